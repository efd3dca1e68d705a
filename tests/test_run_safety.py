"""Run directories under misuse: crafted, truncated, foreign, missing and concurrent files, bad input.

Every case is a user error: the CLI prints one line on stderr and exits 2 (or repairs what it can),
never a traceback, and nothing is executed, overwritten or half-made on the way.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys

import pytest
import torch
from cli_checks import one_line_exit_2 as _one_line_exit_2

from qnav.cli import main
from qnav.config import TrainConfig
from qnav.envs.scenes import TRAIN_PED_DISTANCES, TRAIN_PED_SPEEDS, scene_grid
from qnav.evaluation import evaluate_run
from qnav.rundir import RunDir, atomic_write_bytes
from qnav.trainer import train

ENV = {**TrainConfig().env, "max_steps": 5}
TINY = {"model": "nava2c", "episodes": 2, "checkpoint_every": 1, "snapshot_every": 1, "env": ENV}


def _tiny_run(path, **changes):
    train(TrainConfig(**{**TINY, **changes}), path, progress=False)
    return RunDir(path)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 2-episode run with all three checkpoint kinds, and one with another seed."""
    root = tmp_path_factory.mktemp("runs")
    return _tiny_run(root / "seed0"), _tiny_run(root / "seed1", seed=1)


@pytest.fixture
def run(finished, tmp_path):
    shutil.copytree(finished[0].path, tmp_path / "run")
    return RunDir(tmp_path / "run")


def _resume(run, *flags):
    return ["train", "--out", str(run.path), "--resume", "--no-progress", *flags]


# -- 1. checkpoints load with weights_only=True -----------------------------------------------------


def test_every_real_checkpoint_kind_loads_with_weights_only(run):
    paths = [run.checkpoint_path, run.final_path, *sorted(run.snapshots.glob("episode_*.pt"))]
    assert [p.name for p in paths] == ["checkpoint.pt", "final.pt", "episode_000001.pt", "episode_000002.pt"]
    for path in paths:
        torch.load(path, weights_only=True)  # the independent truth: torch's safe loader accepts them
        assert run.read_checkpoint(path)["config"]["model"] == "nava2c"  # and qnav's loader uses it


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):  # unpickling this object would create the marker file
        return (open, (self.marker, "w"))


def test_a_crafted_checkpoint_is_refused_not_executed(run, tmp_path, capsys):
    marker = tmp_path / "code_ran"
    state = torch.load(run.final_path, weights_only=True)
    torch.save({**state, "payload": _Payload(str(marker))}, run.final_path)
    run.checkpoint_path.unlink()
    _one_line_exit_2(capsys, ["eval", str(run.path), "--limit", "1", "--no-progress"], "final.pt")
    assert not marker.exists()


# -- 2. one trainer per run directory ---------------------------------------------------------------


def test_a_second_trainer_is_refused_naming_the_holder(run, capsys):
    holder = RunDir(run.path)
    holder.acquire_lock()
    try:
        before = run.metrics_path.read_bytes()
        _one_line_exit_2(capsys, _resume(run, "--episodes", "3"), "in use", f"PID {os.getpid()}")
        assert run.metrics_path.read_bytes() == before  # nothing written by the refused trainer
    finally:
        holder.release_lock()


def test_a_dead_trainers_lock_is_taken_over(run, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    run.lock_path.write_text(f"{dead.pid}\n")  # a lock file left by a trainer killed with -9
    stale = run.path / f".checkpoint.pt.{dead.pid}.0123abcd.tmp"  # its half-written temporary file
    stale.write_bytes(b"half")
    assert main(_resume(run, "--episodes", "3")) == 0
    assert [int(r["episode"]) for r in run.read_metrics()] == [0, 1, 2]
    assert not stale.exists()


def test_temporary_files_are_unique_per_writer(tmp_path, monkeypatch):
    target = tmp_path / "checkpoint.pt"
    (tmp_path / "checkpoint.pt.tmp").mkdir()  # the old shared temporary name, taken by someone else
    sources, replace = [], os.replace
    monkeypatch.setattr(os, "replace", lambda src, dst: (sources.append(str(src)), replace(src, dst)))
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "checkpoint.pt.tmp"]
    assert len(set(sources)) == 2 and all(str(os.getpid()) in s for s in sources)


# -- 7. a failed atomic write leaves no temporary file ----------------------------------------------


