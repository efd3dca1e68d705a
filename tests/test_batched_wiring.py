"""The batched simulation where qnav uses it (training, evaluation, scripted drivers, yield-required scenes),
each against the highway-env path it replaces: the same metrics, outcomes and scenes."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

from qnav.cli import main
from qnav.config import TRAINING_ENV, ConfigError, TrainConfig
from qnav.envs import BatchedCrossing, cruise, paper_test_scenes, paper_train_scenes, yielding
from qnav.envs.yield_required import cruise_collisions
from qnav.evaluation import run_episodes, run_policy_episodes
from qnav.factory import make_agent, make_env, make_envs
from qnav.trainer import train

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
from learning_check import ENV as LEARNING_CHECK_ENV  # noqa: E402
from learning_check import TRAINING as LEARNING_CHECK_TRAINING  # noqa: E402


def _metrics(run) -> list[dict]:
    with open(Path(run) / "metrics.csv") as f:
        return list(csv.DictReader(f))


def _same_runs(a, b) -> None:
    rows_a, rows_b = _metrics(a), _metrics(b)
    assert len(rows_a) == len(rows_b) > 0
    for ra, rb in zip(rows_a, rows_b, strict=True):
        ra.pop("wall_seconds"), rb.pop("wall_seconds")  # the one column that measures the machine
        assert ra == rb


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings",
    [
        # the learning check's settings (16 envs, failure replay, its env), shortened
        dict(
            model="nava2c",
            latent_dim=6,
            episodes=32,
            env={**LEARNING_CHECK_ENV, "max_steps": 24},
            **LEARNING_CHECK_TRAINING,
        ),
        # one env (the paper's one update per episode) with self-imitation, whose replays play kept episodes again
        dict(model="nava2c", episodes=5, env={"max_steps": 30}, sil_coef=0.5, sil_batch=4),
        dict(model="navq", diff_method="parameter-shift", episodes=4, num_envs=2, env={"max_steps": 20}),
        # PPO with the potential-based shaping, which reads the scene's state at every step
        dict(model="nava2c", algo="ppo", shaping="ttc", episodes=8, num_envs=4, env={"max_steps": 30}),
    ],
    ids=["learning-check-16-envs", "one-env-self-imitation", "navq-2-envs", "ppo-shaping-4-envs"],
)
def test_training_gives_the_same_metrics_on_both_paths(tmp_path, settings):
    runs = {}
    for impl in ("highway", "batched"):
        runs[impl] = train(TrainConfig(seed=2, env_impl=impl, **settings), tmp_path / impl, progress=False)
    _same_runs(runs["highway"], runs["batched"])


def test_make_envs_follows_env_impl():
    batched = make_envs(TrainConfig(num_envs=3))
    assert isinstance(batched, BatchedCrossing) and len(batched) == 3
    rendering = {"offscreen_rendering"}  # set by highway-env when its env is built
    assert {k: v for k, v in batched.config.items() if k not in rendering} == {
        k: v for k, v in make_env(TrainConfig()).config.items() if k not in rendering
    }
    highway = make_envs(TrainConfig(num_envs=2, env_impl="highway"))
    assert isinstance(highway, list) and len(highway) == 2
    with pytest.raises(ConfigError, match="env_impl must be one of batched, highway"):
        TrainConfig(env_impl="gpu").validate()


@pytest.mark.parametrize("deterministic", [False, True])
def test_evaluation_outcomes_are_the_same_on_both_paths_and_any_batch(deterministic):
    config = TrainConfig(model="nava2c", seed=3, env=dict(LEARNING_CHECK_ENV))
    env = make_env(config)
    agent = make_agent(config, env, critic=False).eval()
    scenes = paper_test_scenes()[::31]
    highway = run_episodes(agent, env, scenes, deterministic=deterministic, seed=5, env_impl="highway")
    assert run_episodes(agent, env, scenes, deterministic=deterministic, seed=5) == highway  # one chunk of 41
    assert run_episodes(agent, env, scenes, deterministic=deterministic, seed=5, batch=4) == highway
    with pytest.raises(ValueError, match="env_impl must be one of"):
        run_episodes(agent, env, scenes, deterministic=deterministic, env_impl="gpu")


def test_scripted_drivers_and_yield_required_scenes_are_the_same_on_both_paths():
    env = make_env(TrainConfig(env=dict(LEARNING_CHECK_ENV)))
    scenes = paper_train_scenes()[::25] + paper_test_scenes()[::80]
    for driver in (cruise(50.0, env.config), yielding(env.config)):
        highway = run_policy_episodes(driver, env, scenes, env_impl="highway")
        assert run_policy_episodes(driver, env, scenes) == highway
        assert run_policy_episodes(driver, env, scenes, batch=7) == highway
    # the scenes where the 50 km/h cruise collides (pedestrians fast and triggered early), with both defaults
    fast = [(s, d) for s, d in paper_train_scenes() if s >= 1.4 and d >= 20][::3]
    for config in (dict(TRAINING_ENV), dict(LEARNING_CHECK_ENV)):
        expected = cruise_collisions(fast, config, env_impl="highway")
        assert 0 < len(expected) < len(fast)
        assert cruise_collisions(fast, config) == expected


def test_eval_cli_takes_env_impl(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--model", "nava2c", "--episodes", "1", "--env", "max_steps=20", "--out", str(run)]) == 0
    for impl in ("highway", "batched"):
        assert main(["eval", str(run), "--limit", "3", "--no-progress", "--json", "--env-impl", impl]) == 0
    assert main(["eval", str(run), "--env-impl", "gpu"]) == 2
