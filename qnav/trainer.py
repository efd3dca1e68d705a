"""A2C training of Nav-Q (quantum critic) and NavA2C (classical critic) on scenario 1.

:func:`train` reads top to bottom, CleanRL style. Per update of ``config.num_envs`` episodes (N; 1 by
default, the paper's one update per episode):

1. roll out episodes ``k .. k+N-1`` in N envs stepped in lockstep (one batched actor forward per step,
   no gradients); an env whose episode ended waits until all have;
2. replay them: the encoder on all grids at once, the LSTM through time batched over the episodes, the
   actor on every step, and the critic on every hidden state of every episode in ONE backend call;
3. advantages and value targets per episode: discounted returns, clamped and normalised (or GAE);
4. one A2C update on the mean of the episodes' losses (advantage-weighted policy loss, smooth-L1 value
   loss, entropy bonus); Adam.

With self-imitation (``config.sil_coef > 0``, :mod:`qnav.self_imitation`), step 1 also plays up to
``sil_batch`` kept episodes again from their seeds and actions, step 2 replays them in the same CNN/LSTM
pass and the same critic call, step 4 adds their self-imitation loss, and the update's episodes then
join the buffer.

Every random stream (weights, actions, scenes, shots, gate error) derives from ``config.seed``;
:class:`TrainState` holds all of them with the agent and optimizer. Checkpoints are written at update
boundaries only, so a resumed run continues exactly where it stopped.

Streams with N envs: the scenes of episodes ``k .. k+N-1`` are drawn in episode order at the start of
their update; env ``i`` resets with the episode's seed ``seed * 1_000_003 + k + i`` (as with one env);
at every lockstep step the actions of the envs still playing are drawn in one ``torch.multinomial``
call, one draw per env in episode order (torch draws the rows of a batch one after the other, so with
N = 1 this is exactly the one-env stream).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .agent import Agent
from .config import TrainConfig
from .diagnostics import COLUMNS as DIAGNOSTIC_COLUMNS
from .diagnostics import critic_diagnostics
from .envs.scenes import scene_grid
from .factory import load_agent, make_agent, make_critic, make_env, obs_tensors
from .rollout import Episode, TrainingDiverged, check_finite, collect_episode, collect_episodes, replay_actions
from .rundir import RunDir
from .scene_sampling import SceneSampler
from .self_imitation import SelfImitationBuffer, StoredEpisode, priority, sil_loss

VALUE_LOSS = F.smooth_l1_loss  # the critic's loss towards its value targets (authors' code)

# -- the maths -----------------------------------------------------------------------------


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
    """``"episode"``: zero mean and unit variance within the episode; ``"running"``: with the
    mean and std in ``moments`` (the caller updates them first); ``"none"``: unchanged."""
    if mode == "episode":
        return (returns - returns.mean()) / (returns.std(unbiased=False) + 1e-8)
    if mode == "running":
        if moments is None:
            raise ValueError("return normalization 'running' needs the run's RunningMoments")
        return (returns - moments.mean) / (moments.std + 1e-8)
    if mode == "none":
        return returns
    raise ValueError(f"unknown return normalization {mode!r}")


def gae(rewards: torch.Tensor, values: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimation: ``A_t = sum_l (gamma lam)^l delta_{t+l}``.

    The last step bootstraps nothing, also when the episode ran out of time: a timeout fails the
    task, and the observation does not show the time left, so bootstrapping from a car standing
    still would let the critic's guess keep it standing (measured: 0 % goal).
    """
    next_values = torch.cat([values[1:], values.new_zeros(1)])
    deltas = rewards.to(values.dtype) + gamma * next_values - values
    # the advantage is the (gamma * lambda)-discounted sum of the TD errors that follow
    return discounted_returns(deltas, gamma * lam)


