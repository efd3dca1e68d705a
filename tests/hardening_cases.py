"""Every case of issue 35 (the adversarial pass), run again: CLI, API, run-directory files, study records.

    PYTHONPATH=. python tests/hardening_cases.py [--only WORD] [--timeout 90] [--root CHECKOUT]

``--root`` runs the cases against another checkout's qnav and studies (a baseline).

Each case runs in its own process with a time limit and is classified as

- ``ok``: refused with one line (CLI: exit 2 and one line on stderr; API: ``ValueError`` / ``TypeError``),
  or, for a valid input, accepted (exit 0, or no exception);
- ``traceback``: any other exception, a traceback on stderr, another exit status;
- ``accepted``: an input that must be refused went through (exit 0, or no exception), or a corrupt file
  was used without a line naming it;
- ``hang``: no answer within the time limit (90 s, as the issue's pass used).

Prints one table (cases, tracebacks, silently accepted, hangs per part) and a line per case that is not
``ok``; exits 1 if any case is not ``ok``. Not a pytest module (it takes minutes): ``tests/test_hardening.py``
holds one case of each kind.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
T = ["train", "--episodes", "2", "--env", "max_steps=10", "--no-progress"]
BUDGET = ["budget", "--device", "FakeManilaV2", "--shots", "100"]
STUDIES = ("gradient_methods", "hardware_budget", "learning_check", "noise_sweep", "noisy_training")


@dataclass
class Case:
    part: str  # CLI, API, run-dir files, study records
    name: str
    kind: str  # "cli": qnav argv; "script": python argv; "api": python code
    args: list | str
    expect: str = "refuse"  # "refuse", "accept", or "named": exit 0 allowed if stderr names `words[0]`
    words: tuple = ()  # words the refusal must contain
    setup: object = None  # callable(workdir) run before the case (copies, corruptions)
    check: object = None  # callable(workdir, rc, out, err) -> (status, detail) | None, after the case
    results: dict = field(default_factory=dict)


def _env():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "ignore", "SDL_VIDEODRIVER": "dummy"}
    env.pop("PYTHONSTARTUP", None)
    return env


API_WRAPPER = """
import sys, traceback
try:
{body}
except (ValueError, TypeError) as err:
    text = str(err)
    print("REFUSED " + type(err).__name__ + ": " + text.replace(chr(10), " | "))
    sys.exit(3 if chr(10) in text.strip() else 2)
except BaseException:
    traceback.print_exc()
    sys.exit(1)
