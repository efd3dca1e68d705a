"""A run's record: the part of a finished study run that its summary reads, small enough to commit.

A run directory holds checkpoints, TensorBoard logs and every metrics column (several megabytes for a
paper-length run). A study's summary reads far less: per episode the return, entropy, goal and
collision (its curves, AUC and late-training scores), the run's totals (circuits, shots, estimated QPU
hours, wall seconds), its critic diagnostics averaged over the updates, and the metrics of its test-grid
evaluation. A record holds exactly these, beside the run's resolved configuration and the settings of
its evaluation, as one gzipped JSON file (``records/<variant>/seed<k>.json.gz`` in the study's folder).

Why: a study of 100 paper-length runs outlasts a sitting, and a run directory does not always outlast
the machine it was made on. Committing the records of the runs finished so far keeps them: a study
started on another machine, in a folder that holds the records, summarises those runs from their
records and trains only the rest (:func:`qnav.study.run_study`).

The per-episode values are the ``metrics.csv`` values themselves (JSON writes a float's shortest exact
form), so a summary made from records equals the one made from the run directories, digit for digit.
The gzip header carries no time stamp, so writing the same record again gives the same bytes and leaves
a committed file unchanged. Values that are not numbers (NaN: no QPU estimate, no diagnostics, a
metric with no episode to average) are written as ``NaN``, the extension of JSON that Python's ``json``
reads and writes and that ``qnav eval``'s own files use.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from .rundir import atomic_write_bytes

FORMAT = 1
CURVES = ("return", "entropy", "goal", "collision")  # the per-episode columns a study summary reads
INTEGER_CURVES = ("goal", "collision")  # 0 / 1 per episode


class RecordError(ValueError):
    """A record that cannot be read, or that holds another run than the one asked for."""


def encode(config: dict, curves: dict, totals: dict, evaluation: dict) -> bytes:
    """A record's bytes. ``curves``: per-episode arrays for every key of :data:`CURVES`; ``totals``: the
    run's scalar summaries (NaN allowed); ``evaluation``: the saved test-grid evaluation's settings and
    metrics (``limit``, ``seed``, ``deterministic``, ``draws``, ``metrics``)."""
    lengths = {len(curves[key]) for key in CURVES}
    if len(lengths) != 1:
        raise ValueError(f"a record's curves must have one length, got {sorted(lengths)}")
    episodes = {
        key: [int(v) for v in curves[key]] if key in INTEGER_CURVES else [float(v) for v in curves[key]]
        for key in CURVES
    }
    body = {
        "qnav_record": FORMAT,
        "config": config,
        "evaluation": evaluation,
        "totals": {key: float(value) for key, value in totals.items()},
        "episodes": episodes,
    }
    text = json.dumps(body, separators=(",", ":"))
    return gzip.compress(text.encode(), mtime=0)


def write(path: Path, config: dict, curves: dict, totals: dict, evaluation: dict) -> Path:
    """Write a record (atomically: readers see the old file or the new one, never half)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, encode(config, curves, totals, evaluation))
    return path


def read(path: Path) -> dict:
    """A record as ``{"config", "evaluation", "totals", "curves"}``, the curves as numpy arrays.
    Raises :class:`RecordError` naming the file if it is no record."""
    path = Path(path)
    try:
        body = json.loads(gzip.decompress(path.read_bytes()))
    except (OSError, EOFError, ValueError) as err:  # gzip.BadGzipFile is an OSError
        raise RecordError(f"{path} is not a readable qnav record ({err})") from None
    if not isinstance(body, dict) or body.get("qnav_record") != FORMAT:
        raise RecordError(f"{path} is not a qnav record of format {FORMAT}")
    try:
        curves = {key: np.asarray(body["episodes"][key], dtype=float) for key in CURVES}
        totals = {key: float(value) for key, value in body["totals"].items()}
        return {"config": body["config"], "evaluation": body["evaluation"], "totals": totals, "curves": curves}
    except (KeyError, TypeError, ValueError) as err:
        raise RecordError(f"{path} is not a complete qnav record (missing or bad {err})") from None
