"""The study scripts' shared command line (``studies/*.py``): presets, output folder, executor, seeds,
reuse, one-line errors with exit status 2, and ``--status``."""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

from ..rundir import RunDir
from .design import Preset, Variant, record_path_for, run_dir_for, study_config
from .execution import EXECUTORS, saved_evaluation
from .records import load_record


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
            if load_record(record, study_config(variant, preset, seed), preset.eval_limit) is not None:
                finished.append(seed)
                if not run.final_path.exists():
                    recorded.append(seed)
                continue
            episodes = run.read_config().get("episodes") if run.exists() else preset.episodes
            if episodes != preset.episodes:
                other.append(f"seed {seed} ({episodes} episodes)")
            elif run.final_path.exists():
                (finished if saved_evaluation(run.path, preset.eval_limit) is not None else unevaluated).append(seed)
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


# a study's seeds: 1000 seeds of 20 variants are 20,000 runs (the studies here run 5 to 10 seeds)
MAX_SEEDS = 1000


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
        "--seeds",
        type=int,
        default=None,
        help=f"number of seeds (0..N-1, N in [1, {MAX_SEEDS}]), overriding the preset's seed count",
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


def study_main(
    name: str,
    presets: dict,
    body,
    results_root,
    argv=None,
    add_arguments=None,
    variants=None,
    reuses: bool = False,
    status=None,
) -> int:
    """Shared command line of the study scripts: one-line errors, exit status 2. ``add_arguments(parser)``
    adds a study's own flags (the body reads them from ``args``). A training study passes its
    ``variants``, which adds ``--status`` (:func:`study_status`); one that lays out its runs itself and
    copies them with ``--reuse`` on its own (yield_noise) passes ``reuses=True``, and its own
    ``status(preset, out) -> str`` for ``--status``."""
    import argparse

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

    class Parser(argparse.ArgumentParser):
        def error(self, message):
            print(f"{self.prog}: error: {message}", file=sys.stderr)
            raise SystemExit(2)

    parser = Parser(prog=f"studies/{name}.py", description=(body.__doc__ or "").strip())
    add_study_arguments(parser, presets)
    if variants is not None or status is not None:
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
    if args.seeds is not None and not 1 <= args.seeds <= MAX_SEEDS:
        parser.error(f"--seeds must be in [1, {MAX_SEEDS}], got {args.seeds}")
    if args.reuse and variants is None and not reuses:
        parser.error("--reuse copies study runs, and this study trains none; drop --reuse")
    for folder in args.reuse or ():
        if not (Path(folder) / "runs").is_dir():
            parser.error(f"--reuse must name a study folder (one that holds runs/), got {folder!r}")
    if args.out is not None and not args.out.strip():
        parser.error("--out must name a folder, got an empty string")
    out = Path(args.out) if args.out else Path(results_root) / f"{name}-{args.preset}"
    if out.exists() and not out.is_dir():
        parser.error(f"--out must name a folder, and {out} is a file")
    preset = presets[args.preset]
    if args.seeds is not None:  # a preset that nests its runs' settings says how (``with_seeds``)
        seeds = tuple(range(args.seeds))
        preset = preset.with_seeds(seeds) if hasattr(preset, "with_seeds") else dataclasses.replace(preset, seeds=seeds)
    if getattr(args, "status", False):
        try:
            print(status(preset, out) if status is not None else study_status(variants, preset, out))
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


__all__ = ["add_study_arguments", "executor_options", "study_main", "study_status"]
