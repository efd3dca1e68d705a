"""The batched scene (qnav.envs.batched) and its vector env (qnav.envs.vector) against the highway-env env.

The truth is ``PedestrianCrossingEnv`` on highway-env 1.12.1, played scene by scene; the batched simulation plays
the same scenes with the same actions all at once. Everything is compared exactly (observations, rewards, reward
terms, info), which is stronger than the 1e-9 / 1e-12 the issue asks for: the batched code repeats highway-env's
floating-point operations in the same order, so any difference is a defect.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from highway_env import utils

import qnav.envs.batched as batched_module
from qnav.config import TRAINING_ENV
from qnav.envs import (
    ACCELERATE,
    DECELERATE,
    MAINTAIN,
    PEDESTRIAN_CROSSING_ID,
    REWARD_TERMS,
    BatchedCrossing,
    PedestrianCrossingEnv,
    PedestrianCrossingVectorEnv,
    cruise,
    paper_test_scenes,
    paper_train_scenes,
    yielding,
)
from qnav.envs.batched import polygon, polygons_intersecting, polygons_intersecting_one
from qnav.envs.pedestrian_crossing import KMH

INFO_KEYS = ("goal_reached", "collision", "near_miss", "speed_kmh", "time", "distance_to_goal", "ped_speed")
INFO_KEYS += ("ped_distance", "car_x", "car_y", "ped_x", "ped_y", "ped_walking")
# the learning check's env (studies/learning_check.py): 0.5 s decisions, 10 km/h steps, the ped-speed channel
LEARNING_CHECK = {**TRAINING_ENV, "policy_frequency": 2, "max_steps": 50, "speed_step_kmh": 10.0}
LEARNING_CHECK["ped_speed_channel"] = True


_REFERENCE_ENVS: dict[str, PedestrianCrossingEnv] = {}


def play_reference(config: dict, scene, policy) -> list[tuple]:
    """One episode on the highway-env env: ``[(obs, reward, terminated, truncated, info)]``, the reset first."""
    key = repr(sorted(config.items()))
    if key not in _REFERENCE_ENVS:  # one env per config, reset per episode (as the trainer uses its envs)
        _REFERENCE_ENVS[key] = PedestrianCrossingEnv(config=config)
    env = _REFERENCE_ENVS[key]
    obs, info = env.reset(options={"ped_speed": scene[0], "ped_distance": scene[1]})
    steps, done, t = [(obs, None, False, False, info)], False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs, t))
        steps.append((obs, reward, terminated, truncated, info))
        done, t = terminated or truncated, t + 1
    return steps


def play_batched(config: dict, scenes, policies) -> list[list[tuple]]:
    """The same episodes in one BatchedCrossing, all scenes stepped together (finished ones drop out)."""
    sim = BatchedCrossing(len(scenes), config)
    obs, info = sim.reset(scenes)
    out = [[(_row(obs, k), None, False, False, _row(info, k))] for k in range(len(scenes))]
    playing, t = np.arange(len(scenes)), 0
    while len(playing):
        actions = np.array([policies[k](out[k][-1][0], t) for k in playing])
        obs, reward, terminated, truncated, info = sim.step(actions, playing)
        for j, k in enumerate(playing):
            out[k].append((_row(obs, j), reward[j], terminated[j], truncated[j], _row(info, j)))
        playing, t = playing[~(terminated | truncated)], t + 1
    return out


def _row(tree, j):
    return {k: _row(v, j) if isinstance(v, dict) else v[j] for k, v in tree.items()}


def assert_same_episode(reference: list[tuple], batched: list[tuple], label: str) -> None:
    assert len(batched) == len(reference), f"{label}: {len(batched) - 1} decisions, highway-env {len(reference) - 1}"
    for t, ((o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2)) in enumerate(zip(reference, batched, strict=True)):
        where = f"{label}, step {t}"
        assert o2["grid"].dtype == np.float32 and o2["scalars"].dtype == np.float32, where
        assert np.array_equal(o1["grid"], o2["grid"]), (
            f"{where}: grid differs in {np.argwhere(o1['grid'] != o2['grid'])[:5]}"
        )
        assert np.array_equal(o1["scalars"], o2["scalars"]), f"{where}: scalars {o1['scalars']} vs {o2['scalars']}"
        if t:
            assert r1 == r2, f"{where}: reward {r1!r} vs {r2!r}"
            assert (te1, tr1) == (bool(te2), bool(tr2)), f"{where}: terminated/truncated {(te1, tr1)} vs {(te2, tr2)}"
        for key in INFO_KEYS:
            assert i1[key] == i2[key], f"{where}: info {key} {i1[key]!r} vs {i2[key]!r}"
        assert i1["reward_terms"] == {k: float(v) for k, v in i2["reward_terms"].items()}, where


def random_policy(seed: int, p=(0.65, 0.25, 0.1)):
    actions = np.random.default_rng(seed).choice(3, size=600, p=p)
    return lambda obs, t: int(actions[t])


def driver_policy(driver):
    driver = copy.deepcopy(driver)  # a driver keeps per-episode state: one per episode
    return lambda obs, t: driver(obs)


def random_scenes(count: int, seed: int) -> list[tuple[float, float]]:
    rng = np.random.default_rng(seed)
    return list(zip(rng.uniform(0.0, 3.0, count).tolist(), rng.uniform(0.0, 60.0, count).tolist(), strict=True))


def pick(scenes: list, count: int, offset: int) -> list:
    step = len(scenes) / count
    return [scenes[(int(i * step) + offset) % len(scenes)] for i in range(count)]


# (config, scenes per grid for random actions, scenes per grid for each driver): every option that changes
# the dynamics or the observation appears, alone and together
SWEEP = {
    "training (5 Hz, 5 km/h, 50 km/h limiter)": (TRAINING_ENV, 40, 8),
    "learning check (2 Hz, 10 km/h, ped-speed channel)": (LEARNING_CHECK, 40, 8),
    "paper reward rates, 2 Hz": ({**LEARNING_CHECK, "paper_reward_rates": True}, 16, 4),
    "paper reward rates, 5 Hz, 60 km/h, ped-speed channel": (
        {**TRAINING_ENV, "paper_reward_rates": True, "max_speed_kmh": 60.0, "ped_speed_channel": True},
        14,
        4,
    ),
    "paper step (20 Hz, 60 km/h, 500 steps)": ({}, 6, 2),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SWEEP))
def test_batched_equals_highway_env_on_grids_and_random_scenes(name, monkeypatch):
    """Training grid, test grid and random off-grid scenes, with random actions and both scripted drivers."""
    config, n_random, n_driver = SWEEP[name]
    predicted = []  # contacts highway-env predicts a frame ahead (its `impact`) without the polygons touching yet
    original = batched_module.polygons_intersecting

    def counting(*args):
        hit, will, move = original(*args)
        predicted.append(int((will & ~hit).sum()))
        return hit, will, move

    monkeypatch.setattr(batched_module, "polygons_intersecting", counting)
    offset = sum(map(ord, name)) % 7
    grids = [paper_train_scenes(), paper_test_scenes(), random_scenes(3 * n_random, offset)]
    cases = []
    for g, scenes in enumerate(grids):
        for i, scene in enumerate(pick(scenes, n_random, offset)):
            cases.append((scene, random_policy(1000 * g + i), f"random actions {i}"))
        for scene in pick(scenes, n_driver, offset + 3):
            cases.append((scene, driver_policy(cruise(min(50.0, config.get("max_speed_kmh", 60.0)), config)), "cruise"))
        for scene in pick(scenes, n_driver, offset + 5):
            cases.append((scene, driver_policy(yielding(config)), "yielding"))
    # each side gets its own policy objects (the drivers keep per-episode state)
    batched = play_batched(config, [c[0] for c in cases], [copy.deepcopy(c[1]) for c in cases])
    outcomes = {"collision": 0, "goal": 0, "truncated": 0}
    for (scene, policy, label), episode in zip(cases, batched, strict=True):
        reference = play_reference(config, scene, policy)
        assert_same_episode(reference, episode, f"{name}, scene {scene}, {label}")
        last = reference[-1]
        outcomes["collision"] += last[4]["collision"]
        outcomes["goal"] += last[4]["goal_reached"]
        outcomes["truncated"] += last[3]
    # the sweep reaches collisions and goals, not just timeouts
    assert outcomes["collision"] > 0 and outcomes["goal"] > 0, outcomes
    if name.startswith(("training", "learning")):
        assert sum(predicted) > 0, "no predicted contact (highway-env's impact) was exercised"


def test_sweep_covers_at_least_500_scenes():
    total = sum(3 * (n_random + 2 * n_driver) for _, n_random, n_driver in SWEEP.values())
    assert total >= 500, total


NEAR_GRID = {"ped_speed": (0.6, 2.0, 0.1), "ped_distance": (0.0, 2.0, 1.0)}


@pytest.mark.parametrize(
    "config",
    [
        # overlapping the car at reset
        {**TRAINING_ENV, "ped_position": 2.0, "ped_start_lateral": 2.0, "train_grid": NEAR_GRID},
        {
            **LEARNING_CHECK,
            "initial_speed_kmh": 30.0,
            "ped_position": 5.0,
            "ped_start_lateral": 2.0,
            "train_grid": NEAR_GRID,
        },
    ],
)
def test_collision_at_the_first_step(config):
    for action in (ACCELERATE, MAINTAIN, DECELERATE):
        policy = lambda obs, t, a=action: a  # noqa: E731
        reference = play_reference(config, (1.0, 0.0), policy)
        assert len(reference) == 2 and reference[1][4]["collision"] and reference[1][2]
        assert_same_episode(reference, play_batched(config, [(1.0, 0.0)], [policy])[0], f"action {action}")


def test_episode_ending_at_its_last_allowed_step():
    """max_steps set to the decision at which the cruise reaches the goal (goal, not truncated), and one fewer
    (truncated at the last allowed step)."""
    config = dict(TRAINING_ENV)
    steps = play_reference(config, (1.0, 0.0), driver_policy(cruise(50.0, config)))
    goal_at = len(steps) - 1
    assert steps[-1][4]["goal_reached"]
    for max_steps, goal in ((goal_at, True), (goal_at - 1, False)):
        cfg = {**config, "max_steps": max_steps}
        reference = play_reference(cfg, (1.0, 0.0), driver_policy(cruise(50.0, cfg)))
        assert len(reference) == max_steps + 1 and reference[-1][4]["goal_reached"] is goal
        assert reference[-1][3] is (not goal) and reference[-1][2] is goal
        episode = play_batched(cfg, [(1.0, 0.0)], [driver_policy(cruise(50.0, cfg))])[0]
        assert_same_episode(reference, episode, f"max_steps {max_steps}")


@pytest.mark.parametrize("start", [1.0, -1.0, 3.5])
def test_pedestrian_already_on_the_road_at_reset(start):
    """In the car's lane (1.0), in the oncoming lane (-1.0, it crosses the car's path) and beside the car's
    footprint walking away from it (3.5, never hit)."""
    config = {**TRAINING_ENV, "ped_start_lateral": start, "ped_speed_channel": True}
    scenes = [(0.6, 0.0), (1.0, 10.0), (1.5, 25.0), (2.0, 40.0), (0.3, 60.0)]
    policies = [random_policy(i, p=(0.7, 0.2, 0.1)) for i in range(len(scenes))]
    batched = play_batched(config, scenes, policies)
    collisions = 0
    for scene, policy, episode in zip(scenes, policies, batched, strict=True):
        reference = play_reference(config, scene, policy)
        assert_same_episode(reference, episode, f"ped at y = {start}, scene {scene}")
        collisions += reference[-1][4]["collision"]
    assert (collisions > 0) is (start < 3.0)


def test_off_centre_car_steers_back_as_highway_env():
    """The lane-following controller and the bicycle model where they act: the car put 0.5 m off the lane centre
    (as tests/test_env.py does), so that it steers, turns and its tilted footprint meets the pedestrian."""
    config = dict(TRAINING_ENV)
    for scene, shift in (((1.0, 0.0), 0.5), ((1.4, 30.0), -0.7), ((2.0, 35.0), 0.3)):
        env, sim = PedestrianCrossingEnv(config=config), BatchedCrossing(1, config)
        env.reset(options={"ped_speed": scene[0], "ped_distance": scene[1]})
        sim.reset([scene])
        env.vehicle.position[1] += shift
        env.vehicle.speed = env.vehicle.target_speed = 20 * KMH
        sim.y[0] += shift
        sim.speed[0] = sim.target[0] = 20 * KMH
        policy = random_policy(7, p=(0.6, 0.3, 0.1))
        steered = False
        for t in range(config["max_steps"]):
            o1, r1, te1, tr1, i1 = env.step(policy(None, t))
            o2, r2, te2, tr2, i2 = sim.step(np.array([policy(None, t)]))
            steered |= i1["reward_terms"]["steer"] != 0
            assert np.array_equal(o1["grid"], o2["grid"][0]) and np.array_equal(o1["scalars"], o2["scalars"][0])
            assert r1 == r2[0] and (te1, tr1) == (te2[0], tr2[0]), f"step {t}"
            assert i1["reward_terms"] == {k: float(v[0]) for k, v in i2["reward_terms"].items()}
            assert env.vehicle.heading == sim.heading[0] and tuple(env.vehicle.position) == (sim.x[0], sim.y[0])
            if te1 or tr1:
                break
        assert steered


def test_polygon_check_equals_highway_env():
    """``polygons_intersecting`` against ``utils.are_polygons_intersecting`` on car/pedestrian pairs near contact:
    axis-aligned (the vectorised path) and tilted (highway-env's own function), outputs compared exactly."""
    rng = np.random.default_rng(0)
    for tilted in (False, True):
        a, b, da, db, expected = [], [], [], [], []
        for _ in range(400):
            heading = rng.normal(0, 0.2) if tilted else 0.0
            car = polygon(np.array([rng.uniform(60, 72), 2.0]), heading, 5.0, 2.0)
            ped = polygon(np.array([70.0, rng.uniform(-1, 5)]), np.pi / 2 * rng.choice([-1, 1]), 0.6, 0.6)
            d_car = np.array([rng.uniform(0, 1), 0.0 if not tilted else rng.uniform(-0.1, 0.1)])
            d_ped = np.array([1e-17, rng.uniform(-0.15, 0.15)])
            a.append(car), b.append(ped), da.append(d_car), db.append(d_ped)
            expected.append(utils.are_polygons_intersecting(car, ped, d_car, d_ped))
        hit, will, move = polygons_intersecting(np.array(a), np.array(b), np.array(da), np.array(db))
        assert [e[0] for e in expected] == hit.tolist() and [e[1] for e in expected] == will.tolist()
        assert 0 < will.sum() < len(will) and 0 < hit.sum()
        for e, m in zip(expected, move, strict=True):
            if e[1]:
                assert m.tolist() == e[2].tolist()
        # the one-pair version on Python floats (the scalar frame loop's): the same outputs, None where tilted
        for car, ped, d_car, d_ped, e in zip(a, b, da, db, expected, strict=True):
            one = polygons_intersecting_one(car.tolist(), ped.tolist(), d_car.tolist(), d_ped.tolist())
            if tilted:
                assert one is None
            else:
                assert one[:2] == (e[0], e[1]), (car, ped, d_car, d_ped)
                assert one[2] == (tuple(e[2].tolist()) if e[1] else (0.0, 0.0))


@pytest.mark.parametrize("config", [TRAINING_ENV, LEARNING_CHECK], ids=["training", "learning-check"])
def test_scalar_frame_loop_equals_the_array_loop(config, monkeypatch):
    """The frame loop in Python floats (``_frames_one``, used for up to ``SCALAR_UP_TO`` scenes) and the frame loop
    in arrays give the same observations, rewards, flags and info, bit for bit, on 16 scenes of random actions with
    restarts (collisions, predicted contacts and goals among them)."""

    def play(scalar_up_to: int):
        monkeypatch.setattr(batched_module, "SCALAR_UP_TO", scalar_up_to)
        sim, rng = BatchedCrossing(16, config), np.random.default_rng(5)
        scenes = paper_train_scenes() + random_scenes(40, 5)
        draw = lambda k: [scenes[i] for i in rng.integers(len(scenes), size=k)]  # noqa: E731
        out, ends = [sim.reset(draw(16))], {"collision": 0, "goal_reached": 0}
        for t in range(400):
            step = sim.step(rng.choice(3, size=16, p=[(0.6, 0.3, 0.1), (0.2, 0.3, 0.5)][t // 50 % 2]))
            out.append(step)
            done = (step[2] | step[3]).nonzero()[0]
            ends = {k: v + int(step[4][k][done].sum()) for k, v in ends.items()}
            if len(done):
                out.append(sim.reset(draw(len(done)), done))
        return out, ends

    checks = []  # the scalar polygon check's (intersecting, will_intersect)
    original = batched_module.polygons_intersecting_one

    def counting(*args):
        out = original(*args)
        checks.append(out[:2])
        return out

    monkeypatch.setattr(batched_module, "polygons_intersecting_one", counting)
    scalar, ends = play(batched_module.SCALAR_UP_TO)
    arrays, _ = play(0)
    # the scalar path saw collisions, contacts predicted a frame ahead (highway-env's impact) and goals
    assert ends["collision"] > 0 and ends["goal_reached"] > 10, ends
    assert (True, True) in checks and (False, True) in checks, set(checks)
    for a, b in zip(scalar, arrays, strict=True):
        for x, y in zip(a, b, strict=True):
            _assert_tree_equal(x, y) if isinstance(x, dict) else _assert_tree_equal(np.asarray(x), np.asarray(y))


def test_separation_shortcut_never_skips_a_contact():
    """The frames skip highway-env's polygon check for a car with heading 0 and the pedestrian that are apart along
    x or y by more than their half sizes, both frame displacements and a 1e-6 m margin (``BatchedCrossing._apart``).
    On pairs around that boundary (within 1e-5 m of touching at the frame's end, and farther), the check itself
    finds no contact for every skipped pair; and some unskipped pairs do touch, so the pairs are near contact."""
    rng = np.random.default_rng(3)
    for config in (dict(TRAINING_ENV), LEARNING_CHECK, {"ped_size": 1.3}):
        sim = BatchedCrossing(1, config)
        size, dt = sim.ped_size, sim.dt
        skipped = touching = close_calls = 0
        for _ in range(1500):
            speed, ped_speed = rng.uniform(0, 15), rng.uniform(0, 2.5) * rng.choice([0, 1])
            car = np.array([rng.uniform(0, 80), 2.0])
            reach = (speed + ped_speed) * dt
            touch_x, touch_y = CAR_LENGTH_HALF + size / 2 + reach, CAR_WIDTH_HALF + size / 2 + reach
            offset = rng.choice([rng.uniform(-1e-5, 1e-5), rng.uniform(-0.5, 0.5), 0.0])
            if rng.random() < 0.5:  # near the boundary along x, anywhere along y within it
                gap = np.array([touch_x + offset, rng.uniform(-touch_y, touch_y)])
            else:
                gap = np.array([rng.uniform(-touch_x, touch_x), touch_y + offset])
            gap *= rng.choice([-1, 1], size=2)
            ped = car + gap
            apart = bool(sim._apart(np.abs(gap[0]), np.abs(gap[1]), speed, ped_speed))
            car_poly = polygon(car, 0.0, 5.0, 2.0)
            ped_poly = polygon(ped, sim.ped_heading, size, size)
            hit, will, _ = utils.are_polygons_intersecting(
                car_poly, ped_poly, np.array([speed, 0.0]) * dt, ped_speed * sim.ped_direction * dt
            )
            if apart:
                assert not hit and not will, (car, ped, speed, ped_speed)
                skipped += 1
                close_calls += abs(offset) <= 1e-5
            touching += will
        assert skipped > 300 and touching > 100 and close_calls > 50


CAR_LENGTH_HALF, CAR_WIDTH_HALF = 2.5, 1.0  # highway-env's Vehicle.LENGTH / 2, WIDTH / 2


# ---------------------------------------------------------------- the vector env
def _assert_tree_equal(a, b, path="") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), f"{path}: keys {sorted(set(a) ^ set(b))}"
        for key in a:
            _assert_tree_equal(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert a.shape == b.shape, path
        for x, y in zip(a, b, strict=True):
            assert (x is None) == (y is None), path
            if x is not None:
                _assert_tree_equal(x, y, path)
    else:
        assert a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        assert np.array_equal(a, b), f"{path}: {a} vs {b}"


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_vector_env_equals_sync_vector_env_through_autoreset(mode):
    config = {**LEARNING_CHECK, "max_steps": 12}  # short episodes: many resets
    n = 5
    reference = SyncVectorEnv([lambda: PedestrianCrossingEnv(config=config) for _ in range(n)], autoreset_mode=mode)
    vector = gym.make_vec(
        PEDESTRIAN_CROSSING_ID, num_envs=n, vectorization_mode="vector_entry_point", config=config, autoreset_mode=mode
    )
    assert isinstance(vector, PedestrianCrossingVectorEnv) and vector.metadata["autoreset_mode"] == mode
    assert vector.single_observation_space == reference.single_observation_space
    assert vector.observation_space == reference.observation_space and vector.action_space == reference.action_space
    for got, want in zip(vector.reset(seed=11), reference.reset(seed=11), strict=True):
        _assert_tree_equal(want, got)
    rng = np.random.default_rng(3)
    finished = 0
    for _ in range(60):
        actions = rng.choice(3, size=n, p=(0.6, 0.3, 0.1))
        want, got = reference.step(actions), vector.step(actions)
        for x, y in zip(want, got, strict=True):
            _assert_tree_equal(x, y)
        done = want[2] | want[3]
        finished += int(done.sum())
        if mode == AutoresetMode.DISABLED and done.any():
            options = {"reset_mask": done}
            for x, y in zip(reference.reset(options=dict(options)), vector.reset(options=dict(options)), strict=True):
                _assert_tree_equal(x, y)
    assert finished >= 10
    # scenes given for every sub-env, one each
    scenes = {"ped_speed": [0.6, 1.0, 1.4, 1.8, 2.2], "ped_distance": [0.0, 10.0, 20.0, 30.0, 40.0]}
    obs, info = vector.reset(options=scenes)
    assert info["ped_speed"].tolist() == scenes["ped_speed"] and info["ped_distance"].tolist() == scenes["ped_distance"]
    reference.close()
    vector.close()


def test_make_vec_defaults_to_the_vector_entry_point():
    envs = gym.make_vec(PEDESTRIAN_CROSSING_ID, num_envs=3)
    assert isinstance(envs, PedestrianCrossingVectorEnv) and envs.num_envs == 3
    obs, _ = envs.reset(seed=0)
    assert obs["grid"].shape == (3, 4, 48, 32) and obs["scalars"].shape == (3, 3)


# ---------------------------------------------------------------- refusals and errors
def test_refused_options_name_themselves():
    with pytest.raises(ValueError, match="road_margin=1.0 with goal_tolerance=1.0"):
        BatchedCrossing(2, {"road_margin": 1.0, "goal_tolerance": 1.0})
    with pytest.raises(ValueError, match="unknown env config key"):
        BatchedCrossing(2, {"no_such_key": 1})
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        PedestrianCrossingVectorEnv(2, render_mode="rgb_array")
    envs = PedestrianCrossingVectorEnv(2)
    with pytest.raises(ValueError, match="config"):
        envs.reset(options={"config": {"max_steps": 3}})
    with pytest.raises(ValueError, match="autoreset_mode='sometimes'"):
        PedestrianCrossingVectorEnv(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="ped_speed=9.0 is outside"):
        envs.reset(options={"ped_speed": 9.0, "ped_distance": 1.0})
    with pytest.raises(ValueError, match="pass both"):
        envs.reset(options={"ped_speed": 1.0})


def test_invalid_actions_and_finished_slots_raise():
    sim = BatchedCrossing(2, TRAINING_ENV)
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(np.array([0, 0]))
    sim.reset([(1.0, 0.0), (1.0, 0.0)])
    for bad in (np.array([0, 3]), np.array([0.0, 1.0]), np.array([1])):
        with pytest.raises(ValueError, match="actions"):
            sim.step(bad)
    sim.reset([(1.0, 0.0)], [1])
    sim.speed[1] = 0.0
    sim.x[1] = sim.goal[0]  # at the goal: the next decision ends the episode
    _, _, terminated, _, _ = sim.step(np.array([ACCELERATE]), [1])
    assert terminated[0]
    with pytest.raises(RuntimeError, match="have ended"):
        sim.step(np.array([ACCELERATE]), [1])
    assert set(REWARD_TERMS) == set(sim.reset([(1.0, 0.0)], [1])[1]["reward_terms"])


@pytest.mark.parametrize(
    "overrides",
    [
        # speed_tau of one frame: a gain of exactly 1 per frame, no trail shortcut
        {"speed_tau": 0.05},
        {"speed_tau": 0.04},  # a gain above 1 per frame: the speed overshoots, then settles (no shortcut assumes it)
        {"max_speed_kmh": 160.0, "speed_step_kmh": 20.0, "initial_speed_kmh": 140.0},  # beyond MAX_SPEED's clip
        {"grid_resolution": [0.5, 0.25]},  # a frame moves the car more than a grid row
        {"simulation_frequency": 40, "ped_size": 1.0},  # other frames; a pedestrian whose rotation rounds
        {"road_margin": 0.0, "goal_tolerance": 3.0, "goal_distance": 90.0},
        {"goal_tolerance": 0.0, "ped_start_lateral": 4.0, "ped_end_lateral": -4.5},  # walking the other way
    ],
    ids=[
        "one-frame-speed-tau",
        "overshooting-speed",
        "beyond-max-speed",
        "fine-grid",
        "40-hz-large-pedestrian",
        "no-margin",
        "reversed",
    ],
)
def test_other_options_equal_highway_env(overrides):
    config = {**TRAINING_ENV, **overrides}
    scenes = [(1.5, 30.0), (2.0, 40.0), (1.0, 20.0), (0.8, 0.0), (1.8, 35.0), (2.5, 45.0)]
    policies = [random_policy(30 + i, p=(0.7, 0.2, 0.1)) for i in range(len(scenes))]
    for scene, policy, episode in zip(scenes, policies, play_batched(config, scenes, policies), strict=True):
        assert_same_episode(play_reference(config, scene, policy), episode, f"{overrides}, scene {scene}")
