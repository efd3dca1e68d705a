"""Shared set-up and fixtures of the suite.

Runs here are short: episodes of a few decisions (``max_steps``, the env's cap) train the same loop as
the paper's 125; each test picks the length its check needs. The fixtures:

- ``train_cli``: ``qnav train`` through its command line into a folder, returns the folder;
- ``read_metrics``: a run's ``metrics.csv`` rows (columns in ``drop`` left out);
- ``short_config``: a :class:`qnav.config.TrainConfig` with episodes of ``max_steps`` decisions.

Tests that train or evaluate whole runs or studies for tens of seconds are marked ``slow``
(``pytest -m "not slow"`` leaves them out; CI runs everything).
"""

import csv
import os
from pathlib import Path

import pytest

# Headless rendering for highway-env / pygame.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import torch  # noqa: E402

# Tiny tensors: one thread is much faster than several contending for 2 cores.
torch.set_num_threads(1)


def _train_cli(out, *flags, episodes: int = 3, seed: int = 1, max_steps: int = 40, resume: bool = False) -> Path:
    from qnav.cli import main

    argv = ["train", "--episodes", str(episodes), "--seed", str(seed), "--out", str(out), "--no-progress"]
    argv += ["--env", f"max_steps={max_steps}", *flags, *(["--resume"] if resume else [])]
    assert main(argv) == 0, argv
    return Path(out)


def _read_metrics(run, drop=()) -> list[dict]:
    with open(Path(run) / "metrics.csv") as f:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(f)]


def _short_config(max_steps: int = 20, **settings):
    from qnav.config import TrainConfig

    env = {**settings.pop("env", {}), "max_steps": max_steps}
    return TrainConfig(**settings, env=env)


@pytest.fixture
def train_cli():
    """``train_cli(out, *flags, episodes=3, seed=1, max_steps=40, resume=False)``: ``qnav train`` into
    ``out`` (exit status 0 asserted), episodes of ``max_steps`` decisions; returns ``out``."""
    return _train_cli


@pytest.fixture
def read_metrics():
    """``read_metrics(run, drop=())``: the rows of ``run/metrics.csv`` as dicts of strings."""
    return _read_metrics


@pytest.fixture
def short_config():
    """``short_config(max_steps=20, **settings)``: a TrainConfig whose episodes end after ``max_steps``
    decisions (other ``env`` keys in ``settings["env"]`` are kept)."""
    return _short_config
