"""The inputs a trained critic really sees: the LSTM hidden states of its agent's episodes.

In training (:func:`qnav.trainer.train`) the critic evaluates ``V(h_t)`` on the hidden states ``h_t`` that
``agent.unroll`` computes when it replays an episode the actor has just played on a scene of the env's
training grid (``env.config["train_grid"]``). :func:`agent_inputs` does the same with a trained run's
final agent (:func:`qnav.factory.load_agent`): it plays ``episodes`` episodes with the actor on scenes
drawn uniformly from the training grid (:func:`qnav.rollout.collect_episode`, actions sampled as in
training), replays each with ``agent.unroll`` and keeps every ``h_t``. The Fisher information of the
trained critic over these states (:func:`qnav.analysis.fisher_samples` with the critic's own
parameters, :func:`trained_parameters`) is the learnability of the model at the point training reached,
over the distribution it was trained on; random parameters over the same states separate the input
distribution's effect from the weights'.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..config import TrainConfig
from ..envs.scenes import scene_grid
from ..factory import load_agent
from ..rollout import Episode, collect_episode
from .jacobians import flat_parameters


@dataclass
class AgentInputs:
    """``inputs [T_total, latent_dim]`` (float64): every hidden state of the ``episodes`` played, in order;
    ``episode [T_total]``: which episode each came from; ``scenes``: (pedestrian speed, distance) per
    episode; ``episodes``: the played episodes; ``critic``: the trained critic (its own backend, trained
    parameters); ``config``: the run's settings."""

    inputs: torch.Tensor
    episode: np.ndarray
    scenes: list
    episodes: list[Episode]
    critic: nn.Module
    config: TrainConfig

    def sample(self, num: int, seed: int = 0) -> torch.Tensor:
        """``num`` of the hidden states drawn uniformly without replacement (all if fewer), seeded."""
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ValueError(f"num must be a positive int, got {num!r}")
        if num >= len(self.inputs):
            return self.inputs
        rng = np.random.default_rng(seed)
        return self.inputs[np.sort(rng.choice(len(self.inputs), num, replace=False))]


def agent_inputs(run_dir, episodes: int, seed: int = 0) -> AgentInputs:
    """Play ``episodes`` episodes of the trained agent in ``run_dir`` on training scenes and collect the
    LSTM hidden states its critic is evaluated on (module docstring). Seeded: scenes, episode resets and
    sampled actions all follow from ``seed``."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    agent, config, env = load_agent(run_dir, critic=True)
    grid = env.config["train_grid"]
    scenes = scene_grid(grid["ped_speed"], grid["ped_distance"])
    rng = np.random.default_rng(seed)
    actions = torch.Generator().manual_seed(seed)
    played, chosen, hs, index = [], [], [], []
    with torch.no_grad():
        for i in range(episodes):
            scene = scenes[int(rng.integers(len(scenes)))]
            episode = collect_episode(env, agent, scene, actions, seed=seed * 1_000_003 + i)
            _, h = agent.unroll(episode.grids, episode.scalars)
            played.append(episode)
            chosen.append(tuple(scene))
            hs.append(h.double())
            index.append(np.full(len(h), i))
    env.close()
    return AgentInputs(torch.cat(hs), np.concatenate(index), chosen, played, agent.critic, config)


def trained_parameters(critic: nn.Module) -> torch.Tensor:
    """The trained critic's parameters as one ``[1, d]`` weight sample for :func:`fisher_samples`."""
    return flat_parameters(critic)[None]


__all__ = ["AgentInputs", "agent_inputs", "trained_parameters"]
