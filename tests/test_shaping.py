"""Potential-based shaping (qnav.shaping): the potential against hand computations, and the telescoping
identity of Ng, Harada and Russell (1999) on hand-made and on real episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from qnav.a2c import discounted_returns
from qnav.config import TrainConfig
from qnav.envs import cruise, yield_required_scenes
from qnav.factory import make_env
from qnav.rollout import replay_actions
from qnav.shaping import conflict_state, learning_rewards, potential, shaped_rewards

ENV_CONFIG = {"ped_size": 0.6, "ped_start_lateral": -4.0, "ped_end_lateral": 4.5}
# the learning check's env: 0.5 s decisions, 10 km/h steps
LEARNING_ENV = {"policy_frequency": 2, "max_steps": 50, "speed_step_kmh": 10.0, "ped_speed_channel": True}


def test_the_potential_of_states_computed_by_hand():
    # [car_x, car_y, v, ped_x, ped_y, u]; car 5 x 2 m, pedestrian 0.6 m: half extents 2.8 m along x, 1.3 m across
    states = np.array(
        [
            # 30 m ahead at 10 m/s: c_in = 27.2 / 10, c_out = 32.8 / 10; 3 m before the car's centre line at 2 m/s:
            # p_in = 1.7 / 2 = 0.85, p_out = 4.3 / 2 = 2.15. before-exit ramp (2.15 + 1 - 2.72) / 2 = 0.215, the
            # passing-ahead one (3.28 - 0.85 + 1) / 0.5 > 1
            [40.0, 2.0, 10.0, 70.0, -1.0, 2.0],
            # 10 m ahead at 14 m/s: c_in = 7.2 / 14, c_out = 12.8 / 14; just started at 3 m/s: p_in = 4.7 / 3,
            # p_out = 7.3 / 3. Passing-ahead ramp (12.8 / 14 - 4.7 / 3 + 1) / 0.5, before-exit ramp > 1
            [60.0, 2.0, 14.0, 70.0, -4.0, 3.0],
            [40.0, 2.0, 10.0, 70.0, -4.0, 0.0],  # the pedestrian stands: no conflict at constant speeds
            [40.0, 2.0, 0.0, 70.0, -1.0, 2.0],  # the car stands
            [73.0, 2.0, 10.0, 70.0, -1.0, 2.0],  # the car has passed the crossing line (by more than 2.8 m)
            [40.0, 2.0, 10.0, 70.0, 3.5, 2.0],  # the pedestrian has passed the car's lateral extent
        ]
    )
    expected = [
        -0.1 * math.exp(-2.72 / 3.0) * 0.215,
        -0.1 * math.exp(-(7.2 / 14) / 3.0) * ((12.8 / 14 - 4.7 / 3 + 1) / 0.5),
        0.0,
        0.0,
        0.0,
        0.0,
    ]
    got = potential(states, ENV_CONFIG, 0.1)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)
    assert 0 < (12.8 / 14 - 4.7 / 3 + 1) / 0.5 < 1  # the second state is inside the ramp, not at its ends
    # the scale multiplies; the walking direction comes from the config (walking the other way: mirrored)
    np.testing.assert_allclose(potential(states, ENV_CONFIG, 0.3), 3 * np.array(expected), rtol=1e-12)
    mirrored = states.copy()
    mirrored[:, [1, 4]] *= -1
    flipped = {"ped_size": 0.6, "ped_start_lateral": 4.0, "ped_end_lateral": -4.5}
    np.testing.assert_allclose(potential(mirrored, flipped, 0.1), expected, rtol=1e-12, atol=1e-15)


def test_conflict_state_reads_one_info_or_a_dict_of_arrays():
    info = {"car_x": 1.0, "car_y": 2.0, "speed_kmh": 36.0, "ped_x": 70.0, "ped_y": -3.0, "ped_walking": True}
    info["ped_speed"] = 1.5
    np.testing.assert_allclose(conflict_state(info), [1.0, 2.0, 10.0, 70.0, -3.0, 1.5])
    arrays = {k: np.array([v, v]) for k, v in info.items()}
    arrays["ped_walking"] = np.array([True, False])  # a standing pedestrian has walking speed 0
    expected = [[1.0, 2.0, 10.0, 70.0, -3.0, 1.5], [1.0, 2.0, 10.0, 70.0, -3.0, 0.0]]
    np.testing.assert_allclose(conflict_state(arrays), expected)


def test_shaped_discounted_return_is_the_unshaped_one_plus_the_telescoped_sum():
    gamma = 0.9
    states = np.array(
        [
            [40.0, 2.0, 10.0, 70.0, -1.0, 2.0],  # Phi(s_0) != 0
            [45.0, 2.0, 10.0, 70.0, 0.0, 2.0],
            [49.0, 2.0, 8.0, 70.0, 1.0, 2.0],
            [52.0, 2.0, 6.0, 70.0, 2.0, 2.0],
            [55.0, 2.0, 6.0, 70.0, 3.0, 2.0],  # s_T: terminal, Phi = 0 whatever the state
        ]
    )
    rewards = torch.tensor([0.01, -0.02, 0.005, 0.2], dtype=torch.float64)
    shaped, phi = shaped_rewards(rewards, states, gamma, ENV_CONFIG, 0.1)
    phi0 = potential(states[:1], ENV_CONFIG, 0.1)[0]
    assert phi0 < -1e-3 and phi[-1] == 0.0
    # by hand: sum_t gamma^t (gamma Phi_{t+1} - Phi_t) = gamma^T Phi_T - Phi_0 = -Phi_0
    unshaped_return = 0.01 + gamma * -0.02 + gamma**2 * 0.005 + gamma**3 * 0.2
    shaped_return = sum(gamma**t * float(r) for t, r in enumerate(shaped))
    assert shaped_return == pytest.approx(unshaped_return - phi0, abs=1e-15)
    assert float((shaped - rewards).abs().max()) > 1e-3  # the per-step rewards do change
    # and every return-to-go: G'_t = G_t - Phi(s_t)
    np.testing.assert_allclose(
        discounted_returns(shaped, gamma).numpy(), discounted_returns(rewards, gamma).numpy() - phi[:-1], atol=1e-15
    )
    with pytest.raises(ValueError, match="T \\+ 1"):
        shaped_rewards(rewards, states[:-1], gamma, ENV_CONFIG, 0.1)


def test_a_real_episode_telescopes_and_the_potential_sees_the_cruise_run_into_the_pedestrian():
    """The cruise at 50 km/h in a yield-required scene of the learning check's env: the potential falls as
    it nears the walking pedestrian, and the shaped return-to-go is the env's minus the potential at every
    step (the learner's shaped rewards, as the trainer computes them)."""
    config = TrainConfig(model="nava2c", env=LEARNING_ENV, shaping="ttc", gamma=0.904).validate()
    env = make_env(config)
    scene = yield_required_scenes(env.train_scenes(), env.config)[0]
    driver, actions = cruise(50, env.config), []
    obs, _ = env.reset(seed=0, options={"ped_speed": scene[0], "ped_distance": scene[1]})
    done = False
    while not done:
        actions.append(driver(obs))
        obs, _, terminated, truncated, _ = env.step(actions[-1])
        done = terminated or truncated
    episode = replay_actions(env, scene, 0, actions)
    assert episode.info["collision"] and len(episode.states) == len(actions) + 1
    rewards = episode.rewards.double()
    shaped = learning_rewards(episode, config).double()
    phi = potential(episode.states, env.config, config.shaping_scale)
    phi[-1] = 0.0
    assert phi[0] == 0.0 and phi[:-1].min() < -0.09  # nothing at the start; close to the full scale at the end
    walking = np.flatnonzero(phi[:-1] < 0)
    assert (np.diff(phi[walking]) < 0).all()  # the danger grows at every step of the cruise towards it
    g, g_shaped = discounted_returns(rewards, config.gamma), discounted_returns(shaped, config.gamma)
    np.testing.assert_allclose(g_shaped.numpy(), g.numpy() - phi[:-1], atol=1e-6)  # float32 rewards
    assert float(g_shaped[0]) == pytest.approx(float(g[0]), abs=1e-6)  # Phi(s_0) = 0
    env.close()
