"""Executing a study: each run trained (or resumed) and evaluated on the test grid, in parallel on local
processes or a Ray cluster, skipped when finished; safe to kill and start again at any moment."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ..config import TrainConfig
from ..rundir import RunDir
from .design import Preset, Variant, record_path_for, run_dir_for, study_config, study_evaluation
from .records import load_record, write_run_record
from .report import StudyResult, collect
from .reuse import copy_equal_run

EXECUTORS = ("local", "ray")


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
    return saved_evaluation(run.path, eval_limit) is not None


def saved_evaluation(run_dir: Path, eval_limit: int | None, deterministic: bool = False) -> dict | None:
    """The metrics of a saved test-grid evaluation made as a study makes them (:func:`study_evaluation`),
    else None."""
    saved = RunDir(run_dir).saved_eval("test", deterministic=deterministic, limit=eval_limit)
    if saved is None:  # none saved, or saved of another agent (a run extended since)
        return None
    return saved["metrics"] if study_evaluation(saved, eval_limit, deterministic) else None


def evaluate_on_test_grid(run_dir: Path, eval_limit: int | None, deterministic: bool = False) -> dict:
    """``qnav eval`` metrics on the test grid (seed 0), reusing a saved evaluation with these settings."""
    saved = saved_evaluation(run_dir, eval_limit, deterministic)
    if saved is not None:
        return saved
    from ..evaluation import evaluate_run

    return evaluate_run(run_dir, scenes="test", deterministic=deterministic, limit=eval_limit, seed=0)["metrics"]


def execute_run(
    run_dir: str, config: dict, eval_limit: int | None, reuse: tuple = (), record: str | None = None
) -> str:
    """Train (or resume) one run and evaluate it on the test grid. Safe to call again after a kill.
    With ``reuse`` (other studies' folders), a finished run with the same configuration there is
    copied instead of trained (:func:`copy_equal_run`); it is looked for when the job starts, so a
    run that another study finishes meanwhile is found. With ``record`` (a path), the finished run's
    record is written there (:func:`write_run_record`) as soon as the run is done."""
    import torch

    from ..trainer import train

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


def exit_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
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

            def each(job, call):
                call()
                bar.update(1)

            map_in_processes(_run_star, jobs, workers, each)
    finally:
        bar.close()


def map_in_processes(function, jobs: list, workers: int | None, each) -> None:
    """``function(job)`` for every job, on ``workers`` spawned processes (all cores if None; in this
    process for 1), each worker ending with its parent (:func:`exit_with_parent`). As each job ends,
    ``each(job, call)`` runs here: ``call()`` returns the job's result or raises its error, so that
    ``each`` decides whether one job's error ends the others."""
    if not jobs:
        return
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        for job in jobs:
            each(job, lambda job=job: function(job))
        return
    import multiprocessing as mp

    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)),
        mp_context=mp.get_context("spawn"),
        initializer=exit_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        futures = {pool.submit(function, job): job for job in jobs}
        for future in as_completed(futures):
            each(futures[future], future.result)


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
            config = study_config(variant, preset, seed)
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


__all__ = [
    "EXECUTORS",
    "evaluate_on_test_grid",
    "execute",
    "execute_run",
    "exit_with_parent",
    "run_is_finished",
    "run_study",
    "saved_evaluation",
]