print("ACCEPTED")
"""


def run_case(case: Case, work: Path, timeout: float) -> tuple[str, str]:
    if case.setup is not None:
        case.setup(work)
    if case.kind == "cli":
        argv = [PY, "-m", "qnav", *[str(a).format(work=work) for a in case.args]]
    elif case.kind == "script":
        argv = [PY, *[str(a).format(work=work) for a in case.args]]
    else:
        body = textwrap.indent(textwrap.dedent(case.args).format(work=work), "    ")
        argv = [PY, "-c", API_WRAPPER.format(body=body)]
    try:
        proc = subprocess.run(argv, cwd=work, env=_env(), capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "hang", f"no answer in {timeout:g} s"
    rc, out, err = proc.returncode, proc.stdout, proc.stderr
    if case.check is not None:
        verdict = case.check(work, rc, out, err)
        if verdict is not None:
            return verdict
    if "Traceback" in err or rc not in (0, 2) and not (case.kind == "api" and rc == 3):
        lines = err.strip().splitlines()
        return "traceback", f"rc {rc}: {lines[-1] if lines else out.strip()[-200:]}"
    if case.kind == "api":
        said = out.strip().splitlines()[-1] if out.strip() else ""
        if rc == 3:
            return "traceback", f"a refusal of several lines: {said[:200]}"
        refused = said.startswith("REFUSED")
        message = said
    else:
        refused = rc == 2
        lines = [line for line in err.strip().splitlines() if line.strip()]
        if refused and len(lines) != 1:
            return "traceback", f"a refusal of {len(lines)} lines: {' | '.join(lines)[:300]}"
        message = lines[-1] if lines else ""
    if case.expect == "accept":
        return ("ok", message[:200]) if not refused else ("traceback", f"a valid input refused: {message[:200]}")
    if case.expect == "named" and not refused:
        if case.words and case.words[0] in err:
            return "ok", f"used a good file, naming the bad one: {err.strip().splitlines()[-1][:200]}"
        return "accepted", "a corrupt file was used without a line naming it"
    if not refused:
        return "accepted", f"exit {rc}, no refusal: {(err or out).strip()[-200:]}"
    missing = [w for w in case.words if w not in message]
    if missing:
        return "traceback", f"the refusal does not name {missing}: {message[:200]}"
    return "ok", message[:200]


# -- fixtures: a finished 2-episode run, and a tiny finished study ---------------------------------------


def make_fixtures(base: Path) -> None:
    subprocess.run([PY, "-m", "qnav", *T, "--out", str(base / "RUN")], cwd=base, env=_env(), check=True)
    code = textwrap.dedent(
        f"""
        from qnav.study import Preset, Variant, run_study
        preset = Preset(episodes=2, seeds=(0,), window=1, eval_limit=1, env={{"max_steps": 10}}, checkpoint_every=1)
        variants = [Variant("NavA2C", {{"model": "nava2c"}})]
        run_study(variants, preset, {str(base / "STUDY")!r}, progress=False, workers=1)
        """
    )
    subprocess.run([PY, "-c", code], cwd=base, env=_env(), check=True, capture_output=True)


def copy_run(name="run"):
    def setup(work: Path):
        shutil.copytree(work.parent / "RUN", work / name)

    return setup


def copy_study(work: Path):
    shutil.copytree(work.parent / "STUDY", work / "study", symlinks=True)


def _state(path):
    import torch

    return torch.load(path, weights_only=True)


def _save_plain(state, path):
    """A checkpoint written as torch writes it (no qnav digest): what a crafted or older file looks like."""
    import torch

    torch.save(state, path)


def edit_checkpoints(edit):
    """Copy RUN and apply ``edit(state)`` to both of its checkpoints (written without a digest)."""

    def setup(work: Path):
        copy_run()(work)
        for name in ("final.pt", "checkpoint.pt"):
            path = work / "run" / name
            state = _state(path)
            edit(state)
            _save_plain(state, path)

    return setup


def _nan_weights(state):
    key = next(k for k, v in state["agent"].items() if v.is_floating_point())
    state["agent"][key] = state["agent"][key].clone().fill_(float("nan"))


def _missing_key(state):
    state["agent"].pop(next(iter(state["agent"])))


def _wrong_shape(state):
    key = next(k for k, v in state["agent"].items() if v.dim() == 2)
    state["agent"][key] = state["agent"][key][:, :-1].clone()


def _bad_latent(work: Path):
    copy_run()(work)
    for name in ("final.pt", "checkpoint.pt"):
        path = work / "run" / name
        state = _state(path)
        state["config"]["latent_dim"] = -3
        _save_plain(state, path)
    config = json.loads((work / "run" / "config.json").read_text())
    config["latent_dim"] = -3
    (work / "run" / "config.json").write_text(json.dumps(config))


def garble(name: str, seed: int, size: int = 64):
    def setup(work: Path):
        copy_run()(work)
        path = work / "run" / name
        data = bytearray(path.read_bytes())
        rng = random.Random(seed)
        at = rng.randrange(0, len(data) - size)
        data[at : at + size] = bytes(rng.randrange(256) for _ in range(size))
        path.write_bytes(bytes(data))

    return setup


def _garble_metrics_utf8(work: Path):
    copy_run()(work)
    path = work / "run" / "metrics.csv"
    data = bytearray(path.read_bytes())
    data[len(data) // 3 : len(data) // 3 + 8] = b"\xff\xfe\x80\x81\xc3\x28\xa0\xa1"
    path.write_bytes(bytes(data))


def _change_a_digit(work: Path):
    copy_run()(work)
    path = work / "run" / "metrics.csv"
    lines = path.read_text().splitlines(keepends=True)
    cells = lines[1].split(",")
    # the return of episode 0: another value, still a number
    cells[1] = cells[1].replace(cells[1][-1], "9" if cells[1][-1] != "9" else "8")
    lines[1] = ",".join(cells)
    path.write_text("".join(lines))


def _lock_symlink(work: Path):
    copy_run()(work)
    target = work / "precious.txt"
    target.write_text("the user's data\n")
    lock = work / "run" / "train.lock"
    lock.unlink(missing_ok=True)
    lock.symlink_to(target)


def _lock_symlink_check(work, rc, out, err):
    if (work / "precious.txt").read_text() != "the user's data\n":
        return "accepted", "the lock's symlink target was overwritten"
    return None


def _user_tmp(work: Path):
    copy_run()(work)
    (work / "run" / "notes.tmp").write_text("mine\n")
    (work / "run" / "checkpoints").mkdir(exist_ok=True)
    (work / "run" / "checkpoints" / "draft.tmp").write_text("mine too\n")


def _user_tmp_check(work, rc, out, err):
    gone = [p for p in ("notes.tmp", "checkpoints/draft.tmp") if not (work / "run" / p).exists()]
    if gone:
        return "accepted", f"qnav deleted the user's {gone}"
    if rc == 0:
        return "ok", "the user's .tmp files are kept"
    return None


def _reuse_symlink(work: Path):
    copy_study(work)
    run = next((work / "study" / "runs").glob("*/seed0"))
    secret = work / "secret.txt"
    secret.write_text("not for copying\n")
    (run / "notes.txt").symlink_to(secret)


def _reuse_symlink_check(work, rc, out, err):
    copied = work / "new" / "runs"
    leaked = [p for p in copied.rglob("notes.txt")] if copied.exists() else []
    if any(p.is_file() and not p.is_symlink() and p.read_text() == "not for copying\n" for p in leaked):
        return "accepted", "--reuse copied a symlink's target as a regular file"
    if rc == 0 and "symbolic link" not in err:
        return "accepted", "the symlink was dropped without a line"
    if rc == 0:
        return "ok", [line for line in err.splitlines() if "symbolic link" in line][0][:200]
    return None


def _truncate_record(work: Path):
    import gzip

    copy_study(work)
    path = next((work / "study" / "records").rglob("seed0.json.gz"))
    body = json.loads(gzip.decompress(path.read_bytes()))
    for key in body["episodes"]:
        body["episodes"][key] = body["episodes"][key][:1]
    path.write_bytes(gzip.compress(json.dumps(body).encode(), mtime=0))
    shutil.rmtree(work / "study" / "runs")  # the study reads the record alone


def _garble_eval_json(work: Path):
    copy_study(work)
    (work / "study" / "records").rename(work / "study" / "records.away")
    path = next((work / "study" / "runs").rglob("eval_test_limit1.json"))
    path.write_text(path.read_text()[:40])


def _regular_file(work: Path):
    (work / "afile").write_text("a regular file\n")


STUDY_VARIANT = """
from qnav.study import Preset, Variant, load_record, study_status, study_config
preset = Preset(episodes=2, seeds=(0,), window=1, eval_limit=1, env={{"max_steps": 10}}, checkpoint_every=1)
variants = [Variant("NavA2C", {{"model": "nava2c"}})]
"""


def cases() -> list[Case]:
    c = []
    # ---- CLI: huge values ----------------------------------------------------------------------------
    for flags, words in [
        (["--lr", "1e300"], ["--lr"]),
        (["--return-floor", "1e300"], ["--return-floor"]),
        (["--threads", "100000"], ["--threads"]),
        (["--qubits", "1000"], ["qubits"]),
        (["--feature-dim", "1000000000"], ["--feature-dim"]),
        (["--diff-method", "parameter-shift", "--shots", "99999999999999999999"], ["--shots"]),
        (["--diff-method", "spsa", "--spsa-directions", "100000000"], ["--spsa-directions"]),
        (["--env", "grid_resolution=[0.001,0.001]"], ["grid"]),
        (["--num-envs", "100000"], ["--num-envs"]),
        (["--layers", "100000"], ["--layers"]),
        (["--latent-dim", "100000000"], ["--latent-dim"]),
        (["--mitigation", "zne", "--zne-scales", "1,3,100001"], ["--zne-scales"]),
        (["--env", "simulation_frequency=1000000", "--env", "policy_frequency=1"], ["simulation_frequency"]),
        (["--env", "reward_scale=-1"], ["reward_scale"]),
        (["--env", "reward_scale=0"], ["reward_scale"]),
        (["--env", "speed_tau=1e-300"], ["speed_tau"]),
        (["--env", "ped_start_lateral=1e300"], ["ped_start_lateral"]),
        (["--env", "lane_width=1e-9"], ["lane_width"]),
        (["--backend", "device", "--device-noise", ""], ["device_noise"]),
        (["--gate-error", "1e300"], ["--gate-error"]),
        (["--diff-method", "spsa", "--spsa-epsilon", "1e300"], ["--spsa-epsilon"]),
        (["--sil-coef", "1e300"], ["--sil-coef"]),
        (["--mitigation", "zne", "--zne-scales", "1,1,3"], ["--zne-scales", "more than once"]),
    ]:
        c.append(Case("CLI", "T " + " ".join(flags), "cli", [*T, *flags, "--out", "{work}/o"], words=tuple(words)))
    # a run that diverges within the bounds (none does in a few updates: the loss is made NaN from the third
    # update on): the message names the run's settings that can cause it, not only --lr
    c.append(
        Case(
            "CLI",
            "T --gate-error 0.5 --sil-coef 2, diverging",
            "api",
            """
            import contextlib, io, math
            import qnav.a2c
            from qnav.cli import main
            real, calls = qnav.a2c.a2c_loss, []
            def nan_loss(*args, **kwargs):
                calls.append(1)
                loss, parts = real(*args, **kwargs)
                return loss * (math.nan if len(calls) > 2 else 1.0), parts
            qnav.a2c.a2c_loss = nan_loss
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                rc = main(["train", "--episodes", "4", "--env", "max_steps=10", "--no-progress", "--gate-error",
                           "0.5", "--sil-coef", "2", "--out", "{work}/o"])
            if rc != 2 or len(err.getvalue().strip().splitlines()) != 1:
                raise RuntimeError("exit %d: %r" % (rc, err.getvalue()))
            raise ValueError(err.getvalue().strip())
            """,
            words=("diverged", "--lr", "--gate-error 0.5", "--sil-coef 2"),
        )
    )
    c.append(
        Case(
            "CLI",
            "qnav eval RUN --seed 2**64-1",
            "cli",
            ["eval", "run", "--limit", "2", "--seed", str(2**64 - 1), "--no-progress"],
            expect="accept",
            setup=copy_run(),
        )
    )
    c.append(
        Case(
            "CLI",
            "qnav eval RUN --record ''",
            "cli",
            ["eval", "run", "--record", "", "--limit", "1", "--no-progress"],
            words=("--record",),
            setup=copy_run(),
        )
    )
    for flags, words in [
        (["--num-envs", "100000000"], ["--num-envs"]),
        (["--zne-scales", "1,3,100001"], ["--zne-scales"]),
        (["--mitigation", "zne", "--zne-scales", "1,3,100001"], ["--zne-scales"]),
        (["--latent-dim", "100000"], ["--latent-dim"]),
        (["--layers", "100000"], ["--layers"]),
        (["--qubits", "1000"], ["qubits"]),
        (["--shots", "99999999999999999999"], ["--shots"]),
        (["--steps", "100000000"], ["--steps", "at most 10000"]),
    ]:
        c.append(Case("CLI", "qnav budget " + " ".join(flags), "cli", [*BUDGET, *flags], words=tuple(words)))
    c.append(
        Case(
            "CLI",
            "noisy_training --seeds 100000000 --status",
            "script",
            [
                str(ROOT / "studies/noisy_training.py"),
                "--preset",
                "smoke",
                "--seeds",
                "100000000",
                "--status",
                "--out",
                "{work}/s",
            ],
            words=("--seeds",),
        )
    )
    for study in STUDIES:
        c.append(
            Case(
                "CLI",
                f"{study} --status --out FILE",
                "script",
                [str(ROOT / f"studies/{study}.py"), "--status", "--out", "{work}/afile"],
                words=("afile",),
                setup=_regular_file,
            )
        )

    # ---- API -------------------------------------------------------------------------------------------
    qcritic = """
    import torch
    from qnav import QIDEP, make_backend
    from qnav.critic import QuantumCritic, ClassicalCritic
    q = QuantumCritic(QIDEP(2, 1, 6), make_backend("exact"))
    """
    qcritic = textwrap.dedent(qcritic)
    for name, line in [
        ("QuantumCritic(x.half())", "q(torch.randn(3, 6).half())"),
        ("QuantumCritic(x on device meta)", "q(torch.randn(3, 6, device='meta'))"),
        ("QuantumCritic(x of width 7)", "q(torch.randn(3, 7))"),
        (
            "QuantumCritic(input_norm='batch')(x of width 7)",
            "QuantumCritic(QIDEP(2, 1, 6), make_backend('exact'), input_norm='batch')(torch.randn(3, 7))",
        ),
        (
            "QuantumCritic(NaN in its linear head)",
            "q.linear.weight.data.fill_(float('nan'))\nprint(q(torch.randn(3, 6)))",
        ),
        ("QuantumCritic(x with NaN)", "q(torch.full((3, 6), float('nan')))"),
        ("ClassicalCritic(6)(x of width 7)", "ClassicalCritic(6)(torch.randn(3, 7))"),
        ("ClassicalCritic(6)(x.half())", "ClassicalCritic(6)(torch.randn(3, 6).half())"),
        ("ClassicalCritic(6)(x on device meta)", "ClassicalCritic(6)(torch.randn(3, 6, device='meta'))"),
        ("ClassicalCritic(6)(x with NaN)", "print(ClassicalCritic(6)(torch.full((3, 6), float('nan'))))"),
        (
            "ClassicalCritic(NaN weights)",
            "k = ClassicalCritic(6)\nk.net[0].weight.data.fill_(float('nan'))\nprint(k(torch.randn(3, 6)))",
        ),
        ("make_backend('exact', gate_error=1e300)", "make_backend('exact', gate_error=1e300)"),
        (
            "QuantumCritic(spsa_epsilon=1e300)",
            "QuantumCritic(QIDEP(2, 1, 6), make_backend('shots', shots=10), 'spsa', spsa_epsilon=1e300)",
        ),
        (
            "TrainConfig(spsa_epsilon=1e300)",
            "from qnav.config import TrainConfig\nTrainConfig(diff_method='spsa', spsa_epsilon=1e300).validate()",
        ),
        ("TrainConfig(lr=1e300)", "from qnav.config import TrainConfig\nTrainConfig(lr=1e300).validate()"),
        ("TrainConfig(qubits=40)", "from qnav.config import TrainConfig\nTrainConfig(qubits=40).validate()"),
        (
            "TrainConfig(num_envs=512, qubits=12)",
            "from qnav.config import TrainConfig\nTrainConfig(num_envs=512, qubits=12).validate()",
        ),
    ]:
        c.append(Case("API", name, "api", qcritic + line))
    for name, line in [
        ("QIDEP(np.int64(2), 1, 6)", "import numpy as np\nfrom qnav import QIDEP\nQIDEP(np.int64(2), 1, 6)"),
        (
            "TrainConfig(episodes=np.int64(10))",
            "import json, numpy as np\nfrom qnav.config import TrainConfig\n"
            "json.dumps(TrainConfig(episodes=np.int64(10), lr=np.float32(0.5)).validate().to_dict())",
        ),
        (
            "ClassicalCritic(np.int64(6))",
            "import numpy as np\nfrom qnav.critic import ClassicalCritic\nClassicalCritic(np.int64(6))",
        ),
    ]:
        c.append(Case("API", name, "api", line, expect="accept"))
    for seed, expect in (("-1", "refuse"), ("1.5", "refuse"), (str(2**64 - 1), "accept"), (str(2**64), "refuse")):
        c.append(
            Case(
                "API",
                f"evaluate_run(seed={seed})",
                "api",
                f"from qnav.evaluation import evaluate_run\nevaluate_run('{{work}}/run', limit=1, seed={seed})",
                expect=expect,
                setup=copy_run(),
            )
        )
    for name, edit, words in [
        ("load_agent(missing keys)", _missing_key, ("final.pt", "missing")),
        ("load_agent(a wrong-shape tensor)", _wrong_shape, ("final.pt", "shape")),
        ("load_agent(NaN weights)", _nan_weights, ("final.pt", "finite")),
    ]:
        c.append(
            Case(
                "API",
                name,
                "api",
                "from qnav.factory import load_agent\nload_agent('{work}/run')",
                words=words,
                setup=edit_checkpoints(edit),
            )
        )
    c.append(
        Case(
            "API",
            "load_agent(latent_dim=-3)",
            "api",
            "from qnav.factory import load_agent\nload_agent('{work}/run')",
            words=("latent_dim",),
            setup=_bad_latent,
        )
    )

    # ---- run-directory files ----------------------------------------------------------------------------
    resume = ["train", "--out", "run", "--resume", "--episodes", "3", "--no-progress"]
    evaluate = ["eval", "run", "--limit", "1", "--no-progress"]
    c.append(
        Case(
            "run-dir files",
            "--resume, metrics.csv not UTF-8",
            "cli",
            resume,
            words=("metrics.csv",),
            setup=_garble_metrics_utf8,
        )
    )
    c.append(
        Case(
            "run-dir files",
            "--resume, a changed digit in metrics.csv",
            "cli",
            resume,
            words=("metrics.csv",),
            setup=_change_a_digit,
        )
    )
    for name, edit, words in [
        ("NaN weights", _nan_weights, ("finite",)),
        ("missing keys", _missing_key, ("missing",)),
        ("a wrong-shape tensor", _wrong_shape, ("shape",)),
    ]:
        c.append(
            Case(
                "run-dir files",
                f"qnav eval, checkpoints with {name}",
                "cli",
                evaluate,
                words=(".pt", *words),
                setup=edit_checkpoints(edit),
            )
        )
        c.append(
            Case(
                "run-dir files",
                f"--resume, checkpoints with {name}",
                "cli",
                resume,
                words=("checkpoint.pt", *words),
                setup=edit_checkpoints(edit),
            )
        )
    c.append(
        Case("run-dir files", "qnav eval, config latent_dim=-3", "cli", evaluate, words=("latent",), setup=_bad_latent)
    )
    for i in range(20):
        c.append(
            Case(
                "run-dir files",
                f"qnav eval, final.pt garbled (64 bytes, #{i})",
                "cli",
                evaluate,
                expect="named",
                words=("final.pt",),
                setup=garble("final.pt", i),
            )
        )
    for i in range(3):
        c.append(
            Case(
                "run-dir files",
                f"--resume, checkpoint.pt garbled (64 bytes, #{i})",
                "cli",
                resume,
                expect="named",
                words=("checkpoint.pt",),
                setup=garble("checkpoint.pt", 100 + i),
            )
        )
    c.append(
        Case(
            "run-dir files",
            "train.lock a symlink to the user's file",
            "cli",
            resume,
            words=("train.lock", "symbolic link"),
            setup=_lock_symlink,
            check=_lock_symlink_check,
        )
    )
    c.append(
        Case(
            "run-dir files",
            "the user's *.tmp files in the run dir",
            "cli",
            resume,
            expect="accept",
            setup=_user_tmp,
            check=_user_tmp_check,
        )
    )

    # ---- study records, eval json, --reuse ----------------------------------------------------------------
    c.append(
        Case(
            "study records",
            "a record with truncated curves",
            "api",
            STUDY_VARIANT + "print(study_status(variants, preset, '{work}/study'))",
            words=("seed0.json.gz",),
            setup=_truncate_record,
        )
    )
    c.append(
        Case(
            "study records",
            "a record with truncated curves (load_record)",
            "api",
            STUDY_VARIANT + "import glob\nload_record(glob.glob('{work}/study/records/*/seed0.json.gz')[0], "
            "study_config(variants[0], preset, 0), 1)",
            words=("seed0.json.gz",),
            setup=_truncate_record,
        )
    )
    c.append(
        Case(
            "study records",
            "a garbled eval_*.json",
            "api",
            STUDY_VARIANT + "print(study_status(variants, preset, '{work}/study'))",
            words=("eval_test_limit1.json",),
            setup=_garble_eval_json,
        )
    )
    c.append(
        Case(
            "study records",
            "--reuse from a run dir holding a symlink",
            "api",
            STUDY_VARIANT + "from qnav.study.reuse import copy_equal_run\n"
            "import pathlib\nprint(copy_equal_run(pathlib.Path('{work}/new/runs/nava2c/seed0'), "
            "study_config(variants[0], preset, 0), ['{work}/study']))",
            words=("symbolic link",),
            setup=_reuse_symlink,
            check=_reuse_symlink_check,
        )
    )
    return c


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=None, help="run the cases whose name contains this")
    parser.add_argument("--timeout", type=float, default=90.0)
    parser.add_argument("--keep", action="store_true", help="keep the work folders")
    parser.add_argument("--root", default=None, help="the checkout whose qnav and studies run (default this one)")
    args = parser.parse_args()
    global ROOT
    if args.root is not None:
        ROOT = Path(args.root).resolve()
    base = Path(tempfile.mkdtemp(prefix="qnav-hardening-"))
    started = time.time()
    make_fixtures(base)
    chosen = [c for c in cases() if args.only is None or args.only in c.name]
    table: dict[str, dict[str, int]] = {}
    failures = []
    for i, case in enumerate(chosen):
        work = base / f"case{i:03d}"
        work.mkdir()
        status, detail = run_case(case, work, args.timeout)
        row = table.setdefault(case.part, {"cases": 0, "traceback": 0, "accepted": 0, "hang": 0})
        row["cases"] += 1
        if status != "ok":
            row[status] += 1
            failures.append(f"{status:<9} [{case.part}] {case.name}: {detail}")
        print(f"{status:<9} {case.name}: {detail}", file=sys.stderr, flush=True)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    print("| part | cases | traceback | silently accepted | hang |")
    print("|---|---|---|---|---|")
    for part, row in table.items():
        print(f"| {part} | {row['cases']} | {row['traceback']} | {row['accepted']} | {row['hang']} |")
    total = {k: sum(r[k] for r in table.values()) for k in ("cases", "traceback", "accepted", "hang")}
    print(f"| all | {total['cases']} | {total['traceback']} | {total['accepted']} | {total['hang']} |")
    print(f"\n{len(failures)} of {total['cases']} cases not ok ({time.time() - started:.0f} s)")
    for line in failures:
        print(line)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
