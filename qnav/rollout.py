"""Playing one episode with an agent's actor: the rollout of training and of evaluation."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .agent import Agent
from .factory import obs_tensors


class TrainingDiverged(RuntimeError):
    """The loss, the weights or the actor's logits stopped being finite numbers (e.g. a far too
    large ``lr``). The trainer raises it before anything non-finite reaches a checkpoint."""


def check_finite(what: str, tensors, episode: int | None = None) -> None:
    if not all(bool(torch.isfinite(t).all()) for t in tensors):
        at = f" at episode {episode}" if episode is not None else ""
        raise TrainingDiverged(
            f"training diverged{at}: {what} are not finite (is --lr too large?); "
            "the last checkpoint was written before and is intact"
        )


@dataclass
class Episode:
    grids: torch.Tensor  # [T, C, H, W]
    scalars: torch.Tensor  # [T, S]
    actions: torch.Tensor  # [T]
    rewards: torch.Tensor  # [T]
    info: dict  # the last step's info
    near_miss: bool  # a near miss at any step


@torch.no_grad()
def collect_episode(
    env, agent: Agent, scene, generator: torch.Generator, seed: int, deterministic: bool = False
) -> Episode:
    """Run one episode with the actor, step by step (actions sampled with ``generator``, or greedy)."""
    obs, info = env.reset(seed=seed, options={"ped_speed": scene[0], "ped_distance": scene[1]})
    state = agent.initial_state()
    grids, scalars, actions, rewards = [], [], [], []
    done = near_miss = False
    while not done:
        grid, scalar = obs_tensors(obs)
        logits, _, state = agent.step(grid, scalar, state)
        check_finite("the actor's logits", [logits])
        if deterministic:
            action = int(logits.argmax())
        else:
            action = int(torch.multinomial(torch.softmax(logits[0], -1), 1, generator=generator))
        grids.append(grid)
        scalars.append(scalar)
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        near_miss |= bool(info["near_miss"])
        done = terminated or truncated
    return Episode(
        torch.cat(grids),
        torch.cat(scalars),
        torch.tensor(actions),
        torch.tensor(rewards, dtype=torch.float32),
        info,
        near_miss,
    )


__all__ = ["Episode", "TrainingDiverged", "check_finite", "collect_episode"]
