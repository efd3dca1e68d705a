"""The ``qnav`` command line: ``train``, ``eval``, ``backends``, ``budget``.

User errors (bad flags, invalid combinations, missing run directories) print one line on
stderr and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import typing

from .config import SEED_LIMIT, TRAINING_ENV, ConfigError, TrainConfig, bounds_text, field_type
from .envs.env_config import ENV_IMPLS

EXIT_USAGE = 2
RECORD_SCENE = (1.5, 30.0)  # default scene of eval --record: ped_speed [m/s], ped_distance [m]


class UsageError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(f"{self.prog}: error: {message}")


def _int_at_least(minimum: int, what: str, limit: int | None = None):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum or (limit is not None and value >= limit):
            bound = f" at most {limit - 1}" if limit is not None else ""
            raise argparse.ArgumentTypeError(f"expected a {what} integer{bound}, got {text!r}")
        return value

    return parse


_positive_int = _int_at_least(1, "positive")


def _scalar(kind: type, optional: bool):
    """argparse ``type`` of a config field: ``int`` / ``float`` / ``str``, plus ``none`` if optional.
    Ranges are not checked here: :meth:`TrainConfig.validate` does that for flags and API alike."""

    def parse(text):
        if optional and text.lower() == "none":
            return None
        try:
            return kind(text)
        except ValueError:
            what = {int: "an integer", float: "a number"}.get(kind, kind.__name__)
            raise argparse.ArgumentTypeError(f"expected {what}{' or none' if optional else ''}, got {text!r}") from None

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


def _env_item(text: str) -> tuple[str, object]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=JSON, got {text!r}")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw  # a bare string


def _field(name: str) -> dataclasses.Field:
    return next(f for f in dataclasses.fields(TrainConfig) if f.name == name)


def _add_config_flags(
    parser: argparse.ArgumentParser, only: tuple[str, ...] | None = None, changes: dict | None = None
) -> None:
    """One flag per :class:`TrainConfig` field (or per field named in ``only``): name, type, choices,
    default and help from its declaration; ``changes``: per field, argparse keywords that differ there
    (``qnav budget``'s required ``--device``, its hardware-only ``--diff-method`` choices).

    Every flag defaults to "not given" (``SUPPRESS``), so that ``--resume`` can tell which ones were given."""
    hints = typing.get_type_hints(TrainConfig)
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        if only is not None and f.name not in only:
            continue
        kind, optional = field_type(hints[f.name])
        flag = "--" + f.name.replace("_", "-")
        text = f.metadata["help"].replace("%", "%%")
        if kind is dict:  # env: repeatable KEY=JSON overrides
            parser.add_argument(
                flag,
                action="append",
                type=_env_item,
                default=argparse.SUPPRESS,
                metavar="KEY=JSON",
                help=f"{text}, e.g. --env max_steps=300 (repeatable; training defaults {TRAINING_ENV})",
            )
            continue
        default = getattr(defaults, f.name)
        bounds = bounds_text(f.metadata)  # a numeric setting's bounds (docs/bounds.md#training-settings)
        options = dict(
            type=_scalar(kind, optional),
            choices=f.metadata.get("choices"),
            default=argparse.SUPPRESS,
            metavar=None if "choices" in f.metadata else f.name.upper(),
            help=f"{text} (default {'none' if default is None else default}" + (f"; {bounds})" if bounds else ")"),
        )
        options.update((changes or {}).get(f.name, {}))
        if options["choices"] is not None:
            options["metavar"] = None
        parser.add_argument(flag, **options)


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="qnav", description="Noise and hardware realism for quantum-supported RL (Nav-Q).")
    sub = parser.add_subparsers(dest="command", metavar="{train,eval,backends,budget}", parser_class=_Parser)
    sub.required = True

    t = sub.add_parser(
        "train",
        help="train Nav-Q or NavA2C on scenario 1",
        description="Train Nav-Q (quantum critic) or NavA2C (classical critic) on the "
        "pedestrian-crossing scenario. Backend flags compose like make_backend: "
        "--backend depolarizing --gate-error 0.01 --shots 1000. Optional numbers take 'none'.",
    )
    _add_config_flags(t)
    t.add_argument("--out", required=True, metavar="DIR", help="run directory")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")

    e = sub.add_parser(
        "eval",
        help="driving-policy metrics of a trained run",
        description="Play every scene of a grid with a run's trained actor and report time to "
        "goal, crash rate, near-miss rate, safety index and mean return.",
    )
    e.add_argument("run_dir", metavar="RUN_DIR")
    e.add_argument("--scenes", choices=("test", "train"), default="test", help="scene grid (default test)")
    e.add_argument("--deterministic", action="store_true", help="greedy actions instead of sampling")
    e.add_argument("--limit", type=_positive_int, default=None, help="evaluate an even spread of N scenes")
    e.add_argument("--seed", type=_int_at_least(0, "non-negative", SEED_LIMIT), default=0, help="default 0")
    e.add_argument("--json", action="store_true", help="print the metrics as JSON")
    e.add_argument(
        "--env-impl",
        choices=ENV_IMPLS,
        default="batched",
        help="the scene's implementation: batched (numpy, default) or highway (highway-env, the reference; "
        "the same metrics, slower)",
    )
    e.add_argument(
        "--record",
        metavar="PATH",
        default=None,
        help="also write one greedy episode to PATH (.gif) for the scene --record-scene",
    )
    e.add_argument(
        "--record-scene",
        nargs=2,
        type=float,
        metavar=("PED_SPEED", "PED_DISTANCE"),
        default=None,
        help=f"scene of --record (default {RECORD_SCENE[0]} m/s, {RECORD_SCENE[1]:g} m)",
    )
    e.add_argument("--no-progress", action="store_true")

    b = sub.add_parser(
        "backends",
        help="the backend x engine x gradient-method matrix",
        description="Which gradient methods each backend supports on each engine.",
    )
    b.add_argument("--json", action="store_true")
    _add_budget_parser(sub)
    return parser


# TrainConfig fields qnav budget takes as qnav train does
BUDGET_SETTINGS = (
    "device",
    "shots",
    "diff_method",
    "episodes",
    "qubits",
    "layers",
    "latent_dim",
    "mitigation",
    "zne_scales",
    "num_envs",
    "algo",
    "ppo_epochs",
    "ppo_minibatches",
    "layout",
)
# what the budget passes on to qnav.hardware.budget as TrainConfig holds them
BUDGET_PASSED = BUDGET_SETTINGS[3:]


def _add_budget_parser(sub) -> None:
    from .envs.env_config import MAX_STEPS
    from .hardware import DEFAULT_STEPS, hardware_diff_methods

    g = sub.add_parser(
        "budget",
        help="QPU time a training run would take on an IBM device",
        description="Cost a Nav-Q training run on an IBM device snapshot: circuits, executions, jobs and "
        "estimated QPU seconds per episode and per run, for every gradient method hardware can run. "
        "Circuits come from the trainer's own update on a STEPS-decision episode.",
    )
    changes = {
        "device": dict(required=True, metavar="NAME", help="device snapshot, e.g. FakeManilaV2, FakeTorino"),
        "shots": dict(
            required=True,
            help=f"shots per circuit ({bounds_text(_field('shots').metadata)}: one circuit's shots fit one job)",
        ),
        # a QPU runs the methods of a shot-based backend without autodiff; every one is costed, this one marked
        "diff_method": dict(
            choices=hardware_diff_methods(), help="the method to mark in the table (default parameter-shift)"
        ),
    }
    _add_config_flags(g, only=BUDGET_SETTINGS, changes=changes)  # qnav train's flags, choices and rules
    g.add_argument(
        "--steps",
        type=_int_at_least(1, "positive", MAX_STEPS + 1),
        default=DEFAULT_STEPS,
        help=f"decisions per episode (default {DEFAULT_STEPS}, the episode cap; 60 for a policy at the limiter; "
        f"in [1, {MAX_STEPS}], the env's max_steps bound)",
    )
    g.add_argument("--json", action="store_true", help="print the budget as JSON")


def _given_settings(args) -> dict:
    """The :class:`TrainConfig` fields given on the command line (``--env`` items as one dict)."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    given = {k: v for k, v in vars(args).items() if k in names}
    if "env" in given:
        given["env"] = dict(given["env"])  # TrainConfig adds them to the training defaults
    return given


def _cmd_train(args) -> int:
    from .rollout import TrainingDiverged
    from .rundir import RunDir
    from .trainer import train

    given = _given_settings(args)
    if not args.out.strip():
        raise UsageError("qnav train: error: --out must name a directory, got an empty string")
    try:
        run = RunDir(args.out)
        if args.resume:
            if not run.exists():
                raise UsageError(
                    f"qnav train: --resume: {args.out} holds no run (no config.json); drop --resume to start one"
                )
            saved = TrainConfig.from_dict(run.read_config())
            config = dataclasses.replace(saved, **given).validate()
            checkpoint = run.load_checkpoint(quiet=True)  # the trainer loads it again, and names what it skips
            if checkpoint is not None:  # what the trainer checks: the episodes played were played under its config
                from .factory import checkpoint_config

                saved = checkpoint_config(checkpoint, run.loaded_path)
            config.check_resume(saved, checkpoint["episode"] if checkpoint is not None else 0)
        elif run.exists():
            raise UsageError(
                f"qnav train: {args.out} already holds a run; add --resume to continue it or choose another --out"
            )
        else:
            config = TrainConfig(**given).validate()
        run.path.mkdir(parents=True, exist_ok=True)
    except ConfigError as err:
        raise UsageError(f"qnav train: error: --{err.field.replace('_', '-')}: {err}") from None
    except (ValueError, TypeError) as err:
        raise UsageError(f"qnav train: error: {err}") from None
    except OSError as err:
        raise UsageError(f"qnav train: cannot use --out {args.out}: {err.strerror or err}") from None
    # From here on a failure is not a usage error (traceback), except a locked or inconsistent run
    # directory, or a diverged run.
    from .rundir import RunDirError

    try:
        path = train(config, args.out, resume=args.resume, progress=not args.no_progress)
    except (RunDirError, TrainingDiverged) as err:
        raise UsageError(f"qnav train: {err}") from None
    except ConfigError as err:  # the trainer's own resume check, against the checkpoint it loaded
        raise UsageError(f"qnav train: error: --{err.field.replace('_', '-')}: {err}") from None
    print(f"run saved to {path}")
    return 0


def _cmd_eval(args) -> int:
    import torch

    from .evaluation import evaluate_run, format_metrics, format_split
    from .rundir import RunDir, RunDirError

    if args.record is not None and not args.record.strip():
        raise UsageError("qnav eval: --record must name a file (.gif or .mp4), got an empty string")
    if args.record_scene is not None and args.record is None:
        raise UsageError("qnav eval: --record-scene chooses the scene of --record; add --record PATH")
    torch.set_num_threads(1)
    run = RunDir(args.run_dir)
    if not run.exists():
        raise UsageError(f"qnav eval: {args.run_dir} is not a qnav run directory (no config.json)")
    if not (run.final_path.exists() or run.checkpoint_path.exists()):
        raise UsageError(f"qnav eval: {args.run_dir} has no checkpoint yet")
    if args.record is not None:
        from .evaluation import record_run_episode

        speed, distance = args.record_scene or RECORD_SCENE
        try:
            rec = record_run_episode(args.run_dir, args.record, ped_speed=speed, ped_distance=distance)
        except ValueError as err:
            raise UsageError(f"qnav eval: --record: {err}") from None
        print(f"recorded {rec['steps']} steps to {args.record}", file=sys.stderr)
    try:
        result = evaluate_run(
            args.run_dir,
            scenes=args.scenes,
            deterministic=args.deterministic,
            limit=args.limit,
            seed=args.seed,
            progress=not args.no_progress,
            env_impl=args.env_impl,
        )
    except RunDirError as err:  # corrupt, foreign or missing checkpoints
        raise UsageError(f"qnav eval: {err}") from None
    if args.json:
        print(json.dumps(result["metrics"], indent=2))
    else:
        mode = "greedy" if args.deterministic else "sampled"
        print(f"{args.run_dir}: {args.scenes} scenes, {mode} actions")
        print(format_metrics(result["metrics"]))
        print(format_split(result["metrics"]["split"]))
    return 0


def _cmd_backends(args) -> int:
    from .backends import DIFF_METHODS, capabilities

    rows = capabilities()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    table = {}
    for r in rows:
        table.setdefault((r["backend"], r["engine"]), {})[r["diff_method"]] = "yes" if r["valid"] else "-"
    width = max(len(b) for b, _ in table)  # modifier rows ("exact+amplitude_damping") are long
    head = f"{'backend':<{width}} {'engine':<10} " + " ".join(f"{m:<16}" for m in DIFF_METHODS)
    print(head)
    print("-" * len(head))
    for (backend, engine), cells in table.items():
        print(f"{backend:<{width}} {engine:<10} " + " ".join(f"{cells[m]:<16}" for m in DIFF_METHODS))
    print("\n'-': invalid; `qnav backends --json` gives the reason for each cell.")
    return 0


def _cmd_budget(args) -> int:
    from .hardware import budget, format_budget

    try:
        # qnav train's rules for every setting given, on the device's backend
        settings = {"diff_method": "parameter-shift", **_given_settings(args)}
        # memory=False: the budget simulates no state (qnav.hardware.budget bounds what it allocates)
        config = TrainConfig(model="navq", backend="device", **settings).validate(memory=False)
        result = budget(
            config.device,
            shots=config.shots,
            steps=args.steps,
            **{k: getattr(config, k) for k in BUDGET_PASSED},
        )
    except ConfigError as err:
        raise UsageError(f"qnav budget: --{err.field.replace('_', '-')}: {err}") from None
    except (ValueError, TypeError) as err:
        raise UsageError(f"qnav budget: {err}") from None
    print(json.dumps(result, indent=2) if args.json else format_budget(result, config.diff_method))
    return 0


def main(argv=None) -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    parser = _build_parser()
    args = argparse.Namespace(command=None)
    try:
        args = parser.parse_args(argv)
        handler = {"train": _cmd_train, "eval": _cmd_eval, "backends": _cmd_backends, "budget": _cmd_budget}
        handler = handler[args.command]
        return handler(args)
    except UsageError as err:
        print(str(err), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        hint = "; continue with the same command plus --resume" if args.command == "train" else ""
        print(f"qnav: interrupted{hint}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (`qnav eval RUN | head -3`): stop quietly. stdout is pointed
        # at /dev/null so that the interpreter's final flush does not fail a second time.
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 141  # what a shell reports for a writer stopped by SIGPIPE (128 + 13)


if __name__ == "__main__":
    sys.exit(main())
