"""Studies: sets of independent training runs (variant x seed), executed in parallel,
skipped when already finished, and summarised as CSV, figures and Markdown.

A study script (``studies/*.py``) declares its variants and presets and calls
:func:`run_study`; everything else (execution, resume, curves, AUC, plots) lives here.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import sys
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import records, statistics
from .config import TrainConfig
from .diagnostics import COLUMNS as DIAGNOSTIC_COLUMNS
from .rundir import RunDir, _normalised, atomic_write_bytes

EXECUTORS = ("local", "ray")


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


# -- one run -------------------------------------------------------------------------------


def run_is_finished(run_dir: Path, config: dict | None = None, eval_limit: int | None = None) -> bool:
    """True if the run was trained to the end and evaluated as the study asks. A run directory
    that holds a different configuration (or more episodes than asked) raises ``ValueError``
    rather than being reused (:meth:`TrainConfig.check_resume`)."""
    run = RunDir(run_dir)
    if config is not None and run.exists():
        saved = TrainConfig.from_dict(run.read_config())
        checkpoint = run.load_checkpoint()
        TrainConfig.from_dict(config).check_resume(saved, checkpoint["episode"] if checkpoint is not None else 0)
        if saved.episodes != config["episodes"]:
            return False
    if not run.final_path.exists():
        return False
    return _saved_eval(run.path, eval_limit) is not None


def _saved_eval(run_dir: Path, eval_limit: int | None, deterministic: bool = False) -> dict | None:
    """The metrics of a saved test-grid evaluation made with these settings (seed 0, and for sampled
    actions today's :data:`qnav.evaluation.DRAWS`), else None."""
    from .evaluation import DRAWS

    path = RunDir(run_dir).eval_path("test", deterministic=deterministic, limit=eval_limit)
    if not path.exists():
        return None
    saved = json.loads(path.read_text())
    if (
        saved.get("limit") == eval_limit
        and saved.get("seed") == 0
        and bool(saved.get("deterministic")) == deterministic
        and (deterministic or saved.get("draws") == DRAWS)  # greedy evaluations draw nothing
    ):
        return saved["metrics"]
    return None


def evaluate_on_test_grid(run_dir: Path, eval_limit: int | None, deterministic: bool = False) -> dict:
    """``qnav eval`` metrics on the test grid (seed 0), reusing a saved evaluation with these settings."""
    saved = _saved_eval(run_dir, eval_limit, deterministic)
    if saved is not None:
        return saved
    from .evaluation import evaluate_run

    return evaluate_run(run_dir, scenes="test", deterministic=deterministic, limit=eval_limit, seed=0)["metrics"]


# -- runs shared between studies ---------------------------------------------------------------

COPIED_FROM = "copied_from.txt"  # in a run directory copied from another study: the source folder


def _same_config(saved: dict, config: dict) -> bool:
    """True if a saved ``config.json`` resolves to exactly ``config``. A setting added since the saved
    run was made takes its default, which reproduces the old behaviour (``TrainConfig``). The env
    settings must match as written: ``TrainConfig`` merges today's training env defaults into any env
    it is given, which would make a run trained under older env defaults look equal."""
    try:
        resolved = TrainConfig.from_dict(saved).to_dict()
    except (TypeError, ValueError):  # a key this version does not know: another configuration
        return False
    return _normalised(resolved) == _normalised(config) and _normalised(saved.get("env")) == _normalised(
        config.get("env")
    )


def find_equal_run(config: dict, studies) -> Path | None:
    """A finished run (``final.pt`` written) under ``<study>/runs/*/seed<seed>/`` of one of the
    ``studies`` folders whose configuration equals ``config``; the first in the order given, else None.

    Training is deterministic given the configuration (seeded scenes, actions and initialisation; the
    resume test checks an interrupted run against an unbroken one), so such a run is the run this
    study would train."""
    for study in studies:
        for candidate in sorted(Path(study).glob(f"runs/*/seed{config['seed']}")):
            run = RunDir(candidate)
            if not (run.exists() and run.final_path.exists()):
                continue
            try:
                saved = run.read_config()
            except ValueError:  # RunDirError: unreadable, not a qnav run
                continue
            if _same_config(saved, config):
                return candidate
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def copy_equal_run(run_dir: Path, config: dict, studies) -> Path | None:
    """Copy a finished run with this configuration from another study into ``run_dir`` (which must
    not exist yet), so that it is not trained again; its test-grid evaluations come with it.

    The copy is written beside ``run_dir`` under a name of this process's own and renamed into place,
    so neither a kill nor a second study copying the same run at once leaves a half copy: the second
    rename fails, and its copy is removed. Copies left by killed processes are removed too.
    ``copied_from.txt`` names the run that was trained (the source's own source, for a copy of a
    copy). A copy that fails (a source removed meanwhile, a full disk) is removed and the run is
    trained instead. Returns the source, or None when nothing was copied."""
    import shutil

    run_dir = Path(run_dir)
    if run_dir.exists():
        return None
    source = find_equal_run(config, studies)
    if source is None:
        return None
    for stale in run_dir.parent.glob(f".{run_dir.name}.copying-*"):
        pid = stale.name.rsplit("-", 2)[-2]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    partial = run_dir.with_name(f".{run_dir.name}.copying-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    origin = source / COPIED_FROM
    trained = origin.read_text().strip() if origin.exists() else str(source.resolve())
    try:
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(source, partial, ignore=shutil.ignore_patterns(RunDir.LOCK, ".*.tmp"))
        (partial / COPIED_FROM).write_text(f"{trained}\n")
        os.replace(partial, run_dir)
    except OSError as err:  # shutil.Error too; or run_dir appeared meanwhile (another copier won)
        shutil.rmtree(partial, ignore_errors=True)
        if not run_dir.exists():
            print(f"qnav: could not copy {source} ({err}); training the run instead", file=sys.stderr)
        return None
    return source


def execute_run(
    run_dir: str, config: dict, eval_limit: int | None, reuse: tuple = (), record: str | None = None
) -> str:
    """Train (or resume) one run and evaluate it on the test grid. Safe to call again after a kill.
    With ``reuse`` (other studies' folders), a finished run with the same configuration there is
    copied instead of trained (:func:`copy_equal_run`); it is looked for when the job starts, so a
    run that another study finishes meanwhile is found. With ``record`` (a path), the finished run's
    record is written there (:func:`write_run_record`) as soon as the run is done."""
    import torch

    from .trainer import train

    torch.set_num_threads(1)
    run_dir = Path(run_dir)
    if reuse:
        copy_equal_run(run_dir, config, reuse)
    run = RunDir(run_dir)
    # not trained yet, interrupted, or finished with fewer episodes than asked (extended: only episodes may
    # change on resume, TrainConfig.check_resume)
    if not run.final_path.exists() or run.read_config()["episodes"] != config["episodes"]:
        train(TrainConfig.from_dict(config), run_dir, resume=run.exists(), progress=False)
    evaluate_on_test_grid(run_dir, eval_limit)
    if record is not None:
        write_run_record(run_dir, Path(record), eval_limit)
    return str(run_dir)


def _run_star(args):
    return execute_run(*args)


def _exit_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
    """Pool-worker initializer: a daemon thread ends this worker once its parent (the study) is gone.

    A study killed with SIGTERM or SIGKILL cannot shut its pool down, and its spawned workers would
    go on training their runs, holding each run's lock against the resumed study. Ending the worker
    mid-run loses nothing: the run resumes from its last checkpoint."""
    import threading
    import time

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def execute(
    jobs: list[tuple],
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
) -> None:
    """Run ``execute_run`` jobs in parallel on local processes or a Ray cluster."""
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if not jobs:
        return
    bar = tqdm(total=len(jobs), disable=not progress, unit="run", desc="study", dynamic_ncols=True)
    try:
        if executor == "ray":
            try:
                import ray
            except ImportError:
                raise ValueError("--executor ray needs Ray: pip install 'qnav[ray]'") from None
            started = not ray.is_initialized()
            if started:
                ray.init(
                    address=address,
                    num_cpus=None if address else (workers or os.cpu_count()),
                    include_dashboard=False,
                    log_to_driver=False,
                    ignore_reinit_error=True,
                )
            remote = ray.remote(num_cpus=1)(execute_run)
            pending = [remote.remote(*job) for job in jobs]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                ray.get(done)
                bar.update(len(done))
            if started:
                ray.shutdown()
        else:
            workers = workers or os.cpu_count() or 1
            if workers == 1:
                for job in jobs:
                    execute_run(*job)
                    bar.update(1)
            else:
                import multiprocessing as mp

                with ProcessPoolExecutor(
                    max_workers=min(workers, len(jobs)),
                    mp_context=mp.get_context("spawn"),
                    initializer=_exit_with_parent,
                    initargs=(os.getpid(),),
                ) as pool:
                    for future in as_completed([pool.submit(_run_star, job) for job in jobs]):
                        future.result()
                        bar.update(1)
    finally:
        bar.close()


# -- curves and metrics ------------------------------------------------------------------------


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
        data[key] = np.array([_number(r.get(key)) for r in rows])
    # NaN for episodes without an estimate: not a device backend, or written before the column existed
    data["est_qpu_seconds"] = np.array([_number(r.get("est_qpu_seconds")) for r in rows])
    eval_path = RunDir(run_dir).eval_path("test", limit=eval_limit)
    data["eval"] = json.loads(eval_path.read_text())["metrics"] if eval_path.exists() else {}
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


# -- records: what a summary reads of a finished run, small enough to commit (qnav.records) -------


def record_path_for(out_dir: Path, variant: Variant, seed: int) -> Path:
    return Path(out_dir) / "records" / variant.slug / f"seed{seed}.json.gz"


def write_run_record(run_dir: Path, path: Path, eval_limit: int | None) -> Path:
    """Write the record of a finished, evaluated run (:mod:`qnav.records`)."""
    from .evaluation import DRAWS

    run = RunDir(run_dir)
    data = read_run(run.path, eval_limit)
    saved = json.loads(run.eval_path("test", limit=eval_limit).read_text())
    evaluation = {key: saved.get(key) for key in ("limit", "seed", "deterministic", "draws")}
    evaluation["metrics"] = saved["metrics"]
    if not (evaluation["seed"] == 0 and evaluation["draws"] == DRAWS and not evaluation["deterministic"]):
        raise ValueError(f"{run.path}: its test-grid evaluation was not made with the study's settings")
    curves = {key: data[key] for key in records.CURVES}
    return records.write(path, run.read_config(), curves, run_totals(data), evaluation)


def load_record(path: Path, config: dict, eval_limit: int | None) -> dict | None:
    """A record's data (as :func:`read_run` returns it, with the run's ``totals``) if ``path`` holds the
    run of ``config`` evaluated as the study asks; None if there is no record, or one whose evaluation
    had other settings (the run is then made again, and its record rewritten). A record of a run with
    other settings raises ``ValueError`` naming the file, as a run directory does
    (:func:`run_is_finished`)."""
    from .evaluation import DRAWS

    path = Path(path)
    if not path.exists():
        return None
    record = records.read(path)
    if not _same_config(record["config"], config):
        raise records.RecordError(
            f"{path} records a run with other settings than this study's run (seed {config['seed']}, "
            f"{config['episodes']} episodes); move it away, or use another --out"
        )
    evaluation = record["evaluation"]
    if not (
        evaluation.get("limit") == eval_limit
        and evaluation.get("seed") == 0
        and not evaluation.get("deterministic")
        and evaluation.get("draws") == DRAWS
    ):
        return None
    return {**record["curves"], "totals": record["totals"], "eval": evaluation["metrics"]}


def _number(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):  # missing or empty cell
        return math.nan


def mean_std(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if not (isinstance(x, float) and math.isnan(x))], dtype=float)
    if len(v) == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


# -- the study --------------------------------------------------------------------------------


@dataclass
class StudyResult:
    out_dir: Path
    variants: list[Variant]
    curves: dict  # variant name -> {"return", "entropy", "goal", "collision": [seeds x episodes]}
    runs: list[dict]  # one summary row per run
    table: list[dict]  # one row per variant: mean and std over seeds


def run_dir_for(out_dir: Path, variant: Variant, seed: int) -> Path:
    return Path(out_dir) / "runs" / variant.slug / f"seed{seed}"


def _study_config(variant: Variant, preset: Preset, seed: int) -> dict:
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


def run_study(
    variants: list[Variant],
    preset: Preset,
    out_dir,
    *,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    reuse=(),
    records: bool = True,
) -> StudyResult:
    """Train every variant x seed (skipping finished runs, resuming interrupted ones), then aggregate.
    ``reuse``: other studies' folders whose finished runs with a run's exact configuration are copied
    rather than trained again (:func:`copy_equal_run`). ``records``: every finished run leaves its
    record under ``records/`` (:mod:`qnav.records`), and a run whose record is there is summarised from
    it, with or without its run directory, and not trained again; a study that reads more of its run
    directories than a summary does (greedy evaluations, agent copies) passes False."""
    reuse = tuple(str(Path(d).resolve()) for d in reuse)  # workers may start elsewhere (Ray)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = []
    for variant in variants:
        for seed in preset.seeds:
            config = _study_config(variant, preset, seed)
            run_dir = run_dir_for(out_dir, variant, seed)
            record = record_path_for(out_dir, variant, seed) if records else None
            if record is not None and load_record(record, config, preset.eval_limit) is not None:
                continue
            if run_is_finished(run_dir, config, preset.eval_limit):
                if record is not None:  # finished before records existed, or by another code version
                    write_run_record(run_dir, record, preset.eval_limit)
                continue
            job = (str(run_dir), config, preset.eval_limit, reuse)
            jobs.append((*job, str(record)) if record is not None else job)
    execute(jobs, executor=executor, workers=workers, address=address, progress=progress)
    return collect(variants, preset, out_dir, records=records)


def _run_data(out_dir: Path, variant: Variant, preset: Preset, seed: int, records: bool) -> dict:
    """One run's data for the summary: from its record where there is one, else from its run directory."""
    if records:
        data = load_record(
            record_path_for(out_dir, variant, seed), _study_config(variant, preset, seed), preset.eval_limit
        )
        if data is not None:
            return data
    return read_run(run_dir_for(out_dir, variant, seed), preset.eval_limit)


def collect(variants: list[Variant], preset: Preset, out_dir: Path, records: bool = True) -> StudyResult:
    """Summarise a study's finished runs (from their records where ``records``, else their run
    directories): curves, one row per run, one row per variant; writes ``runs.csv`` and ``summary.csv``."""
    out_dir = Path(out_dir)
    curves, runs, table = {}, [], []
    for variant in variants:
        per_seed = [_run_data(out_dir, variant, preset, s, records) for s in preset.seeds]
        curves[variant.name] = {
            key: np.stack([d[key] for d in per_seed]).astype(float)
            for key in ("return", "entropy", "goal", "collision")
        }
        rows = []
        for seed, data in zip(preset.seeds, per_seed, strict=True):
            row = {"variant": variant.name, "seed": seed, **summarise_run(data, preset.window)}
            rows.append(row)
            runs.append(row)
        agg = {"variant": variant.name, "seeds": len(rows)}
        for key in rows[0]:
            if key in ("variant", "seed", "episodes"):
                continue
            if key in ("circuits", "shots", "est_qpu_hours", "wall_seconds"):
                agg[key] = sum(r[key] for r in rows)  # the variant's total cost
            else:
                values = [r[key] for r in rows]
                agg[f"{key}_mean"], agg[f"{key}_std"] = mean_std(values)
                ci = _mean_ci(values)
                agg[f"{key}_ci_low"], agg[f"{key}_ci_high"] = ci.low, ci.high
        table.append(agg)
    write_csv(out_dir / "runs.csv", runs)
    write_csv(out_dir / "summary.csv", table)
    return StudyResult(out_dir, variants, curves, runs, table)


def _mean_ci(values) -> statistics.Interval:
    """The mean over seeds with its 95 % Student-t interval (NaN where there are no finite values)."""
    v = np.asarray(values, dtype=float)
    if np.isnan(v).all():
        return statistics.Interval(math.nan, math.nan, math.nan, 0)
    return statistics.mean_interval(v)


def write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    import io

    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(Path(path), out.getvalue().encode())


# -- figures ------------------------------------------------------------------------------------


def plot_curves(result: StudyResult, key: str, window: int, path: Path, ylabel: str, title: str):
    """Smoothed curves: the mean over seeds, its 95 % confidence band (Student t over seeds, shown from
    2 seeds on), min/max dotted. (The paper draws a standard-deviation band instead.)"""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, variant in enumerate(result.variants):
        curves = np.stack([smooth(c, window) for c in result.curves[variant.name][key]])
        x = np.arange(1, curves.shape[1] + 1)
        n = curves.shape[0]
        mean = curves.mean(0)
        color = colors[i % len(colors)]
        ax.plot(x, mean, color=color, lw=1.8, label=variant.name)
        if n > 1:
            import scipy.stats

            half = scipy.stats.t.ppf(0.975, n - 1) * curves.std(0, ddof=1) / math.sqrt(n)
            ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.18, lw=0)
        ax.plot(x, curves.min(0), color=color, lw=0.7, ls=":")
        ax.plot(x, curves.max(0), color=color, lw=0.7, ls=":")
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title}\nline: mean over seeds; band: its 95 % CI; dotted: min / max", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return fig


