"""A2C training of Nav-Q (quantum critic) and NavA2C (classical critic) on scenario 1.

Readable top to bottom, CleanRL style:

1. roll out one episode step by step with the actor (no gradients);
2. replay it: the encoder on all grids at once, the LSTM through time, the actor on every step,
   and the critic on every hidden state in ONE batched backend call;
3. one A2C update: normalised discounted returns, advantage-weighted policy loss, smooth-L1
   value loss, entropy bonus; Adam.

Every random stream (weights, actions, scenes, shots, gate error) derives from ``config.seed``
and is checkpointed, so a resumed run continues exactly where it stopped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .agent import Agent
from .backends import make_backend
from .circuit import QIDEP
from .config import TrainConfig
from .critic import ClassicalCritic, QuantumCritic
from .envs import PedestrianCrossingEnv
from .envs.scenes import scene_grid
from .rundir import RunDir

# -- building blocks ---------------------------------------------------------------------


def make_env(config: TrainConfig, render_mode: str | None = None) -> PedestrianCrossingEnv:
    return PedestrianCrossingEnv(config=dict(config.env), render_mode=render_mode)


def make_critic(config: TrainConfig):
    if config.model == "nava2c":
        return ClassicalCritic(config.latent_dim)
    options = {"device": config.device} if config.device is not None else {}
    backend = make_backend(
        config.backend,
        engine=config.engine,
        shots=config.shots,
        p1=config.p1,
        p2=config.p2,
        gate_error=config.gate_error,
        gate_error_targets=config.gate_error_targets,
        seed=config.seed,
        **options,
    )
    circuit = QIDEP(config.qubits, config.layers, config.latent_dim)
    return QuantumCritic(circuit, backend, config.diff_method)


def make_agent(config: TrainConfig, env: PedestrianCrossingEnv) -> Agent:
    torch.manual_seed(config.seed)
    spaces = env.observation_space
    return Agent(
        spaces["grid"].shape, spaces["scalars"].shape[0], config.latent_dim, make_critic(config), config.feature_dim
    )


def obs_tensors(obs) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(obs["grid"])[None], torch.from_numpy(obs["scalars"])[None]


class TrainingDiverged(RuntimeError):
    """The loss, the weights or the actor's logits stopped being finite numbers (e.g. a far too
    large ``lr``). Raised before anything non-finite reaches a checkpoint."""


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
    """Run one episode with the actor, step by step."""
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


def discounted_returns(rewards: torch.Tensor, gamma: float) -> torch.Tensor:
    out = torch.empty_like(rewards)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = float(rewards[t]) + gamma * running
        out[t] = running
    return out


class RunningMoments:
    """Mean and variance of every return seen so far (Chan et al.'s parallel update), for
    ``return_normalization="running"``. Plain floats, so it checkpoints exactly."""

    def __init__(self):
        self.count, self.mean, self.m2 = 0, 0.0, 0.0

    def update(self, values: torch.Tensor) -> None:
        n = values.numel()
        mean = float(values.double().mean())
        m2 = float(((values.double() - mean) ** 2).sum())
        total = self.count + n
        delta = mean - self.mean
        self.mean += delta * n / total
        self.m2 += m2 + delta**2 * self.count * n / total
        self.count = total

    @property
    def std(self) -> float:
        return (self.m2 / self.count) ** 0.5 if self.count else 1.0

    def state_dict(self) -> dict:
        return {"count": self.count, "mean": self.mean, "m2": self.m2}

    def load_state_dict(self, state: dict) -> None:
        self.count, self.mean, self.m2 = state["count"], state["mean"], state["m2"]


def normalize_returns(returns: torch.Tensor, mode: str, moments: RunningMoments | None = None) -> torch.Tensor:
    if mode == "episode":
        return (returns - returns.mean()) / (returns.std(unbiased=False) + 1e-8)
    if mode == "running":
        moments.update(returns)
        return (returns - moments.mean) / (moments.std + 1e-8)
    return returns


def gae(
    episode: Episode, values: torch.Tensor, config: TrainConfig, moments: RunningMoments, returns: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation: ``(advantages, value targets)``.

    Rewards are divided by the running std of the discounted returns (``"running"``), never
    shifted. The last step bootstraps nothing, also when the episode ran out of time: a timeout
    fails the task, and the observation does not show the time left, so bootstrapping from a
    car standing still would let the critic's guess keep it standing (measured: 0 % goal).
    """
    scale = 1.0
    if config.return_normalization == "running":
        moments.update(returns)
        scale = moments.std + 1e-8
    rewards = episode.rewards.to(values.dtype) / scale
    next_values = torch.cat([values[1:], values.new_zeros(1)])
    deltas = rewards + config.gamma * next_values - values
    # the advantage is the (gamma * lambda)-discounted sum of the TD errors that follow
    advantages = discounted_returns(deltas, config.gamma * config.gae_lambda)
    return advantages, advantages + values


def a2c_loss(
    agent: Agent, episode: Episode, config: TrainConfig, entropy_coef: float, moments: RunningMoments | None = None
):
    """The A2C loss of one episode and its parts."""
    logits, h = agent.unroll(episode.grids, episode.scalars)
    values = agent.critic(h).squeeze(1)  # the whole episode in one critic (backend) call
    dist = torch.distributions.Categorical(logits=logits)
    log_probs = dist.log_prob(episode.actions)
    entropy = dist.entropy().mean()

    returns = discounted_returns(episode.rewards, config.gamma).to(values.dtype)
    if config.return_floor is not None:
        returns = returns.clamp(min=config.return_floor)
    if config.gae_lambda is None:
        returns = normalize_returns(returns, config.return_normalization, moments or RunningMoments())
        advantage = returns - values.detach()
    else:
        advantage, returns = gae(episode, values.detach(), config, moments or RunningMoments(), returns)
    policy_loss = -(log_probs * advantage).mean()
    value_loss = F.smooth_l1_loss(values, returns)
    loss = policy_loss + config.value_coef * value_loss - entropy_coef * entropy
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(), "entropy": entropy.item()}


