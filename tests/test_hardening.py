"""Hardening (issue 35): one case of each kind of the adversarial pass, as a test.

Bounded settings (refused in one line before anything is allocated), checkpoint and metrics digests
(any changed byte is found), load-time validation, the critics' input checks, the divergence message,
the lock and the temporary files, ``--reuse`` and study records. ``tests/hardening_cases.py`` re-runs
every case the issue lists (minutes); this module keeps one of each kind in the suite.
"""

from __future__ import annotations

import dataclasses
import gzip
import hashlib
import io
import json
import math
import os
import random
import re
import shutil
import typing
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_checks import one_line_exit_2 as _one_line_exit_2

from qnav import QIDEP, make_backend
from qnav.cli import main
from qnav.config import ConfigError, TrainConfig, bounds_text, field_type
from qnav.critic import ClassicalCritic, QuantumCritic
from qnav.envs.pedestrian_crossing import validate_env_config
from qnav.factory import load_agent
from qnav.rundir import DIGEST_PREFIX, RunDir, RunDirError, check_digest, with_digest
from qnav.study import records
from qnav.trainer import train

ENV = {"max_steps": 5}
TINY = {"model": "nava2c", "episodes": 2, "checkpoint_every": 1, "snapshot_every": 1, "env": ENV}
DOCS = Path(__file__).resolve().parent.parent / "docs" / "bounds.md"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    path = tmp_path_factory.mktemp("runs") / "run"
    train(TrainConfig(**TINY), path, progress=False)
    return RunDir(path)


@pytest.fixture
def run(finished, tmp_path):
    shutil.copytree(finished.path, tmp_path / "run")
    return RunDir(tmp_path / "run")


# -- 1. every numeric setting has a bound, declared once, documented, checked before allocation -----------


def _numeric_fields():
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        kind, _ = field_type(hints[f.name])
        if kind in (int, float):
            yield f, kind


def test_every_numeric_setting_has_an_upper_bound_in_the_flag_help_and_the_docs(capsys):
    fields = list(_numeric_fields())
    assert len(fields) > 30
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    docs = DOCS.read_text()
    for f, _ in fields:
        assert "max" in f.metadata, f"{f.name} has no upper bound"
        assert bounds_text(f.metadata) in help_text, f.name  # the generated help states it
        assert f"`{f.name}`" in docs, f"{f.name} is not in docs/bounds.md#training-settings"


@pytest.mark.parametrize("name", [f.name for f, _ in _numeric_fields()])
def test_a_setting_just_beyond_its_bound_is_refused_naming_the_bound(name):
    f = next(f for f, _ in _numeric_fields() if f.name == name)
    kind = next(k for g, k in _numeric_fields() if g.name == name)
    high = f.metadata["max"]
    beyond = high + 1 if kind is int else high * (1 + 1e-9) + 1e-12
    with pytest.raises(ConfigError, match=rf"{name} must be .*{re.escape(bounds_text(f.metadata))}") as err:
        TrainConfig(**{name: beyond}).validate()
    assert err.value.field == name


def test_a_bound_is_checked_before_anything_is_built(tmp_path, capsys, monkeypatch):
    import qnav.circuit
    import qnav.envs.pedestrian_crossing
    import qnav.trainer

    def refuse(*args, **kwargs):
        raise AssertionError("built before the settings were checked")

    monkeypatch.setattr(qnav.trainer, "train", refuse)  # no run and no env gets made
    monkeypatch.setattr(qnav.envs.pedestrian_crossing.PedestrianCrossingEnv, "__init__", refuse)
    built, real = [], qnav.circuit.QIDEP.__init__

    def record(self, *args, **kwargs):
        built.append(args)
        real(self, *args, **kwargs)

    monkeypatch.setattr(qnav.circuit.QIDEP, "__init__", record)  # validate builds the (bounded) circuit only
    out = str(tmp_path / "o")
    _one_line_exit_2(capsys, ["train", "--num-envs", "100000", "--out", out], "--num-envs", "in [1, 1024]")
    _one_line_exit_2(capsys, ["train", "--layers", "100000", "--out", out], "--layers", "in [1, 100]")
    _one_line_exit_2(capsys, ["train", "--env", "grid_resolution=[0.001,0.001]", "--out", out], "--env", "65,536")
    assert not (tmp_path / "o").exists() and built == [(2, 1, 6)]


