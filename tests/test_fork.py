"""A run forked from a snapshot and continued under a later schedule is the run that schedule trains from the start."""

import shutil

import pytest
import torch

from qnav.cli import main
from qnav.config import ConfigError
from qnav.factory import load_agent
from qnav.rundir import ForeignCheckpoint, RunDir, RunDirError
from qnav.trainer import train

# 10 episodes, 2 per update (updates start at 0, 2, ..., 8), a snapshot after episode 4. The decaying run's learning
# rate and entropy bonus fall from episode 0.4 * 9 = 3.6 on: episodes 0-3 keep the constant run's values and episode 4,
# the first the fork plays, already has lower ones (an off-by-one in the check would refuse the fork).
COMMON = dict(model="nava2c", episodes=10, num_envs=2, checkpoint_every=2, snapshot_every=4, lr=0.01)
COMMON |= dict(entropy_coef=0.01, entropy_coef_final=0.01)
DECAY = dict(lr_final=0.0, lr_decay_start=0.4, entropy_coef_final=0.0, entropy_decay_start=0.4)


def _weights(run):
    return torch.load(RunDir(run).final_path, weights_only=False)["agent"]


@pytest.fixture
def runs(tmp_path, short_config):
    constant = train(short_config(12, **COMMON), tmp_path / "constant", progress=False)
    decaying = short_config(12, **{**COMMON, **DECAY})
    from_start = train(decaying, tmp_path / "from-start", progress=False)
    return tmp_path, constant, decaying, from_start


def test_a_fork_continued_under_a_late_decay_equals_the_decaying_run_from_its_start(runs, read_metrics):
    tmp_path, constant, decaying, from_start = runs
    assert decaying.lr_at(3) == 0.01 and decaying.lr_at(4) < 0.01  # the decay acts from the fork's first update
    assert decaying.entropy_coef_at(3) == 0.01 and decaying.entropy_coef_at(4) < 0.01  # A2C reads it per episode
    before = sorted((p.name, p.read_bytes()) for p in constant.rglob("*") if p.is_file())
    fork = RunDir(tmp_path / "fork")
    fork.fork(constant, 4)
    assert [int(r["episode"]) for r in fork.read_metrics()] == [0, 1, 2, 3]
    snapshot = torch.load(constant / "checkpoints" / "episode_000004.pt", weights_only=False)
    assert fork.read_config() == snapshot["config"]  # the config it was written with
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
    tmp_path, constant, _, _ = runs
    fork = RunDir(tmp_path / "fork")
    fork.fork(constant, 4)
    early = short_config(12, **COMMON, lr_final=0.0, lr_decay_start=0.3)  # falls from episode 2.7 on
    with pytest.raises(ConfigError, match=r"lr_final=0.0, lr_decay_start=0.3: the learning rate of episode 3, "):
        train(early, fork.path, resume=True, progress=False)
    entropy = short_config(12, **{**COMMON, "entropy_coef_final": 0.0})  # decays from episode 0
    with pytest.raises(ConfigError, match=r"entropy_coef_final=0.0: the entropy bonus of episode 1, "):
        train(entropy, fork.path, resume=True, progress=False)
    longer = short_config(12, **{**COMMON, "episodes": 12, "entropy_coef_final": 0.0})
    with pytest.raises(ConfigError, match=r"entropy_coef_final=0.0 and episodes=12 \(was 10\): the entropy bonus of"):
        train(longer, fork.path, resume=True, progress=False)
    other = short_config(12, **{**COMMON, "lr": 0.02})
    with pytest.raises(ConfigError, match="started with lr=0.01, not 0.02"):
        train(other, fork.path, resume=True, progress=False)


def test_the_command_line_checks_a_forks_schedule_against_its_checkpoint(runs, capsys, read_metrics):
    # a fork killed after its config.json was rewritten, before its next checkpoint: the CLI judged a change
    # against config.json while the trainer judged it against the checkpoint, and its refusal was a traceback
    tmp_path, constant, decaying, from_start = runs
    fork = RunDir(tmp_path / "fork")
    fork.fork(constant, 4)
    fork.write_config(decaying.to_dict())
    assert main(["train", "--out", str(fork.path), "--resume", "--episodes", "6", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episodes=6 (was 10)" in err[0] and "learning rate of episode 3" in err[0], err
    assert main(["train", "--out", str(fork.path), "--resume", "--no-progress"]) == 0
    assert read_metrics(fork.path, drop=["wall_seconds"]) == read_metrics(from_start, drop=["wall_seconds"])


def test_a_checkpoint_that_played_another_schedule_is_still_another_runs(runs):
    tmp_path, constant, _, from_start = runs
    copy = tmp_path / "copy"
    shutil.copytree(constant, copy)
    (copy / "final.pt").write_bytes((from_start / "final.pt").read_bytes())  # the decaying run's agent
    with pytest.raises(ForeignCheckpoint, match=r"played episode 4 with the learning rate"):
        load_agent(copy)


def test_fork_names_a_missing_snapshot_and_refuses_an_existing_run(runs):
    tmp_path, constant, _, from_start = runs
    with pytest.raises(RunDirError, match=r"no snapshot of episode 2; it keeps \[4, 8"):
        RunDir(tmp_path / "new").fork(constant, 2)
    with pytest.raises(RunDirError, match="already holds a run"):
        RunDir(from_start).fork(constant, 4)


@pytest.mark.parametrize("damage", ["edited", "cut"])
def test_a_fork_refused_for_its_rows_leaves_nothing(runs, damage):
    tmp_path, constant, _, _ = runs
    lines = RunDir(constant).metrics_path.read_text().splitlines(keepends=True)
    if damage == "edited":
        lines[2] = lines[2].replace(",", ",9", 1)  # episode 1's return edited
    else:
        lines = lines[:3]  # episodes 0-1 only
    RunDir(constant).metrics_path.write_text("".join(lines))
    with pytest.raises(RunDirError, match=r"rows 1-4 are missing or differ from those .*episode_000004.pt was written"):
        RunDir(tmp_path / "new").fork(constant, 4)
    assert not (tmp_path / "new").exists() and not list(tmp_path.glob(".new.fork-*"))
