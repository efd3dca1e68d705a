"""Training configuration: every flag of ``qnav train`` with its default, in one place."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

MODELS = ("navq", "nava2c")
# The agent decides every 0.2 s (4 simulation steps of 0.05 s) for at most 125 decisions, i.e. the
# paper's 500 simulation steps (25 s). Deciding every 0.05 s, the policy gradient of one-update-per-
# episode A2C was too noisy to learn within 2500 episodes here. The car's top speed is the 50 km/h
# limit (a speed limiter): with targets up to 60 km/h a sampled policy cannot hold exactly 50, so it
# either pays the over-speeding penalty or hovers at 30-45 km/h, where it meets more pedestrians in
# its lane (README, "Learning check").
TRAINING_ENV = {"policy_frequency": 5, "max_steps": 125, "max_speed_kmh": 50.0}
RETURN_NORMALIZATIONS = ("running", "episode", "none")


@dataclass
class TrainConfig:
    # model
    model: str = "navq"  # navq (quantum critic) or nava2c (classical critic)
    qubits: int = 2
    layers: int = 1
    latent_dim: int = 6  # LSTM hidden size = critic input size
    feature_dim: int = 32  # CNN feature size
    # quantum backend (navq only)
    backend: str = "exact"
    engine: str = "pennylane"
    diff_method: str = "backprop"
    shots: int | None = None
    p1: float | None = None
    p2: float | None = None
    gate_error: float | None = None
    gate_error_targets: str = "ansatz"
    device: str | None = None
    # training (paper and authors' code)
    episodes: int = 2500
    seed: int = 0
    lr: float = 3e-3  # paper: 5e-4 (see README, "Learning check")
    gamma: float = 0.99
    value_coef: float = 1.0
    entropy_coef: float = 0.001  # entropy bonus at the first episode
    # linear schedule to this value at the last episode (None or = entropy_coef: constant). Decaying
    # to 0 lets the sampled policy sharpen late in the run (README, "Learning check")
    entropy_coef_final: float | None = 0.0
    return_floor: float | None = -1.0  # authors' code clamps discounted returns at -1
    # "running": with the mean and variance of all returns seen so far, which keeps "this episode
    # went better than the last ones" in the advantage; "episode": zero mean / unit variance within
    # each episode (authors' code), which makes a timeout at standstill look like a reached goal
    # (README, "Learning check")
    return_normalization: str = "running"
    # None: advantages from Monte Carlo returns (paper). A number in [0, 1]: generalised advantage
    # estimation with this lambda; the critic's values bootstrap the returns, and rewards are only
    # scaled (by the running std of returns, "running") because a shifted reward changes the task.
    gae_lambda: float | None = None
    max_grad_norm: float | None = None
    # bookkeeping
    checkpoint_every: int = 10  # episodes between resumable checkpoints
    snapshot_every: int = 500  # episodes between kept copies under checkpoints/
    # overrides of the env's default_config(); flags and studies add to these
    env: dict = field(default_factory=lambda: dict(TRAINING_ENV))

    def validate(self) -> TrainConfig:
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        for name in ("qubits", "layers", "latent_dim", "feature_dim", "episodes", "checkpoint_every", "snapshot_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.return_normalization not in RETURN_NORMALIZATIONS:
            raise ValueError(
                f"return_normalization must be one of {', '.join(RETURN_NORMALIZATIONS)}, "
                f"got {self.return_normalization!r}"
            )
        for name in (
            "lr",
            "gamma",
            "entropy_coef",
            "value_coef",
            "entropy_coef_final",
            "return_floor",
            "max_grad_norm",
            "p1",
            "p2",
            "gate_error",
            "gae_lambda",
        ):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or None, got {self.max_grad_norm}")
        if self.gae_lambda is not None:
            if not 0 <= self.gae_lambda <= 1:
                raise ValueError(f"gae_lambda must be in [0, 1] or None, got {self.gae_lambda}")
            if self.return_normalization == "episode":
                raise ValueError(
                    "gae_lambda needs return_normalization 'running' or 'none': per-episode "
                    "normalisation would shift the rewards the critic bootstraps"
                )
        if self.entropy_coef_final is not None and self.entropy_coef_final < 0:
            raise ValueError(f"entropy_coef_final must be >= 0, got {self.entropy_coef_final}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        for name in ("entropy_coef", "value_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.model == "nava2c":
            quantum = {
                k: getattr(self, k)
                for k in ("shots", "p1", "p2", "gate_error", "device")
                if getattr(self, k) is not None
            }
            if self.backend != "exact" or quantum:
                raise ValueError(
                    "--backend/--shots/--p1/--p2/--gate-error/--device configure the quantum critic "
                    "and apply only to --model navq"
                )
        from .envs.env_config import validate_env_config  # unknown keys, types and ranges of the env

        validate_env_config(self.env)
        return self

    def entropy_coef_at(self, episode: int) -> float:
        if self.entropy_coef_final is None or self.episodes == 1:
            return self.entropy_coef
        frac = min(episode / (self.episodes - 1), 1.0)
        return self.entropy_coef + frac * (self.entropy_coef_final - self.entropy_coef)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid: {sorted(names)}")
        return cls(**data)
