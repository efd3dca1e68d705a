"""The env's config check (unknown keys, types, ranges) and highway-env's reward hook."""

from __future__ import annotations

import pytest

from qnav.config import TrainConfig
from qnav.envs import ACCELERATE, DECELERATE, MAINTAIN, PedestrianCrossingEnv, validate_env_config


def test_reward_hook_equals_the_step_reward_at_every_step():
    # highway-env's AbstractEnv calls _reward(action) after the frames; it must give the reward
    # step() returned, braking term included. Driving up to 10 km/h and braking to a stop crosses
    # the 1 km/h standstill threshold, where a hook reading the speed after the step would differ.
    env = PedestrianCrossingEnv(config={"policy_frequency": 5, "max_steps": 40})
    env.reset(seed=0, options={"ped_speed": 1.0, "ped_distance": 0.0})
    braked = 0
    for action in [ACCELERATE, ACCELERATE, MAINTAIN] + [DECELERATE] * 12:
        _, reward, terminated, truncated, info = env.step(action)
        assert env._reward(action) == pytest.approx(reward, abs=1e-12)
        braked += info["reward_terms"]["braking"] != 0
        assert not (terminated or truncated)
    assert braked > 0  # the sequence reached standstill and paid the braking penalty


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"max_step": 10}, ["max_step", "max_steps"]),  # unknown key: named, valid ones listed
        ({"max_ped_speed": -1}, ["max_ped_speed", "-1"]),
        ({"max_steps": "abc"}, ["max_steps", "abc", "integer"]),
        ({"max_steps": 0}, ["max_steps", "0"]),
        ({"max_steps": 2.5}, ["max_steps", "integer"]),
        ({"policy_frequency": 0}, ["policy_frequency"]),
        ({"policy_frequency": 3}, ["simulation_frequency", "policy_frequency"]),
        ({"lane_width": float("nan")}, ["lane_width", "nan"]),
        ({"goal_reward": True}, ["goal_reward", "True"]),
        ({"train_grid": [0.6, 2.0, 0.1]}, ["train_grid", "ped_speed", "ped_distance"]),
        ({"train_grid": {"ped_speed": (0.6, 2.0), "ped_distance": (0, 40, 1)}}, ["ped_speed", "(start, stop, step)"]),
        ({"train_grid": {"ped_speed": (0.6, 2.0, 0), "ped_distance": (0, 40, 1)}}, ["ped_speed", "step"]),
        ({"train_grid": {"ped_speed": (2.0, 0.6, 0.1), "ped_distance": (0, 40, 1)}}, ["ped_speed", "stop"]),
        ({"train_grid": {"ped_speed": (0.6, 9.0, 0.1), "ped_distance": (0, 40, 1)}}, ["ped_speed", "9"]),
        ({"train_grid": {"ped_speed": (0.6, 2.0, 0.1), "ped_distance": (0, 90, 1)}}, ["ped_distance", "90"]),
        ({"train_grid": {"ped_speed": (0.6, 2.0, 0.1)}}, ["train_grid", "ped_distance"]),
        ({"max_speed_kmh": 52}, ["max_speed_kmh", "speed_step_kmh"]),
        ({"ped_position": 130}, ["ped_position", "goal_distance"]),
        ({"grid_resolution": [1.0, 0.3]}, ["grid_resolution"]),
        ({"grid_resolution": [1.0]}, ["grid_resolution", "2"]),
        ({"hit_area_front": "wide"}, ["hit_area_front"]),
        ({"show_trajectories": 1}, ["show_trajectories", "bool"]),
        ("max_steps=10", ["dict"]),
    ],
)
def test_bad_env_config_is_refused_with_the_key_and_what_is_accepted(overrides, words):
    with pytest.raises((ValueError, TypeError)) as err:
        validate_env_config(overrides)
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message, (word, message)
    # the env refuses the same config when built with it
    if isinstance(overrides, dict):
        with pytest.raises((ValueError, TypeError)):
            PedestrianCrossingEnv(config=overrides)


def test_good_env_configs_pass_and_come_back_complete():
    defaults = PedestrianCrossingEnv.default_config()
    assert validate_env_config({}) == defaults
    ok = {
        "max_steps": 30,
        "policy_frequency": 5,
        "max_speed_kmh": 50.0,
        "initial_speed_kmh": 10,
        "train_grid": {"ped_speed": [1.0, 1.5, 0.5], "ped_distance": [0, 10, 5]},
    }
    full = validate_env_config(ok)
    assert {k: full[k] for k in ok} == ok and set(full) == set(defaults)
    env = PedestrianCrossingEnv(config=ok)  # and the env accepts it
    assert len(env.train_scenes()) == 2 * 3


def test_train_config_checks_its_env_before_anything_is_built():
    with pytest.raises(ValueError, match="max_step"):
        TrainConfig(env={"max_step": 10}).validate()
    with pytest.raises(ValueError, match="max_ped_speed"):
        TrainConfig(env={**TrainConfig().env, "max_ped_speed": -1}).validate()
    TrainConfig().validate()


def test_a_bad_config_at_reset_changes_nothing():
    env = PedestrianCrossingEnv(config={"max_steps": 30})
    with pytest.raises(ValueError, match="max_steps"):
        env.reset(options={"config": {"max_steps": 0}})
    assert env.config["max_steps"] == 30
    env.reset(seed=0)  # still usable with its old config
