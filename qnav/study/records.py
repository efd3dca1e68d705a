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
records and trains only the rest (:func:`qnav.study.run_study`). :func:`write_run_record` and
:func:`load_record` are the study's side: a finished run's record written, and read back for a summary.

The per-episode values are the ``metrics.csv`` values themselves (JSON writes a float's shortest exact
form), so a summary made from records equals the one made from the run directories, digit for digit.
The gzip header carries no time stamp, so writing the same record again gives the same bytes and leaves
a committed file unchanged. Values that are not numbers (NaN: no QPU estimate, no diagnostics, a
metric with no episode to average) are written as ``NaN``, the extension of JSON that Python's ``json``
reads and writes and that ``qnav eval``'s own files use.

A study that reads more than these may add, in the same format: per-episode columns of
:data:`OPTIONAL_CURVES` (the 0/1 flag of an episode that played a yield-required scene, its near miss),
and ``extra``, any JSON object of its own (per-update tables, greedy evaluations, a snapshot's episode);
a record without them reads as before (``extra`` empty).
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from ..rundir import RunDir, atomic_write_bytes
from .curves import read_run, run_totals
from .design import Preset, Variant, record_path_for, run_dir_for, study_config, study_evaluation
from .reuse import same_config

FORMAT = 1
CURVES = ("return", "entropy", "goal", "collision")  # the per-episode columns a study summary reads
# per-episode columns a study may add: an episode played one of the study's selected scenes (the
# yield-required ones), it had a near miss
OPTIONAL_CURVES = ("yield_required", "near_miss")
INTEGER_CURVES = ("goal", "collision", *OPTIONAL_CURVES)  # 0 / 1 per episode
TOTALS = ("circuits", "shots", "est_qpu_hours", "wall_seconds")  # totals every record holds (and a summary reads)


class RecordError(ValueError):
    """A record that cannot be read, or that holds another run than the one asked for."""


def encode(config: dict, curves: dict, totals: dict, evaluation: dict, extra: dict | None = None) -> bytes:
    """A record's bytes. ``curves``: per-episode arrays for every key of :data:`CURVES`, and any of
    :data:`OPTIONAL_CURVES`; ``totals``: the run's scalar summaries (NaN allowed); ``evaluation``: the
    saved test-grid evaluation's settings and metrics (``limit``, ``seed``, ``deterministic``, ``draws``,
    ``metrics``); ``extra``: a JSON object of the study's own (omitted when None)."""
    unknown = sorted(set(curves) - set(CURVES) - set(OPTIONAL_CURVES))
    if unknown:
        raise ValueError(f"a record holds the curves {CURVES + OPTIONAL_CURVES}, not {unknown}")
    keys = [*CURVES, *(key for key in OPTIONAL_CURVES if key in curves)]
    lengths = {len(curves[key]) for key in keys}
    if len(lengths) != 1:
        raise ValueError(f"a record's curves must have one length, got {sorted(lengths)}")
    episodes = {
        key: [int(v) for v in curves[key]] if key in INTEGER_CURVES else [float(v) for v in curves[key]] for key in keys
    }
    body = {
        "qnav_record": FORMAT,
        "config": config,
        "evaluation": evaluation,
        "totals": {key: float(value) for key, value in totals.items()},
        "episodes": episodes,
    }
    if extra is not None:
        body["extra"] = extra
    text = json.dumps(body, separators=(",", ":"))
    return gzip.compress(text.encode(), mtime=0)


def write(path: Path, config: dict, curves: dict, totals: dict, evaluation: dict, extra: dict | None = None) -> Path:
    """Write a record (atomically: readers see the old file or the new one, never half)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, encode(config, curves, totals, evaluation, extra))
    return path


def read(path: Path) -> dict:
    """A record as ``{"config", "evaluation", "totals", "curves", "extra"}``, the curves (those of
    :data:`CURVES`, and of :data:`OPTIONAL_CURVES` it holds) as numpy arrays, ``extra`` as written (empty
    if none).
    Raises :class:`RecordError` naming the file if it is no record."""
    path = Path(path)
    try:
        body = json.loads(gzip.decompress(path.read_bytes()))
    except (OSError, EOFError, ValueError) as err:  # gzip.BadGzipFile is an OSError
        raise RecordError(f"{path} is not a readable qnav record ({err})") from None
    if not isinstance(body, dict) or body.get("qnav_record") != FORMAT:
        raise RecordError(f"{path} is not a qnav record of format {FORMAT}")
    try:
        keys = [*CURVES, *(key for key in OPTIONAL_CURVES if key in body["episodes"])]
        curves = {key: np.asarray(body["episodes"][key], dtype=float) for key in keys}
        totals = {key: float(value) for key, value in body["totals"].items()}
        extra = body.get("extra", {})
        if not isinstance(extra, dict):
            raise TypeError("extra")
        record = {
            "config": body["config"],
            "evaluation": body["evaluation"],
            "totals": totals,
            "curves": curves,
            "extra": extra,
        }
    except (KeyError, TypeError, ValueError) as err:
        raise RecordError(f"{path} is not a complete qnav record (missing or bad {err})") from None
    problem = _inconsistency(record)
    if problem is not None:
        raise RecordError(f"{path} is not a complete qnav record: {problem}")
    return record


def _inconsistency(record: dict) -> str | None:
    """What in a record disagrees with its own declared lengths and settings, or None: every curve one
    value per episode of its config (and 0 / 1 for goal and collision), every total a summary reads, and
    an evaluation of as many episodes as its limit asks (the whole test grid without one)."""
    from ..envs.scenes import paper_test_scenes

    config, evaluation = record["config"], record["evaluation"]
    if (
        not isinstance(config, dict)
        or isinstance(config.get("episodes"), bool)
        or not isinstance(config.get("episodes"), int)
    ):
        return "its config declares no number of episodes"
    episodes = config["episodes"]
    for key, curve in record["curves"].items():
        if curve.ndim != 1 or len(curve) != episodes:
            return f"curve {key!r} has {curve.size} values, its config declares {episodes} episodes"
    for key in (k for k in INTEGER_CURVES if k in record["curves"]):
        if not np.isin(record["curves"][key], (0.0, 1.0)).all():
            return f"curve {key!r} holds values other than 0 and 1"
    if not np.isfinite(record["curves"]["return"]).all():
        return "its returns are not all finite"
    missing = [key for key in TOTALS if key not in record["totals"]]
    if missing:
        return f"its totals lack {missing[0]!r}"
    if not isinstance(evaluation, dict) or not isinstance(evaluation.get("metrics"), dict):
        return "it holds no evaluation metrics"
    limit, played = evaluation.get("limit"), evaluation["metrics"].get("episodes")
    grid = len(paper_test_scenes())
    expected = grid if limit is None else min(limit, grid) if isinstance(limit, int) and limit >= 1 else None
    if expected is None:
        return f"its evaluation limit {limit!r} is not a positive integer or null"
    if played != expected:
        return f"its evaluation played {played!r} episodes, its limit {limit!r} asks for {expected}"
    return None


# -- a study's records ----------------------------------------------------------------------


def write_run_record(run_dir: Path, path: Path, eval_limit: int | None) -> Path:
    """Write the record of a finished, evaluated run (:mod:`qnav.records`)."""
    run = RunDir(run_dir)
    data = read_run(run.path, eval_limit)
    saved = run.saved_eval("test", limit=eval_limit)
    if saved is None:
        raise ValueError(f"{run.path}: no test-grid evaluation of its final agent with the study's settings")
    evaluation = {key: saved.get(key) for key in ("limit", "seed", "deterministic", "draws")}
    evaluation["metrics"] = saved["metrics"]
    if not study_evaluation(evaluation, eval_limit):
        raise ValueError(f"{run.path}: its test-grid evaluation was not made with the study's settings")
    curves = {key: data[key] for key in CURVES}
    return write(path, run.read_config(), curves, run_totals(data), evaluation)


def load_record(path: Path, config: dict, eval_limit: int | None) -> dict | None:
    """A record's data (as :func:`read_run` returns it, with the run's ``totals``) if ``path`` holds the
    run of ``config`` evaluated as the study asks; None if there is no record, or one whose evaluation
    had other settings (the run is then made again, and its record rewritten). A record of a run with
    other settings raises ``ValueError`` naming the file, as a run directory does
    (:func:`run_is_finished`)."""
    path = Path(path)
    if not path.exists():
        return None
    record = read(path)
    if not same_config(record["config"], config):
        raise RecordError(
            f"{path} records a run with other settings than this study's run (seed {config['seed']}, "
            f"{config['episodes']} episodes); move it away, or use another --out"
        )
    evaluation = record["evaluation"]
    if not study_evaluation(evaluation, eval_limit):
        return None
    return {**record["curves"], "totals": record["totals"], "eval": evaluation["metrics"]}


def run_data(out_dir: Path, variant: Variant, preset: Preset, seed: int, records: bool) -> dict:
    """One run's data for the summary: from its record where there is one, else from its run directory."""
    if records:
        data = load_record(
            record_path_for(out_dir, variant, seed), study_config(variant, preset, seed), preset.eval_limit
        )
        if data is not None:
            return data
    return read_run(run_dir_for(out_dir, variant, seed), preset.eval_limit)


__all__ = [
    "CURVES",
    "FORMAT",
    "INTEGER_CURVES",
    "RecordError",
    "encode",
    "load_record",
    "read",
    "run_data",
    "write",
    "write_run_record",
]
