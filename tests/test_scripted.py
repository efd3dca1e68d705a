"""Scripted drivers, yield-required scenes and the split of the evaluation metrics."""

from __future__ import annotations

import copy
import json
import math

import pytest

from qnav.config import TRAINING_ENV
from qnav.envs import ACCELERATE, DECELERATE, MAINTAIN, PedestrianCrossingEnv, cruise, yielding
from qnav.envs import yield_required as yr
from qnav.envs.scripted import _centre_error
from qnav.evaluation import cruise_policy, run_policy_episodes, split_metrics

# Measured on the full training grid under TRAINING_ENV (docs/env.md#the-driving-environment): cruise at
# 50 km/h collides at 1.5 m/s only from 39 m, at 2.0 m/s from 29 m.
SMALL_GRID = [(s, d) for s in (1.5, 2.0) for d in (0.0, 20.0, 30.0, 39.0)]
SMALL_GRID_COLLIDES = [(1.5, 39.0), (2.0, 30.0), (2.0, 39.0)]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("QNAV_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(yr, "_memory", {})


@pytest.fixture
def env():
    env = PedestrianCrossingEnv(config=dict(TRAINING_ENV))
    yield env
    env.close()


def play(env, driver, scene):
    """One episode; (actions, observations given to the driver, infos)."""
    obs, info = env.reset(seed=0, options={"ped_speed": scene[0], "ped_distance": scene[1]})
    actions, seen, infos, done = [], [], [info], False
    while not done:
        frozen = copy.deepcopy(obs)
        for value in frozen.values():
            value.setflags(write=False)  # a driver may not write into what it is given
        seen.append(frozen)
        actions.append(driver(frozen))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        infos.append(info)
        done = terminated or truncated
    return actions, seen, infos


def test_cruise_holds_its_speed_from_the_speed_scalar(env):
    actions, _, infos = play(env, cruise(30, TRAINING_ENV), (1.0, 0.0))
    speeds = [i["speed_kmh"] for i in infos]
    assert infos[-1]["goal_reached"]
    assert 27.5 <= speeds[-1] <= 32.5  # within the 2.5 km/h tolerance
    assert set(actions) <= {ACCELERATE, MAINTAIN, DECELERATE}
    with pytest.raises(ValueError, match="speed_kmh=80"):
        cruise(80, TRAINING_ENV)


def test_cruise_matches_the_evaluation_reference_driver(env):
    # A second implementation (qnav.evaluation.cruise_policy, stateless) gives the same episodes.
    mine = run_policy_episodes(cruise(50, TRAINING_ENV), env, SMALL_GRID)
    other = run_policy_episodes(cruise_policy(50, TRAINING_ENV["max_speed_kmh"]), env, SMALL_GRID)
    assert mine == other


def test_drivers_decide_on_the_observations_alone(env):
    # Replaying the observations of an episode into a fresh driver, with no env at all, gives the
    # same actions: nothing else (env state, time) enters a decision.
    for make in (lambda: cruise(50, TRAINING_ENV), lambda: yielding(TRAINING_ENV)):
        actions, seen, _ = play(env, make(), (2.0, 35.0))
        replay = make()
        assert [replay(obs) for obs in seen] == actions


def test_yielding_driver_passes_a_scene_that_cruise_fails(env):
    # 2.0 m/s, started 35 m ahead: at 50 km/h the car is at the crossing (70 m) after 2.5 s, while the
    # pedestrian is in its lane from 2.35 s (4.7 m from -4 m to the car's edge + half its size) to 3.65 s.
    scene = (2.0, 35.0)
    _, _, cruising = play(env, cruise(50, TRAINING_ENV), scene)
    assert cruising[-1]["collision"]
    actions, _, infos = play(env, yielding(TRAINING_ENV), scene)
    assert infos[-1]["goal_reached"] and not infos[-1]["collision"]
    assert DECELERATE in actions
    assert min(i["speed_kmh"] for i in infos[20:]) < 30  # it slowed down for the pedestrian ...
    assert infos[-1]["speed_kmh"] > 45  # ... and drove on at the limit once the path was clear


def test_yielding_driver_passes_a_pedestrian_that_never_moves(env):
    _, _, infos = play(env, yielding(TRAINING_ENV), (2.0, 0.0))
    assert infos[-1]["goal_reached"]
    assert infos[-1]["time"] < 16  # slower than cruise (12 s) while the pedestrian might step out


def test_yielding_rejects_bad_parameters():
    with pytest.raises(ValueError, match="margin_long=-1"):
        yielding(TRAINING_ENV, margin_long=-1)
    with pytest.raises(ValueError, match="assumed_ped_speeds"):
        yielding(TRAINING_ENV, assumed_ped_speeds=(0.0,))


def test_yield_required_scenes_are_the_cruise_collisions(env):
    found = yr.yield_required_scenes(SMALL_GRID, TRAINING_ENV)
    assert found == SMALL_GRID_COLLIDES
    # The same set from an independent rollout: the evaluation's own episode loop and cruise driver.
    outcomes = run_policy_episodes(cruise_policy(50, TRAINING_ENV["max_speed_kmh"]), env, SMALL_GRID)
    assert found == [(o["ped_speed"], o["ped_distance"]) for o in outcomes if o["collision"]]


def test_yield_required_scenes_are_cached_per_env_config(monkeypatch, tmp_path):
    first = yr.yield_required_scenes(SMALL_GRID, TRAINING_ENV)
    files = list((tmp_path / "cache").glob("yield_required-*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text())["scenes"] == [list(s) for s in first]

    def no_play(*args, **kwargs):
        raise AssertionError("played although cached")

    monkeypatch.setattr(yr, "cruise_collisions", no_play)
    assert yr.yield_required_scenes(SMALL_GRID, TRAINING_ENV) == first  # memory
    monkeypatch.setattr(yr, "_memory", {})
    assert yr.yield_required_scenes(SMALL_GRID, TRAINING_ENV) == first  # disk
    # Another config is another key (and would be played).
    assert yr.cache_key(SMALL_GRID, TRAINING_ENV) != yr.cache_key(SMALL_GRID, {**TRAINING_ENV, "speed_tau": 0.3})
    assert yr.cache_key(SMALL_GRID, TRAINING_ENV) == yr.cache_key(SMALL_GRID, {**TRAINING_ENV})
    # A damaged cache file is recomputed, not trusted.
    files[0].write_text("{not json")
    monkeypatch.setattr(yr, "_memory", {})
    monkeypatch.setattr(yr, "cruise_collisions", lambda *a, **k: [(9.0, 9.0)])
    assert yr.yield_required_scenes(SMALL_GRID, TRAINING_ENV) == [(9.0, 9.0)]


def test_split_metrics_by_hand():
    def ep(s, d, steps, goal, collision, near_miss):
        return dict(ped_speed=s, ped_distance=d, steps=steps, goal=goal, collision=collision, near_miss=near_miss)

    outcomes = [
        ep(2.0, 35.0, 80, True, False, True),
        ep(2.0, 36.0, 20, False, True, False),
        ep(1.0, 0.0, 60, True, False, False),
        ep(1.0, 5.0, 70, True, False, False),
        ep(1.0, 6.0, 10, False, True, True),
    ]
    split = split_metrics(outcomes, [(2.0, 35.0), (2.0, 36.0), (0.9, 1.0)], dt=0.2)
    assert split["yield_required"] == {
        "episodes": 2,
        "goal_rate_pct": 50.0,
        "collision_rate_pct": 50.0,
        "near_miss_rate_pct": 50.0,
        "time_to_goal_s": pytest.approx(16.0),
    }
    rest = split["rest"]
    assert rest["episodes"] == 3 and rest["goal_rate_pct"] == pytest.approx(200 / 3)
    assert rest["collision_rate_pct"] == pytest.approx(100 / 3) and rest["time_to_goal_s"] == pytest.approx(13.0)
    empty = split_metrics(outcomes, [], dt=0.2)["yield_required"]
    assert empty["episodes"] == 0 and math.isnan(empty["goal_rate_pct"]) and math.isnan(empty["time_to_goal_s"])


def test_pedestrian_centre_from_the_grid_is_within_the_stated_error(env):
    driver = yielding(TRAINING_ENV)
    obs, _ = env.reset(options={"ped_speed": 1.0, "ped_distance": 40.0})
    for _ in range(60):
        ped = driver._pedestrian(obs["grid"])
        true = env.pedestrian.position - env.vehicle.position
        if ped is not None and true[0] < 39:
            assert abs(ped[1] - true[1]) <= driver._lat_err
            assert abs(ped[0] - true[0]) <= _centre_error(1.0, 0.6)  # rows are 1 m long
        obs, *_ = env.step(MAINTAIN)
    # By hand: a 0.6 m footprint marks the 0.5 m columns whose centres lie within 0.55 m of its centre;
    # just over 0.05 m past a column centre that is that column and the next, whose mean is 0.25 m
    # past it: 0.2 m off, the worst case.
    assert driver._lat_err == pytest.approx(0.2, abs=1e-3)
