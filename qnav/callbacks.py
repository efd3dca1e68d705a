"""What hangs off the training loop: metrics, TensorBoard, critic diagnostics, checkpoints, progress bar.

In the manner of Stable-Baselines3's callbacks (``stable_baselines3.common.callbacks.BaseCallback``):
the loop of :func:`qnav.trainer.train` collects a batch, runs the update and hands the outcome to
each callback in turn; the callbacks own every side effect of the run directory. Hooks, in the order
the loop calls them:

- :meth:`Callback.on_training_start` ``(state)``: once, after a resumed state is loaded;
- :meth:`Callback.on_update_start` ``(state)``: before each update's episodes are collected;
- :meth:`Callback.on_critic` ``(state, critic_pass) -> dict``: inside the update, after its loss and
  before its backward pass (:class:`qnav.a2c.CriticPass`); the columns returned join the update's
  :class:`qnav.a2c.Losses`. It must draw no random numbers;
- :meth:`Callback.on_update_end` ``(state, batch, losses)``: after the update, ``state.episode``
  already past the batch;
- :meth:`Callback.close` ``()``: always, also when training raised.

The order matters (:func:`default_callbacks`): a checkpoint covers the rows and scalars written before
it, so :class:`Checkpoints` comes after :class:`MetricsCSV` and flushes :class:`TensorBoard` first.
"""

from __future__ import annotations

import math

from .diagnostics import COLUMNS as DIAGNOSTIC_COLUMNS
from .diagnostics import critic_diagnostics
from .rundir import RunDir
from .shaping import learning_rewards


class Callback:
    """A no-op for every hook; subclasses override the ones they need."""

    def on_training_start(self, state) -> None:
        pass

    def on_update_start(self, state) -> None:
        pass

    def on_critic(self, state, critic_pass) -> dict | None:
        return None

    def on_update_end(self, state, batch, losses) -> None:
        pass

    def close(self) -> None:
        pass


class CallbackList(Callback):
    """Callbacks called in their order."""

    def __init__(self, callbacks):
        self.callbacks = list(callbacks)

    def on_training_start(self, state) -> None:
        for c in self.callbacks:
            c.on_training_start(state)

    def on_update_start(self, state) -> None:
        for c in self.callbacks:
            c.on_update_start(state)

    def on_critic(self, state, critic_pass) -> dict:
        columns = {}
        for c in self.callbacks:
            columns.update(c.on_critic(state, critic_pass) or {})
        return columns

    def on_update_end(self, state, batch, losses) -> None:
        for c in self.callbacks:
            c.on_update_end(state, batch, losses)

    def close(self) -> None:
        for c in self.callbacks:
            c.close()


class CriticDiagnostics(Callback):
    """How far the update's values and critic gradients (its own episodes', not the self-imitation
    replays') are from the noiseless critic's (:func:`qnav.diagnostics.critic_diagnostics`)."""

    def on_critic(self, state, p) -> dict:
        return critic_diagnostics(p.critic, p.h, p.values, p.targets, p.value_loss, rows=p.rows)


class MetricsCSV(Callback):
    """One ``metrics.csv`` row per episode (:data:`qnav.rundir.METRICS`).

    An update's circuits and shots are shared over its episodes in proportion to their steps
    (:func:`split_counts`), and so is its estimated QPU time (:class:`qnav.backends.qpu_time.QPUMeter`);
    the loss parts are the episode's own, the update's diagnostics every episode's (NaN where off), and so
    are PPO's KL, clipped share and step count; ``shaped_return`` is the return of the rewards the learner
    saw (:func:`qnav.shaping.learning_rewards`)."""

    def __init__(self, run: RunDir):
        self.run = run

    def on_training_start(self, state) -> None:
        self.run.start_metrics(keep_episodes=state.episode)

    def on_update_start(self, state) -> None:
        self.circuits, self.shots = state.backend_counts()
        self.qpu_seconds = state.backend_qpu_seconds()

    def on_update_end(self, state, batch, losses) -> None:
        circuits, shots = state.backend_counts()
        lengths = batch.lengths
        update_circuits = split_counts(circuits - self.circuits, lengths)
        update_shots = split_counts(shots - self.shots, lengths)
        update_qpu = state.backend_qpu_seconds() - self.qpu_seconds
        diagnostics = {key: losses.columns.get(key, math.nan) for key in DIAGNOSTIC_COLUMNS}
        learner = {key: losses.columns.get(key, math.nan) for key in ("approx_kl", "clip_fraction", "ppo_steps")}
        for i, (rollout, scene) in enumerate(zip(batch.episodes, batch.scenes, strict=True)):
            info = rollout.info
            self.run.append_metrics(
                {
                    "episode": batch.first + i,
                    "return": float(rollout.rewards.sum()),
                    **losses.episodes[i],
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
                    "shaped_return": float(learning_rewards(rollout, state.config).sum()),
                    **learner,
                }
            )