# the per-run scores an IQM table and the performance profiles summarise: (key, label, digits)
AGGREGATES = (
    ("auc", "AUC (smoothed return)", 1),
    ("final_return", "final return", 3),
    ("late_goal_pct", "late goal %", 1),
    ("late_entropy", "late entropy", 3),
)


def _run_scores(result: StudyResult, variant: str, key: str) -> np.ndarray:
    values = np.array([r[key] for r in result.runs if r["variant"] == variant], dtype=float)
    return values[np.isfinite(values)]


def iqm_table(result: StudyResult, keys=AGGREGATES) -> str:
    """Per variant, each score's interquartile mean over the seeds with its 95 % stratified-bootstrap
    interval (rliable, :func:`qnav.statistics.aggregate_interval`). rliable's IQM is
    ``scipy.stats.trim_mean(scores, 0.25)``: it drops ``int(n / 4)`` runs at each end, so from 4 seeds on
    one collapsed run drags the mean but not the IQM, and below 4 seeds the IQM is the mean."""
    head = "| variant | seeds | " + " | ".join(label for _, label, _ in keys) + " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for variant in result.variants:
        seeds = sum(r["variant"] == variant.name for r in result.runs)
        cells = []
        for key, _, digits in keys:
            scores = _run_scores(result, variant.name, key)
            if scores.size == 0:
                cells.append("n/a")
                continue
            ci = statistics.aggregate_interval(scores, "iqm")
            cell = (
                f"{ci.estimate:.{digits}f}"
                if math.isnan(ci.low)
                else f"{ci.estimate:.{digits}f} [{ci.low:.{digits}f}, {ci.high:.{digits}f}]"
            )
            # a score some runs lack (an evaluation not made) says over how many it is
            cells.append(cell if scores.size == seeds else f"{cell} ({scores.size} seed{'s' * (scores.size != 1)})")
        lines.append(f"| {variant.name} | {seeds} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Cells: interquartile mean over seeds [95 % stratified bootstrap interval, rliable]: the mean after "
        "dropping int(n / 4) runs at each end (none below 4 seeds, where it is the mean; 2 of 10 at each end). "
        "A bootstrap interval never reaches beyond the runs' own range, so with few seeds it is narrower than "
        "the Student-t interval of the mean, and less to be trusted.",
    ]
    return "\n".join(lines)


