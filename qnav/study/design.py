"""What a study is: its variants and presets, the reduced critic its variants share, where each run
lives, each run's resolved configuration, and the test-grid evaluation every run gets."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from ..config import TrainConfig

# The reduced Nav-Q critic of the studies: 2 qubits, 1 layer, an LSTM state of 6 (the paper's smallest
# setting); a variant adds its own model and backend settings.
REDUCED = {"qubits": 2, "layers": 1, "latent_dim": 6}


def study_evaluation(saved: dict, eval_limit: int | None, deterministic: bool = False) -> bool:
    """Whether a saved test-grid evaluation (``qnav eval``'s file, or a record's ``evaluation``) was made
    as a study makes them: its ``limit``, seed 0, greedy or sampled as asked, and for sampled actions
    today's :data:`qnav.evaluation.DRAWS` (greedy evaluations draw nothing)."""
    from ..evaluation import DRAWS

    return (
        saved.get("limit") == eval_limit
        and saved.get("seed") == 0
        and bool(saved.get("deterministic")) == deterministic
        and (deterministic or saved.get("draws") == DRAWS)
    )


@dataclass(frozen=True)
class Variant:
    """One training setting of a study: a name and its ``TrainConfig`` overrides."""

    name: str
    config: dict

    @property
    def slug(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.name.lower()).strip("-")


@dataclass(frozen=True)
class Preset:
    episodes: int
    seeds: tuple[int, ...]
    window: int  # smoothing window of the curves, episodes
    eval_limit: int | None = None  # test scenes evaluated per run (None: all 1242)
    env: dict = field(default_factory=dict)
    checkpoint_every: int = 10


def run_dir_for(out_dir: Path, variant: Variant, seed: int) -> Path:
    return Path(out_dir) / "runs" / variant.slug / f"seed{seed}"


def record_path_for(out_dir: Path, variant: Variant, seed: int) -> Path:
    return Path(out_dir) / "records" / variant.slug / f"seed{seed}.json.gz"


def study_config(variant: Variant, preset: Preset, seed: int) -> dict:
    """The resolved configuration of one run of a study (what :func:`run_study` trains)."""
    return (
        TrainConfig(
            **{
                **variant.config,
                "episodes": preset.episodes,
                "seed": seed,
                "checkpoint_every": preset.checkpoint_every,
                "env": {**preset.env, **variant.config.get("env", {})},
            }
        )
        .validate()
        .to_dict()
    )


__all__ = ["REDUCED", "Preset", "Variant", "record_path_for", "run_dir_for", "study_config", "study_evaluation"]