class TensorBoard(Callback):
    """TensorBoard scalars under ``tensorboard/``: each episode's ``train/*``, the diagnostics'
    ``critic/*`` and, with self-imitation, ``train/sil_loss`` and ``train/sil_buffer`` per update.

    On resume, ``purge_step`` drops the events a killed run wrote after its last checkpoint (they are
    played again)."""

    KEYS = ("return", "entropy", "policy_loss", "value_loss", "steps", "goal", "collision")

    def __init__(self, run: RunDir, resume: bool):
        self.run, self.resume, self.writer = run, resume, None

    def on_training_start(self, state) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(self.run.tensorboard), purge_step=state.episode if self.resume else None)

    def on_update_end(self, state, batch, losses) -> None:
        add = self.writer.add_scalar
        if losses.sil_loss is not None:
            add("train/sil_loss", losses.sil_loss, batch.first)
        if state.sil is not None:
            add("train/sil_buffer", len(state.sil), batch.first)
        for episode, rollout, parts in zip(
            range(batch.first, batch.stop), batch.episodes, losses.episodes, strict=True
        ):
            row = {
                "return": float(rollout.rewards.sum()),
                **parts,
                "steps": len(rollout.actions),
                "goal": int(rollout.info["goal_reached"]),
                "collision": int(rollout.info["collision"]),
            }
            for key in self.KEYS:
                add(f"train/{key}", row[key], episode)
            for key in DIAGNOSTIC_COLUMNS:
                value = losses.columns.get(key, math.nan)
                if value == value:  # not NaN
                    add(f"critic/{key}", value, episode)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class Checkpoints(Callback):
    """The resumable state (``checkpoint.pt``) when an update crosses a multiple of ``checkpoint_every``,
    a kept copy when it crosses one of ``snapshot_every``, and ``final.pt`` after the last episode.

    A fresh run's state is its first checkpoint, so a run killed before its first periodic one resumes
    from episode 0 instead of holding rows that nothing can resume. ``before_save``: what must be on disk
    before a checkpoint covers it (the TensorBoard writer's buffer)."""

    def __init__(self, run: RunDir, fresh: bool, before_save=()):
        self.run, self.fresh, self.before_save = run, fresh, list(before_save)

    def on_training_start(self, state) -> None:
        if state.episode < state.config.episodes and self.run.final_path.exists():
            self.run.final_path.unlink()  # a run being extended: the old final agent is no longer final
        if self.fresh:
            self.run.save_checkpoint(state.state_dict())

    def on_update_end(self, state, batch, losses) -> None:
        config = state.config
        # an update may step over a multiple of checkpoint_every: checkpoint when it crosses one
        snapshot = crosses(batch.first, state.episode, config.snapshot_every)
        final = state.episode == config.episodes
        if crosses(batch.first, state.episode, config.checkpoint_every) or final or snapshot:
            for flush in self.before_save:
                flush()
            self.run.save_checkpoint(state.state_dict(), snapshot=snapshot, final=final)


class ProgressBar(Callback):
    """A tqdm bar over the run's episodes, with the smoothed return and the backend's counts."""

    def __init__(self, enabled: bool):
        self.enabled, self.bar, self.smoothed = enabled, None, None

    def on_training_start(self, state) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=state.config.episodes,
            initial=state.episode,
            disable=not self.enabled,
            unit="ep",
            dynamic_ncols=True,
            desc="train",
        )

    def on_update_end(self, state, batch, losses) -> None:
        for rollout in batch.episodes:
            ret = float(rollout.rewards.sum())
            self.smoothed = ret if self.smoothed is None else 0.95 * self.smoothed + 0.05 * ret
        circuits, shots = state.backend_counts()
        self.bar.set_postfix_str(f"return {self.smoothed:+.3f}  circuits {circuits:,}  shots {shots:,}")
        self.bar.update(len(batch.episodes))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def default_callbacks(run: RunDir, config, *, resume: bool, fresh: bool, progress: bool) -> CallbackList:
    """What every run writes, in the order it must be written: diagnostics (if on), metrics, TensorBoard,
    checkpoints (after the rows and scalars they cover), progress bar."""
    tensorboard = TensorBoard(run, resume)
    callbacks = [CriticDiagnostics()] if config.critic_diagnostics == "on" else []
    callbacks += [MetricsCSV(run), tensorboard, Checkpoints(run, fresh, [tensorboard.flush]), ProgressBar(progress)]
    return CallbackList(callbacks)


def crosses(start: int, stop: int, every: int) -> bool:
    """Whether the episodes ``start .. stop - 1`` of an update finish a multiple of ``every``."""
    return stop // every > start // every


def split_counts(total: int, lengths: list[int]) -> list[int]:
    """An update's circuit (or shot) count over its episodes in proportion to their steps: exact, as
    every gradient method's circuits are a fixed number per input (the remainder, if any, goes to the
    first episodes), and the parts add up to ``total``."""
    steps = sum(lengths)
    parts = [total * n // steps for n in lengths]
    for i in range(total - sum(parts)):
        parts[i] += 1
    return parts


__all__ = [
    "Callback",
    "CallbackList",
    "Checkpoints",
    "CriticDiagnostics",
    "MetricsCSV",
    "ProgressBar",
    "TensorBoard",
    "crosses",
    "default_callbacks",
    "split_counts",
]
