"""What the yield-noise study's branching rests on: a run started from another run's checkpoint
(``init_from``, qnav.initialisation), a snapshot at the first update that reaches a level
(qnav.callbacks.LevelSnapshot) and the critic diagnostics split by scene group (qnav.callbacks.CriticSplit);
neither callback changes what is trained."""

import csv
import math
from pathlib import Path

import pytest
import torch

from qnav.callbacks import Callback, CriticSplit, LevelSnapshot, read_split
from qnav.cli import main
from qnav.config import ConfigError, TrainConfig
from qnav.learning_speed import Level, reach_episode
from qnav.rundir import RunDir, RunDirError
from qnav.trainer import train

ENV = {"max_steps": 6}
# a noisy critic (shots), so that the diagnostics differ from the noiseless twin; constant schedules
NOISY = dict(
    model="navq", diff_method="parameter-shift", shots=100, num_envs=2, entropy_coef_final=None, env=ENV, seed=3
)


def _rows(run) -> list[dict]:
    with open(Path(run) / "metrics.csv") as f:
        return list(csv.DictReader(f))


def _scenes(run) -> list[tuple[float, float]]:
    return [(float(r["ped_speed"]), float(r["ped_distance"])) for r in _rows(run)]


def _same_training(a, b) -> None:
    rows_a, rows_b = _rows(a), _rows(b)
    assert len(rows_a) == len(rows_b)
    for x, y in zip(rows_a, rows_b, strict=True):
        assert {k: v for k, v in x.items() if k != "wall_seconds"} == {
            k: v for k, v in y.items() if k != "wall_seconds"
        }


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """The reference run: 8 episodes, 2 per update, a kept snapshot after every update."""
    out = tmp_path_factory.mktemp("plain") / "run"
    train(TrainConfig(**NOISY, episodes=8, snapshot_every=2), out, progress=False)
    return out


def test_the_level_snapshot_is_the_state_of_the_update_that_reaches_the_level_and_changes_nothing(plain, tmp_path):
    scenes = _scenes(plain)
    goals = [int(r["goal"]) for r in _rows(plain)]
    # a level the run reaches at episode 3 (selected: the scenes of episodes 0-2; share 0): update [2, 4)
    level = Level(3, 0.0)
    selected = scenes[:3]
    flags = [s in set(selected) for s in scenes]
    assert reach_episode(flags, goals, level) == 3
    run = tmp_path / "run"
    snapshot = LevelSnapshot(run, selected, level, name="yield_level")
    split = CriticSplit(run, selected)
    train(TrainConfig(**NOISY, episodes=8, snapshot_every=2), run, progress=False, callbacks=[split, snapshot])
    _same_training(plain, run)
    state = torch.load(snapshot.path, weights_only=True)
    assert (state["level_reached"], state["episode"]) == (3, 4)
    reference = torch.load(RunDir(plain).snapshot_path(4), weights_only=True)
    for key, value in reference["agent"].items():
        assert torch.equal(state["agent"][key], value), key
    assert state["return_moments"] == reference["return_moments"]


def test_the_critic_split_on_every_scene_is_the_updates_own_diagnostics(plain, tmp_path):
    run = tmp_path / "run"
    split = CriticSplit(run, _scenes(plain))  # every episode's scene is selected
    train(TrainConfig(**NOISY, episodes=8), run, progress=False, callbacks=[split])
    _same_training(plain, run)
    rows, metrics = read_split(run / CriticSplit.FILE), _rows(run)
    assert [int(r["episode"]) for r in rows] == [0, 2, 4, 6]
    for row in rows:
        first = int(row["episode"])
        steps = sum(int(m["steps"]) for m in metrics[first : first + 2])
        assert int(row["rows_selected"]) == steps and int(row["rows_other"]) == 0
        for key in ("value_rmse", "grad_cos_hidden", "value_explained_variance"):
            # critic_diagnostics' value on all rows; it computes in the values' float32, the split in float64,
            # so they agree to float32 rounding (about 1e-7 of the variance ratio)
            assert float(row[f"{key}_selected"]) == pytest.approx(float(row[key]), rel=1e-5, abs=1e-6), key
            assert math.isnan(float(row[f"{key}_other"]))
        assert float(row["value_rmse"]) > 0  # shot noise: the values differ from the noiseless twin's


def test_the_critic_split_into_two_groups_adds_up(plain, tmp_path):
    run = tmp_path / "run"
    scenes = _scenes(plain)
    selected = scenes[::3]
    train(TrainConfig(**NOISY, episodes=8), run, progress=False, callbacks=[CriticSplit(run, selected)])
    metrics = _rows(run)
    for row in read_split(run / CriticSplit.FILE):
        first = int(row["episode"])
        episodes = metrics[first : first + 2]
        chosen = [(float(m["ped_speed"]), float(m["ped_distance"])) in set(selected) for m in episodes]
        assert int(row["selected_episodes"]) == sum(chosen)
        n_sel = sum(int(m["steps"]) for m, c in zip(episodes, chosen, strict=True) if c)
        n_all = sum(int(m["steps"]) for m in episodes)
        assert (int(row["rows_selected"]), int(row["rows_other"])) == (n_sel, n_all - n_sel)
        # mean squared error over all rows = the groups' row-weighted mean
        parts = [(int(row[f"rows_{g}"]), float(row[f"value_rmse_{g}"])) for g in ("selected", "other")]
        pooled = sum(n * r**2 for n, r in parts if n) / n_all
        assert math.sqrt(pooled) == pytest.approx(float(row["value_rmse"]), rel=1e-5)