def test_an_update_that_cannot_fit_this_machine_is_refused_with_its_estimate(monkeypatch):
    import qnav.config

    # the estimate is the formula of TrainConfig.update_memory: 125 inputs x 2^14 amplitudes x 16 bytes x 84 gates
    parts = TrainConfig(qubits=14).validate().update_memory()
    assert parts["critic"] == 125 * 2**14 * 16 * 84
    monkeypatch.setattr(qnav.config, "machine_memory", lambda: 4 * 2**30)  # a 4 GiB machine
    with pytest.raises(ConfigError, match=r"about 2\.\d+ GiB .* 4 GiB; lower --qubits") as err:
        TrainConfig(qubits=14).validate()
    assert err.value.field == "qubits"
    TrainConfig(qubits=12).validate()  # 4 times smaller: fits
    # the budget simulates nothing: the same circuit's budget is not refused for its state
    TrainConfig(qubits=14, backend="shots", shots=10, diff_method="parameter-shift").validate(memory=False)


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"reward_scale": 0}, "reward_scale"),
        ({"reward_scale": -1}, "reward_scale"),
        ({"speed_tau": 1e-300}, "speed_tau"),
        ({"speed_tau": 0.025}, "half a simulation step"),  # dt / speed_tau = 2 at 20 Hz: oscillates for ever
        ({"ped_start_lateral": 1e300}, "ped_start_lateral"),
        ({"ped_end_lateral": -7.5}, "ped_end_lateral"),
        ({"lane_width": 1e-9}, "lane_width"),
        ({"simulation_frequency": 1000, "policy_frequency": 1, "max_steps": 125}, "simulation steps"),
        ({"grid_resolution": [0.001, 0.001]}, "grid_resolution"),
        ({"train_grid": {"ped_speed": [0, 5, 1e-9], "ped_distance": [0, 40, 1]}}, "train_grid"),
        ({"max_steps": 10_001}, "max_steps"),
    ],
)
def test_env_settings_without_physical_sense_are_refused(overrides, words):
    with pytest.raises(ValueError, match=words):
        validate_env_config(overrides)


def test_a_speed_controller_that_overshoots_but_settles_is_valid():
    validate_env_config({"speed_tau": 0.04})  # dt / speed_tau = 1.25 at 20 Hz (test_batched plays it)
    validate_env_config({"speed_tau": 0.5 / 20 * (1 + 1e-9)})


def test_budget_and_study_bounds_answer_in_one_line(capsys, tmp_path):
    budget = ["budget", "--device", "FakeManilaV2", "--shots", "100"]
    _one_line_exit_2(capsys, [*budget, "--layers", "100000"], "--layers", "in [1, 100]")
    _one_line_exit_2(capsys, [*budget, "--num-envs", "100000000"], "--num-envs")
    _one_line_exit_2(capsys, [*budget[:-1], "99999999999999999999"], "--shots", "in [1, 10000000]")
    from qnav.study import study_main

    (tmp_path / "afile").write_text("mine\n")
    for argv, words in [
        (["--seeds", "100000000", "--status", "--out", str(tmp_path / "s")], "--seeds must be in [1, 1000]"),
        (["--status", "--out", str(tmp_path / "afile")], "is a file"),
    ]:
        with pytest.raises(SystemExit) as exit_:
            study_main("x", {"quick": None}, lambda *a: None, tmp_path, argv, variants=[])
        assert exit_.value.code == 2 and words in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == "mine\n"


def test_numpy_numbers_are_valid_settings():
    assert QIDEP(np.int64(2), np.int32(1), np.int64(6)).num_angles == 10
    config = TrainConfig(episodes=np.int64(10), lr=np.float32(0.5), seed=np.uint64(3)).validate()
    assert (type(config.episodes), type(config.lr), type(config.seed)) == (int, float, int)
    json.dumps(config.to_dict())  # config.json can be written
    assert ClassicalCritic(np.int64(6))(torch.zeros(2, 6)).shape == (2, 1)