def robust_lines(result: StudyResult, profiles: str | None = None) -> list[str]:
    """A summary's robust-aggregate block: the IQM table, the runs that stopped driving, and, when
    ``profiles`` names the figure, its image line."""
    lines = [
        "The same runs as robust aggregates (from 4 seeds on, one collapsed run drags the mean but not the IQM):",
        "",
        iqm_table(result),
        "",
        stopped_runs(result),
        "",
    ]
    return lines + ([f"![profiles]({profiles})", ""] if profiles else [])


def plot_profiles(result: StudyResult, keys, path: Path, title: str, points: int = 101):
    """Performance profiles (rliable's ``create_performance_profile``): for each score in ``keys``
    (``(key, label)`` pairs), the fraction of a variant's runs that score above each threshold, with
    its 95 % bootstrap band; one panel per score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 3.8), squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    # one colour per variant in every panel, also where a variant has no scores for a panel
    colors = {v.name: cycle[i % len(cycle)] for i, v in enumerate(result.variants)}
    for ax, (key, label) in zip(axes[0], keys, strict=True):
        scores = {v.name: _run_scores(result, v.name, key) for v in result.variants}
        scores = {name: s for name, s in scores.items() if s.size}
        if not scores:
            continue
        every = np.concatenate(list(scores.values()))
        taus = np.linspace(every.min(), every.max(), points)
        profiles, bands = statistics.performance_profile(scores, taus)
        for name in scores:
            color = colors[name]
            ax.plot(
                taus,
                profiles[name],
                color=color,
                lw=1.6,
                label=f"{name} ({scores[name].size} run{'s' * (scores[name].size != 1)})",
            )
            ax.fill_between(taus, bands[name][0], bands[name][1], color=color, alpha=0.15, lw=0)
        ax.set_xlabel(f"{label} threshold")
        ax.set_ylabel("fraction of runs above")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title}\nline: fraction of runs above the threshold; band: 95 % bootstrap CI", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig


def fmt(row: dict, key: str, digits: int = 3) -> str:
    """``mean [low, high]``: the mean over seeds and its 95 % interval (no interval for one seed)."""
    mean, low, high = row[f"{key}_mean"], row.get(f"{key}_ci_low", math.nan), row.get(f"{key}_ci_high", math.nan)
    if isinstance(mean, float) and math.isnan(mean):
        return "n/a"
    if isinstance(low, float) and math.isnan(low):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def qpu_hours(row: dict) -> str:
    """A variant's estimated QPU hours, or ``-`` where the runs were not on backend ``device``."""
    hours = row.get("est_qpu_hours", math.nan)
    if hours != hours:
        return "-"
    return f"{hours:,.1f}" if hours >= 10 else f"{hours:.3g}"


