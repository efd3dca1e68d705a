"""Potential-based reward shaping from the time to conflict with the pedestrian (``--shaping ttc``).

Ng, Harada and Russell ("Policy invariance under reward transformations", ICML 1999): training on the
reward ``r_t + F_t`` with ``F_t = gamma Phi(s_{t+1}) - Phi(s_t)`` and ``Phi(terminal) = 0`` leaves the optimal
policies unchanged. Here every episode's last state counts as terminal (``Phi(s_T) = 0`` also at a timeout:
the learner's objective is the return up to the episode's end, and the trainer bootstraps nothing past it),
so an episode's shaped discounted return-to-go telescopes to

    G'_t = G_t + gamma^(T - t) Phi(s_T) - Phi(s_t) = G_t - Phi(s_t)

for every policy: the shaping shifts the value of each state by ``-Phi(s)`` and leaves every action's
advantage as it was. The potential reads the scene's state (car and pedestrian positions, speeds, whether
the pedestrian walks), which the agent observes only in part; the identity above holds for any policy, the
agent's memory-based one included, so the ordering of policies is unchanged all the same. What it changes is
the learning signal of a bootstrapped estimator (GAE with lambda < 1, PPO): the TD error of a decision that
brakes towards a yield carries ``gamma Phi(s') - Phi(s) > 0`` at once, before a whole yield has been sampled
and before the critic has learnt what a yield is worth. With Monte Carlo advantages (``gae_lambda`` none) the
shaping only adds the state-dependent baseline ``-Phi(s_t)``: an unbiased change of the variance, not of the
expected gradient.

The potential (the formula, with its symbols, is in
docs/conventions.md#5-reward-shaping-qnavs-option-not-the-papers): with the car and
the pedestrian keeping their present speeds, the car's footprint covers the pedestrian's crossing line during
``[c_in, c_out]`` (seconds from now) and the pedestrian's footprint overlaps the car's lateral extent during
``[p_in, p_out]``. Then

    D = exp(-max(c_in, 0) / TIME_SCALE)
        * clip((p_out + MARGIN - c_in) / YIELD_RAMP, 0, 1)
        * clip((c_out - p_in + MARGIN) / AHEAD_RAMP, 0, 1)
    Phi = -scale * D

``D`` is 0 unless the pedestrian walks, the car moves, and neither has passed the other; it is 1 for a
conflict that is imminent and that the car would meet well before the pedestrian has crossed. The first
factor is the time to conflict (the car's time to reach the crossing); the second falls to 0 as the car's
arrival moves past the pedestrian's exit plus a safety margin (a yield); the third falls to 0 as the car would
clear the crossing a margin before the pedestrian enters (passing ahead), so that ``D`` is continuous in both
directions. Braking towards
a yield raises ``Phi`` through the first two factors; cruising into a predicted conflict lowers it through the
first. ``scale`` defaults to the hit penalty at full impact speed in reward units (100 x 1/1000).

:func:`conflict_state` reads the state from an env's info (one dict, or the batched env's dict of arrays,
which carry the same keys); :func:`potential` is vectorised over states; :func:`shaped_rewards` gives an
episode's ``r_t + F_t``.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import torch

SHAPINGS = ("none", "ttc")
# highway-env's Vehicle.LENGTH and Vehicle.WIDTH: the env's car (qnav.envs.pedestrian_crossing)
CAR_LENGTH, CAR_WIDTH = 5.0, 2.0
KMH = 1 / 3.6  # [m/s] per km/h
# Measured on the scripted drivers' episodes of the learning check's env (0.5 s decisions, all 615 training
# scenes; docs/conventions.md#5-reward-shaping-qnavs-option-not-the-papers): in the 35 yield-required
# scenes the cruise's danger is
# 0.39-0.60 when the pedestrian starts and 0.97-1.0 at the collision, the yielding driver's peaks at
# 0.39-0.55 and falls to 0 as it lets the pedestrian cross; of the other 580 scenes, the cruise passes 101
# within the margin below (danger up to 0.99 before it clears the crossing) and 479 with none at any step.
# Without the margin the cruise, which misses passing ahead of a yield-required pedestrian only just, scored
# little danger (at most 0.03-0.4 in three such scenes) and braking raised it.
# [s] the time to conflict at which the danger has fallen to 1/e: a conflict 3 s away (a car at 50 km/h about
# 40 m from the crossing, about when a yield-required pedestrian starts) counts about a third of one now
TIME_SCALE = 3.0
# [s] a safety margin on both sides of the pedestrian's time in the car's path: arriving less than MARGIN
# after its exit, or clearing the crossing less than MARGIN before its entry, still counts as danger
MARGIN = 1.0
# [s] the danger is full when the car would arrive YIELD_RAMP or more before the pedestrian's exit (+ margin)
YIELD_RAMP = 2.0
# [s] ... and when it would clear the crossing AHEAD_RAMP or more after the pedestrian's entry (- margin)
AHEAD_RAMP = 0.5
# [m/s] below this the car counts as standing (no conflict at constant speed)
STANDING = 1e-3
# the info keys conflict_state reads (both envs' info carries them)
STATE_KEYS = ("car_x", "car_y", "speed_kmh", "ped_x", "ped_y", "ped_walking", "ped_speed")


def conflict_state(info: dict) -> np.ndarray:
    """``[car_x, car_y, car speed m/s, ped_x, ped_y, ped walking speed m/s]`` from an env's info: shape
    ``(6,)`` for one env's dict, ``(n, 6)`` for a dict of arrays (the walking speed is 0 while it stands)."""
    walking = np.asarray(info["ped_walking"], dtype=bool)
    columns = (
        info["car_x"],
        info["car_y"],
        np.asarray(info["speed_kmh"], dtype=float) * KMH,
        info["ped_x"],
        info["ped_y"],
        np.where(walking, np.asarray(info["ped_speed"], dtype=float), 0.0),
    )
    return np.stack([np.asarray(c, dtype=float) for c in columns], axis=-1)


