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
import warnings

from .config import MODELS, TrainConfig

EXIT_USAGE = 2
# Flags that only mean something for the quantum critic (Nav-Q).
QUANTUM_FLAGS = (
    "backend",
    "engine",
    "diff_method",
    "shots",
    "p1",
    "p2",
    "gate_error",
    "gate_error_targets",
    "device",
    "qubits",
    "layers",
)


class UsageError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(f"{self.prog}: {message}")


def _int_at_least(minimum: int, what: str):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return value

    return parse


_positive_int = _int_at_least(1, "positive")
_nonneg_int = _int_at_least(0, "non-negative")


def _build_parser() -> argparse.ArgumentParser:
    from .backends import BACKENDS, DIFF_METHODS

    parser = _Parser(prog="qnav", description="Noise and hardware realism for quantum-supported RL (Nav-Q).")
    sub = parser.add_subparsers(dest="command", metavar="{train,eval,backends,budget}", parser_class=_Parser)
    sub.required = True

    d = TrainConfig()
    t = sub.add_parser(
        "train",
        help="train Nav-Q or NavA2C on scenario 1",
        description="Train Nav-Q (quantum critic) or NavA2C (classical critic) on the "
        "pedestrian-crossing scenario. Backend flags compose like make_backend: "
        "--backend depolarizing --gate-error 0.01 --shots 1000.",
    )
    # Every flag defaults to None so that --resume can tell which ones were given.
    t.add_argument("--model", choices=MODELS, default=None, help=f"default {d.model}")
    t.add_argument("--backend", choices=BACKENDS, default=None, help=f"quantum backend (default {d.backend})")
    t.add_argument("--engine", choices=("pennylane", "aer"), default=None, help=f"default {d.engine}")
    t.add_argument("--diff-method", choices=DIFF_METHODS, default=None, help=f"default {d.diff_method}")
    t.add_argument("--shots", type=_positive_int, default=None, help="shots per circuit (default exact)")
    t.add_argument("--p1", type=float, default=None, help="one-qubit depolarizing strength (default 0.001)")
    t.add_argument("--p2", type=float, default=None, help="two-qubit depolarizing strength (default 0.01)")
    t.add_argument("--gate-error", type=float, default=None, metavar="EPS", help="over-rotation strength")
    t.add_argument("--gate-error-targets", choices=("ansatz", "all"), default=None, help="default ansatz")
    t.add_argument("--device", default=None, metavar="NAME", help="device snapshot for --backend device")
    t.add_argument("--qubits", type=_positive_int, default=None, help=f"default {d.qubits}")
    t.add_argument("--layers", type=_positive_int, default=None, help=f"default {d.layers}")
    t.add_argument("--latent-dim", type=_positive_int, default=None, help=f"LSTM size (default {d.latent_dim})")
    t.add_argument("--episodes", type=_positive_int, default=None, help=f"default {d.episodes}")
    t.add_argument("--seed", type=_nonneg_int, default=None, help=f"default {d.seed}")
    t.add_argument("--lr", type=float, default=None, help=f"Adam learning rate (default {d.lr})")
    t.add_argument("--entropy-coef", type=float, default=None, help=f"default {d.entropy_coef}")
    t.add_argument(
        "--entropy-coef-final",
        type=float,
        default=None,
        help=f"entropy bonus at the last episode, linear schedule (default {d.entropy_coef_final}; "
        "equal to --entropy-coef for a constant bonus)",
    )
    t.add_argument(
        "--return-normalization",
        choices=("running", "episode", "none"),
        default=None,
        help=f"how returns are normalised (default {d.return_normalization})",
    )
    t.add_argument("--value-coef", type=float, default=None, help=f"value-loss weight (default {d.value_coef})")
    t.add_argument(
        "--gae-lambda",
        type=float,
        default=None,
        help="generalised advantage estimation with this lambda (default: Monte Carlo returns)",
    )
    t.add_argument("--gamma", type=float, default=None, help=f"discount (default {d.gamma})")
    t.add_argument("--checkpoint-every", type=_positive_int, default=None, help=f"default {d.checkpoint_every}")
    t.add_argument(
        "--env",
        action="append",
        default=None,
        metavar="KEY=JSON",
        help=f"override an env config key, e.g. --env max_steps=300 (repeatable; training defaults {d.env})",
    )
    t.add_argument("--out", required=True, metavar="DIR", help="run directory")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument(
        "--threads",
        type=_positive_int,
        default=1,
        help="torch threads (default 1: fastest per run; run seeds in parallel instead)",
    )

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
    e.add_argument("--seed", type=_nonneg_int, default=0)
    e.add_argument("--json", action="store_true", help="print the metrics as JSON")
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
        default=(1.5, 30.0),
        help="scene of --record (default 1.5 m/s, 30 m)",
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


