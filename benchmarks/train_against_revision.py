"""Whole-run NavA2C throughput at the learning check's settings: this checkout against an earlier revision.

Issue 30's whole-run target is relative to the trainer as it was when the issue was filed (main at 3389aea,
before the batched env and the trainer work that came with it), not to the highway-env path of the current
trainer, which shares the trainer's later savings. This checks that revision out into a temporary git
worktree and times both in turn, ``--rounds`` times each (old, new, old, new, ...), each pass in its own
process with one torch thread: NavA2C (latent_dim 6) with the learning check's training and env settings (16
envs, failure replay 0.5, entropy 0.005, gamma 0.99 ** 10; 0.5 s decisions, 50 per episode, 10 km/h steps,
the pedestrian-speed channel), ``--episodes`` timed episodes after one warm-up update, seed 0, process CPU
time with the cost of a resume that trains nothing subtracted (as ``benchmarks/train_throughput.py`` does).
Both write ``metrics.csv``; the columns the old one has are compared cell by cell (``wall_seconds`` aside),
so the two time the same episodes.

    python benchmarks/train_against_revision.py [--revision 3389aea] [--episodes 160] [--rounds 4] [--json]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the learning check's settings (studies/learning_check.py TRAINING, ENV, NAVA2C), spelled out: the old
# revision reads them through its own TrainConfig, which names them the same
ENV = {"policy_frequency": 2, "max_steps": 50, "speed_step_kmh": 10.0, "ped_speed_channel": True}
TRAINING = {
    "model": "nava2c",
    "latent_dim": 6,
    "num_envs": 16,
    "scene_sampling": "failures",
    "failure_fraction": 0.5,
    "entropy_coef": 0.005,
    "entropy_coef_final": 0.005,
    "gamma": 0.99 ** (20 / ENV["policy_frequency"]),
}


def one_pass(checkout: str, episodes: int, metrics_out: str) -> None:
    """Run in a child process: time one training run of the qnav in ``checkout``; print a JSON line."""
    sys.path.insert(0, checkout)
    import time

    import torch

    torch.set_num_threads(1)
    import qnav
    from qnav.config import TrainConfig
    from qnav.trainer import train

    if not Path(qnav.__file__).resolve().is_relative_to(Path(checkout).resolve()):
        raise SystemExit(f"imported qnav from {qnav.__file__}, not from the checkout under test")
    n = TRAINING["num_envs"]
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        config = TrainConfig(episodes=episodes + n, seed=0, env=dict(ENV), **TRAINING)
        warm_up = TrainConfig(**{**config.to_dict(), "episodes": n})
        train(warm_up, run, progress=False)
        setup = time.process_time()
        train(warm_up, run, resume=True, progress=False)
        setup = time.process_time() - setup
        cpu = time.process_time()
        train(config, run, resume=True, progress=False)
        cpu = time.process_time() - cpu - setup
        Path(metrics_out).write_bytes((run / "metrics.csv").read_bytes())
    load = f"{os.getloadavg()[0]:.2f}"  # what else loads the machine, at the pass's end
    print(json.dumps({"episodes_per_cpu_s": episodes / cpu, "cpu_s": cpu, "load": load}))


def differing_cells(old_csv: Path, new_csv: Path) -> tuple[int, int]:
    """Cells of the old ``metrics.csv``'s columns (but ``wall_seconds``) that differ in the new one, and their count."""
    old, new = (list(csv.DictReader(p.open())) for p in (old_csv, new_csv))
    columns = [c for c in old[0] if c != "wall_seconds"]
    if len(old) != len(new):
        return len(old) * len(columns), len(old) * len(columns)
    return sum(a[c] != b.get(c) for a, b in zip(old, new, strict=True) for c in columns), len(old) * len(columns)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--revision", default="3389aea", help="the earlier git revision (default: issue 30's filing)")
    parser.add_argument("--episodes", type=int, default=160, help="timed episodes per pass (a multiple of 16)")
    parser.add_argument("--rounds", type=int, default=4, help="passes of each, alternated")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child", nargs=3, metavar=("CHECKOUT", "EPISODES", "METRICS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return one_pass(args.child[0], int(args.child[1]), args.child[2])
    if args.episodes < 16 or args.episodes % 16 or args.rounds < 1:
        parser.error(f"--episodes={args.episodes} must be a positive multiple of 16 and --rounds={args.rounds} >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), args.revision], check=True)
        try:
            rates: dict[str, list[float]] = {"old": [], "new": []}
            loads = []
            for _ in range(args.rounds):
                for name, checkout in (("old", old), ("new", ROOT)):
                    cmd = [sys.executable, __file__, "--child", str(checkout), str(args.episodes), f"{tmp}/{name}.csv"]
                    line = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1]
                    result = json.loads(line)
                    rates[name].append(result["episodes_per_cpu_s"])
                    loads.append(result["load"])
            cells = differing_cells(Path(tmp) / "old.csv", Path(tmp) / "new.csv")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=False)
    ratios = [b / a for a, b in zip(rates["old"], rates["new"], strict=True)]
    logs = [math.log(r) for r in ratios]
    report = {"revision": args.revision, "episodes": args.episodes, **rates, "ratios": ratios, "loads": loads}
    report["differing_cells"], report["cells"] = cells
    report["geometric_mean_ratio"] = math.exp(statistics.fmean(logs))
    if len(logs) > 1:
        from scipy import stats

        half = stats.t.ppf(0.975, len(logs) - 1) * statistics.stdev(logs) / math.sqrt(len(logs))
        report["ratio_95"] = [math.exp(statistics.fmean(logs) - half), math.exp(statistics.fmean(logs) + half)]
    if args.json:
        print(json.dumps(report, indent=2))
        return report
    print(f"NavA2C, the learning check's settings, {args.episodes} timed episodes per pass, one torch thread; "
          f"episodes per CPU second, {args.revision} against this checkout, alternated")  # fmt: skip
    for k, (a, b) in enumerate(zip(rates["old"], rates["new"], strict=True)):
        print(f"round {k + 1}: {args.revision} {a:6.2f}  this checkout {b:6.2f}  ratio {b / a:5.2f}x")
    interval = report.get("ratio_95")
    extra = f", 95 % [{interval[0]:.2f}, {interval[1]:.2f}] over rounds" if interval else ""
    print(f"ratio (geometric mean) {report['geometric_mean_ratio']:.2f}x{extra}; target 4x")
    print(f"metrics.csv: {cells[0]} of {cells[1]} cells differ (the old run's columns, wall_seconds aside)")
    print(f"load average (1 min) at each pass: {' '.join(loads)}")
    return report


if __name__ == "__main__":
    main()
