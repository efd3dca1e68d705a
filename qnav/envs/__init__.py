"""Driving environments. Importing this package registers ``qnav/PedestrianCrossing-v0``: the highway-env env
(:class:`PedestrianCrossingEnv`, the reference, which renders) as its entry point, and N scenes stepped together
in numpy (:class:`~qnav.envs.vector.PedestrianCrossingVectorEnv`, equal to it) as its vector entry point.

>>> import gymnasium as gym, qnav.envs
>>> env = gym.make("qnav/PedestrianCrossing-v0")
>>> obs, info = env.reset(seed=0, options={"ped_speed": 1.2, "ped_distance": 25})
>>> envs = gym.make_vec("qnav/PedestrianCrossing-v0", num_envs=16, vectorization_mode="vector_entry_point")
>>> obs, info = envs.reset(seed=0)
"""

from __future__ import annotations

import gymnasium as gym

from qnav.envs.batched import BatchedCrossing
from qnav.envs.pedestrian_crossing import (
    ACCELERATE,
    ACTION_NAMES,
    DECELERATE,
    GRID_CHANNELS,
    MAINTAIN,
    REWARD_TERMS,
    PedestrianCrossingEnv,
    validate_env_config,
)
from qnav.envs.recording import record_episode
from qnav.envs.scenes import paper_test_scenes, paper_train_scenes, validate_scene
from qnav.envs.scripted import cruise, yielding
from qnav.envs.vector import PedestrianCrossingVectorEnv
from qnav.envs.yield_required import yield_required_scenes

PEDESTRIAN_CROSSING_ID = "qnav/PedestrianCrossing-v0"


def register_envs() -> None:
    """Register the qnav environments with Gymnasium; safe to call more than once."""
    if PEDESTRIAN_CROSSING_ID not in gym.registry:
        gym.register(
            id=PEDESTRIAN_CROSSING_ID,
            entry_point="qnav.envs.pedestrian_crossing:PedestrianCrossingEnv",
            vector_entry_point="qnav.envs.vector:PedestrianCrossingVectorEnv",
            # No max_episode_steps: the env truncates itself at config["max_steps"].
        )


register_envs()

__all__ = [
    "PEDESTRIAN_CROSSING_ID",
    "PedestrianCrossingEnv",
    "PedestrianCrossingVectorEnv",
    "BatchedCrossing",
    "ACCELERATE",
    "MAINTAIN",
    "DECELERATE",
    "ACTION_NAMES",
    "REWARD_TERMS",
    "GRID_CHANNELS",
    "record_episode",
    "register_envs",
    "paper_train_scenes",
    "paper_test_scenes",
    "validate_scene",
    "validate_env_config",
    "cruise",
    "yielding",
    "yield_required_scenes",
]