def potential(states: np.ndarray, env_config: dict, scale: float) -> np.ndarray:
    """``Phi`` of each state ``states [..., 6]`` (:func:`conflict_state`'s columns) in reward units, <= 0.

    ``env_config``: the env's config (``ped_size``, and the walking direction from ``ped_start_lateral`` to
    ``ped_end_lateral``)."""
    s = np.asarray(states, dtype=float)
    car_x, car_y, v, ped_x, ped_y, u = np.moveaxis(s, -1, 0)
    size = float(env_config["ped_size"])
    sign = 1.0 if env_config["ped_end_lateral"] >= env_config["ped_start_lateral"] else -1.0
    half_long, half_lat = (CAR_LENGTH + size) / 2, (CAR_WIDTH + size) / 2
    moving, walking = v > STANDING, u > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = ped_x - car_x  # ahead of the car's centre
        c_in = np.where(moving, (gap - half_long) / v, np.inf)
        c_out = np.where(moving, (gap + half_long) / v, np.inf)
        r = sign * (ped_y - car_y)  # along the walking direction, from the car's lateral centre
        p_in = np.where(walking, np.maximum(0.0, (-half_lat - r) / u), np.inf)
        p_out = np.where(walking, (half_lat - r) / u, np.inf)
        live = moving & walking & (c_out > 0) & (p_out > 0)
        urgency = np.exp(-np.maximum(c_in, 0.0) / TIME_SCALE)
        before_exit = np.clip((p_out + MARGIN - c_in) / YIELD_RAMP, 0.0, 1.0)
        not_ahead = np.clip((c_out - p_in + MARGIN) / AHEAD_RAMP, 0.0, 1.0)
        danger = np.where(live, urgency * before_exit * not_ahead, 0.0)
    return -float(scale) * danger


def shaped_rewards(rewards: torch.Tensor, states: np.ndarray, gamma: float, env_config: dict, scale: float):
    """An episode's ``r_t + gamma Phi(s_{t+1}) - Phi(s_t)`` for ``t < T``, with ``Phi(s_T) = 0`` (the episode's
    last state is terminal, module docstring). ``states``: the ``T + 1`` states ``s_0 .. s_T``. Returns the
    shaped rewards (``rewards``' dtype) and the potentials ``Phi(s_0 .. s_T)`` (float64, the last one 0)."""
    phi = potential(states, env_config, scale)
    if len(phi) != len(rewards) + 1:
        raise ValueError(f"need T + 1 = {len(rewards) + 1} states for {len(rewards)} rewards, got {len(phi)}")
    phi[-1] = 0.0
    bonus = gamma * phi[1:] - phi[:-1]
    return rewards + torch.as_tensor(bonus, dtype=rewards.dtype), phi


@functools.lru_cache(maxsize=16)
def _full_env_config(overrides: str) -> dict:
    from .envs.pedestrian_crossing import validate_env_config

    return validate_env_config(json.loads(overrides))


def env_config_of(config) -> dict:
    """The full env config of a :class:`qnav.config.TrainConfig` (its ``env`` overrides on the env's defaults)."""
    return _full_env_config(json.dumps(config.env, sort_keys=True))


def learning_rewards(episode, config) -> torch.Tensor:
    """The rewards the learner sees for an episode (:class:`qnav.rollout.Episode`): the env's, or with
    ``config.shaping`` "ttc" the shaped ones (:func:`shaped_rewards` with ``config.gamma`` and
    ``config.shaping_scale``)."""
    if config.shaping == "none":
        return episode.rewards
    if episode.states is None:
        raise ValueError("shaping needs the episode's scene states (Episode.states), which this episode lacks")
    return shaped_rewards(episode.rewards, episode.states, config.gamma, env_config_of(config), config.shaping_scale)[0]


__all__ = [
    "SHAPINGS",
    "STATE_KEYS",
    "conflict_state",
    "env_config_of",
    "learning_rewards",
    "potential",
    "shaped_rewards",
]