def a2c_loss(
    logits: torch.Tensor,
    values: torch.Tensor,
    actions: torch.Tensor,
    advantages: torch.Tensor,
    targets: torch.Tensor,
    *,
    value_coef: float,
    entropy_coef: float,
) -> tuple[torch.Tensor, dict]:
    """The A2C loss of one episode and its parts: advantage-weighted policy loss, smooth-L1 value
    loss towards ``targets``, entropy bonus. Pure: ``advantages`` and ``targets`` come in fixed."""
    dist = torch.distributions.Categorical(logits=logits)
    log_probs = dist.log_prob(actions)  # before the entropy: keeps autograd's summation order of earlier runs
    entropy = dist.entropy().mean()
    policy_loss = -(log_probs * advantages).mean()
    value_loss = VALUE_LOSS(values, targets)
    loss = policy_loss + value_coef * value_loss - entropy_coef * entropy
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(), "entropy": entropy.item()}


# -- the state a checkpoint restores --------------------------------------------------------


@dataclass
class TrainState:
    """Everything a checkpoint restores: agent, optimizer, the random streams (actions, scenes,
    and the backend's shots and gate error with its counters), return moments, episode, wall time.
    ``state_dict()`` is the checkpoint; ``load_state_dict()`` resumes from one."""

    config: TrainConfig
    agent: Agent
    optimizer: torch.optim.Optimizer
    actions_rng: torch.Generator
    scenes: SceneSampler
    moments: RunningMoments
    episode: int = 0  # episodes done
    wall_seconds: float = 0.0
    sil: SelfImitationBuffer | None = None  # the self-imitation buffer (config.sil_coef > 0)

    @classmethod
    def start(cls, config: TrainConfig, env) -> TrainState:
        """A fresh run. Independent streams from one seed: weights (``make_agent``), actions,
        scenes; the backend's shots and gate error draw from ``default_rng(seed)`` itself."""
        agent = make_agent(config, env)
        action_seed, scene_seed = np.random.SeedSequence([config.seed, 1]).generate_state(2)
        return cls(
            config,
            agent,
            torch.optim.Adam(agent.parameters(), lr=config.lr),
            torch.Generator().manual_seed(int(action_seed)),
            SceneSampler(
                len(scene_list(env)),
                np.random.default_rng(int(scene_seed)),
                config.scene_sampling,
                config.failure_fraction,
                config.replay_window,
                config.replay_staleness,
            ),
            RunningMoments(),
            sil=SelfImitationBuffer(config.sil_capacity) if config.sil_coef > 0 else None,
        )

    @property
    def backend(self):
        return getattr(self.agent.critic, "backend", None)

    def backend_counts(self) -> tuple[int, int]:
        """Circuits and shots the backend has run so far."""
        return (0, 0) if self.backend is None else (self.backend.stats.circuits, self.backend.stats.shots)

    def backend_qpu_seconds(self) -> float:
        """Estimated QPU seconds of what the backend has run so far (NaN: not a device backend with shots)."""
        meter = getattr(self.backend, "meter", None)
        return float("nan") if meter is None else meter.seconds

    def state_dict(self) -> dict:
        backend = self.backend
        backend_state = (
            None if backend is None else {"rng": backend.rng.bit_generator.state, "stats": backend.stats.as_dict()}
        )
        if hasattr(backend, "mitigation_state"):  # readout calibrations (qnav.mitigation.readout)
            backend_state["mitigation"] = backend.mitigation_state()
        return {
            "episode": self.episode,
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "actions_rng": self.actions_rng.get_state(),
            "scenes": self.scenes.state_dict(),
            "backend": backend_state,
            "return_moments": self.moments.state_dict(),
            "wall_seconds": self.wall_seconds,
            "config": self.config.to_dict(),
            "self_imitation": None if self.sil is None else self.sil.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a checkpoint; its ``config`` is checked by :meth:`TrainConfig.check_resume`, not here."""
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.actions_rng.set_state(state["actions_rng"])
        self.scenes.load_state_dict(state["scenes"] if "scenes" in state else state["scene_rng"])
        if self.backend is not None and state["backend"] is not None:
            self.backend.rng.bit_generator.state = state["backend"]["rng"]
            for key, value in state["backend"]["stats"].items():
                setattr(self.backend.stats, key, value)
            if "mitigation" in state["backend"]:
                self.backend.load_mitigation_state(state["backend"]["mitigation"])
        self.moments.load_state_dict(state["return_moments"])
        if self.sil is not None:
            self.sil.load_state_dict(state["self_imitation"])
        self.episode, self.wall_seconds = state["episode"], state["wall_seconds"]


def scene_list(env) -> list:
    """The env's training scenes (615 by default), in the order the scene sampler indexes them."""
    grid = env.config["train_grid"]
    return scene_grid(grid["ped_speed"], grid["ped_distance"])


# -- the run -------------------------------------------------------------------------------


def train(config: TrainConfig, out_dir, *, resume: bool = False, progress: bool = True) -> Path:
    """Train into ``out_dir`` (created), or continue the run there with ``resume=True``.

    Raises :class:`TrainingDiverged` if the loss or the weights stop being finite; the last
    checkpoint then holds the last finite state.
    """
    config.validate()
    torch.set_num_threads(config.threads)
    run = RunDir(out_dir)
    run.acquire_lock()  # one trainer per run directory (RunDirError names the holder)
    num_envs = config.num_envs
    envs = [make_env(config) for _ in range(num_envs)]  # the lockstep envs; each episode resets one with its seed
    env = envs[0]
    state = TrainState.start(config, env)
    checkpoint = run.load_checkpoint() if resume else None
    if checkpoint is not None:
        config.check_resume(TrainConfig.from_dict(checkpoint["config"]), checkpoint["episode"])
        state.load_state_dict(checkpoint)
    agent, optimizer = state.agent, state.optimizer
    scenes = scene_list(env)

    run.write_config(config.to_dict())
    run.start_metrics(keep_episodes=state.episode)
    if state.episode < config.episodes and run.final_path.exists():
        run.final_path.unlink()  # a run being extended: the old final agent is no longer final
    if checkpoint is None:
        # a fresh run's state as its first checkpoint: a run killed before its first periodic checkpoint
        # (--checkpoint-every episodes, or the update that passes it) resumes from episode 0 instead of
        # holding rows that nothing can resume
        run.save_checkpoint(state.state_dict())

    from torch.utils.tensorboard import SummaryWriter

    # purge_step drops events a killed run wrote after its last checkpoint (they are replayed)
    writer = SummaryWriter(str(run.tensorboard), purge_step=state.episode if resume else None)
    bar = _progress(progress, state.episode, config.episodes)
    smoothed = None
    try:
        while state.episode < config.episodes:
            t0 = time.perf_counter()
            circuits_before, shots_before = state.backend_counts()
            qpu_before = state.backend_qpu_seconds()
            first = state.episode
            batch = range(first, min(first + num_envs, config.episodes))  # the episodes of this update

            # 1. roll out the update's episodes with the actor, in lockstep; their scenes are drawn in episode
            # order before any of them plays (so with scene_sampling "failures" they see the outcomes of earlier
            # updates only)
            indices = [state.scenes.draw() for _ in batch]
            picks = [scenes[index] for index in indices]
            seeds = [config.seed * 1_000_003 + episode for episode in batch]
            rollouts = collect_episodes(envs, agent, picks, state.actions_rng, seeds)
            lengths = [len(r.actions) for r in rollouts]

            # 1b. self-imitation (config.sil_coef > 0): kept episodes whose returns beat the critic, played
            # again from their seeds and actions (qnav.self_imitation); drawn before this update's episodes join
            kept, replays = [], []
            if state.sil is not None:
                kept = state.sil.sample(config.sil_batch, np.random.default_rng([config.seed, 3, first]))
                replays = [_replay(envs[0], scenes, state.sil.episodes[k], config) for k in kept]
            replay_lengths = [len(r.actions) for r in replays]

            # 2. replay them: logits of every step, and the critic's values of all episodes (with the
            # self-imitation replays) in one backend call
            all_logits, h = agent.unroll_episodes(
                [r.grids for r in rollouts + replays], [r.scalars for r in rollouts + replays]
            )
            all_values = agent.critic(h).squeeze(1)
            steps = sum(lengths)
            logits, values = all_logits[:steps], all_values[:steps]
            sil_logits, sil_values = all_logits[steps:], all_values[steps:]

            # 3. advantages and value targets, episode by episode in episode order. Monte Carlo: normalised
            # discounted returns. GAE: the critic's values bootstrap every step but the last (see gae), and
            # rewards are only scaled by the running std of the returns, never shifted (a shifted reward
            # changes the task).
            losses, parts, all_targets, priorities, clamped = [], [], [], [], []
            for episode, rollout, episode_logits, episode_values in zip(
                batch, rollouts, logits.split(lengths), values.split(lengths), strict=True
            ):
                clamped.append(_clamped_returns(rollout.rewards, config))  # kept for the self-imitation buffer
                returns = clamped[-1].to(values.dtype)
                if config.return_normalization == "running":
                    state.moments.update(returns)
                if config.gae_lambda is None:
                    targets = normalize_returns(returns, config.return_normalization, state.moments)
                    advantages = targets - episode_values.detach()
                else:
                    scale = state.moments.std + 1e-8 if config.return_normalization == "running" else 1.0
                    advantages = gae(
                        rollout.rewards.to(values.dtype) / scale,
                        episode_values.detach(),
                        config.gamma,
                        config.gae_lambda,
                    )
                    targets = advantages + episode_values.detach()
                loss, episode_parts = a2c_loss(
                    episode_logits,
                    episode_values,
                    rollout.actions,
                    advantages,
                    targets,
                    value_coef=config.value_coef,
                    entropy_coef=config.entropy_coef_at(episode),
                )
                losses.append(loss)
                parts.append(episode_parts)
                all_targets.append(targets)
                priorities.append(priority(targets, episode_values, config.sil_priority_clip))

            # 4. one A2C update: the mean of the episodes' losses (each episode weighs the same, as one
            # episode does with one env), plus the self-imitation loss of the replays (their mean), whose
            # priorities are refreshed with this update's critic values
            loss = torch.stack(losses).mean()
            if replays:
                sil_losses = []
                for k, replay, episode_logits, episode_values in zip(
                    kept, replays, sil_logits.split(replay_lengths), sil_values.split(replay_lengths), strict=True
                ):
                    returns = torch.tensor(state.sil.episodes[k].returns, dtype=values.dtype)
                    targets = normalize_returns(returns, config.return_normalization, state.moments)
                    sil_term, new_priority = sil_loss(
                        episode_logits, episode_values, replay.actions, targets, config.sil_priority_clip
                    )
                    sil_losses.append(sil_term)
                    state.sil.set_priority(k, new_priority)
                sil_mean = torch.stack(sil_losses).mean()
                loss = loss + config.sil_coef * sil_mean
                writer.add_scalar("train/sil_loss", float(sil_mean.detach()), first)
            check_finite("the loss", [loss], first)
            # how far this update's values and critic gradients (its own episodes', not the self-imitation
            # replays') are from the noiseless critic's (no random draws: the curve is the same without it)
            diagnostics = (
                critic_diagnostics(agent.critic, h, all_values, torch.cat(all_targets), VALUE_LOSS, rows=steps)
                if config.critic_diagnostics == "on"
                else dict.fromkeys(DIAGNOSTIC_COLUMNS, float("nan"))
            )
            optimizer.zero_grad()
            for group in optimizer.param_groups:  # the schedule's rate for this update (constant by default)
                group["lr"] = config.lr_at(first)
            loss.backward()
            if config.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(agent.parameters(), config.max_grad_norm)
            optimizer.step()
            check_finite("the updated weights", agent.parameters(), first)
            for index, rollout in zip(indices, rollouts, strict=True):
                state.scenes.record(index, bool(rollout.info["goal_reached"]))
            if state.sil is not None:  # this update's episodes join the buffer after their update
                for index, seed, rollout, returns, kept_priority in zip(
                    indices, seeds, rollouts, clamped, priorities, strict=True
                ):
                    state.sil.add(StoredEpisode(index, seed, rollout.actions.tolist(), returns.tolist(), kept_priority))
                writer.add_scalar("train/sil_buffer", len(state.sil), first)
            state.episode = batch.stop
            state.wall_seconds += time.perf_counter() - t0

            # 5. record the episodes (one row each); checkpoint at the update's end
            circuits, shots = state.backend_counts()
            update_circuits = _split(circuits - circuits_before, lengths)
            update_shots = _split(shots - shots_before, lengths)
            # qnav.hardware's QPU-time estimate of the update, shared over its episodes like the circuits
            update_qpu = state.backend_qpu_seconds() - qpu_before
            for i, (episode, rollout, scene) in enumerate(zip(batch, rollouts, picks, strict=True)):
                info = rollout.info
                row = {
                    "episode": episode,
                    "return": float(rollout.rewards.sum()),
                    **parts[i],
                    "steps": lengths[i],
                    "goal": int(info["goal_reached"]),
                    "collision": int(info["collision"]),
                    "near_miss": int(rollout.near_miss),
                    "ped_speed": scene[0],
                    "ped_distance": scene[1],
                    "circuits": update_circuits[i],
                    "shots": update_shots[i],
                    "wall_seconds": round(state.wall_seconds, 4),
                    "est_qpu_seconds": update_qpu * lengths[i] / sum(lengths),
                    **diagnostics,
                }
                run.append_metrics(row)
                for key in ("return", "entropy", "policy_loss", "value_loss", "steps", "goal", "collision"):
                    writer.add_scalar(f"train/{key}", row[key], episode)
                for key, value in diagnostics.items():
                    if value == value:  # not NaN
                        writer.add_scalar(f"critic/{key}", value, episode)
                smoothed = row["return"] if smoothed is None else 0.95 * smoothed + 0.05 * row["return"]

            # an update may step over a multiple of checkpoint_every: checkpoint when it crosses one
            snapshot = _crosses(first, state.episode, config.snapshot_every)
            final = state.episode == config.episodes
            if _crosses(first, state.episode, config.checkpoint_every) or final or snapshot:
                writer.flush()  # the checkpoint must not cover scalars still in the writer's buffer
                run.save_checkpoint(state.state_dict(), snapshot=snapshot, final=final)

            bar.set_postfix_str(f"return {smoothed:+.3f}  circuits {circuits:,}  shots {shots:,}")
            bar.update(len(batch))
    finally:
        bar.close()
        writer.close()
    # killed between the last checkpoint and final.pt, or final.pt unreadable: the checkpoint is the final agent
    run.finish(config.episodes)
    run.release_lock()
    return run.path


def _clamped_returns(rewards: torch.Tensor, config: TrainConfig) -> torch.Tensor:
    """The discounted returns-to-go of an episode, clamped at ``config.return_floor``."""
    returns = discounted_returns(rewards, config.gamma)
    return returns if config.return_floor is None else returns.clamp(min=config.return_floor)


def _replay(env, scenes: list, kept: StoredEpisode, config: TrainConfig) -> Episode:
    """A kept episode played again; its returns must be the stored ones (the env is deterministic)."""
    episode = replay_actions(env, scenes[kept.scene], kept.seed, kept.actions)
    returns = _clamped_returns(episode.rewards, config)
    if not torch.allclose(returns, torch.tensor(kept.returns, dtype=returns.dtype), rtol=0, atol=1e-6):
        raise RuntimeError(
            f"self-imitation: scene {scenes[kept.scene]} (seed {kept.seed}) played again gave other returns "
            "than it did in training; the env is not deterministic given its seed and actions"
        )
    return episode


def _crosses(start: int, stop: int, every: int) -> bool:
    """Whether the episodes ``start .. stop - 1`` of an update finish a multiple of ``every``."""
    return stop // every > start // every


def _split(total: int, lengths: list[int]) -> list[int]:
    """An update's circuit (or shot) count over its episodes in proportion to their steps: exact, as
    every gradient method's circuits are a fixed number per input (the remainder, if any, goes to the
    first episodes), and the parts add up to ``total``."""
    steps = sum(lengths)
    parts = [total * n // steps for n in lengths]
    for i in range(total - sum(parts)):
        parts[i] += 1
    return parts


def _progress(enabled: bool, start: int, total: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=start, disable=not enabled, unit="ep", dynamic_ncols=True, desc="train")


__all__ = [
    "Episode",
    "RunningMoments",
    "TrainState",
    "TrainingDiverged",
    "a2c_loss",
    "collect_episode",
    "collect_episodes",
    "discounted_returns",
    "gae",
    "load_agent",
    "make_agent",
    "make_critic",
    "make_env",
    "normalize_returns",
    "obs_tensors",
    "train",
]
