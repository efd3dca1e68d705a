"""A run's curves and scores: its metrics.csv columns, the smoothed return and its AUC (the paper's
trainability metric), late-training scores, totals, and the mean and spread over seeds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..diagnostics import COLUMNS as DIAGNOSTIC_COLUMNS
from ..rundir import RunDir


def smooth(values, window: int) -> np.ndarray:
    """Trailing moving average: point ``i`` is the mean of the last ``window`` values up to ``i``
    (fewer at the start), so the curve has one point per episode."""
    v = np.asarray(values, dtype=float)
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    csum = np.concatenate([[0.0], np.cumsum(v)])
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def auc(values, window: int) -> float:
    """The paper's trainability metric: area under the smoothed return curve (trapezoids, unit
    episode spacing)."""
    s = smooth(values, window)
    return float(np.sum((s[1:] + s[:-1]) / 2)) if len(s) > 1 else 0.0


def read_run(run_dir: Path, eval_limit: int | None = None) -> dict:
    rows = RunDir(run_dir).read_metrics()
    data = {
        key: np.array([float(r[key]) for r in rows])
        for key in ("return", "entropy", "circuits", "shots", "goal", "collision", "wall_seconds")
    }
    # the critic diagnostics (qnav.diagnostics); NaN where off, for NavA2C's fidelities, or in runs
    # written before the columns existed
    for key in DIAGNOSTIC_COLUMNS:
        data[key] = np.array([number(r.get(key)) for r in rows])
    # NaN for episodes without an estimate: not a device backend, or written before the column existed
    data["est_qpu_seconds"] = np.array([number(r.get("est_qpu_seconds")) for r in rows])
    saved = RunDir(run_dir).saved_eval("test", limit=eval_limit)  # None if it evaluated another agent
    data["eval"] = saved["metrics"] if saved is not None else {}
    return data


def run_totals(data: dict) -> dict:
    """A run's scalar summaries from its per-episode columns (:func:`read_run`): total circuits and
    shots, estimated QPU hours, wall seconds, and each critic diagnostic's mean over the updates."""
    n = len(data["return"])
    out = {
        "circuits": int(data["circuits"].sum()),
        "shots": int(data["shots"].sum()),
        # estimated QPU hours (qnav.backends.qpu_time); NaN unless every episode has an estimate
        "est_qpu_hours": float(data["est_qpu_seconds"].sum() / 3600) if n else math.nan,
        "wall_seconds": float(data["wall_seconds"][-1]) if n else 0.0,
    }
    for key in DIAGNOSTIC_COLUMNS:  # the run's mean over its updates
        values = data.get(key, np.array([]))
        finite = values[np.isfinite(values)]
        out[key] = float(finite.mean()) if len(finite) else math.nan
    return out


def summarise_run(data: dict, window: int) -> dict:
    """A run's row of ``runs.csv``. ``data``: :func:`read_run`'s columns, or a record's curves with its
    ``totals`` (:func:`load_record`)."""
    n = len(data["return"])
    tail = max(1, n // 10)  # the last 10 % of training
    totals = data["totals"] if "totals" in data else run_totals(data)
    out = {
        "episodes": n,
        "auc": auc(data["return"], window),
        "final_return": float(data["return"][-tail:].mean()),
        "late_entropy": float(data["entropy"][-tail:].mean()),
        "late_goal_pct": float(100 * data["goal"][-tail:].mean()),
        "late_collision_pct": float(100 * data["collision"][-tail:].mean()),
        **{key: totals[key] for key in ("circuits", "shots", "est_qpu_hours", "wall_seconds")},
    }
    if isinstance(out["circuits"], float):  # a record's totals are floats
        out["circuits"], out["shots"] = int(out["circuits"]), int(out["shots"])
    for key in ("time_to_goal_s", "crash_rate_pct", "near_miss_rate_pct", "safety_index", "mean_return"):
        out[f"eval_{key}"] = data["eval"].get(key, math.nan)
    for key in DIAGNOSTIC_COLUMNS:
        out[key] = totals.get(key, math.nan)
    return out


def number(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):  # missing or empty cell
        return math.nan


def mean_std(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if not (isinstance(x, float) and math.isnan(x))], dtype=float)
    if len(v) == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


__all__ = ["auc", "mean_std", "number", "read_run", "run_totals", "smooth", "summarise_run"]