def test_threads_beyond_this_machines_cores_are_refused_to_train_but_a_stored_run_stays_loadable(run, monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 1)  # a machine smaller than the one that trained the run
    with pytest.raises(ConfigError, match=r"at most this machine's 1 CPU cores to train here, got 2") as err:
        TrainConfig(threads=2).validate()
    assert err.value.field == "threads"
    TrainConfig(threads=2).validate(memory=False)  # within the fixed bound (1024): a valid config anywhere
    config = json.loads(run.config_path.read_text())
    run.config_path.write_text(json.dumps({**config, "threads": 2}))
    _edit_checkpoints(run, lambda state: state["config"].update(threads=2))
    agent, loaded, _ = load_agent(run.path)  # qnav eval of a run trained with 2 threads, on 1 core
    assert loaded.threads == 2


# -- 2. checkpoint and metrics digests -----------------------------------------------------------------


def test_a_checkpoint_carries_the_sha256_of_its_bytes_in_its_zip_comment(finished):
    data = finished.final_path.read_bytes()
    comment = zipfile.ZipFile(io.BytesIO(data)).comment  # an independent zip reader finds it
    assert comment.startswith(DIGEST_PREFIX)
    # the digest is hashlib's SHA-256 of the file as torch wrote it (an empty comment)
    original = data[: -len(comment) - 2] + b"\x00\x00"
    assert comment[len(DIGEST_PREFIX) :].decode() == hashlib.sha256(original).hexdigest()
    assert check_digest(data) is True and check_digest(original) is None  # a file before digests: unchecked
    assert with_digest(original) == data
    assert torch.load(io.BytesIO(data), weights_only=True)["episode"] == 2  # torch still reads it


def test_twenty_random_garblings_of_a_checkpoint_are_all_detected(finished, tmp_path):
    data = finished.final_path.read_bytes()
    rng = random.Random(35)
    path = tmp_path / "final.pt"
    detected = 0
    for _ in range(20):
        garbled = bytearray(data)
        at = rng.randrange(0, len(data) - 64)
        garbled[at : at + 64] = bytes(rng.randrange(256) for _ in range(64))
        assert bytes(garbled) != data
        path.write_bytes(bytes(garbled))
        with pytest.raises(RunDirError, match=r"final\.pt is (garbled|unreadable)"):
            RunDir(tmp_path).read_checkpoint(path)
        detected += 1
    assert detected == 20