def _add_budget_parser(sub) -> None:
    from .hardware import DEFAULT_STEPS

    d = TrainConfig()
    g = sub.add_parser(
        "budget",
        help="QPU time a training run would take on an IBM device",
        description="Cost a Nav-Q training run on an IBM device snapshot: circuits, executions, jobs and "
        "estimated QPU seconds per episode and per run, for every gradient method hardware can run. "
        "Circuits come from the trainer's own update on a STEPS-decision episode.",
    )
    g.add_argument("--device", required=True, metavar="NAME", help="device snapshot, e.g. FakeManilaV2, FakeTorino")
    g.add_argument("--shots", type=_positive_int, required=True, help="shots per circuit")
    g.add_argument("--episodes", type=_positive_int, default=d.episodes, help=f"default {d.episodes}")
    g.add_argument(
        "--diff-method", default="parameter-shift", help="the method to mark in the table (default parameter-shift)"
    )
    g.add_argument(
        "--steps",
        type=_positive_int,
        default=DEFAULT_STEPS,
        help=f"decisions per episode (default {DEFAULT_STEPS}, the episode cap; 60 for a policy at the limiter)",
    )
    g.add_argument("--qubits", type=_positive_int, default=d.qubits, help=f"default {d.qubits}")
    g.add_argument("--layers", type=_positive_int, default=d.layers, help=f"default {d.layers}")
    g.add_argument("--latent-dim", type=_positive_int, default=d.latent_dim, help=f"default {d.latent_dim}")
    g.add_argument("--json", action="store_true", help="print the budget as JSON")


def _config_from_args(args) -> tuple[TrainConfig, dict]:
    given = {}
    for f in dataclasses.fields(TrainConfig):
        value = getattr(args, f.name, None)
        if f.name == "env":
            continue
        if value is not None:
            given[f.name] = value
    if args.env:
        env = dict(TrainConfig().env)  # flags add to the training defaults
        for item in args.env:
            key, sep, raw = item.partition("=")
            if not sep or not key:
                raise UsageError(f"qnav train: --env expects KEY=JSON, got {item!r}")
            try:
                env[key] = json.loads(raw)
            except json.JSONDecodeError:
                env[key] = raw
        given["env"] = env
    return TrainConfig(**given), given


def _cmd_train(args) -> int:
    from .rundir import RunDir
    from .trainer import train

    config, given = _config_from_args(args)
    run = RunDir(args.out)
    if args.resume:
        if not run.exists():
            raise UsageError(
                f"qnav train: --resume: {args.out} holds no run (no config.json); drop --resume to start one"
            )
        saved = TrainConfig.from_dict(run.read_config())
        conflicts = [k for k, v in given.items() if k != "episodes" and getattr(saved, k) != v]
        if conflicts:
            k = conflicts[0]
            raise UsageError(
                f"qnav train: --resume: the run was started with {k}={getattr(saved, k)!r}, not "
                f"{given[k]!r}; drop the flag (only --episodes may change on resume)"
            )
        if "episodes" in given:
            saved.episodes = given["episodes"]
        config = saved
    elif run.exists():
        raise UsageError(
            f"qnav train: {args.out} already holds a run; add --resume to continue it or choose another --out"
        )
    if config.model == "nava2c":
        quantum = [k for k in QUANTUM_FLAGS if k in given]
        if quantum:
            flag = "--" + quantum[0].replace("_", "-")
            raise UsageError(f"qnav train: {flag} configures the quantum critic and applies only to --model navq")
    try:
        config.validate()
        _check_backend(config)
        if args.resume:
            checkpoint = run.load_checkpoint()
            if checkpoint is not None and config.episodes < checkpoint["episode"]:
                raise UsageError(
                    f"qnav train: --episodes {config.episodes} is fewer than the {checkpoint['episode']} "
                    "episodes this run already has"
                )
        run.path.mkdir(parents=True, exist_ok=True)
    except (ValueError, TypeError) as err:
        raise UsageError(f"qnav: error: {err}") from None
    except OSError as err:
        raise UsageError(f"qnav train: cannot use --out {args.out}: {err.strerror or err}") from None
    # From here on a failure is not a usage error (traceback), except a locked or inconsistent run directory.
    from .rundir import RunDirError

    try:
        path = train(config, args.out, resume=args.resume, progress=not args.no_progress, threads=args.threads)
    except RunDirError as err:
        raise UsageError(f"qnav train: {err}") from None
    print(f"run saved to {path}")
    return 0


def _check_backend(config: TrainConfig) -> None:
    """Build the critic once so that invalid backend combinations fail before any file is written."""
    from .trainer import make_critic

    make_critic(config)


def _cmd_eval(args) -> int:
    import torch

    from .evaluation import evaluate_run, format_metrics, format_split
    from .rundir import RunDir, RunDirError

    torch.set_num_threads(1)
    run = RunDir(args.run_dir)
    if not run.exists():
        raise UsageError(f"qnav eval: {args.run_dir} is not a qnav run directory (no config.json)")
    if not (run.final_path.exists() or run.checkpoint_path.exists()):
        raise UsageError(f"qnav eval: {args.run_dir} has no checkpoint yet")
    if args.record:
        from .evaluation import record_run_episode

        try:
            rec = record_run_episode(
                args.run_dir, args.record, ped_speed=args.record_scene[0], ped_distance=args.record_scene[1]
            )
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
    from .hardware import budget, format_budget, hardware_diff_methods

    usable = hardware_diff_methods(args.shots)
    if args.diff_method not in usable:
        raise UsageError(
            f"qnav budget: --diff-method {args.diff_method!r} cannot run on hardware; usable: {', '.join(usable)}"
        )
    try:
        result = budget(
            args.device,
            shots=args.shots,
            episodes=args.episodes,
            steps=args.steps,
            qubits=args.qubits,
            layers=args.layers,
            latent_dim=args.latent_dim,
        )
    except (ValueError, TypeError) as err:
        raise UsageError(f"qnav budget: {err}") from None
    print(json.dumps(result, indent=2) if args.json else format_budget(result, args.diff_method))
    return 0


def main(argv=None) -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    warnings.filterwarnings("ignore", category=UserWarning)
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


if __name__ == "__main__":
    sys.exit(main())