def test_a_failed_atomic_write_cleans_up(tmp_path, monkeypatch):
    target = tmp_path / "config.json"
    target.write_bytes(b"old")

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space"):
        atomic_write_bytes(target, b"new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]
    assert target.read_bytes() == b"old"


# -- 3. resume checks the metrics rows it keeps ------------------------------------------------------


def _rewrite_rows(run, edit):
    with open(run.metrics_path) as f:
        rows = list(csv.DictReader(f))
    rows = edit(rows)
    with open(run.metrics_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda rows: [rows[1], rows[0]], ["row 1", "episode 1", "expected episode 0"]),  # swapped
        (lambda rows: [{**rows[0], "episode": "junk"}, rows[1]], ["row 1", "junk"]),  # a junk row
        (lambda rows: [rows[0], rows[0], rows[1]], ["row 2", "expected episode 1"]),  # a duplicate
        (lambda rows: [rows[1]], ["row 1", "expected episode 0"]),  # a lost row
    ],
    ids=["swapped", "junk", "duplicate", "lost"],
)
def test_resume_refuses_metrics_rows_that_are_not_episodes_0_to_n(run, capsys, edit, words):
    _rewrite_rows(run, edit)
    before = run.metrics_path.read_bytes()
    _one_line_exit_2(capsys, _resume(run, "--episodes", "3"), "metrics.csv", *words)
    assert run.metrics_path.read_bytes() == before


# -- 4. a missing checkpoint.pt ---------------------------------------------------------------------


def test_a_finished_run_without_checkpoint_pt_is_not_retrained(run, capsys):
    run.checkpoint_path.unlink()
    final = run.final_path.read_bytes()
    rows = run.metrics_path.read_bytes()
    assert main(_resume(run)) == 0
    assert run.final_path.read_bytes() == final and run.metrics_path.read_bytes() == rows


def test_without_checkpoint_pt_and_final_pt_the_newest_snapshot_resumes(run):
    run.checkpoint_path.unlink()
    run.final_path.unlink()
    (run.snapshots / "episode_000002.pt").unlink()  # the newest left is episode 1
    first = run.read_metrics()[0]  # an edit would be refused (the snapshot holds the rows' digest)
    assert main(_resume(run)) == 0
    rows = run.read_metrics()
    assert [int(r["episode"]) for r in rows] == [0, 1]
    # kept from the snapshot's episodes, not retrained from 0: the same row, its wall time included
    assert rows[0] == first and rows[1]["wall_seconds"] != first["wall_seconds"]
    assert torch.load(run.final_path, weights_only=True)["episode"] == 2


def test_episodes_without_any_checkpoint_are_refused(run, capsys):
    for path in (run.checkpoint_path, run.final_path):
        path.unlink()
    shutil.rmtree(run.snapshots)
    _one_line_exit_2(capsys, _resume(run), "no checkpoint", "metrics.csv")
    assert len(run.read_metrics()) == 2


# -- 5. --env is checked before anything exists ------------------------------------------------------


@pytest.mark.parametrize(
    "item, words",
    [
        ("max_ped_speed=-1", ["max_ped_speed"]),
        ("max_steps=abc", ["max_steps", "abc"]),
        ("max_steps=0", ["max_steps"]),
        ('train_grid={"ped_speed": [0.6, 2.0], "ped_distance": [0, 40, 1]}', ["train_grid", "(start, stop, step)"]),
        ("max_step=10", ["max_step", "valid keys", "max_steps"]),
    ],
)
def test_bad_env_values_leave_no_run_directory(tmp_path, capsys, item, words):
    out = tmp_path / "new"
    argv = ["train", "--model", "nava2c", "--episodes", "1", "--no-progress", "--out", str(out)]
    _one_line_exit_2(capsys, [*argv, "--env", item], *words)
    assert not out.exists()
    assert main([*argv, "--env", "max_steps=3"]) == 0  # the corrected command then runs


# -- 6. truncated and foreign checkpoints -----------------------------------------------------------


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_a_truncated_checkpoint_is_named_in_one_line(run, capsys):
    _truncate(run.checkpoint_path)
    final = run.final_path.read_bytes()
    run.final_path.unlink()
    # eval: the only checkpoint is garbled
    _one_line_exit_2(capsys, ["eval", str(run.path), "--limit", "1", "--no-progress"], "checkpoint.pt", "truncated")
    shutil.rmtree(run.snapshots)
    _one_line_exit_2(capsys, _resume(run, "--episodes", "3"), "checkpoint.pt", "truncated")
    # resume: skipped, in one line naming it, for the next good one
    run.final_path.write_bytes(final)
    assert main(_resume(run, "--episodes", "3")) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint.pt is unreadable: truncated" in err[0] and "using" in err[0], err
    assert "final.pt" in err[0], err
    assert [int(r["episode"]) for r in run.read_metrics()] == [0, 1, 2]


