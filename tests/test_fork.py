"""A run forked from a snapshot and continued under a later schedule is the run that schedule trains from the start."""

import pytest
import torch

from qnav.config import ConfigError
from qnav.rundir import RunDir, RunDirError
from qnav.trainer import train

# 10 episodes, 2 per update (updates start at 0, 2, ..., 8), a snapshot after episode 4. The decaying run's learning
# rate falls from episode 0.45 * 9 = 4.05 on, so episodes 0-4 share the constant run's rate and the fork at 4 is
# exact; the update at episode 6 is the first with a lower rate, which rows 8-9 and the final weights show.
COMMON = dict(model="nava2c", episodes=10, num_envs=2, checkpoint_every=2, snapshot_every=4, lr=0.01)
COMMON |= dict(entropy_coef=0.01, entropy_coef_final=0.01)


def _weights(run):
    return torch.load(RunDir(run).final_path, weights_only=False)["agent"]


@pytest.fixture
def runs(tmp_path, short_config):
    constant = train(short_config(12, **COMMON), tmp_path / "constant", progress=False)
    decaying = short_config(12, **COMMON, lr_final=0.0, lr_decay_start=0.45)
    from_start = train(decaying, tmp_path / "from-start", progress=False)
    return tmp_path, constant, decaying, from_start


def test_a_fork_continued_under_a_late_decay_equals_the_decaying_run_from_its_start(runs, read_metrics):
    tmp_path, constant, decaying, from_start = runs
    assert decaying.lr_at(4) == 0.01 and decaying.lr_at(6) < 0.01  # the decay does act after the fork
    before = sorted((p.name, p.read_bytes()) for p in constant.rglob("*") if p.is_file())
    fork = RunDir(tmp_path / "fork")
    fork.fork(constant, 4)
    assert [int(r["episode"]) for r in fork.read_metrics()] == [0, 1, 2, 3]
    # a kill right after the trainer wrote the new config.json: the forked checkpoint still loads
    fork.write_config(decaying.to_dict())
    assert fork.load_checkpoint()["episode"] == 4
    train(decaying, fork.path, resume=True, progress=False)
    assert read_metrics(fork.path, drop=["wall_seconds"]) == read_metrics(from_start, drop=["wall_seconds"])
    assert read_metrics(fork.path, drop=["wall_seconds"]) != read_metrics(constant, drop=["wall_seconds"])
    ours, theirs, unchanged = _weights(fork.path), _weights(from_start), _weights(constant)
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert not all(torch.equal(ours[k], unchanged[k]) for k in ours)
    assert sorted((p.name, p.read_bytes()) for p in constant.rglob("*") if p.is_file()) == before  # source unchanged


def test_a_schedule_change_that_reaches_played_episodes_is_refused(runs, short_config):
    tmp_path, constant, decaying, _ = runs
    fork = RunDir(tmp_path / "fork")
    fork.fork(constant, 4)
    early = short_config(12, **COMMON, lr_final=0.0, lr_decay_start=0.3)  # falls from episode 2.7 on
    with pytest.raises(ConfigError, match=r"lr_final=0.0: it changes the learning rate of episode 3 \(0.01 ->"):
        train(early, fork.path, resume=True, progress=False)
    other = short_config(12, **{**COMMON, "lr": 0.02})
    with pytest.raises(ConfigError, match="started with lr=0.01, not 0.02"):
        train(other, fork.path, resume=True, progress=False)


def test_fork_names_a_missing_snapshot_and_refuses_an_existing_run(runs):
    tmp_path, constant, _, from_start = runs
    with pytest.raises(RunDirError, match=r"no snapshot of episode 2; it keeps \[4, 8"):
        RunDir(tmp_path / "new").fork(constant, 2)
    with pytest.raises(RunDirError, match="already holds a run"):
        RunDir(from_start).fork(constant, 4)


def test_fork_refuses_rows_that_differ_from_the_snapshots(runs):
    tmp_path, constant, _, _ = runs
    lines = RunDir(constant).metrics_path.read_text().splitlines(keepends=True)
    lines[2] = lines[2].replace(",", ",9", 1)  # episode 1's return edited
    RunDir(constant).metrics_path.write_text("".join(lines))
    with pytest.raises(RunDirError, match=r"rows 1-4 differ from those .*episode_000004.pt was written after"):
        RunDir(tmp_path / "new").fork(constant, 4)
    assert not RunDir(tmp_path / "new").exists()