# -- the run -----------------------------------------------------------------------------


def _rng_state(agent) -> dict | None:
    backend = getattr(agent.critic, "backend", None)
    return None if backend is None else {"rng": backend.rng.bit_generator.state, "stats": backend.stats.as_dict()}


def _restore_backend(agent, state) -> None:
    backend = getattr(agent.critic, "backend", None)
    if backend is not None and state is not None:
        backend.rng.bit_generator.state = state["rng"]
        for key, value in state["stats"].items():
            setattr(backend.stats, key, value)


def train(config: TrainConfig, out_dir, *, resume: bool = False, progress: bool = True) -> Path:
    """Train into ``out_dir`` (created), or continue the run there with ``resume=True``."""
    config.validate()
    torch.set_num_threads(config.threads)
    run = RunDir(out_dir)
    run.acquire_lock()  # one trainer per run directory (RunDirError names the holder)
    env = make_env(config)
    agent = make_agent(config, env)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.lr)
    # Independent streams from one seed: weights (torch global, in make_agent), actions, scenes;
    # the backend's shots and gate error draw from default_rng(seed) itself.
    action_seed, scene_seed = np.random.SeedSequence([config.seed, 1]).generate_state(2)
    actions_gen = torch.Generator().manual_seed(int(action_seed))
    scene_rng = np.random.default_rng(int(scene_seed))
    moments = RunningMoments()
    grid = env.config["train_grid"]  # the env's training scenes (615 by default)
    scenes = scene_grid(grid["ped_speed"], grid["ped_distance"])
    start, wall = 0, 0.0

    checkpoint = run.load_checkpoint() if resume else None
    if checkpoint is not None:
        config.check_resume(TrainConfig.from_dict(checkpoint["config"]), checkpoint["episode"])
        agent.load_state_dict(checkpoint["agent"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        actions_gen.set_state(checkpoint["actions_rng"])
        scene_rng.bit_generator.state = checkpoint["scene_rng"]
        _restore_backend(agent, checkpoint["backend"])
        moments.load_state_dict(checkpoint["return_moments"])
        start, wall = checkpoint["episode"], checkpoint["wall_seconds"]
    run.write_config(config.to_dict())
    run.start_metrics(keep_episodes=start)
    if start < config.episodes and run.final_path.exists():
        run.final_path.unlink()  # a run being extended: the old final agent is no longer final

    from torch.utils.tensorboard import SummaryWriter

    # purge_step drops events a killed run wrote after its last checkpoint (they are replayed)
    writer = SummaryWriter(str(run.tensorboard), purge_step=start if resume else None)
    bar = _progress(progress, start, config.episodes)
    smoothed = None
    try:
        for episode in range(start, config.episodes):
            t0 = time.perf_counter()
            scene = scenes[int(scene_rng.integers(len(scenes)))]
            stats_before = _backend_counts(agent)
            rollout = collect_episode(env, agent, scene, actions_gen, seed=config.seed * 1_000_003 + episode)
            loss, parts = a2c_loss(agent, rollout, config, config.entropy_coef_at(episode), moments)
            check_finite("the loss", [loss], episode)
            optimizer.zero_grad()
            loss.backward()
            if config.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(agent.parameters(), config.max_grad_norm)
            optimizer.step()
            check_finite("the updated weights", agent.parameters(), episode)
            circuits, shots = (a - b for a, b in zip(_backend_counts(agent), stats_before, strict=True))
            wall += time.perf_counter() - t0

            info = rollout.info
            row = {
                "episode": episode,
                "return": float(rollout.rewards.sum()),
                **parts,
                "steps": len(rollout.actions),
                "goal": int(info["goal_reached"]),
                "collision": int(info["collision"]),
                "near_miss": int(rollout.near_miss),
                "ped_speed": scene[0],
                "ped_distance": scene[1],
                "circuits": circuits,
                "shots": shots,
                "wall_seconds": round(wall, 4),
            }
            run.append_metrics(row)
            for key in ("return", "entropy", "policy_loss", "value_loss", "steps", "goal", "collision"):
                writer.add_scalar(f"train/{key}", row[key], episode)

            done = episode + 1
            snapshot = done % config.snapshot_every == 0
            if done % config.checkpoint_every == 0 or done == config.episodes or snapshot:
                writer.flush()  # the checkpoint must not cover scalars still in the writer's buffer
                run.save_checkpoint(
                    {
                        "episode": done,
                        "agent": agent.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "actions_rng": actions_gen.get_state(),
                        "scene_rng": scene_rng.bit_generator.state,
                        "backend": _rng_state(agent),
                        "return_moments": moments.state_dict(),
                        "wall_seconds": wall,
                        "config": config.to_dict(),
                    },
                    snapshot=snapshot,
                    final=done == config.episodes,
                )
            smoothed = row["return"] if smoothed is None else 0.95 * smoothed + 0.05 * row["return"]
            total_circuits, total_shots = _backend_counts(agent)
            bar.set_postfix_str(f"return {smoothed:+.3f}  circuits {total_circuits:,}  shots {total_shots:,}")
            bar.update(1)
    finally:
        bar.close()
        writer.close()
    # killed between the last checkpoint and final.pt, or final.pt unreadable: the checkpoint is the final agent
    run.finish(config.episodes)
    run.release_lock()
    return run.path


def _backend_counts(agent) -> tuple[int, int]:
    backend = getattr(agent.critic, "backend", None)
    return (0, 0) if backend is None else (backend.stats.circuits, backend.stats.shots)


def _progress(enabled: bool, start: int, total: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=start, disable=not enabled, unit="ep", dynamic_ncols=True, desc="train")


def load_agent(run_dir) -> tuple[Agent, TrainConfig, PedestrianCrossingEnv]:
    """The trained agent of a run (final checkpoint, else the latest)."""
    run = RunDir(run_dir)
    if not run.exists():
        raise ValueError(f"{run_dir} is not a qnav run directory (no config.json)")
    checkpoint = run.load_checkpoint(final_first=True)
    if checkpoint is None:
        raise ValueError(f"{run_dir} has no checkpoint yet")
    config = TrainConfig.from_dict(checkpoint["config"])
    env = make_env(config)
    agent = make_agent(config, env)
    agent.load_state_dict(checkpoint["agent"])
    agent.eval()
    return agent, config, env


__all__ = [
    "Episode",
    "a2c_loss",
    "collect_episode",
    "discounted_returns",
    "gae",
    "load_agent",
    "make_agent",
    "make_critic",
    "make_env",
    "train",
]