def test_a_garbled_checkpoint_is_skipped_for_the_next_good_one_in_one_line(run, capsys):
    data = bytearray(run.checkpoint_path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one bit pattern inside a tensor: torch alone would load it
    run.checkpoint_path.write_bytes(bytes(data))
    assert main(["train", "--out", str(run.path), "--resume", "--episodes", "3", "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint.pt is garbled" in err[0] and "using" in err[0], err
    assert [int(r["episode"]) for r in run.read_metrics()] == [0, 1, 2]


@pytest.mark.parametrize("edit", ["digit", "utf8"])
def test_resume_refuses_metrics_rows_that_differ_from_the_checkpoints_digest(run, capsys, edit):
    lines = run.metrics_path.read_bytes().splitlines(keepends=True)
    if edit == "digit":  # episode 0's return, another number: a row the old check (numbers, in order) kept
        cells = lines[1].split(b",")
        cells[1] = cells[1][:-1] + (b"1" if cells[1][-1:] != b"1" else b"2")
        lines[1] = b",".join(cells)
    else:
        lines[1] = lines[1][:5] + b"\xff\xfe" + lines[1][7:]
    run.metrics_path.write_bytes(b"".join(lines))
    before = run.metrics_path.read_bytes()
    words = ("rows 1-2 differ", "SHA-256") if edit == "digit" else ("not UTF-8",)
    _one_line_exit_2(capsys, ["train", "--out", str(run.path), "--resume", "--episodes", "3"], "metrics.csv", *words)
    assert run.metrics_path.read_bytes() == before


# -- 3. load-time validation -----------------------------------------------------------------------------


def _edit_checkpoints(run, edit):
    for path in (run.final_path, run.checkpoint_path):
        state = torch.load(path, weights_only=True)
        edit(state)
        torch.save(state, path)  # no digest: as a crafted file or one from before digests


def _nan(state):
    state["agent"]["actor.net.0.weight"] = torch.full_like(state["agent"]["actor.net.0.weight"], math.nan)


def _missing(state):
    del state["agent"]["lstm.weight_hh"]


def _shape(state):
    state["agent"]["actor.net.0.weight"] = state["agent"]["actor.net.0.weight"][:, :-1].clone()


def _latent(state):
    state["config"]["latent_dim"] = -3


@pytest.mark.parametrize(
    "edit, words",
    [(_nan, "not finite"), (_missing, "missing 1 key"), (_shape, "has shape"), (_latent, "latent_dim")],
    ids=["nan", "missing", "shape", "config"],
)
def test_load_agent_and_resume_check_the_config_keys_shapes_and_finiteness(run, capsys, edit, words):
    if edit is _latent:  # config.json says so too, else the checkpoint is another run's
        config = json.loads(run.config_path.read_text())
        run.config_path.write_text(json.dumps({**config, "latent_dim": -3}))
    _edit_checkpoints(run, edit)
    with pytest.raises(RunDirError, match=words) as err:
        load_agent(run.path)
    assert str(run.path) in str(err.value) and len(str(err.value).splitlines()) == 1
    _one_line_exit_2(capsys, ["eval", str(run.path), "--limit", "1", "--no-progress"], words)
    if edit is not _latent:  # (--resume refuses config.json's latent_dim before any checkpoint is read)
        _one_line_exit_2(
            capsys, ["train", "--out", str(run.path), "--resume", "--episodes", "3"], "checkpoint.pt", words
        )


def test_evaluation_seeds_are_checked_and_every_seed_below_2_to_the_64_is_valid(run):
    from qnav.evaluation import evaluate_run

    for seed, error in ((-1, ValueError), (1.5, TypeError), (2**64, ValueError)):
        with pytest.raises(error, match="seed must be"):
            evaluate_run(run.path, limit=1, seed=seed)
    top = evaluate_run(run.path, limit=2, seed=2**64 - 1)  # its second scene's seed wraps to 0
    assert top["metrics"]["episodes"] == 2


def test_an_agent_is_evaluated_as_its_run_and_a_bad_request_is_named(run):
    """evaluate_agent (an agent that is not a run's) plays and counts as evaluate_run does for the run's agent,
    and both refuse a bad grid or scene limit with its value, before anything is played."""
    from qnav.evaluation import evaluate_agent, evaluate_run
    from qnav.factory import load_agent

    agent, _, env = load_agent(run.path, critic=False)
    saved = evaluate_run(run.path, scenes="train", limit=3, deterministic=True)
    metrics, outcomes = evaluate_agent(agent, env, scenes="train", limit=3, deterministic=True)
    assert metrics == saved["metrics"] and outcomes == saved["episodes"]
    for kwargs, words in (
        (dict(scenes="tset"), "scenes must be one of .* got 'tset'"),
        (dict(limit=0), "limit must be a positive integer, got 0"),
        (dict(limit=True), "limit must be a positive integer, got True"),
    ):
        with pytest.raises(ValueError, match=words):
            evaluate_agent(agent, env, **kwargs)
        with pytest.raises(ValueError, match=words):
            evaluate_run(run.path, **kwargs)


# -- 4. the critics check their input --------------------------------------------------------------------


@pytest.mark.parametrize(
    "x, error, words",
    [
        (torch.zeros(3, 6, dtype=torch.float16), TypeError, "float32 or float64"),
        (torch.zeros(3, 6, device="meta"), ValueError, "device meta"),
        (torch.zeros(3, 7), ValueError, r"shape \[B, 6\]"),
        (torch.full((3, 6), math.nan), ValueError, "NaN"),
    ],
    ids=["half", "device", "width", "nan"],
)
@pytest.mark.parametrize("kind", ["quantum", "quantum-batchnorm", "classical"])
def test_a_critic_refuses_bad_inputs_with_its_own_message(kind, x, error, words):
    if kind == "classical":
        critic, who = ClassicalCritic(6), "ClassicalCritic"
    else:
        norm = "batch" if kind == "quantum-batchnorm" else "none"
        critic, who = QuantumCritic(QIDEP(2, 1, 6), make_backend("exact"), input_norm=norm), "QuantumCritic"
    with pytest.raises(error, match=words) as err:
        critic(x)
    assert who in str(err.value)


def test_a_non_finite_value_anywhere_in_a_critics_forward_pass_is_refused():
    quantum = QuantumCritic(QIDEP(2, 1, 6), make_backend("exact"))
    classical = ClassicalCritic(6)
    x = torch.randn(3, 6)
    assert torch.isfinite(quantum(x)).all() and torch.isfinite(classical(x)).all()
    with torch.no_grad():
        quantum.linear.bias.fill_(math.inf)
        classical.net[3].weight.fill_(math.nan)
    with pytest.raises(ValueError, match="linear head weights bias"):
        quantum(x)
    with pytest.raises(ValueError, match="net.3.weight"):
        classical(x)
    with pytest.raises(ValueError, match="gate_error must be a finite number in"):
        make_backend("exact", gate_error=1e300)


# -- 5. the divergence message names what can cause it ---------------------------------------------------


def test_the_divergence_stop_names_the_runs_settings_that_can_cause_it(tmp_path, capsys, monkeypatch):
    import qnav.a2c

    real, calls = qnav.a2c.a2c_loss, []

    def nan_after_two_updates(*args, **kwargs):  # no bounded setting diverges in a few updates: force it
        calls.append(1)
        loss, parts = real(*args, **kwargs)
        return loss * (math.nan if len(calls) > 2 else 1.0), parts

    monkeypatch.setattr(qnav.a2c, "a2c_loss", nan_after_two_updates)
    out = tmp_path / "diverged"
    flags = ["--episodes", "4", "--checkpoint-every", "1", "--no-progress", "--env", "max_steps=5"]
    err = _one_line_exit_2(
        capsys,
        ["train", *flags, "--gate-error", "0.5", "--sil-coef", "2", "--out", str(out)],
        "diverged at episode 2",
        "--lr 0.003",
        "--gate-error 0.5",
        "--sil-coef 2",
    )
    assert "--spsa-epsilon" not in err  # a setting at its default is not named
    from qnav.config import DIVERGENCE_SETTINGS

    assert set(DIVERGENCE_SETTINGS) <= {f.name for f in dataclasses.fields(TrainConfig)}
    checkpoint = torch.load(out / "checkpoint.pt", weights_only=True)
    assert checkpoint["episode"] == 2 and not (out / "final.pt").exists()
    assert all(bool(torch.isfinite(v).all()) for v in checkpoint["agent"].values())


# -- 6. the lock, temporary files and --reuse follow no symlink and delete nothing of the user's ------------


def test_a_symlinked_lock_is_refused_and_its_target_untouched(run, tmp_path, capsys):
    target = tmp_path / "precious.txt"
    target.write_text("the user's data\n")
    run.lock_path.unlink(missing_ok=True)
    run.lock_path.symlink_to(target)
    _one_line_exit_2(capsys, ["train", "--out", str(run.path), "--resume", "--episodes", "3"], "symbolic link")
    assert target.read_text() == "the user's data\n"
    run.lock_path.unlink()
    os.mkfifo(run.lock_path)  # not a regular file either
    _one_line_exit_2(capsys, ["train", "--out", str(run.path), "--resume", "--episodes", "3"], "not a regular file")


def test_taking_the_lock_removes_only_qnavs_own_stale_temporary_files(run):
    dead = 2**22 + 12345  # above the default pid_max: no such process
    ours = run.path / f".checkpoint.pt.{dead}.0123abcd.tmp"
    theirs = [run.path / "notes.tmp", run.path / ".draft.tmp", run.snapshots / f"episode.{dead}.tmp"]
    for path in [ours, *theirs]:
        path.write_text("x")
    run.acquire_lock()
    run.release_lock()
    assert not ours.exists() and all(p.read_text() == "x" for p in theirs)


def test_a_symlink_named_like_qnavs_temporary_files_is_not_followed_or_removed(run, tmp_path):
    dead = 2**22 + 12345
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "data.txt").write_text("the user's data\n")
    stale_there = precious / f".episode_000001.pt.{dead}.0123abcd.tmp"  # qnav's name, in the user's folder
    stale_there.write_text("x")
    link = run.path / f".checkpoint.pt.{dead}.89abcdef.tmp"
    link.symlink_to(precious / "data.txt")
    shutil.rmtree(run.snapshots)
    run.snapshots.symlink_to(precious)  # checkpoints/ a link to the user's folder: not searched
    run.acquire_lock()
    run.release_lock()
    assert link.is_symlink() and (precious / "data.txt").read_text() == "the user's data\n"
    assert stale_there.read_text() == "x"


def test_reuse_refuses_to_copy_a_run_that_holds_a_symlink(tmp_path, capsys):
    from qnav.study import Preset, Variant, run_dir_for, study_config
    from qnav.study.reuse import copy_equal_run

    preset = Preset(episodes=2, seeds=(0,), window=1, eval_limit=1, env=ENV, checkpoint_every=1)
    variant = Variant("NavA2C", {"model": "nava2c"})
    config = study_config(variant, preset, 0)
    source = run_dir_for(tmp_path / "other", variant, 0)
    train(TrainConfig.from_dict(config), source, progress=False)
    secret = tmp_path / "secret.txt"
    secret.write_text("not for copying\n")
    (source / "notes.txt").symlink_to(secret)
    target = run_dir_for(tmp_path / "new", variant, 0)
    assert copy_equal_run(target, config, [tmp_path / "other"]) is None
    assert "notes.txt is a symbolic link" in capsys.readouterr().err and not target.exists()
    (source / "notes.txt").unlink()
    assert copy_equal_run(target, config, [tmp_path / "other"]) == source  # without it, the copy is made


# -- 7. study records and saved evaluations --------------------------------------------------------------


def test_a_record_is_checked_against_its_declared_lengths_and_a_bad_eval_json_is_named(run, tmp_path):
    from qnav.study import saved_evaluation

    curves = {key: [0.0, 1.0] for key in records.CURVES}
    totals = dict.fromkeys(records.TOTALS, 1.0)
    evaluation = {"limit": 1, "seed": 0, "deterministic": False, "draws": "per-scene", "metrics": {"episodes": 1}}
    good = records.write(tmp_path / "good.json.gz", {"episodes": 2}, curves, totals, evaluation)
    assert records.read(good)["curves"]["goal"].tolist() == [0.0, 1.0]
    body = json.loads(gzip.decompress(good.read_bytes()))
    for change, words in [
        (lambda b: b["episodes"].update({k: v[:1] for k, v in b["episodes"].items()}), "has 1 values"),
        (lambda b: b["episodes"].update(goal=[0, 7]), "other than 0 and 1"),
        (lambda b: b["totals"].pop("circuits"), "lack 'circuits'"),
        (lambda b: b["evaluation"]["metrics"].update(episodes=5), "played 5 episodes"),
    ]:
        bad = json.loads(json.dumps(body))
        change(bad)
        path = tmp_path / "bad.json.gz"
        path.write_bytes(gzip.compress(json.dumps(bad).encode(), mtime=0))
        with pytest.raises(records.RecordError, match=rf"bad\.json\.gz is not a complete qnav record: .*{words}"):
            records.read(path)
    saved = run.eval_path("test", limit=1)
    saved.write_text('{"metrics": {"episodes"')
    with pytest.raises(RunDirError, match=r"eval_test_limit1\.json is unreadable"):
        saved_evaluation(run.path, 1)


def test_scratch_of_dead_processes_is_removed_and_nothing_else(tmp_path):
    from qnav.rundir import remove_scratch_of_dead

    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    dead, live = tmp_path / ".seed0.replay-999999999", tmp_path / f".seed0.replay-{os.getpid()}"
    link, file, other = tmp_path / ".seed0.replay-999999998", tmp_path / ".seed0.replay-999999997", tmp_path / "seed0"
    for folder in (dead, live, other):
        folder.mkdir()
    link.symlink_to(target, target_is_directory=True)
    file.write_text("not a scratch directory")
    remove_scratch_of_dead(tmp_path, ".seed0.replay-")
    assert not dead.exists() and live.is_dir() and other.is_dir() and file.is_file()
    assert link.is_symlink() and (target / "keep.txt").exists()
