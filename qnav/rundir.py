"""A run directory: resolved config, per-episode CSV, TensorBoard scalars, checkpoints.

Everything is written so that a run killed at any moment (``kill -9``) resumes
without losing or duplicating an episode: checkpoints and rewritten files go
through a temporary file and ``os.replace``; CSV rows are appended and fsynced
one at a time, and on resume the CSV is cut back to the episodes the last
checkpoint contains.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import torch

METRICS = (
    "episode",
    "return",
    "entropy",
    "policy_loss",
    "value_loss",
    "steps",
    "goal",
    "collision",
    "near_miss",
    "ped_speed",
    "ped_distance",
    "circuits",
    "shots",
    "wall_seconds",
)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_torch_save(obj, path: Path) -> None:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


class RunDir:
    def __init__(self, path):
        self.path = Path(path)
        self.config_path = self.path / "config.json"
        self.metrics_path = self.path / "metrics.csv"
        self.checkpoint_path = self.path / "checkpoint.pt"
        self.final_path = self.path / "final.pt"
        self.snapshots = self.path / "checkpoints"
        self.tensorboard = self.path / "tensorboard"

    # -- config ------------------------------------------------------------------
    def exists(self) -> bool:
        return self.config_path.exists()

    def write_config(self, config: dict) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.config_path, (json.dumps(config, indent=2) + "\n").encode())

    def read_config(self) -> dict:
        return json.loads(self.config_path.read_text())

    # -- metrics -----------------------------------------------------------------
    def start_metrics(self, keep_episodes: int) -> None:
        """(Re)write the CSV with the header and the first ``keep_episodes`` complete rows."""
        rows = self.read_metrics()[:keep_episodes] if self.metrics_path.exists() else []
        if len(rows) < keep_episodes:
            raise RuntimeError(
                f"{self.metrics_path} holds {len(rows)} episodes but the checkpoint has "
                f"{keep_episodes}; the run directory is inconsistent"
            )
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=METRICS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_bytes(self.metrics_path, out.getvalue().encode())

    def append_metrics(self, row: dict) -> None:
        out = io.StringIO()
        csv.DictWriter(out, fieldnames=METRICS, lineterminator="\n").writerow(row)
        with open(self.metrics_path, "a") as f:
            f.write(out.getvalue())
            f.flush()
            os.fsync(f.fileno())

    def read_metrics(self) -> list[dict]:
        """Complete rows only: a line cut short by a kill is dropped."""
        if not self.metrics_path.exists():
            return []
        text = self.metrics_path.read_text()
        lines = text.splitlines(keepends=True)
        if lines and not lines[-1].endswith("\n"):
            lines = lines[:-1]
        rows = list(csv.DictReader(lines))
        return [r for r in rows if None not in r.values() and len(r) == len(METRICS)]

    # -- checkpoints ---------------------------------------------------------------
    def save_checkpoint(self, state: dict, snapshot: bool = False, final: bool = False) -> None:
        atomic_torch_save(state, self.checkpoint_path)
        if snapshot:
            self.snapshots.mkdir(exist_ok=True)
            atomic_torch_save(state, self.snapshots / f"episode_{state['episode']:06d}.pt")
        if final:
            atomic_torch_save(state, self.final_path)

    def load_checkpoint(self, final_first: bool = False) -> dict | None:
        order = [self.final_path, self.checkpoint_path] if final_first else [self.checkpoint_path]
        for path in order:
            if path.exists():
                return torch.load(path, weights_only=False)
        return None
