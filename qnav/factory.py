"""Building a run's pieces from its :class:`~qnav.config.TrainConfig`: env, critic, agent, and
loading a trained agent from a run directory.

Evaluation and studies build from here without importing the training loop.
"""

from __future__ import annotations

import torch

from .agent import Agent
from .backends import make_backend
from .circuit import QIDEP
from .config import TrainConfig
from .critic import ClassicalCritic, QuantumCritic
from .envs import BatchedCrossing, PedestrianCrossingEnv
from .rundir import RunDir


def make_env(config: TrainConfig, render_mode: str | None = None) -> PedestrianCrossingEnv:
    """The env with the run's settings (``config.env`` already holds the training defaults)."""
    return PedestrianCrossingEnv(config=dict(config.env), render_mode=render_mode)


def make_envs(config: TrainConfig) -> BatchedCrossing | list[PedestrianCrossingEnv]:
    """The run's ``config.num_envs`` lockstep envs: one :class:`BatchedCrossing` of that many scenes
    (``env_impl="batched"``), or that many highway-env envs (``"highway"``, the reference)."""
    if config.env_impl == "batched":
        return BatchedCrossing(config.num_envs, dict(config.env))
    return [make_env(config) for _ in range(config.num_envs)]


def make_critic(config: TrainConfig) -> QuantumCritic | ClassicalCritic:
    if config.model == "nava2c":
        return ClassicalCritic(config.latent_dim)
    backend = make_backend(config.backend, **config.backend_options())
    circuit = QIDEP(config.qubits, config.layers, config.latent_dim)
    return QuantumCritic(circuit, backend, config.diff_method, **config.critic_options())


def make_agent(config: TrainConfig, env: PedestrianCrossingEnv, *, critic: bool = True) -> Agent:
    """The agent with its initial weights drawn from ``config.seed``.

    The weights come from torch's global generator seeded with ``config.seed`` inside
    ``torch.random.fork_rng``, so building an agent leaves the caller's global RNG as it was.
    ``critic=False`` builds the actor only (no critic, so no quantum backend), for evaluation.
    """
    spaces = env.observation_space
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        return Agent(
            spaces["grid"].shape,
            spaces["scalars"].shape[0],
            config.latent_dim,
            make_critic(config) if critic else None,
            config.feature_dim,
            config.actor_input,
        )


def obs_tensors(obs) -> tuple[torch.Tensor, torch.Tensor]:
    """One env observation as the agent's inputs, a batch of one: ``(grid [1, C, H, W], scalars [1, S])``."""
    return torch.from_numpy(obs["grid"])[None], torch.from_numpy(obs["scalars"])[None]


def load_agent(run_dir, *, critic: bool = True) -> tuple[Agent, TrainConfig, PedestrianCrossingEnv]:
    """The trained agent of a run (final checkpoint, else the latest), in eval mode.

    ``critic=False``: the actor only; the critic's weights are not loaded and no backend is built
    (driving needs only the actor)."""
    run = RunDir(run_dir)
    if not run.exists():
        raise ValueError(f"{run_dir} is not a qnav run directory (no config.json)")
    checkpoint = run.load_checkpoint(final_first=True)
    if checkpoint is None:
        raise ValueError(f"{run_dir} has no checkpoint yet")
    config = TrainConfig.from_dict(checkpoint["config"])
    env = make_env(config)
    agent = make_agent(config, env, critic=critic)
    weights = checkpoint["agent"]
    if not critic:
        weights = {k: v for k, v in weights.items() if not k.startswith("critic.")}
    agent.load_state_dict(weights)
    agent.eval()
    return agent, config, env


__all__ = ["load_agent", "make_agent", "make_critic", "make_env", "make_envs", "obs_tensors"]
