"""Tests of the scenario-1 pedestrian-crossing environment (qnav/PedestrianCrossing-v0)."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless rendering

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import qnav.envs as envs
from qnav.envs import ACCELERATE, DECELERATE, MAINTAIN, REWARD_TERMS
from qnav.envs.pedestrian_crossing import KMH, PedestrianCrossingEnv

ENV_ID = "qnav/PedestrianCrossing-v0"
INFO_KEYS = {
    "goal_reached",
    "collision",
    "near_miss",
    "speed_kmh",
    "time",
    "distance_to_goal",
    "ped_speed",
    "ped_distance",
    "reward_terms",
    "car_x",
    "car_y",
    "ped_x",
    "ped_y",
    "ped_walking",
}


def make(**kwargs) -> PedestrianCrossingEnv:
    return gym.make(ENV_ID, **kwargs).unwrapped


def run(env, policy, options=None, seed=None):
    """Play one episode; return the list of (obs, reward, terminated, truncated, info) per step."""
    obs, info = env.reset(seed=seed, options=options)
    steps = []
    done = False
    while not done:
        assert len(steps) < env.config["max_steps"], "episode not truncated at max_steps"
        action = policy(obs) if callable(policy) else policy
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((obs, reward, terminated, truncated, info))
        done = terminated or truncated
    return steps


@pytest.fixture(scope="module")
def env():
    e = make()
    yield e
    e.close()


# ---------------------------------------------------------------- API and determinism
def test_registered_once_and_importable_twice():
    import importlib

    importlib.reload(envs)  # a second import must not raise on double registration
    envs.register_envs()
    assert ENV_ID in gym.registry
    e = gym.make(ENV_ID)
    assert isinstance(e.unwrapped, PedestrianCrossingEnv)
    e.close()


def test_check_env_passes():
    e = make()
    check_env(e)
    e.close()


def test_spaces_and_info_keys(env):
    assert env.action_space == gym.spaces.Discrete(3)
    grid_space, scalar_space = env.observation_space["grid"], env.observation_space["scalars"]
    assert grid_space.shape == (4, 48, 32) and grid_space.dtype == np.float32
    assert scalar_space.shape == (3,) and scalar_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert set(info) == INFO_KEYS and set(info["reward_terms"]) == set(REWARD_TERMS)
    assert env.observation_space.contains(obs)
    obs, _, _, _, info = env.step(MAINTAIN)
    assert set(info) == INFO_KEYS and env.observation_space.contains(obs)
    assert info["time"] == pytest.approx(0.05)


def test_config_exposes_the_scenario_numbers(env):
    cfg = env.config
    assert cfg["simulation_frequency"] == cfg["policy_frequency"] == 20
    assert (cfg["max_steps"], cfg["goal_distance"], cfg["ped_position"]) == (500, 120.0, 70.0)
    assert (cfg["ped_start_lateral"], cfg["ped_end_lateral"]) == (-4.0, 4.5)
    assert (cfg["goal_reward"], cfg["hit_penalty"], cfg["near_miss_penalty"]) == (200, 100, 10)
    assert cfg["reward_scale"] == 1e-3 and cfg["speed_limit_kmh"] == 50


def test_same_seed_and_actions_give_same_trajectory():
    actions = np.random.default_rng(3).integers(0, 3, size=300)

    def trajectory(seed):
        e = make()
        obs, info = e.reset(seed=seed)
        out = [(obs["grid"].copy(), obs["scalars"].copy(), 0.0, info["ped_speed"], info["ped_distance"])]
        for a in actions:
            obs, r, term, trunc, info = e.step(int(a))
            out.append((obs["grid"].copy(), obs["scalars"].copy(), r, info["speed_kmh"], info["time"]))
            if term or trunc:
                break
        return out

    first, second = trajectory(11), trajectory(11)
    assert len(first) == len(second) > 1
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        assert a[2:] == b[2:]


def test_reset_without_options_draws_training_scenes_reproducibly(env):
    train = set(envs.paper_train_scenes())
    drawn = []
    for seed in range(12):
        _, info = env.reset(seed=seed)
        scene = (info["ped_speed"], info["ped_distance"])
        assert scene in train
        drawn.append(scene)
    again = [(i["ped_speed"], i["ped_distance"]) for i in (env.reset(seed=s)[1] for s in range(12))]
    assert drawn == again
    assert len(set(drawn)) > 6  # different seeds, different scenes


def test_reset_options_pick_the_scene(env):
    _, info = env.reset(options={"ped_speed": 1.3, "ped_distance": 17.0})
    assert (info["ped_speed"], info["ped_distance"]) == (1.3, 17.0)
    assert env.pedestrian.walk_speed == 1.3 and env.pedestrian.trigger_distance == 17.0


# ---------------------------------------------------------------- scene grids
@pytest.mark.parametrize(
    "grid_fn, count, speeds, distances",
    [
        ("paper_train_scenes", 615, (0.6, 2.0, 15), (0.0, 40.0, 41)),
        ("paper_test_scenes", 1242, (0.25, 2.85, 27), (4.75, 49.75, 46)),
    ],
)
def test_scene_grids(grid_fn, count, speeds, distances):
    scenes = getattr(envs, grid_fn)()
    assert len(scenes) == count == len(set(scenes))
    for values, (low, high, n) in zip(zip(*scenes, strict=True), (speeds, distances), strict=True):
        unique = sorted(set(values))
        assert (unique[0], unique[-1], len(unique)) == (low, high, n)
        steps = np.diff(unique)
        np.testing.assert_allclose(steps, steps[0], atol=1e-9)
        # Clean floats: each value equals its own short decimal form (0.9, not 0.9000000000000001).
        assert all(v == float(f"{v:.2f}") for v in unique)
    assert {s for s, _ in scenes} >= ({0.6, 0.9, 2.0} if grid_fn == "paper_train_scenes" else {0.25, 1.15, 2.85})


# ---------------------------------------------------------------- invalid input
@pytest.mark.parametrize(
    "options, words",
    [
        ({"ped_speed": -0.1, "ped_distance": 10}, ["ped_speed=-0.1", "[0, 5] m/s"]),
        ({"ped_speed": 5.5, "ped_distance": 10}, ["ped_speed=5.5", "[0, 5] m/s"]),
        ({"ped_speed": float("nan"), "ped_distance": 10}, ["ped_speed=nan", "[0, 5] m/s"]),
        ({"ped_speed": "fast", "ped_distance": 10}, ["ped_speed='fast'", "[0, 5] m/s"]),
        ({"ped_speed": 1.0, "ped_distance": -1}, ["ped_distance=-1", "[0, 70] m"]),
        ({"ped_speed": 1.0, "ped_distance": 70.5}, ["ped_distance=70.5", "[0, 70] m"]),
        ({"ped_speed": 1.0}, ["ped_distance", "both"]),
        ({"ped_speed": 1.0, "ped_distance": 5, "speed": 3}, ["speed", "accepted"]),
    ],
)
def test_invalid_scene_raises_value_error_naming_the_range(env, options, words):
    with pytest.raises(ValueError) as err:
        env.reset(options=options)
    for word in words:
        assert word in str(err.value)


def test_boundary_scene_values_are_accepted(env):
    for speed, distance in [(0.0, 0.0), (5.0, 70.0)]:
        _, info = env.reset(options={"ped_speed": speed, "ped_distance": distance})
        assert (info["ped_speed"], info["ped_distance"]) == (speed, distance)


@pytest.mark.parametrize("action", [3, -1, 1.5, "0", True])
def test_invalid_action_raises(env, action):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="0 \\(accelerate\\), 1 \\(maintain\\) or 2 \\(decelerate\\)"):
        env.step(action)


def test_numpy_actions_are_accepted(env):
    env.reset(seed=0)
    env.step(np.int64(ACCELERATE))
    env.step(np.array(MAINTAIN))


# ---------------------------------------------------------------- physics with scripted policies
def test_action_order_and_speed_tracking(env):
    env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    env.step(ACCELERATE)  # the paper's 0 = accelerate (highway-env's 0 would be SLOWER)
    assert env.vehicle.target_speed == pytest.approx(5 * KMH)
    for _ in range(100):  # 5 s of "maintain": the controller settles on 5 km/h
        *_, info = env.step(MAINTAIN)
    assert info["speed_kmh"] == pytest.approx(5.0, abs=0.05)
    env.step(DECELERATE)
    assert env.vehicle.target_speed == pytest.approx(0.0)
    for _ in range(100):
        *_, info = env.step(MAINTAIN)
    assert info["speed_kmh"] < 0.1


def test_always_accelerate_without_pedestrian_reaches_goal(env):
    for speed in (0.6, 1.3, 2.0):
        steps = run(env, ACCELERATE, options={"ped_speed": speed, "ped_distance": 0.0})
        *_, terminated, truncated, info = steps[-1]
        assert terminated and not truncated
        assert info["goal_reached"] and not info["collision"]
        assert not any(s[4]["collision"] or s[4]["near_miss"] for s in steps)
        assert env.pedestrian.position[1] == -4.0  # never started
        assert 8.0 < info["time"] < 14.0  # 120 m from standstill, capped at 60 km/h
        assert info["distance_to_goal"] <= env.config["goal_tolerance"]
        # Speed stays on the 5 km/h target grid's cap.
        assert max(s[4]["speed_kmh"] for s in steps) <= 60.0 + 1e-9


def test_early_fast_pedestrian_is_hit_by_always_accelerate(env):
    outcomes = {}
    for distance in range(30, 41, 2):
        steps = run(env, ACCELERATE, options={"ped_speed": 2.0, "ped_distance": float(distance)})
        info = steps[-1][4]
        outcomes[distance] = info["collision"] or any(s[4]["near_miss"] for s in steps)
        if info["collision"]:
            assert steps[-1][2] and not steps[-1][3]  # terminated, not truncated
            assert not info["goal_reached"]
            assert env.pedestrian.crashed  # a real highway-env collision
            # Impact above 50 km/h: the speed factor is capped at 1 (+0.1).
            assert info["reward_terms"]["hit"] == pytest.approx(-100 * 1.1)
            assert all(s[4]["reward_terms"]["hit"] == 0.0 for s in steps[:-1])
    assert any(outcomes.values()), outcomes
    # A pedestrian that starts late is never reached: same policy, same speed.
    steps = run(env, ACCELERATE, options={"ped_speed": 2.0, "ped_distance": 5.0})
    assert steps[-1][4]["goal_reached"] and not steps[-1][4]["collision"]


def test_always_decelerate_from_standstill_never_collides(env):
    for speed, distance in [(0.6, 40.0), (2.0, 40.0), (2.85, 49.75), (1.0, 0.0)]:
        steps = run(env, DECELERATE, options={"ped_speed": speed, "ped_distance": distance})
        assert len(steps) == 500
        *_, terminated, truncated, info = steps[-1]
        assert truncated and not terminated
        assert not any(s[4]["collision"] for s in steps)
        assert info["speed_kmh"] == 0.0 and info["time"] == pytest.approx(25.0)
        # Braking while standing is penalised on every step, nothing else but the distance.
        assert all(s[4]["reward_terms"]["braking"] == -1.0 for s in steps)


def test_over_speeding_term_appears_exactly_above_50_kmh(env):
    steps = run(env, ACCELERATE, options={"ped_speed": 1.0, "ped_distance": 0.0})
    flags = [(s[4]["speed_kmh"] > 50.0, s[4]["reward_terms"]["over_speeding"]) for s in steps]
    assert any(fast for fast, _ in flags) and not all(fast for fast, _ in flags)
    for fast, term in flags:
        assert term == (-10.0 if fast else 0.0)
    # Capped at 50 km/h the term never fires.
    capped = run(make(config={"max_speed_kmh": 50.0}), ACCELERATE, {"ped_speed": 1.0, "ped_distance": 0.0})
    assert all(s[4]["reward_terms"]["over_speeding"] == 0.0 for s in capped)


def test_reward_is_scaled_sum_of_terms_and_fed_back(env):
    steps = run(
        env,
        lambda obs: int(np.random.default_rng(int(obs["scalars"][1] * 1e6)).integers(3)),
        options={"ped_speed": 1.5, "ped_distance": 30.0},
    )
    for obs, reward, _, _, info in steps:
        assert reward == pytest.approx(1e-3 * sum(info["reward_terms"].values()), rel=1e-12, abs=1e-15)
        assert obs["scalars"][0] == pytest.approx(reward, rel=1e-6)
        assert obs["scalars"][1] == pytest.approx(info["speed_kmh"] / 60.0, rel=1e-5, abs=1e-7)
        assert info["reward_terms"]["not_goal"] == pytest.approx(-info["distance_to_goal"] / 1000)


def _brake_to_standstill(k):  # accelerate, brake to a standstill and on (the braking term), go again
    return ACCELERATE if k < 6 or k > 16 else DECELERATE


def _drive_into_it(k):  # 40 km/h into a pedestrian who steps out 20 m ahead: obstacle, near miss, hit
    return ACCELERATE if k < 4 else MAINTAIN


@pytest.mark.parametrize(
    "scene, plan, terms",
    [
        (
            {"ped_speed": 1.5, "ped_distance": 30.0},
            _brake_to_standstill,
            {"not_goal", "braking", "over_speeding", "goal"},
        ),
        ({"ped_speed": 1.0, "ped_distance": 20.0}, _drive_into_it, {"not_goal", "obstacle", "near_miss", "hit"}),
    ],
)
def test_paper_reward_rates_charge_per_step_terms_per_0_05_s(scene, plan, terms):
    # Decisions every 0.5 s: with paper_reward_rates each per-step term is charged 10 times (once per
    # 0.05 s, the paper's step), goal and hit once; the same actions give the same trajectory.
    slow = {"policy_frequency": 2, "max_steps": 50, "max_speed_kmh": 60.0}
    per_decision, paper_rate = make(config=slow), make(config={**slow, "paper_reward_rates": True})
    assert paper_rate.step_term_multiplier == 10.0 and per_decision.step_term_multiplier == 1.0
    per_decision.reset(options=scene)
    paper_rate.reset(options=scene)
    fired, done, k = set(), False, 0
    while not done:
        a, b = per_decision.step(plan(k)), paper_rate.step(plan(k))
        k += 1
        assert a[4]["distance_to_goal"] == b[4]["distance_to_goal"] and a[4]["speed_kmh"] == b[4]["speed_kmh"]
        for term, value in a[4]["reward_terms"].items():
            expected = value if term in ("goal", "hit") else 10 * value
            assert b[4]["reward_terms"][term] == pytest.approx(expected, rel=1e-12, abs=1e-15), term
            fired |= {term} if value else set()
        assert b[4]["reward_terms"]["not_goal"] == pytest.approx(-10 * b[4]["distance_to_goal"] / 1000)
        assert b[1] == pytest.approx(1e-3 * sum(b[4]["reward_terms"].values()), rel=1e-12, abs=1e-15)
        assert abs(b[1]) <= paper_rate.reward_bound and abs(a[1]) <= per_decision.reward_bound
        done = a[2] or a[3]
        assert done == (b[2] or b[3])
    assert fired == terms  # the plan exercises the terms it is meant to
    # at the paper's own 0.05 s decisions the option changes nothing
    assert make(config={"paper_reward_rates": True}).step_term_multiplier == 1.0
    assert paper_rate.reward_bound > per_decision.reward_bound


def test_goal_term_only_on_the_last_step_and_quiet_terms_elsewhere(env):
    steps = run(env, ACCELERATE, options={"ped_speed": 1.0, "ped_distance": 0.0})
    assert steps[-1][4]["reward_terms"]["goal"] == 200.0
    for *_, info in steps[:-1]:
        assert info["reward_terms"]["goal"] == 0.0
    for *_, info in steps:
        terms = info["reward_terms"]
        assert terms["hit"] == terms["obstacle"] == terms["near_miss"] == 0.0
        assert terms["braking"] == terms["steer"] == 0.0


def _place(env, speed_kmh, gap, lateral=0.0):
    """Car at x = 20 m moving at ``speed_kmh``; pedestrian centre ``gap`` m ahead of the bumper."""
    env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})  # pedestrian stays put
    car = env.vehicle
    car.position[:] = [20.0, env.lane.start[1]]
    car.speed = speed_kmh * KMH
    car.target_speed = car.index_to_speed(car.speed_to_index(car.speed))
    env.pedestrian.position[:] = [20.0 + car.LENGTH / 2 + gap, env.lane.start[1] + lateral]


@pytest.mark.parametrize(
    "speed_kmh, gap, obstacle, near_miss",
    [
        (10.0, 0.8, True, True),  # 0.66 m after the step: hit area (1 m) and near-miss box (1.5 m)
        (10.0, 1.3, False, True),  # 1.16 m: near miss only
        (10.0, 3.0, False, False),  # far enough
        (0.0, 0.8, False, True),  # standing car: no obstacle cost, still a near miss
        (30.0, 2.1, True, False),  # 1.68 m above 20 km/h: hit area is 2 m, near miss 1.5 m
        (30.0, 3.2, False, False),
    ],
)
def test_obstacle_and_near_miss_terms(env, speed_kmh, gap, obstacle, near_miss):
    _place(env, speed_kmh, gap)
    _, _, terminated, _, info = env.step(MAINTAIN)
    terms = info["reward_terms"]
    assert not info["collision"] and not terminated
    assert info["near_miss"] is near_miss
    assert terms["near_miss"] == (-10.0 if near_miss else 0.0)
    expected = -10.0 * (info["speed_kmh"] / 50.0 + 0.1) if obstacle else 0.0
    assert terms["obstacle"] == pytest.approx(expected)
    assert terms["hit"] == 0.0


def test_pedestrian_beside_the_near_miss_box_is_not_a_near_miss(env):
    _place(env, 10.0, 0.0, lateral=1.0 + 0.5 + 0.3)  # centre just outside the 0.5 m side margin
    *_, info = env.step(MAINTAIN)
    assert not info["near_miss"] and info["reward_terms"]["near_miss"] == 0.0


def test_hit_term_scales_with_impact_speed(env):
    _place(env, 20.0, 0.2)  # overlapping after one step at 20 km/h
    for _ in range(3):
        _, _, terminated, _, info = env.step(MAINTAIN)
        if terminated:
            break
    assert info["collision"] and terminated
    impact = env.crash_speed / KMH
    assert 15.0 < impact <= 20.0
    assert info["reward_terms"]["hit"] == pytest.approx(-100.0 * (impact / 50.0 + 0.1))
    assert info["reward_terms"]["obstacle"] == 0.0 and info["reward_terms"]["near_miss"] == 0.0


def test_braking_term_only_when_decelerating_at_standstill(env):
    env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    for action in (MAINTAIN, ACCELERATE):
        *_, info = env.step(action)
        assert info["reward_terms"]["braking"] == 0.0
    for _ in range(20):
        env.step(ACCELERATE)
    *_, info = env.step(DECELERATE)  # moving: braking is fine
    assert info["speed_kmh"] > 1.0 and info["reward_terms"]["braking"] == 0.0
    env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    *_, info = env.step(DECELERATE)
    assert info["reward_terms"]["braking"] == -1.0


def test_steer_term_fires_when_the_controller_steers(env):
    env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    car = env.vehicle
    car.speed = car.target_speed = 20 * KMH
    car.position[1] += 0.5  # off the lane centre: the lane-following controller steers back
    *_, info = env.step(MAINTAIN)
    assert abs(car.action["steering"]) > 1e-3 and info["reward_terms"]["steer"] == -1.0
    env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    *_, info = env.step(ACCELERATE)
    assert info["reward_terms"]["steer"] == 0.0


# ---------------------------------------------------------------- pedestrian and observation
def test_info_reports_the_scene_state_as_the_scene_defines_it():
    """car_x / ped_y / ped_walking against the scene's own rules: the car starts at x = 0 in the right lane
    (y = +2), the pedestrian at (70, -4) standing; it starts once the car is within ped_distance, walks
    ped_speed * dt per 0.05 s step, and stands at +4.5 once across."""
    env = make()
    _, info = env.reset(options={"ped_speed": 2.0, "ped_distance": 30.0})
    assert (info["car_x"], info["car_y"], info["ped_x"], info["ped_y"]) == (0.0, 2.0, 70.0, -4.0)
    assert info["ped_walking"] is False
    steps, walked = 0, []
    done = False
    while not done:
        before = info
        _, _, terminated, truncated, info = env.step(ACCELERATE if steps < 300 else MAINTAIN)
        done, steps = terminated or truncated, steps + 1
        assert info["car_y"] == pytest.approx(2.0) and info["ped_x"] == 70.0
        # the car advances by its speed: between the speeds at both ends of the 0.05 s step
        low, high = sorted((before["speed_kmh"], info["speed_kmh"]))
        assert low * KMH * 0.05 - 1e-9 <= info["car_x"] - before["car_x"] <= high * KMH * 0.05 + 1e-9
        if info["ped_walking"] and before["ped_walking"]:
            walked.append(info["ped_y"] - before["ped_y"])
        if not before["ped_walking"] and info["ped_walking"]:  # started in this step, the car within 30 m
            assert 70.0 - info["car_x"] < 30.0 + 1e-9 and 70.0 - before["car_x"] >= 30.0 - 1.0
        if not info["ped_walking"] and info["ped_y"] > -4.0:
            assert info["ped_y"] == 4.5  # arrived: stands on the far side
    assert walked and np.allclose(walked, 2.0 * 0.05)
    env.close()


def test_pedestrian_starts_within_ped_distance_and_stops_on_far_side(env):
    env.reset(options={"ped_speed": 2.0, "ped_distance": 10.0})
    ped = env.pedestrian
    env.vehicle.speed = env.vehicle.target_speed = 0.0
    for outside in (10.5, 10.0):  # "below ped_distance": exactly 10 m does not start it
        env.vehicle.position[0] = 70.0 - outside
        env.step(MAINTAIN)
        assert ped.position[1] == -4.0 and not ped.walking
    env.vehicle.position[0] = 70.0 - 9.5
    env.step(MAINTAIN)
    assert ped.walking and ped.position[1] == pytest.approx(-4.0 + 2.0 * 0.05)
    env.vehicle.position[0] = 0.0  # moving away does not stop it (latched)
    for _ in range(100):
        env.step(MAINTAIN)
    assert ped.arrived and ped.position[1] == 4.5 and ped.speed == 0.0


def test_grid_channels(env):
    obs, _ = env.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    grid = obs["grid"]
    assert set(np.unique(grid[0])) == {0.0, 0.5, 1.0}
    assert grid[1].sum() == 0  # pedestrian 70 m ahead: out of view
    assert grid[3].sum() == 0  # nothing travelled yet
    car_row, lane_col = 40, 16
    assert grid[2, : car_row + 1, lane_col].all() and grid[2].sum() == car_row + 1
    # Road columns: the car's lane centre is 2 m right of the road centre.
    assert grid[0, 0, lane_col] == 1.0 and grid[0, 0, -1] == 0.0 and grid[0, 0, 0] == 0.5

    for _ in range(40):
        obs, *_ = env.step(ACCELERATE)
    rows, cols = np.nonzero(obs["grid"][3])  # travelled: behind the car, on its lane
    assert rows.size >= 3 and rows.min() >= car_row and set(cols) == {lane_col}
    assert obs["grid"][2, car_row + 1 :].sum() == 0  # planned path: ahead only

    env.vehicle.position[0] = 70.0 - 20.0  # pedestrian 20 m ahead, 6 m to the left
    obs, *_ = env.step(MAINTAIN)
    rows, cols = np.nonzero(obs["grid"][1])
    assert rows.size > 0
    assert np.all(np.abs((40.0 - (rows + 0.5)) - 20.0) <= 1.0)
    assert np.all(np.abs((-8.0 + (cols + 0.5) * 0.5) - (-6.0)) <= 0.6)

    env.vehicle.position[0] = 120.0 - 10.0  # goal 10 m ahead: the planned path ends there
    obs, *_ = env.step(MAINTAIN)
    path_rows = np.nonzero(obs["grid"][2, :, lane_col])[0]
    assert path_rows.min() == 40 - 10 and path_rows.max() == car_row


def test_ped_speed_channel_is_off_by_default_and_shows_the_walk():
    plain, with_speed = make(), make(config={"ped_speed_channel": True})
    assert plain.observation_space["grid"].shape == (4, 48, 32)
    assert with_speed.observation_space["grid"].shape == (5, 48, 32)
    scene = {"ped_speed": 1.5, "ped_distance": 30.0}
    a, _ = plain.reset(seed=1, options=scene)
    b, _ = with_speed.reset(seed=1, options=scene)
    for e in (plain, with_speed):  # 35 m before the pedestrian at 10 m/s: seen standing, then walking
        e.vehicle.position[0] = 70.0 - 35.0
        e.vehicle.speed = e.vehicle.target_speed = 10.0
    seen_walking = seen_standing = False
    for _ in range(40):
        assert np.array_equal(a["grid"], b["grid"][:4])  # channels 0-3 unchanged
        ped = with_speed.pedestrian
        expected = b["grid"][1] * (1.5 / 5.0 if ped.walking else 0.0)  # speed / max_ped_speed on its cells
        assert np.array_equal(b["grid"][4], expected.astype(np.float32))
        seen_walking |= bool(ped.walking and b["grid"][1].any())
        seen_standing |= bool(not ped.walking and b["grid"][1].any())
        a, *_ = plain.step(MAINTAIN)
        b, *_ = with_speed.step(MAINTAIN)
    assert seen_walking and seen_standing
    assert with_speed.observation_space["grid"].contains(b["grid"])
    with pytest.raises(TypeError, match="ped_speed_channel"):
        make(config={"ped_speed_channel": "yes"})


def test_scalars_previous_action(env):
    env.reset(seed=0)
    for action, value in [(ACCELERATE, 1.0), (MAINTAIN, 0.0), (DECELERATE, -1.0)]:
        obs, *_ = env.step(action)
        assert obs["scalars"][2] == value


# ---------------------------------------------------------------- rendering and recording
def test_rgb_array_render_draws_the_pedestrian():
    e = make(render_mode="rgb_array")
    e.reset(options={"ped_speed": 1.0, "ped_distance": 0.0})
    e.vehicle.position[0] = 60.0  # pedestrian in view
    frame = e.render()
    assert frame.shape == (200, 600, 3) and frame.dtype == np.uint8
    yellow = (frame[..., 0] > 180) & (frame[..., 1] > 180) & (frame[..., 2] < 60)
    assert yellow.sum() >= 20
    e.close()


def test_record_episode_gif_and_errors(tmp_path):
    import imageio.v3 as iio

    e = make(render_mode="rgb_array")
    out = envs.record_episode(
        e,
        lambda obs: ACCELERATE,
        tmp_path / "ep.gif",
        seed=0,
        options={"ped_speed": 1.0, "ped_distance": 0.0},
        max_steps=6,
    )
    assert out["steps"] == 6 and out["frames"] == 7
    frames = iio.imread(tmp_path / "ep.gif", index=None)
    assert frames.shape[1:] == (200, 600, 3) and len(frames) >= 2
    with pytest.raises(ValueError, match="unsupported extension"):
        envs.record_episode(e, lambda obs: 0, tmp_path / "ep.avi")
    from qnav.envs.recording import _mp4_writer_available

    if not _mp4_writer_available():
        with pytest.raises(ValueError, match="imageio-ffmpeg"):
            envs.record_episode(e, lambda obs: 0, tmp_path / "ep.mp4")
    e.close()
    with pytest.raises(ValueError, match="rgb_array"):
        envs.record_episode(make(), lambda obs: 0, tmp_path / "ep.gif")