def test_eval_falls_back_from_a_bad_final_pt_to_checkpoint_pt(run, capsys):
    _truncate(run.final_path)
    assert main(["eval", str(run.path), "--limit", "1", "--no-progress", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["episodes"] == 1
    assert "final.pt" in captured.err and "checkpoint.pt" in captured.err


def test_a_checkpoint_from_another_run_is_refused(run, finished, capsys):
    shutil.copy(finished[1].final_path, run.final_path)  # seed 1's agent in seed 0's run
    _one_line_exit_2(capsys, ["eval", str(run.path), "--limit", "1", "--no-progress"], "another run", "seed")
    shutil.copy(finished[1].checkpoint_path, run.checkpoint_path)
    _one_line_exit_2(capsys, _resume(run, "--episodes", "3"), "another run", "seed")


def test_resuming_a_finished_run_repairs_a_truncated_final_pt(run, capsys):
    _truncate(run.final_path)
    assert main(_resume(run)) == 0
    assert "run saved" in capsys.readouterr().out
    assert torch.load(run.final_path, weights_only=True)["episode"] == 2  # readable again, the last state


# -- eval: the run's own training grid, partial evaluations, --record -------------------------------


def test_eval_on_train_scenes_uses_the_runs_own_training_grid(tmp_path):
    grid = {"ped_speed": [1.0, 1.5, 0.5], "ped_distance": [0.0, 0.0, 1.0]}  # two scenes
    run = _tiny_run(tmp_path / "grid", episodes=1, env={**ENV, "train_grid": grid})
    result = evaluate_run(run.path, scenes="train", limit=3)
    played = [(e["ped_speed"], e["ped_distance"]) for e in result["episodes"]]
    assert played == [(1.0, 0.0), (1.5, 0.0)]
    assert played != scene_grid(TRAIN_PED_SPEEDS, TRAIN_PED_DISTANCES)[:3]


def test_a_partial_evaluation_does_not_replace_the_full_one(run):
    full = run.path / "eval_test.json"
    full.write_text('{"sentinel": true}\n')
    evaluate_run(run.path, scenes="test", limit=2)
    assert json.loads(full.read_text()) == {"sentinel": True}
    partial = json.loads((run.path / "eval_test_limit2.json").read_text())
    assert partial["limit"] == 2 and partial["metrics"]["episodes"] == 2
    assert run.eval_path("test", limit=2) == run.path / "eval_test_limit2.json"


def test_eval_record_to_an_unwritable_path_fails_before_playing(run, tmp_path, capsys, monkeypatch):
    import qnav.envs

    played = []
    monkeypatch.setattr(qnav.envs, "record_episode", lambda *a, **k: played.append(a))
    target = tmp_path / "no_such_dir" / "episode.gif"
    _one_line_exit_2(capsys, ["eval", str(run.path), "--record", str(target), "--limit", "1"], str(target))
    assert not played


def test_run_directory_names_come_from_one_place(tmp_path):
    run = RunDir(tmp_path)
    names = [
        run.config_path,
        run.metrics_path,
        run.checkpoint_path,
        run.final_path,
        run.snapshot_path(500),
        run.tensorboard,
        run.eval_path("test"),
        run.eval_path("train", deterministic=True),
        run.eval_path("test", limit=200),
    ]
    assert [str(p.relative_to(tmp_path)) for p in names] == [
        "config.json",
        "metrics.csv",
        "checkpoint.pt",
        "final.pt",
        "checkpoints/episode_000500.pt",
        "tensorboard",
        "eval_test.json",
        "eval_train_deterministic.json",
        "eval_test_limit200.json",
    ]


def test_read_checkpoint_refuses_a_file_that_is_not_a_checkpoint(tmp_path):
    from qnav.rundir import RunDirError

    path = tmp_path / "final.pt"
    torch.save({"episode": 1}, path)
    with pytest.raises(RunDirError, match="not a qnav checkpoint"):
        RunDir(tmp_path).read_checkpoint(path)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] == "Z"  # a zombie has exited
    except FileNotFoundError:
        return True


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads process states from /proc")
def test_study_pool_workers_end_when_the_study_is_killed():
    """A study killed with SIGKILL leaves no worker training on (and holding its run's lock)."""
    import signal
    import time

    script = (
        "import multiprocessing as mp, os, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from qnav.study import exit_with_parent\n"
        "if __name__ == '__main__':\n"
        "    pool = ProcessPoolExecutor(1, mp_context=mp.get_context('spawn'), initializer=exit_with_parent,\n"
        "                               initargs=(os.getpid(),))\n"
        "    print(pool.submit(os.getpid).result(), flush=True)\n"
        "    pool.submit(time.sleep, 120)\n"
        "    time.sleep(120)\n"
    )
    study = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(study.stdout.readline())
        assert not _gone(worker)
        os.kill(study.pid, signal.SIGKILL)
        study.wait()
        deadline = time.monotonic() + 15
        while not _gone(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _gone(worker), "the pool worker outlived its killed study"
    finally:
        study.kill()


@pytest.mark.parametrize("workers", [1, 2])
def test_map_in_processes_hands_each_result_or_error_to_its_job(workers):
    import math

    from qnav.study import map_in_processes

    seen = {}

    def each(job, call):
        try:
            seen[job] = call()
        except ValueError as err:  # math.sqrt(-1): one job's error, the others still run
            seen[job] = str(err)

    map_in_processes(math.sqrt, [4.0, -1.0, 9.0], workers, each)
    assert seen == {4.0: 2.0, -1.0: "math domain error", 9.0: 3.0}
    map_in_processes(math.sqrt, [], workers, each)  # nothing to do: no pool
