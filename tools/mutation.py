"""Mutation testing of qnav's scientific core with mutmut 3 (docs/test-strength.md#how-it-is-run).

    python tools/mutation.py run [--sample K] [--max-children N]   # mutate and test; resumable
    python tools/mutation.py report [--sample K] [--csv PATH]      # the score, and every survivor
    (both take --seed S, and --exclude-seed S0 for a fresh sample disjoint from seed S0's)

mutmut's settings are in ``pyproject.toml`` (``[tool.mutmut]``): the files it mutates (``only_mutate``),
the tests it may run (``pytest_add_cli_args_test_selection``) and the plugin that pre-imports the heavy
libraries for its forked test runs (``tests/mutation_preload.py``). For each mutant mutmut runs only the
selected tests that called the mutated function when the unmutated suite ran (its "stats" run).

Two files are mutated only in part, so :data:`SCOPE` names the functions, as mutmut names their
mutants: the reward terms and outcome flags of the env, once per env (``qnav.envs.pedestrian_crossing``,
and ``qnav.envs.batched``, which computes the same terms in arrays), and the episodes' outcomes in
``qnav.rollout``. Every other file of ``only_mutate`` is in the scope whole (the QPU-time model is
``qnav/backends/qpu_time.py``; ``qnav/hardware.py`` keeps only the budget, which trains, out of scope).

``run`` hands mutmut the names of the mutants in the scope that have no result yet (mutmut re-tests
every mutant named on its command line, so naming only the unfinished ones resumes; on a fresh start
mutmut first generates the mutants and runs its stats on :data:`BOOTSTRAP`'s few). ``--sample K``
tests a seeded random sample of ``K`` of them (the whole scope is some 4,000 mutants, several hours
on two shared cores): ``report --sample K`` (the same ``K`` and ``--seed``) gives the sample's score
with its 95 % Clopper-Pearson interval as the estimate of the whole scope's.

mutmut writes under ``mutants/`` (not committed). It copies the sources there once (the tests on
every run): after a change to ``qnav/``, delete ``mutants/`` and run again. Not part of ``.ci/run``.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import hashlib
import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTANTS = ROOT / "mutants"

_ENV_CLASS = "qnav.envs.pedestrian_crossing.xǁPedestrianCrossingEnvǁ"
# The reward terms and outcome flags of the env: the terms, the boxes and speeds they test, goal,
# termination and truncation, the info flags, and the step that assembles them.
_ENV_METHODS = (
    "_relative_pedestrian",
    "_in_box",
    "_speed_factor",
    "_near_miss",
    "_in_hit_area",
    "_rewards",
    "_reward",
    "_goal_reached",
    "_is_terminated",
    "_is_truncated",
    "_info",
    "step",
)
_BATCHED_CLASS = "qnav.envs.batched.xǁBatchedCrossingǁ"
# The same in the batched env: goal, distance, the status flags, the boxes, the terms, the info, the step.
_BATCHED_METHODS = ("_goal_at", "_distance", "_status", "_in_box", "_speed_factor", "_rewards", "_info", "step")

SCOPE = (
    "qnav.noise.*",
    "qnav.gradients.*",
    "qnav.circuit.*",
    "qnav.backends.density.*",
    "qnav.backends.sampling.*",
    "qnav.backends.transpiled.*",
    "qnav.backends.qpu_time.*",
    "qnav.mitigation.*",
    "qnav.statistics.*",
    "qnav.diagnostics.*",
    *(f"{_ENV_CLASS}{name}__mutmut_*" for name in _ENV_METHODS),
    *(f"{_BATCHED_CLASS}{name}__mutmut_*" for name in _BATCHED_METHODS),
    "qnav.rollout.x_collect_episodes__*",
    "qnav.rollout.x_replay_actions__*",
)

# Each mutmut process (and every test run it forks) may allocate at most this much: a mutant that loops
# forever appending (``pack_jobs`` with ``start -= fit``) took 22 GB of a shared 24 GB machine before the
# kernel killed it (mutmut calls that a segfault). Capped, it stops growing and mutmut's CPU-time limit
# ends it: a timeout, which counts as killed. mutmut's clean run of every selected test passes under it.
MEMORY_CAP_BYTES = 8 * 2**30

BOOTSTRAP = "qnav.noise._checks.*"  # a handful of mutants, to make mutmut generate the others on a fresh start

# mutmut's exit codes (mutmut.stats.status_by_exit_code); anything else is "suspicious"
STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped", 35: "suspicious"}
STATUS |= {36: "timeout", 37: "caught by type check", -24: "timeout", 24: "timeout", 152: "timeout", 255: "timeout"}
STATUS |= {-11: "segfault", -9: "segfault", None: "not checked"}


def in_scope(name: str) -> bool:
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in SCOPE)


def results() -> dict[str, str]:
    """Every mutant of the scope that mutmut has generated, and its status."""
    out = {}
    for meta in sorted(MUTANTS.rglob("*.py.meta")):
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            if in_scope(name):
                out[name] = STATUS.get(code, "suspicious")
    return out


def mutmut_command() -> list[str]:
    exe = Path(sys.executable).with_name("mutmut")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "mutmut"]


def sample_of(names, k: int | None, seed: int, exclude_seeds=()) -> list[str]:
    """A seeded random ``k`` of ``names`` (all of them when ``k`` is None), in name order.

    The ``k`` names whose keyed hash (BLAKE2b of the seed and the name) is smallest: a uniform random
    sample that stays the same when mutants are added or removed elsewhere (a code change), and the
    sample of ``k`` is the first ``k`` of every larger one (a run stopped early leaves a smaller sample
    whole).

    Samples of different seeds are independent, so they overlap (two samples of 100 of some 4,800 share
    about 2): ``exclude_seeds`` leaves out the sample of ``k`` of each of those seeds first, which gives a
    uniform random ``k`` of the mutants they did not sample (an unbiased score of a suite whose gaps were
    closed for an earlier sample)."""
    names = sorted(names)
    if exclude_seeds and k is not None:
        excluded = {n for s in exclude_seeds for n in sample_of(names, k, s)}
        names = [n for n in names if n not in excluded]
    if k is None or k >= len(names):
        return names

    def key(name: str) -> bytes:
        return hashlib.blake2b(f"{seed}:{name}".encode(), digest_size=16).digest()

    return sorted(sorted(names, key=key)[:k])


def _mutmut(max_children: int, names) -> int:
    # the forked test runs must import the mutated copy under mutants/, not this checkout's qnav
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("OMP_NUM_THREADS", "1")  # forked workers: one thread each (and no fork inside a thread pool)
    command = ["nice", "-n", "10", *mutmut_command(), "run", "--max-children", str(max_children), *names]
    return subprocess.call(command, cwd=ROOT, env=env, preexec_fn=_cap_memory)


def _cap_memory() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_DATA, (MEMORY_CAP_BYTES, MEMORY_CAP_BYTES))


def run(max_children: int, k: int | None, seed: int, exclude_seeds=()) -> int:
    if not (MUTANTS.exists() and results()):
        code = _mutmut(max_children, [BOOTSTRAP])
        if code != 0 or not results():
            return code or 1
    known = results()
    names = [n for n in sample_of(known, k, seed, exclude_seeds) if known[n] == "not checked"]
    if not names:
        print("every mutant asked for has a result: `report` shows them (delete mutants/ to start again)")
        return 0
    return _mutmut(max_children, names)


def report(csv_path: Path | None, k: int | None, seed: int, exclude_seeds=()) -> int:
    known = results()
    if not known:
        print("no results under mutants/: run `python tools/mutation.py run` first")
        return 1
    found = {n: known[n] for n in sample_of(known, k, seed, exclude_seeds)}
    counts = Counter(found.values())
    disjoint = f", disjoint from seed {', '.join(map(str, exclude_seeds))}'s" if exclude_seeds else ""
    what = f"a sample of {len(found)} (seed {seed}{disjoint}) of the {len(known)}" if k is not None else f"{len(found)}"
    print(f"{what} mutants in the scope: " + ", ".join(f"{n} {s}" for s, n in counts.most_common()))
    decided = counts["killed"] + counts["timeout"] + counts["survived"]
    if decided:
        from scipy.stats import binomtest

        killed = decided - counts["survived"]
        ci = binomtest(killed, decided).proportion_ci(0.95, method="exact")
        print(
            f"killed {killed} of {decided} tested (a timeout counts as killed): {100 * killed / decided:.1f} % "
            f"[{100 * ci.low:.1f}, {100 * ci.high:.1f}] (95 %, Clopper-Pearson), equivalent mutants included"
        )
    for name, status in found.items():
        if status in ("survived", "no tests", "suspicious", "segfault"):
            print(f"{status}: {name}")
    if csv_path is not None:
        with open(csv_path, "w", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(["mutant", "status"])
            writer.writerows(sorted((n, status) for n, status in found.items() if status != "not checked"))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="mutate the scope and run the tests (resumable)")
    p_run.add_argument("--max-children", type=int, default=1, help="parallel test runs (default 1)")
    p_report = sub.add_parser("report", help="the score and the survivors")
    p_report.add_argument("--csv", type=Path, default=None, help="write the status of every mutant tested to this CSV")
    for p in (p_run, p_report):
        p.add_argument("--sample", type=int, default=None, metavar="K", help="a seeded random K of the mutants")
        p.add_argument("--seed", type=int, default=0, help="the sample's seed (default 0)")
        p.add_argument(
            "--exclude-seed",
            type=int,
            action="append",
            default=[],
            metavar="SEED",
            help="leave out the sample of the same K at this seed (repeatable): a fresh sample, disjoint from it",
        )
    args = parser.parse_args(argv)
    if args.sample is not None and args.sample < 1:
        parser.error(f"--sample must be >= 1, got {args.sample}")
    if args.exclude_seed and args.sample is None:
        parser.error("--exclude-seed needs --sample")
    if args.seed in args.exclude_seed:
        parser.error(f"--exclude-seed {args.seed} is the sample's own --seed")
    if args.command == "run":
        if args.max_children < 1:
            parser.error(f"--max-children must be >= 1, got {args.max_children}")
        return run(args.max_children, args.sample, args.seed, args.exclude_seed)
    return report(args.csv, args.sample, args.seed, args.exclude_seed)


if __name__ == "__main__":
    sys.exit(main())