def markdown_table(result: StudyResult) -> str:
    """One row per variant: each metric as the mean over seeds with its 95 % confidence interval."""
    head = (
        "| variant | seeds | AUC (smoothed return) | final return | late entropy | late goal % | "
        "late collision % | eval crash % | eval near-miss % | eval TTG s | circuits | shots | est. QPU h |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in result.table:
        lines.append(
            f"| {r['variant']} | {r['seeds']} | {fmt(r, 'auc', 2)} | {fmt(r, 'final_return')} | "
            f"{fmt(r, 'late_entropy')} | {fmt(r, 'late_goal_pct', 1)} | {fmt(r, 'late_collision_pct', 1)} | "
            f"{fmt(r, 'eval_crash_rate_pct', 1)} | {fmt(r, 'eval_near_miss_rate_pct', 1)} | "
            f"{fmt(r, 'eval_time_to_goal_s', 2)} | {r['circuits']:,} | {r['shots']:,} | {qpu_hours(r)} |"
        )
    lines += [
        "",
        "Cells: mean over seeds [95 % confidence interval, Student t over seeds]. Circuits, shots and est. QPU h: "
        "totals over seeds; est. QPU h is qnav.hardware's estimate for backend 'device' ('-' for other backends).",
    ]
    return "\n".join(lines)


FIDELITY = (
    ("value_rmse", "value RMSE", 4),
    ("value_bias", "value bias", 4),
    ("grad_cos_weights", "grad cos: circuit weights", 3),
    ("grad_cos_head", "grad cos: head", 3),
    ("grad_cos_hidden", "grad cos: hidden states", 3),
    ("grad_relerr_hidden", "grad rel. error: hidden", 3),
    ("value_explained_variance", "explained variance", 3),
)


def fidelity_table(result: StudyResult) -> str:
    """The critic diagnostics per variant (each run's mean over its updates, then mean over seeds with
    the 95 % interval): how far the values and gradients the noisy critic used were from its noiseless
    twin's on the same states (README, "Critic diagnostics")."""
    head = "| variant | seeds | " + " | ".join(name for _, name, _ in FIDELITY) + " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in result.table:
        cells = " | ".join(fmt(r, key, digits) for key, _, digits in FIDELITY)
        lines.append(f"| {r['variant']} | {r['seeds']} | {cells} |")
    lines += [
        "",
        "Cells: per run the mean over its updates, then the mean over seeds [95 % confidence interval]. "
        "On a noiseless backend RMSE is 0 and the cosines 1; NavA2C has only the explained variance.",
    ]
    return "\n".join(lines)


def stopped_runs(result: StudyResult) -> str:
    """Per variant, the seeds whose policy no longer reaches the goal at the end of training (late goal
    rate 0 %, the last 10 % of episodes): a run that stopped driving, which no mean over seeds shows by
    itself. One sentence, for a summary."""
    parts = []
    for variant in result.variants:
        rows = [r for r in result.runs if r["variant"] == variant.name]
        seeds = [r["seed"] for r in rows if r["late_goal_pct"] == 0.0]
        parts.append(f"{variant.name} {len(seeds)} of {len(rows)}" + (f" (seeds {seeds})" if seeds else ""))
    return "Runs that no longer reach the goal at the end (late goal rate 0 %): " + "; ".join(parts) + "."


def first_divergence(result: StudyResult, reference: str, others, tol: float = 1e-6) -> list[tuple[int, int | None]]:
    """Per seed, the first episode whose return differs by more than ``tol`` between ``reference`` and
    any of the ``others`` (None: never). Variants that compute the same gradient on an exact simulator
    train the same run until a floating-point difference flips one sampled action."""
    base = result.curves[reference]["return"]
    seeds = [r["seed"] for r in result.runs if r["variant"] == reference]
    out = []
    for i, seed in enumerate(seeds):
        differs = np.zeros(base.shape[1], dtype=bool)
        for name in others:
            differs |= np.abs(result.curves[name]["return"][i] - base[i]) > tol
        out.append((seed, int(np.argmax(differs)) if differs.any() else None))
    return out


def divergence_text(pairs: list[tuple[int, int | None]]) -> str:
    return ", ".join(f"seed {s}: {'never' if e is None else f'episode {e}'}" for s, e in pairs)


def per_seed(result: StudyResult, variant: str, key: str) -> dict[int, float]:
    """``{seed: value}`` of one summary column for one variant."""
    return {r["seed"]: float(r[key]) for r in result.runs if r["variant"] == variant}


def compare(result: StudyResult, a: str, b: str, key: str = "auc") -> str:
    """A sentence comparing two variants on ``key``, worded from the 95 % interval of the paired
    per-seed difference (seed ``k`` of both variants shares scenes and initial weights), with the
    probability of improvement ``P(a > b)`` and its bootstrap interval."""
    va, vb = per_seed(result, a, key), per_seed(result, b, key)
    seeds = sorted(set(va) & set(vb))
    if not seeds:
        raise ValueError(f"variants {a!r} and {b!r} share no seeds")
    xa, xb = np.array([va[s] for s in seeds]), np.array([vb[s] for s in seeds])
    diff = statistics.paired_difference(xa, xb)
    text = statistics.verdict(diff, a, b, key)
    if len(seeds) > 1:
        poi = statistics.probability_of_improvement(xa, xb)
        text += f" P({a} > {b}) = {poi.estimate:.2f} [{poi.low:.2f}, {poi.high:.2f}]."
    return text


def study_status(variants: list[Variant], preset: Preset, out_dir) -> str:
    """Where a study stands, read from its folder (nothing is trained or written): per variant, the seeds
    finished (trained and evaluated as the preset asks, or held as records), trained with no saved
    evaluation (not made yet, or being made now), in progress (with the episodes logged so far), not
    started, and those whose folder holds a run of another length (another preset's), and the total."""
    out_dir = Path(out_dir)
    lines = [
        f"{out_dir}: {len(variants)} variants x {len(preset.seeds)} seeds, {preset.episodes} episodes per run",
    ]
    width = max(len(v.name) for v in variants)
    done_total = 0
    for variant in variants:
        finished, recorded, unevaluated, running, waiting, other = [], [], [], [], [], []
        for seed in preset.seeds:
            record = record_path_for(out_dir, variant, seed)
            run = RunDir(run_dir_for(out_dir, variant, seed))
            if load_record(record, _study_config(variant, preset, seed), preset.eval_limit) is not None:
                finished.append(seed)
                if not run.final_path.exists():
                    recorded.append(seed)
                continue
            episodes = run.read_config().get("episodes") if run.exists() else preset.episodes
            if episodes != preset.episodes:
                other.append(f"seed {seed} ({episodes} episodes)")
            elif run.final_path.exists():
                (finished if _saved_eval(run.path, preset.eval_limit) is not None else unevaluated).append(seed)
            elif run.exists():
                running.append(f"seed {seed} at episode {len(run.read_metrics())}")
            else:
                waiting.append(seed)
        done_total += len(finished)
        parts = [f"{len(finished)} finished" + (f" ({len(recorded)} held only as records)" if recorded else "")]
        if unevaluated:
            parts.append(f"trained, evaluation not saved yet: seeds {unevaluated}")
        if running:
            parts.append("in progress: " + ", ".join(running))
        if waiting:
            parts.append(f"not started: seeds {waiting}")
        if other:
            parts.append("another run in the folder: " + ", ".join(other))
        lines.append(f"  {variant.name:<{width}}  " + "; ".join(parts))
    lines.append(f"  {done_total} of {len(variants) * len(preset.seeds)} runs finished")
    return "\n".join(lines)


def executor_options(args) -> dict:
    """:func:`run_study`'s execution keywords from the shared study command line (:func:`add_study_arguments`)."""
    return dict(
        executor=args.executor,
        workers=args.workers,
        address=args.address,
        progress=not args.no_progress,
        reuse=tuple(args.reuse or ()),
    )


def add_study_arguments(parser, presets: dict) -> None:
    parser.add_argument(
        "--preset",
        choices=list(presets),
        default="quick",
        help="smoke: seconds to minutes (tests); quick: about an hour here; paper: full size",
    )
    parser.add_argument("--out", default=None, help="results folder (default studies/results/<study>-<preset>)")
    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help="local: parallel processes on this machine; ray: a Ray cluster",
    )
    parser.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    parser.add_argument("--workers", type=int, default=None, help="parallel runs (default: CPU count)")
    parser.add_argument(
        "--seeds", type=int, default=None, help="number of seeds (0..N-1), overriding the preset's seed count"
    )
    parser.add_argument(
        "--reuse",
        action="append",
        metavar="DIR",
        default=None,
        help="another study's folder (repeatable): its finished runs whose settings equal one of this "
        "study's runs are copied instead of trained again",
    )
    parser.add_argument("--no-progress", action="store_true")