def test_a_killed_run_resumes_with_each_updates_split_row_once(plain, tmp_path):
    class Kill(Callback):
        """Dies in the third update, after the split row was written and before its checkpoint."""

        def on_update_end(self, state, batch, losses):
            if batch.first == 4:
                raise KeyboardInterrupt

    run = tmp_path / "run"
    selected = _scenes(plain)[:4]
    config = TrainConfig(**NOISY, episodes=8, checkpoint_every=2)
    with pytest.raises(KeyboardInterrupt):
        train(config, run, progress=False, callbacks=[CriticSplit(run, selected), Kill()])
    assert [int(r["episode"]) for r in read_split(run / CriticSplit.FILE)] == [0, 2, 4]
    train(config, run, resume=True, progress=False, callbacks=[CriticSplit(run, selected)])
    whole = tmp_path / "whole"
    train(config, whole, progress=False, callbacks=[CriticSplit(whole, selected)])
    assert read_split(run / CriticSplit.FILE) == read_split(whole / CriticSplit.FILE)
    _same_training(whole, run)


def test_a_run_started_from_a_checkpoint_has_its_agent_and_return_moments_and_a_fresh_optimizer(plain, tmp_path):
    class Start(Callback):
        def on_training_start(self, state):
            self.agent = {k: v.clone() for k, v in state.agent.state_dict().items()}
            self.moments = state.moments.state_dict()
            self.optimizer = state.optimizer.state_dict()
            self.episode = state.episode

    source = torch.load(RunDir(plain).final_path, weights_only=True)
    start = Start()
    run = tmp_path / "continued"
    # another backend and seed: a new run from those weights
    config = TrainConfig(model="navq", num_envs=2, env=ENV, episodes=4, seed=7, init_from=str(RunDir(plain).final_path))
    train(config, run, progress=False, callbacks=[start])
    assert start.episode == 0 and start.optimizer["state"] == {}
    for key, value in source["agent"].items():
        assert torch.equal(start.agent[key], value), key
    assert start.moments == source["return_moments"] and start.moments["count"] > 0
    assert RunDir(run).read_config()["init_from"] == str(RunDir(plain).final_path)
    # a resumed run continues from its own checkpoint and does not read init_from again
    copy = tmp_path / "source.pt"
    copy.write_bytes(RunDir(plain).final_path.read_bytes())
    config = TrainConfig(model="navq", num_envs=2, env=ENV, episodes=2, seed=7, init_from=str(copy))
    train(config, tmp_path / "short", progress=False)
    copy.unlink()
    config.episodes = 4
    train(config, tmp_path / "short", resume=True, progress=False)
    assert len(_rows(tmp_path / "short")) == 4


def test_a_bad_start_is_refused_with_the_file_named(plain, tmp_path, capsys):
    with pytest.raises(ConfigError, match="init_from must be one of none, yielding or a checkpoint file"):
        TrainConfig(init_from="yesterday").validate()
    missing = tmp_path / "missing.pt"
    with pytest.raises(RunDirError, match="missing.pt does not exist"):
        train(TrainConfig(env=ENV, episodes=1, init_from=str(missing)), tmp_path / "a", progress=False)
    # a NavA2C checkpoint does not fit a Nav-Q agent
    train(TrainConfig(model="nava2c", env=ENV, episodes=1), tmp_path / "classical", progress=False)
    other = RunDir(tmp_path / "classical").final_path
    with pytest.raises(RunDirError, match="holds another model than this run's"):
        train(TrainConfig(env=ENV, episodes=1, init_from=str(other)), tmp_path / "b", progress=False)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    args = ["train", "--episodes", "1", "--env", "max_steps=6", "--no-progress", "--init-from", str(garbage)]
    assert main([*args, "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "garbage.pt is unreadable" in err[0]


def test_the_critic_split_under_ppo_covers_the_inspected_minibatch(tmp_path):
    """PPO inspects its first minibatch: the split's rows are that minibatch's episodes' steps, and on every
    scene its columns are the update's own diagnostics (which PPO computes on the same rows)."""
    run = tmp_path / "run"
    config = TrainConfig(**{**NOISY, "num_envs": 4}, episodes=8, algo="ppo", ppo_minibatches=2, ppo_epochs=1)
    from qnav.factory import make_env

    env = make_env(TrainConfig(env=ENV))  # the training grid: every scene selected
    every = [(float(a), float(b)) for a, b in env.train_scenes()]
    env.close()
    train(config, run, progress=False, callbacks=[CriticSplit(run, every)])
    metrics = _rows(run)
    for row in read_split(run / CriticSplit.FILE):
        first = int(row["episode"])
        steps = [int(m["steps"]) for m in metrics[first : first + 4]]
        assert int(row["rows_selected"]) in {a + b for i, a in enumerate(steps) for b in steps[i + 1 :]}
        assert float(row["value_rmse_selected"]) == pytest.approx(float(row["value_rmse"]), rel=1e-5)