def study_main(name: str, presets: dict, body, results_root, argv=None, add_arguments=None, variants=None) -> int:
    """Shared command line of the study scripts: one-line errors, exit status 2. ``add_arguments(parser)``
    adds a study's own flags (the body reads them from ``args``). A training study passes its
    ``variants``, which adds ``--status`` (:func:`study_status`)."""
    import argparse

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

    class Parser(argparse.ArgumentParser):
        def error(self, message):
            print(f"{self.prog}: error: {message}", file=sys.stderr)
            raise SystemExit(2)

    parser = Parser(prog=f"studies/{name}.py", description=(body.__doc__ or "").strip())
    add_study_arguments(parser, presets)
    if variants is not None:
        parser.add_argument(
            "--status",
            action="store_true",
            help="print which runs of the preset are finished, in progress or not started, and exit",
        )
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.seeds is not None and args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.reuse and variants is None:
        parser.error("--reuse copies study runs, and this study trains none; drop --reuse")
    for folder in args.reuse or ():
        if not (Path(folder) / "runs").is_dir():
            parser.error(f"--reuse must name a study folder (one that holds runs/), got {folder!r}")
    if args.out is not None and not args.out.strip():
        parser.error("--out must name a folder, got an empty string")
    out = Path(args.out) if args.out else Path(results_root) / f"{name}-{args.preset}"
    preset = presets[args.preset]
    if args.seeds is not None:  # a preset that nests its runs' settings says how (``with_seeds``)
        seeds = tuple(range(args.seeds))
        preset = preset.with_seeds(seeds) if hasattr(preset, "with_seeds") else dataclasses.replace(preset, seeds=seeds)
    if getattr(args, "status", False):
        try:
            print(study_status(variants, preset, out))
        except ValueError as err:  # RunDirError: a run folder that cannot be read
            print(f"studies/{name}.py: error: {err}", file=sys.stderr)
            return 2
        return 0
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a file, or below one, or unwritable
        parser.error(f"cannot use --out {out}: {err.strerror or err}")
    try:
        summary = body(preset, out, args)
    except ValueError as err:
        print(f"studies/{name}.py: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"studies/{name}.py: error: cannot write {err.filename or out}: {err.strerror or err}", file=sys.stderr)
        return 2
    print(f"results in {out}")
    if summary:
        print(summary)
    return 0
