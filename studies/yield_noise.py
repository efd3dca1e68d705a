"""Yield-task noise study: does hardware noise cost the agent its yield, its speed of learning, or its safety?

Seven variants, every one on the same training recipe (:func:`recipe`, chosen in ONE place: ``--recipe``,
else :data:`RECIPE_NAME`; the recipes are the learning check's own and its candidates,
``studies/learning_check.py``) and the same seeds, so every comparison is paired by seed: NavA2C; Nav-Q
exact (backprop); Nav-Q parameter-shift with 1000 shots; the paper's noise (depolarizing p1 0.001 / p2
0.01, gate error 0.01, 1000 shots); strong depolarizing (p1 0.005 / p2 0.05, 1000 shots); FakeManilaV2
device noise (1000 shots); SPSA K = 1 under FakeManilaV2.

Stages (each resumable; each run leaves its record under ``records/`` as soon as it is done, and a
run held as a record is never trained again, so the study continues on another machine from its
committed records and branch points):

1. **main**: every variant x seed, the recipe's episodes. Each final agent is evaluated greedily as the
   learning check does (all training scenes, split into the yield-required ones and the rest; the test
   grid, ``eval_limit`` scenes). A run also records which episodes played a yield-required scene, and
   its critic diagnostics split into those episodes and the others (:class:`qnav.callbacks.CriticSplit`);
   the Nav-Q exact runs keep their state at the first update where they reach the yield level
   (:class:`qnav.callbacks.LevelSnapshot`), copied without the optimizer to ``branches/``.
2. **branching**: from the first ``branch_points`` Nav-Q exact runs (by seed) that reach the level, each
   branch point continued under Nav-Q exact and every noisy variant, ``continuation_seeds`` each, for
   ``continuation_episodes`` episodes: a new run initialised from those weights
   (``init_from``, :mod:`qnav.initialisation`). Noise then acts on an agent that has found the yield.
3. **fine-tuning**, only where ``TrainConfig`` accepts ``init_from="yielding"`` (demonstrations): every
   Nav-Q variant continued from the same demonstration-initialised Nav-Q agent, NavA2C from its own.

Outcomes (``summary.md``, ``runs.csv``, ``summary.csv``, ``branching.csv``, figures): the criterion and
yield rates with Wilson intervals, each against Nav-Q exact (Newcombe's interval, Barnard's and Fisher's
exact tests, McNemar's paired test); the speed of learning (the episodes until a training window of
``level.window`` episodes passes ``level.share`` of its yield-required episodes; the fraction of runs
that have by episode t, with bootstrap bands, and its median: :mod:`qnav.learning_speed`); safety on the
test grid; the critic's fidelity split by scene group and by phase (before / after the run first reaches
the level); cost; and, for the continuations, retention (greedy yield-required goal against the exact
continuation of the same branch point) and the criterion rate.

    python studies/yield_noise.py --preset {smoke,quick,paper} [--recipe NAME] [--workers 2] [--no-train]
        [--stages main,branching,finetune] [--variant NAME ...] [--reuse DIR ...] [--out DIR]

``--reuse DIR``: a run whose config equals a finished run in that study folder (the learning check's
rate presets train three of these variants; another preset's folder of this study has the same runs and
continuations of the same starts) is copied, not trained (:func:`run_job`);
docs/yield-noise.md#variants-recipe-and-pairing.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import json
import math
import os
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qnav import statistics
from qnav.learning_speed import Level, median_difference, median_interval, median_reach, reach_episode, reached_band
from qnav.study import Preset, Variant, records, study_main

HERE = Path(__file__).resolve().parent


def _learning_check():
    """``studies/learning_check.py`` as a module (the recipe and the criterion live there)."""
    if "learning_check" not in sys.modules:
        spec = importlib.util.spec_from_file_location("learning_check", HERE / "learning_check.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["learning_check"] = module
        spec.loader.exec_module(module)
    return sys.modules["learning_check"]


LC = _learning_check()


# -- THE recipe: the one place every variant's training settings come from ---------------------------------
# The recipes the study runs on (``--recipe``): the learning check's own, and the candidates of "learning to
# yield" (issue 31; ``CANDIDATES`` in studies/learning_check.py). Each is a set of training settings
# that NavA2C and Nav-Q share, on the learning check's env and run length; a recipe that changes there is
# picked up here with no edit.
RECIPES = {
    "learning-check": ("the learning check's recipe, A2C with Monte Carlo advantages", LC.TRAINING),
    "ppo": ("the learning check's candidate PPO", LC.CANDIDATES["PPO"]),
    "ppo-shaping": ("the learning check's candidate PPO + shaping", LC.CANDIDATES["PPO + shaping"]),
    "a2c-shaping": ("the learning check's candidate A2C + shaping", LC.CANDIDATES["A2C + shaping"]),
    "ppo-annealed": ("the learning check's PPO, its learning rate annealed over the last fifth", LC.ANNEALED),
}
# THE switch: the recipe a new study folder trains on when --recipe is not given. A folder keeps the recipe
# its first training call used (RECIPE_FILE), so its summary rebuilds however this line changes later.
# ppo-annealed: the learning check's best recipe (9 of 10 NavA2C seeds meet its criterion,
# docs/learning-check.md#eleventh-round); the committed quick folder keeps learning-check (its recipe.json)
RECIPE_NAME = "ppo-annealed"
RECIPE_FILE = "recipe.json"


def recipe(name: str = RECIPE_NAME) -> dict:
    """The training recipe ``name`` (:data:`RECIPES`) as every variant takes it: NavA2C's and Nav-Q's configs
    (the learning check's models on the recipe's settings, ``learning_check.models``), the env and the run
    length."""
    if name not in RECIPES:
        raise ValueError(f"recipe must be one of {', '.join(RECIPES)}, got {name!r}")
    nava2c, navq = LC.models(RECIPES[name][1], noisy=False)
    return {
        "name": name,
        "settings": dict(RECIPES[name][1]),
        "nava2c": nava2c.config,
        "navq": navq.config,
        "env": LC.ENV,
        "episodes": LC.PRESETS["quick"].episodes,
    }


DEVICE = "FakeManilaV2"
SHOTS = 1000
PARAMETER_SHIFT = {"diff_method": "parameter-shift", "shots": SHOTS}
ON_DEVICE = {"backend": "device", "engine": "pennylane", "device": DEVICE, "shots": SHOTS}
EXACT = "Nav-Q exact"
# (name, the noise on top of the recipe's Nav-Q)
NOISES = (
    (EXACT, {}),
    ("Nav-Q parameter-shift, 1000 shots", PARAMETER_SHIFT),
    ("Nav-Q paper noise", {**PARAMETER_SHIFT, "backend": "depolarizing", "p1": 0.001, "p2": 0.01, "gate_error": 0.01}),
    ("Nav-Q strong depolarizing", {**PARAMETER_SHIFT, "backend": "depolarizing", "p1": 0.005, "p2": 0.05}),
    (f"Nav-Q {DEVICE}", {**ON_DEVICE, "diff_method": "parameter-shift"}),
    (f"Nav-Q {DEVICE} SPSA K=1", {**ON_DEVICE, "diff_method": "spsa", "spsa_directions": 1}),
)
# Where a cost comes from: (variant, reference, what the variant adds to the reference), each pair the same
# but for that one change, so a cost against Nav-Q exact can be laid at the shots, the noise or the gradient.
STEPS = (
    ("Nav-Q parameter-shift, 1000 shots", EXACT, "parameter-shift with 1000 shots"),
    ("Nav-Q paper noise", "Nav-Q parameter-shift, 1000 shots", "the paper's depolarizing and gate error"),
    ("Nav-Q strong depolarizing", "Nav-Q parameter-shift, 1000 shots", "strong depolarizing"),
    (f"Nav-Q {DEVICE}", "Nav-Q parameter-shift, 1000 shots", f"{DEVICE}'s device noise"),
    (f"Nav-Q {DEVICE} SPSA K=1", f"Nav-Q {DEVICE}", "SPSA K=1 in place of parameter-shift"),
)


def use_recipe(name: str) -> None:
    """Make ``name`` the recipe of this process's study: :data:`RECIPE` and the variants built on it
    (:data:`VARIANTS`, :data:`NAVQ_VARIANTS`, :data:`NOISY`). The study body sets it once, before it plans or
    summarises anything; the workers get each run's resolved config in its job and read none of these."""
    global RECIPE, NAVQ_VARIANTS, VARIANTS, NOISY
    RECIPE = recipe(name)
    NAVQ_VARIANTS = [Variant(variant, {**RECIPE["navq"], **noise}) for variant, noise in NOISES]
    VARIANTS = [Variant("NavA2C", dict(RECIPE["nava2c"])), *NAVQ_VARIANTS]
    NOISY = [v for v in NAVQ_VARIANTS if v.name != EXACT]


RECIPE: dict
NAVQ_VARIANTS: list[Variant]
VARIANTS: list[Variant]
NOISY: list[Variant]
use_recipe(RECIPE_NAME)


def folder_recipe(out: Path, asked: str | None) -> str:
    """The recipe of the study folder ``out``: the one its first training call recorded (:data:`RECIPE_FILE`),
    else ``asked`` (``--recipe``), else :data:`RECIPE_NAME`. Asking a folder for another recipe than the one
    its runs have is refused: their records would not match the variants."""
    path = Path(out) / RECIPE_FILE
    recorded = json.loads(path.read_text())["recipe"] if path.exists() else None
    if recorded is not None and recorded not in RECIPES:
        raise ValueError(f"{path} names recipe {recorded!r}, which this study does not know ({', '.join(RECIPES)})")
    if asked is not None and recorded is not None and asked != recorded:
        raise ValueError(
            f"{out} holds runs on recipe {recorded!r}, not {asked!r}; leave --recipe out (or pass "
            f"--recipe {recorded}), or use another --out for {asked!r}"
        )
    return recorded or asked or RECIPE_NAME


def write_folder_recipe(out: Path) -> None:
    """Record the folder's recipe (its name and settings): before its first run trains, or once a summary
    has read its records as this recipe's runs (each record's config is checked against its variant)."""
    path = Path(out) / RECIPE_FILE
    if not path.exists():
        path.write_text(json.dumps({"recipe": RECIPE["name"], "settings": RECIPE["settings"]}, indent=1) + "\n")


YIELDS = ("yield_goal", ">=", 60.0)  # a run yields: its greedy agent passes >= 60 % of the yield-required scenes


@dataclass(frozen=True)
class YieldPreset:
    """A preset of the main runs (``main``: episodes, seeds, curve window, test-grid scenes, env) and of
    the level, the branching and the fine-tuning. ``level_scenes``: which episodes the level counts,
    ``"yield_required"`` (the study's definition) or ``"all"`` (the smoke preset, whose runs are too
    short to meet a yield-required scene reliably, so that its branching runs)."""

    main: Preset
    level: Level = Level(500, 0.5)
    level_scenes: str = "yield_required"
    train_limit: int | None = None  # training scenes of the greedy evaluation (None: all)
    branch_points: int = 5
    continuation_seeds: tuple[int, ...] = (0, 1, 2)
    continuation_episodes: int = 2000
    finetune_seeds: tuple[int, ...] = (0, 1, 2)
    speed_points: int = 101  # points of the reached-fraction curve

    def with_seeds(self, seeds: tuple[int, ...]) -> YieldPreset:
        """The preset with other main-run seeds (``--seeds N``)."""
        return dataclasses.replace(self, main=dataclasses.replace(self.main, seeds=tuple(seeds)))


PRESETS = {
    "smoke": YieldPreset(
        Preset(
            episodes=4,
            seeds=(0,),
            window=2,
            eval_limit=3,
            # 2 x 3 training scenes: the fine-tuning's demonstrations play every training scene
            env={
                **RECIPE["env"],
                "max_steps": 6,
                "train_grid": {"ped_speed": [1.0, 1.9, 0.9], "ped_distance": [0, 34, 17]},
            },
            checkpoint_every=2,
        ),
        level=Level(1, 0.0),
        level_scenes="all",
        train_limit=3,
        branch_points=1,
        continuation_seeds=(0,),
        continuation_episodes=2,
        finetune_seeds=(0,),
        speed_points=5,
    ),
    "quick": YieldPreset(
        Preset(episodes=RECIPE["episodes"], seeds=(0, 1, 2), window=200, eval_limit=414, env=RECIPE["env"]),
        branch_points=3,
        continuation_seeds=(0, 1),
    ),
    # >= 20 seeds per variant (issue 32); the full test grid; >= 5 branch points x 3 continuation seeds
    "paper": YieldPreset(
        Preset(episodes=RECIPE["episodes"], seeds=tuple(range(20)), window=200, eval_limit=None, env=RECIPE["env"]),
    ),
}
STAGES = ("main", "branching", "finetune")


# -- one run: train, evaluate greedily, record ---------------------------------------------------------------


def portable(config: dict, root: Path) -> dict:
    """``config`` as a record holds it: an ``init_from`` inside the study folder relative to it (a record
    names no machine path, and the folder may move)."""
    source = Path(config.get("init_from", "none"))
    if source.is_absolute():
        try:
            return {**config, "init_from": source.relative_to(Path(root).resolve()).as_posix()}
        except ValueError:
            pass
    return config


def load_run_record(path: Path, config: dict, root: Path, train_limit, test_limit) -> dict | None:
    """The record at ``path`` if it holds the run of ``config`` evaluated as the preset asks, else None;
    a record of another run raises :class:`qnav.study.records.RecordError` (as a run directory would)."""
    from qnav.study import same_config

    if not Path(path).exists():
        return None
    record = records.read(path)
    if not same_config(record["config"], portable(config, root)):
        raise records.RecordError(
            f"{path} records a run with other settings than this study's (seed {config['seed']}, "
            f"{config['episodes']} episodes); move it away, or use another --out"
        )
    extra = record["extra"]
    if record["evaluation"].get("limit") != test_limit or extra.get("train_limit", "unset") != train_limit:
        return None
    return record


def copied_from(run_dir: Path, root: Path) -> str | None:
    """The run a copied run directory was trained as (``qnav.study.COPIED_FROM``), named without machine
    paths: relative to the folder above the study's (``learning_check-rate/runs/nav-q/seed3``); None for a
    run this study trained."""
    from qnav.study import COPIED_FROM

    path = Path(run_dir) / COPIED_FROM
    if not path.exists():
        return None
    source = Path(path.read_text().strip())
    try:
        return source.relative_to(Path(root).resolve().parent).as_posix()
    except ValueError:
        return Path(*source.parts[-4:]).as_posix()


def split_from_metrics(rows: list[dict], selected: set, config: dict) -> list[dict]:
    """:class:`qnav.callbacks.CriticSplit`'s rows as far as ``metrics.csv`` holds them, for a run trained
    without it (copied from another study): per update (``num_envs`` episodes) its first episode, its
    episodes and how many played a ``selected`` scene, and the update's own critic diagnostics, which
    CriticSplit copies from the same place. The scene groups' columns need the update's per-row values,
    which no file keeps, so they are NaN."""
    step = int(config.get("num_envs", 1))
    out = []
    for first in range(0, len(rows), step):
        update = rows[first : first + step]
        row = dict.fromkeys(SPLIT_KEPT, math.nan)
        row["episode"], row["episodes"] = first, len(update)
        row["selected_episodes"] = sum((float(r["ped_speed"]), float(r["ped_distance"])) in selected for r in update)
        for key in WHOLE_UPDATE:
            value = update[0][key]
            row[key] = math.nan if value in ("", None) else float(value)
        out.append(row)
    return out


def split_of_copy(run_dir: Path, rows: list[dict], selected: set, config: dict) -> list[dict]:
    """A copied run's critic split: the ``critic_split.csv`` it came with, where the study that trained it
    split by the same scenes (a copy of this study's own runs, e.g. the quick preset's from the paper
    preset's folder), else :func:`split_from_metrics`. Same scenes: the file has a row for every update,
    and each row's first episode, episodes and count of ``selected`` episodes are the ones ``metrics.csv``
    gives for them."""
    from qnav.callbacks import CriticSplit, read_split

    fallback = split_from_metrics(rows, selected, config)
    own = read_split(Path(run_dir) / CriticSplit.FILE)
    keys = ("episode", "episodes", "selected_episodes")
    if len(own) == len(fallback) and all(
        int(float(a[key])) == int(b[key]) for a, b in zip(own, fallback, strict=True) for key in keys
    ):
        return own
    return fallback


class BranchPointSaved(Exception):
    """Ends :func:`replay_level_snapshot`'s training once its level snapshot is saved."""


def remove_stale_replays(run_dir: Path) -> None:
    """Remove the scratch directories of :func:`replay_level_snapshot` (and of a fork inside one) that a
    process no longer alive left beside ``run_dir``."""
    from qnav.rundir import remove_scratch_of_dead

    name = Path(run_dir).name
    for prefix in (f".{name}.replay-", f"..{name}.replay-"):
        remove_scratch_of_dead(Path(run_dir).parent, prefix)


def replay_level_snapshot(run_dir: Path, snapshot) -> None:
    """Save ``snapshot`` (a :class:`qnav.callbacks.LevelSnapshot` of ``run_dir``) for a finished run that
    was trained without it (copied from another study), by training the run again from its last kept
    snapshot before the update in which it reached the level (from its start if it keeps none) up to that
    update, in a scratch directory of this process's own beside it (one left by a dead process is
    removed). Training is deterministic given the config (the resume tests), so the replay is that run:
    every replayed ``metrics.csv`` row must equal the run's own (all but ``wall_seconds``), else
    :class:`qnav.rundir.RunDirError` says where they part and nothing is saved. The replay ends at that
    update in any case, so it trains at most about one snapshot interval. A run that never
    reached the level has no snapshot, as when trained here."""
    import shutil

    from qnav.callbacks import Callback, LevelSnapshot
    from qnav.config import TrainConfig
    from qnav.rundir import RunDir, RunDirError
    from qnav.trainer import train

    run = RunDir(run_dir)
    config = TrainConfig.from_dict(run.read_config())
    rows = run.read_metrics()
    scenes = [(float(r["ped_speed"]), float(r["ped_distance"])) in snapshot.selected for r in rows]
    reached = reach_episode(scenes, [int(float(r["goal"])) for r in rows], snapshot.level)
    if reached is None:
        return
    end = min(-(-reached // config.num_envs) * config.num_envs, config.episodes)  # its update's last episode
    start = max((e for e in run.snapshot_episodes() if e <= end), default=0)

    class StopWhenSaved(Callback):  # at the snapshot, or at the update that should have reached the level
        def on_training_start(self, state) -> None:
            self.on_update_end(state, None, None)

        def on_update_end(self, state, batch, losses) -> None:
            if watcher.done or state.episode >= end:
                raise BranchPointSaved

    remove_stale_replays(run.path)
    scratch = RunDir(run.path.parent / f".{run.path.name}.replay-{os.getpid()}")  # this process's own
    shutil.rmtree(scratch.path, ignore_errors=True)
    try:
        if start:
            scratch.fork(run, start)
        watcher = LevelSnapshot(scratch.path, snapshot.selected, snapshot.level, snapshot.name)
        try:
            train(config, scratch.path, resume=bool(start), progress=False, callbacks=[watcher, StopWhenSaved()])
        except BranchPointSaved:
            pass
        replayed = scratch.read_metrics()
        for i in range(start, len(replayed)):
            # the columns both files have (a source written before a column was added lacks it)
            differs = [k for k in replayed[i] if k in rows[i] and k != "wall_seconds" and replayed[i][k] != rows[i][k]]
            if differs:
                raise RunDirError(
                    f"{run.path}: training it again from episode {start} gives another episode {i} "
                    f"({differs[0]} {replayed[i][differs[0]]} against {rows[i][differs[0]]}), so its level "
                    "snapshot cannot be recovered; remove that copied run directory (or drop --reuse) to train "
                    "the run here"
                )
        if not watcher.path.exists() or len(replayed) != end:
            raise RunDirError(f"{run.path}: the replay from episode {start} did not reach the level at episode {end}")
        snapshot.path.parent.mkdir(parents=True, exist_ok=True)
        os.replace(watcher.path, snapshot.path)
    finally:
        shutil.rmtree(scratch.path, ignore_errors=True)


def run_job(job: dict) -> str:
    """Train (or resume) one run with the study's callbacks, evaluate its final agent greedily, write its
    record and, for a run that keeps a branch point, the slim branch checkpoint. Safe to call again after
    a kill: a recorded run is skipped, a trained one only evaluated."""
    import torch

    from qnav.callbacks import CriticSplit, LevelSnapshot, read_split
    from qnav.config import TrainConfig
    from qnav.rundir import RunDir
    from qnav.study import copy_equal_run, read_run, run_totals
    from qnav.trainer import train

    torch.set_num_threads(1)
    root, run_dir, config = Path(job["root"]), Path(job["run_dir"]), job["config"]
    if load_run_record(Path(job["record"]), config, root, job["train_limit"], job["test_limit"]) is not None:
        return job["record"]
    run = RunDir(run_dir)
    required = [tuple(s) for s in job["required"]]
    snapshot = LevelSnapshot(run_dir, [tuple(s) for s in job["level_selected"]], Level(*job["level"]), "yield_level")
    if job.get("reuse"):  # a finished run of this config in another study's folder (--reuse) is copied
        copy_equal_run(run_dir, config, job["reuse"])
    copied = copied_from(run_dir, root)
    if copied is not None and job["branch"]:
        if not snapshot.path.exists():
            replay_level_snapshot(run_dir, snapshot)
        remove_stale_replays(run_dir)  # one a kill left after its snapshot was saved
    if not run.final_path.exists():
        callbacks = [CriticSplit(run_dir, required)] + ([snapshot] if job["branch"] else [])
        train(TrainConfig.from_dict(config), run_dir, resume=run.exists(), progress=False, callbacks=callbacks)
    greedy_train = LC.greedy_evaluation(run_dir, "train", job["train_limit"])
    greedy_test = LC.greedy_evaluation(run_dir, "test", job["test_limit"])
    data = read_run(run_dir)
    rows = run.read_metrics()
    selected = {(float(a), float(b)) for a, b in required}
    # return and entropy to 6 decimals: the summary reads means over hundreds of episodes, and the float32
    # entropies' float64 digits were half of a record's size (a 10,000-episode record: 170 kB -> about 90 kB)
    curves = {key: np.round(data[key], RECORD_DECIMALS) for key in records.CURVES}
    curves["yield_required"] = [int((float(r["ped_speed"]), float(r["ped_distance"])) in selected) for r in rows]
    curves["near_miss"] = [int(float(r["near_miss"])) for r in rows]
    split = read_split(run_dir / CriticSplit.FILE) if copied is None else split_of_copy(run_dir, rows, selected, config)
    extra = {
        "train_limit": job["train_limit"],
        "greedy_train": greedy_train,
        "critic_split": {key: [float(r[key]) for r in split] for key in (SPLIT_KEPT if split else ())},
        "level_reached": None,
        "branch_episode": None,
        "copied_from": copied,
    }
    if job["branch"] and snapshot.path.exists():
        state = torch.load(snapshot.path, weights_only=True)
        extra["level_reached"], extra["branch_episode"] = int(state["level_reached"]), int(state["episode"])
        slim = {key: state[key] for key in ("episode", "agent", "return_moments", "config", "level_reached")}
        slim["optimizer"] = None  # a branch starts a new run with a fresh optimizer (qnav.initialisation)
        branch = Path(job["branch"])
        branch.parent.mkdir(parents=True, exist_ok=True)
        from qnav.rundir import atomic_torch_save

        atomic_torch_save(slim, branch)
    evaluation = {"limit": job["test_limit"], "seed": 0, "deterministic": True, "draws": None, "metrics": greedy_test}
    saved = run.read_config()
    if copied is not None:  # a copy's start file is its study's, of the same content (same_start): name ours
        saved["init_from"] = config["init_from"]
    records.write(Path(job["record"]), portable(saved, root), curves, run_totals(data), evaluation, extra)
    return job["record"]


def execute_jobs(jobs: list[dict], workers: int | None, progress: bool) -> None:
    """:func:`run_job` over ``jobs``, on ``workers`` processes (spawned; a worker ends with the study)."""
    from tqdm import tqdm

    from qnav.rollout import TrainingDiverged
    from qnav.study.execution import map_in_processes

    if not jobs:
        return
    bar = tqdm(total=len(jobs), disable=not progress, unit="run", desc="yield_noise", dynamic_ncols=True)
    failed = []

    def done(job, call):
        try:
            call()
        except TrainingDiverged as err:  # one run's failure is the study's data, not the end of the study
            failed.append(f"{job['run_dir']}: {err}")
            print(f"yield_noise: {failed[-1]}", file=sys.stderr)
        bar.update(1)

    try:
        map_in_processes(run_job, jobs, workers, done)
    finally:
        bar.close()
    if failed:
        raise ValueError(f"{len(failed)} run(s) diverged and have no record (the others are recorded): {failed[0]}")


# -- the stages ----------------------------------------------------------------------------------------------


def scenes_of(preset: YieldPreset) -> tuple[list, list]:
    """``(required, level_selected)``: the yield-required training scenes of the preset's env, and the
    scenes whose episodes the level counts (the same, or every training scene for ``level_scenes="all"``)."""
    scenes, required = LC.training_scenes(preset.main)
    required = sorted(required)
    if preset.level_scenes == "yield_required":
        return required, required
    return required, sorted((float(a), float(b)) for a, b in scenes)


def config_for(variant: Variant, preset: Preset, seed: int, episodes: int | None = None, init_from=None) -> dict:
    """The resolved configuration of one run (the recipe's settings, the preset's env and length)."""
    from qnav.config import TrainConfig

    settings = {
        **variant.config,
        "episodes": preset.episodes if episodes is None else episodes,
        "seed": seed,
        "checkpoint_every": preset.checkpoint_every,
        "env": {**preset.env, **variant.config.get("env", {})},
    }
    if init_from is not None:
        settings["init_from"] = str(Path(init_from).resolve())
    key = json.dumps(settings, sort_keys=True)
    if key not in _CONFIGS:  # validating a device config loads its snapshot: once per run, not per lookup
        _CONFIGS[key] = TrainConfig(**settings).validate().to_dict()
    return copy.deepcopy(_CONFIGS[key])


_CONFIGS: dict[str, dict] = {}


@dataclass(frozen=True)
class Cell:
    """One run of the study: its stage, the start it branches from (None for the main runs), variant, seed."""

    stage: str
    start: str | None
    variant: Variant
    seed: int

    def parts(self) -> tuple[str, ...]:
        return (self.stage, *((self.start,) if self.start else ()), self.variant.slug, f"seed{self.seed}")

    def run_dir(self, out: Path) -> Path:
        return out / "runs" / Path(*self.parts()[:-1]) / self.parts()[-1]

    def record(self, out: Path) -> Path:
        return out / "records" / Path(*self.parts()[:-1]) / f"{self.parts()[-1]}.json.gz"


def branch_name(seed: int) -> str:
    return f"from-exact-seed{seed}"


def start_path(out: Path, start: str) -> Path:
    """A start's checkpoint: a branch point (``from-exact-seed<k>``) or a demonstration start."""
    return out / "branches" / f"{start}.pt"


def branch_path(out: Path, seed: int) -> Path:
    return start_path(out, branch_name(seed))


def job_for(cell: Cell, out: Path, preset: YieldPreset, scenes, config: dict, branch: Path | None) -> dict:
    required, level_selected = scenes
    limit = preset.main.eval_limit
    return {
        "root": str(out.resolve()),
        "run_dir": str(cell.run_dir(out).resolve()),
        "record": str(cell.record(out).resolve()),
        "config": config,
        "required": required,
        "level_selected": level_selected,
        "level": (preset.level.window, preset.level.share),
        "train_limit": preset.train_limit,
        "test_limit": limit,
        "branch": None if branch is None else str(branch.resolve()),
    }


def main_cells(preset: YieldPreset) -> list[Cell]:
    """Seed by seed (every variant's seed 0 first), so a study cut short holds whole seeds, which the paired
    comparisons need; within a seed the exact Nav-Q run first (the branch points come from it)."""
    order = [v for v in VARIANTS if v.name == EXACT] + [v for v in VARIANTS if v.name != EXACT]
    return [Cell("main", None, v, s) for s in preset.main.seeds for v in order]


def main_config(cell: Cell, preset: YieldPreset) -> dict:
    return config_for(cell.variant, preset.main, cell.seed)


def branch_starts(out: Path, preset: YieldPreset) -> list[tuple[str, Path]]:
    """The branch points: ``(name, checkpoint)`` of the first ``branch_points`` Nav-Q exact main runs, in
    seed order, whose record says they reached the level (their branch checkpoint is in ``branches/``)."""
    starts = []
    exact = next(v for v in VARIANTS if v.name == EXACT)
    for seed in preset.main.seeds:
        cell = Cell("main", None, exact, seed)
        path = cell.record(out)
        if not path.exists():
            continue
        record = records.read(path)
        if record["extra"].get("branch_episode") is not None and branch_path(out, seed).exists():
            starts.append((branch_name(seed), branch_path(out, seed)))
        if len(starts) == preset.branch_points:
            break
    return starts


def continuation_cells(stage: str, starts, variants, seeds) -> list[tuple[Cell, Path]]:
    return [(Cell(stage, name, v, s), path) for name, path in starts for v in variants for s in seeds]


def continuation_config(cell: Cell, start: Path, preset: YieldPreset) -> dict:
    return config_for(cell.variant, preset.main, cell.seed, preset.continuation_episodes, init_from=start)


def yielding_available() -> bool:
    """Whether ``TrainConfig`` accepts ``init_from="yielding"`` (a start from demonstrations)."""
    from qnav.config import TrainConfig

    try:
        TrainConfig(init_from="yielding").validate()
    except ValueError:
        return False
    return True


def demonstration_plan() -> list[tuple[str, Variant, list[Variant]]]:
    """``(start, the variant whose config builds it, the variants that continue it)`` per demonstration start."""
    return [
        ("from-demonstrations-navq", NAVQ_VARIANTS[0], NAVQ_VARIANTS),
        ("from-demonstrations-nava2c", VARIANTS[0], VARIANTS[:1]),
    ]


def demonstration_starts(out: Path, preset: YieldPreset) -> list[tuple[str, Path, list[Variant]]]:
    """The demonstration-initialised agents (``init_from="yielding"``), one for the Nav-Q variants (built with
    the exact Nav-Q's config) and one for NavA2C, saved once to ``branches/`` and shared by every variant.
    Each is the state :func:`qnav.trainer.train` starts its first update from, wherever the start from
    demonstrations is applied."""
    import tempfile

    from qnav.callbacks import Callback
    from qnav.config import TrainConfig
    from qnav.rundir import atomic_torch_save
    from qnav.trainer import train

    class Captured(Exception):
        pass

    class Capture(Callback):
        def on_update_start(self, state):
            self.state = state.state_dict()
            raise Captured

    starts = []
    for name, base, variants in demonstration_plan():
        path = start_path(out, name)
        if not path.exists():
            config = TrainConfig.from_dict({**config_for(base, preset.main, 0), "init_from": "yielding"})
            capture = Capture()
            with tempfile.TemporaryDirectory() as scratch:
                try:
                    train(config, Path(scratch) / "start", progress=False, callbacks=[capture])
                except Captured:
                    pass
            slim = {key: capture.state[key] for key in ("episode", "agent", "return_moments", "config")}
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_torch_save({**slim, "optimizer": None}, path)
        starts.append((name, path, variants))
    return starts


def start_record_path(out: Path, name: str) -> Path:
    return out / "records" / "finetune" / f"{name}.start.json"


def evaluate_starts(out: Path, preset: YieldPreset) -> None:
    """The greedy outcomes of each demonstration-initialised start itself, on the grids its continuations
    are judged on, saved once as ``records/finetune/<start>.start.json`` with the start file's SHA-256:
    what a fine-tuning continuation keeps is read against them."""
    import hashlib

    import torch

    from qnav.evaluation import evaluate_agent
    from qnav.factory import check_weights, checkpoint_config, make_agent, make_env
    from qnav.rundir import atomic_write_bytes

    torch.set_num_threads(1)
    for name, path, _ in demonstration_starts(out, preset):
        if read_start_record(out, name, path, preset) is not None:
            continue
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        state = torch.load(path, weights_only=True)
        config = checkpoint_config(state, path)
        env = make_env(config)
        agent = make_agent(config, env, critic=False)  # driving needs the actor only
        check_weights(agent, state["agent"], path, prefix_skip="critic.")  # keys, shapes, finite, as load_agent
        agent.load_state_dict({k: v for k, v in state["agent"].items() if not k.startswith("critic.")})
        agent.eval()
        train, _ = evaluate_agent(agent, env, scenes="train", deterministic=True, limit=preset.train_limit)
        test, _ = evaluate_agent(agent, env, scenes="test", deterministic=True, limit=preset.main.eval_limit)
        env.close()
        record = {"start": name, "start_sha256": digest, "greedy_train": train, "greedy_test": test}
        record |= {"train_limit": preset.train_limit, "test_limit": preset.main.eval_limit}
        target = start_record_path(out, name)
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(target, (json.dumps(record, indent=1) + "\n").encode())


def read_start_record(out: Path, name: str, path: Path, preset: YieldPreset) -> dict | None:
    """A start's saved evaluation, or None: none saved, one of another start file (its SHA-256), or one on
    other grids than the preset's (its scene limits), as a run's record is checked (:func:`load_run_record`)."""
    import hashlib

    target = start_record_path(out, name)
    if not target.exists() or not path.exists():
        return None
    record = json.loads(target.read_text())
    if (record.get("train_limit"), record.get("test_limit")) != (preset.train_limit, preset.main.eval_limit):
        return None
    return record if record.get("start_sha256") == hashlib.sha256(path.read_bytes()).hexdigest() else None


def start_lines(out: Path, preset: YieldPreset) -> list[str]:
    """The demonstration starts' own greedy outcomes (the learning check's criterion columns), a table."""
    rows = []
    for path in sorted((out / "branches").glob("from-demonstrations-*.pt")):
        record = read_start_record(out, path.stem, path, preset)
        if record is not None:
            row = LC.row_from("", "-", 0, record["greedy_train"], record["greedy_test"])
            rows.append((path.stem, row, bool(LC.meets(row))))
    if not rows:
        return []
    keys = ("train_goal", "train_collision", "yield_goal", "test_crash", "test_near_miss")
    lines = [
        "The starts themselves, before any training (greedy, the same grids as the continuations):",
        "",
        "| start | train goal % | train collision % | greedy yield-required goal % | test crash % | test near miss % "
        "| criterion met |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row, met in rows:
        lines.append(f"| {name} | " + " | ".join(f"{row[k]:.1f}" for k in keys) + f" | {'yes' if met else 'no'} |")
    return [*lines, ""]


def plan(out: Path, preset: YieldPreset, stages=STAGES, reuse=(), variants=None) -> list[dict]:
    """The jobs of the stages that can run now (branching needs its branch points' records). ``reuse``:
    other studies' folders whose finished runs with a run's exact config are copied, not trained
    (``--reuse``; a continuation's config names this study's own start file, which another study's equals
    if its content does: qnav.study.reuse.same_start). ``variants``: the names of the variants whose runs
    to plan (``--variant``; None: all)."""
    scenes = scenes_of(preset)
    jobs = []
    reuse = [str(Path(folder).resolve()) for folder in reuse]
    if "main" in stages:
        for cell in main_cells(preset):
            if variants is not None and cell.variant.name not in variants:
                continue
            branch = branch_path(out, cell.seed) if cell.variant.name == EXACT else None
            jobs.append({**job_for(cell, out, preset, scenes, main_config(cell, preset), branch), "reuse": reuse})
    if "branching" in stages:
        chosen = [v for v in NAVQ_VARIANTS if variants is None or v.name in variants]
        cells = continuation_cells("branching", branch_starts(out, preset), chosen, preset.continuation_seeds)
        jobs += [
            {**job_for(c, out, preset, scenes, continuation_config(c, p, preset), None), "reuse": reuse}
            for c, p in cells
        ]
    if "finetune" in stages and yielding_available():
        for name, path, starting in demonstration_starts(out, preset):
            chosen = [v for v in starting if variants is None or v.name in variants]
            for cell, start in continuation_cells("finetune", [(name, path)], chosen, preset.finetune_seeds):
                job = job_for(cell, out, preset, scenes, continuation_config(cell, start, preset), None)
                jobs.append({**job, "reuse": reuse})
    return [j for j in jobs if not _recorded(j)]


def _recorded(job: dict) -> bool:
    return (
        load_run_record(Path(job["record"]), job["config"], Path(job["root"]), job["train_limit"], job["test_limit"])
        is not None
    )


# -- what a run's record says --------------------------------------------------------------------------------


def run_row(record: dict, preset: YieldPreset, level_selected_all: bool) -> dict:
    """One run's outcomes from its record: the criterion's columns, criterion and yield verdicts, the
    reach time, safety, late entropy, AUC, cost, and the critic's means by group and phase."""
    from qnav.study import auc

    extra, curves, totals = record["extra"], record["curves"], record["totals"]
    row = LC.row_from(
        "", record["config"]["seed"], len(curves["return"]), extra["greedy_train"], record["evaluation"]["metrics"]
    )
    row.pop("model")
    row["criterion"] = bool(LC.meets(row))
    row["yields"] = bool(row[YIELDS[0]] >= YIELDS[2])
    selected = np.ones(len(curves["goal"])) if level_selected_all else curves["yield_required"]
    row["reach"] = reach_episode(selected, curves["goal"], preset.level)
    test_split = record["evaluation"]["metrics"]["split"]
    row["test_yield_crash"] = test_split["yield_required"]["collision_rate_pct"]
    row["test_yield_near_miss"] = test_split["yield_required"]["near_miss_rate_pct"]
    row["test_rest_crash"] = test_split["rest"]["collision_rate_pct"]
    row["test_rest_near_miss"] = test_split["rest"]["near_miss_rate_pct"]
    n = len(curves["return"])
    tail = max(1, n // 10)
    row["late_entropy"] = float(np.mean(curves["entropy"][-tail:]))
    row["auc"] = auc(curves["return"], preset.main.window)
    row["yield_episode_share"] = float(np.mean(curves["yield_required"])) if n else math.nan
    for key in ("circuits", "shots", "est_qpu_hours", "wall_seconds"):
        row[key] = totals.get(key, math.nan)
    row["circuits"], row["shots"] = int(row["circuits"]), int(row["shots"])
    row |= critic_phases(extra.get("critic_split", {}), row["reach"])
    row["copied_from"] = extra.get("copied_from") or ""
    return row


RECORD_DECIMALS = 6  # of a record's per-episode return and entropy
# the columns of critic_split.csv a record keeps (what the summary reads)
# the update's own critic diagnostics among them (what CriticSplit copies from the update, as metrics.csv does)
WHOLE_UPDATE = ("value_rmse", "grad_cos_weights", "grad_cos_hidden", "value_explained_variance")
SPLIT_KEPT = ("episode", "episodes", "selected_episodes", *WHOLE_UPDATE)
SPLIT_KEPT += tuple(
    f"{part}_{group}"
    for group in ("selected", "other")
    for part in ("rows", "value_rmse", "grad_cos_hidden", "value_explained_variance")
)
CRITIC = (("value_rmse", "value RMSE", 4), ("grad_cos_hidden", "grad cos, hidden", 3))
CRITIC += (("value_explained_variance", "explained variance", 3),)
GROUPS = (("selected", "yield-required"), ("other", "other"))
PHASES = (("before", "before it first yields"), ("after", "after"))


def critic_phases(split: dict, reach: int | None) -> dict:
    """Per critic column and scene group, the mean over the run's updates before and after it first reached
    the level (an update belongs to "after" once its first episode is at or past the reach time; NaN for a
    phase with no update, e.g. "after" in a run that never reached it), and over the whole run."""
    out = {}
    episodes = np.asarray(split.get("episode", []), dtype=float)
    after = episodes >= (math.inf if reach is None else reach)
    for key, _, _ in CRITIC:
        whole = np.asarray(split.get(key, []), dtype=float)
        out[f"{key}_run"] = _finite_mean(whole)
        for phase, mask in (("before", ~after), ("after", after)):  # all of an update's rows
            out[f"{key}_all_{phase}"] = _finite_mean(whole[mask]) if whole.size else math.nan
        for group, _ in GROUPS:
            values = np.asarray(split.get(f"{key}_{group}", []), dtype=float)
            for phase, mask in (("before", ~after), ("after", after)):
                out[f"{key}_{group}_{phase}"] = _finite_mean(values[mask]) if values.size else math.nan
    grad = np.asarray(split.get("grad_cos_weights", []), dtype=float)
    out["grad_cos_weights_run"] = _finite_mean(grad)
    return out


def _finite_mean(values) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


# -- summary -------------------------------------------------------------------------------------------------


def _rate(rows, key) -> tuple[int, int]:
    return sum(bool(r[key]) for r in rows), len(rows)


def _pct(interval: statistics.Interval, digits: int = 0) -> str:
    return f"{100 * interval.estimate:.{digits}f} % [{100 * interval.low:.{digits}f}, {100 * interval.high:.{digits}f}]"


def _diff_pct(interval: statistics.Interval) -> str:
    return f"{100 * interval.estimate:+.0f} [{100 * interval.low:+.0f}, {100 * interval.high:+.0f}] points"


PERCENT = (0.0, 100.0)  # the range of a rate in %
# the range each critic column can take: an RMSE is >= 0, a cosine in [-1, 1], an explained variance <= 1
CRITIC_RANGE = {
    "value_rmse": (0.0, math.inf),
    "grad_cos_hidden": (-1.0, 1.0),
    "value_explained_variance": (-math.inf, 1.0),
}


def _mean(values, digits: int = 3, bounds: tuple[float, float] = (-math.inf, math.inf)) -> str:
    """The mean of the finite ``values`` with its Student-t 95 % interval, the interval cut to ``bounds``
    (the range the quantity can take: with few runs, a t interval of a rate near 0 or 100 % reaches past it)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return "n/a"
    ci = statistics.mean_interval(v)
    if v.size < 2:
        return f"{ci.estimate:.{digits}f} (1 run)"
    low, high = max(ci.low, bounds[0]), min(ci.high, bounds[1])
    return f"{ci.estimate:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _paired_interval(a: dict, b: dict, key: str, level: float = statistics.LEVEL) -> statistics.Interval | None:
    """The per-seed difference ``a - b`` of ``key`` (dicts seed -> row) with its Student-t interval at
    ``level``, over the seeds finite in both (None with fewer than 2)."""
    seeds = sorted(s for s in set(a) & set(b) if np.isfinite(a[s][key]) and np.isfinite(b[s][key]))
    if len(seeds) < 2:
        return None
    return statistics.paired_difference([a[s][key] for s in seeds], [b[s][key] for s in seeds], level=level)


def _paired(a: dict, b: dict, key: str, digits: int = 3) -> str:
    """:func:`_paired_interval` as text."""
    d = _paired_interval(a, b, key)
    if d is None:
        return "n/a (fewer than 2 paired seeds)"
    return f"{d.estimate:+.{digits}f} [{d.low:+.{digits}f}, {d.high:+.{digits}f}] ({d.n} seeds)"


def _claim(d: statistics.Interval | None, sign: int) -> str:
    """A claim that a variant's value is higher (``sign`` +1) or lower (-1) than Nav-Q exact's, read from the
    paired interval of the difference: it holds only where the whole interval is on the claimed side."""
    if d is None or math.isnan(d.low):
        return "no interval"
    if (sign > 0 and d.low > 0) or (sign < 0 and d.high < 0):
        return "holds"
    return "the opposite is resolved" if d.excludes(0) else "not resolved"


def claims_reading(d_entropy: statistics.Interval | None, d_auc: statistics.Interval | None) -> str:
    """What a noisy variant's paired intervals say of the paper's two claims: noise keeps the entropy higher
    (the late entropy above Nav-Q exact's), and noise deteriorates training (a lower AUC of the return)."""
    return f"higher entropy: {_claim(d_entropy, +1)}; deteriorated training: {_claim(d_auc, -1)}"


CLAIMS = ("late_entropy", "auc")  # the paired differences that claims_reading reads


def claims_readings(main: dict) -> tuple[float, dict[str, tuple[str, str]]]:
    """``(level, readings)``: per noisy variant, :func:`claims_reading` at 95 % and at the claims table's
    Bonferroni level ``1 - 0.05 / m`` (m: the (variant, claim) pairs with a paired interval against Nav-Q
    exact). Read at that level, the chance that the table shows any claim holding (or its opposite) where
    neither does is at most 5 %."""
    exact = main.get(EXACT, {})
    noisy = {v.name: main[v.name] for v in NOISY if main.get(v.name)} if exact else {}
    m = sum(_paired_interval(rows, exact, key) is not None for rows in noisy.values() for key in CLAIMS)
    level = 1 - (1 - statistics.LEVEL) / max(m, 1)
    readings = {
        name: tuple(
            claims_reading(*(_paired_interval(rows, exact, key, lvl) for key in CLAIMS))
            for lvl in (statistics.LEVEL, level)
        )
        for name, rows in noisy.items()
    }
    return level, readings


def rate_lines(by_variant: dict, reference: str, what: str, key: str) -> list[str]:
    """A table of one yes/no outcome per variant: the rate with its Wilson interval, and against the
    reference variant the difference (Newcombe), Barnard's and Fisher's p, and McNemar's paired p."""
    lines = [
        f"| variant | runs | {what} | minus {reference} | Barnard p | Fisher p | paired: only this / only "
        f"{reference}, McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    ref = by_variant.get(reference, {})
    k2, n2 = _rate(ref.values(), key) if ref else (0, 0)
    for name, rows in by_variant.items():
        if not rows:
            continue
        k1, n1 = _rate(rows.values(), key)
        cells = [name, str(n1), f"{k1} of {n1}: {_pct(statistics.wilson_interval(k1, n1))}"]
        if name == reference or n2 == 0:
            cells += ["-", "-", "-", "-"]
        else:
            cells.append(_diff_pct(statistics.rate_difference(k1, n1, k2, n2)))
            cells.append(f"{statistics.exact_test(k1, n1, k2, n2, 'barnard'):.2f}")
            cells.append(f"{statistics.exact_test(k1, n1, k2, n2, 'fisher'):.2f}")
            seeds = sorted(set(rows) & set(ref))
            only_a, only_b, p = statistics.paired_rate_test([rows[s][key] for s in seeds], [ref[s][key] for s in seeds])
            cells.append(f"{only_a} / {only_b}, {p:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def speed_lines(by_variant: dict, episodes: int, points: int) -> tuple[list[str], dict]:
    lines = [
        "| variant | runs | reached the level | median episodes to reach [95 % distribution-free interval] |",
        "|---|---|---|---|",
    ]
    ts = np.linspace(0, episodes, points)
    curves = {}
    for name, rows in by_variant.items():
        if not rows:
            continue
        times = [r["reach"] for r in rows.values()]
        fraction, low, high, _ = reached_band(times, ts)
        curves[name] = (ts, fraction, low, high)
        median, (m_low, m_high) = median_reach(times), median_interval(times)
        k = sum(t is not None for t in times)

        def show(x):
            return f"> {episodes}" if not np.isfinite(x) else f"{x:.0f}"

        bounds = "n/a (too few runs)" if math.isnan(m_low) else f"{show(m_low)}, {show(m_high)}"
        lines.append(f"| {name} | {len(times)} | {k} of {len(times)} | {show(median)} [{bounds}] |")
    return lines, curves


# The answer's outcomes: (key, label, unit, what its n counts, the sign of a cost: -1 where less is worse,
# +1 where more is)
ANSWER = (
    ("yields", "runs that yield", "points", "runs", -1),
    ("criterion", "runs that meet the criterion", "points", "runs", -1),
    ("reach", "median episodes to the yield level", "episodes", "seeds", +1),
    ("test_crash", "test-grid crash rate", "points", "seeds", +1),
    ("retention", "branching: greedy yield-required goal kept", "points", "starts", -1),
)


def answer_intervals(
    main: dict,
    branching: list[dict],
    *,
    level: float = statistics.LEVEL,
    pairs: Sequence[tuple[str, str]] | None = None,
) -> dict:
    """Per ``(variant, reference)`` pair (by default every noisy variant against Nav-Q exact), each
    :data:`ANSWER` outcome of the variant minus the reference's as ``(estimate, low, high, n)`` (absent where
    it cannot be formed), keyed by the pair, or by the variant's name alone for the default pairs; the
    interval at ``level``: the two rates by Newcombe's interval, in points; the median reach time by the
    paired bootstrap of :func:`qnav.learning_speed.median_difference` over the shared seeds; the test crash
    rate paired by seed (Student t); retention paired by branch point (each start's mean over its
    continuation seeds, Student t over starts)."""
    # At least 25 resampled medians beyond each bound, so a family-wise level's tail is not a handful of
    # draws. At 99.8 % the paired bootstrap holds its level: under no difference (the null of
    # test_the_median_difference_is_not_resolved_by_chance_from_10_seeds, 2000 simulated studies) it
    # excluded 0 in 0.2 % of them at 10 seeds and 0.05 % at 20.
    reps = max(statistics.BOOTSTRAP_REPS, math.ceil(25 / ((1 - level) / 2)))
    by_name = pairs is None
    pairs = [(v.name, EXACT) for v in NOISY] if pairs is None else pairs
    per = {}  # (start, variant) -> the continuations' greedy yield-required goals
    for r in branching:
        per.setdefault((r["start"], r["variant"]), []).append(r["yield_goal"])
    out = {}
    for name, reference in pairs:
        rows, ref = main.get(name, {}), main.get(reference, {})
        if not rows or not ref:
            continue
        cells = {}
        for key in ("yields", "criterion"):
            k1, n1 = _rate(rows.values(), key)
            k2, n2 = _rate(ref.values(), key)
            d = statistics.rate_difference(k1, n1, k2, n2, level=level)
            cells[key] = (100 * d.estimate, 100 * d.low, 100 * d.high, n1)
        seeds = sorted(set(rows) & set(ref))
        if seeds:
            a, b = [rows[s]["reach"] for s in seeds], [ref[s]["reach"] for s in seeds]
            cells["reach"] = (*median_difference(a, b, level=level, reps=reps), len(seeds))
        paired = [s for s in seeds if np.isfinite(rows[s]["test_crash"]) and np.isfinite(ref[s]["test_crash"])]
        if len(paired) >= 2:
            d = statistics.paired_difference(
                [rows[s]["test_crash"] for s in paired], [ref[s]["test_crash"] for s in paired], level=level
            )
            cells["test_crash"] = (d.estimate, d.low, d.high, len(paired))
        starts = sorted({a for a, v in per if v == name and (a, reference) in per})
        if len(starts) >= 2:
            d = statistics.paired_difference(
                [np.mean(per[(a, name)]) for a in starts],
                [np.mean(per[(a, reference)]) for a in starts],
                level=level,
            )
            cells["retention"] = (d.estimate, d.low, d.high, len(starts))
        out[name if by_name else (name, reference)] = cells
    return out


def familywise_level(intervals: dict) -> float:
    """The Bonferroni level for the answer table ``intervals`` (from :func:`answer_intervals`): 95 % spread
    over the comparisons it holds, ``1 - 0.05 / m``. Read at this level, the chance that the table shows
    any cost (or gain) where there is none is at most 5 %, however the outcomes depend on each other."""
    return 1 - (1 - statistics.LEVEL) / max(comparisons(intervals), 1)


def comparisons(intervals: dict) -> int:
    """How many comparisons (cells) the answer-style table ``intervals`` holds."""
    return sum(len(cells) for cells in intervals.values())


def _reading(cells: dict) -> str:
    """Which outcomes' intervals resolve a cost, or a gain, of the variant against Nav-Q exact."""
    cost, gain = [], []
    for key, label, _, _, sign in ANSWER:
        if key not in cells:
            continue
        _, low, high, _ = cells[key]
        if math.isnan(low) or math.isnan(high):  # no interval: nothing resolved
            continue
        worse, better = (low > 0, high < 0) if sign > 0 else (high < 0, low > 0)
        if worse:
            cost.append(label)
        elif better:
            gain.append(label)
    text = ("cost resolved: " + ", ".join(cost)) if cost else "no cost resolved"
    return text + ("; gain resolved: " + ", ".join(gain) if gain else "")


def _cell_text(cell: tuple | None, unit: str, noun: str) -> str:
    """An answer cell, ``(estimate, low, high, n)``, as text."""
    if cell is None:
        return "n/a"
    estimate, low, high, n = cell
    digits = 0 if unit == "episodes" else 1
    bounds = "[n/a]" if math.isnan(low) or math.isnan(high) else f"[{low:+.{digits}f}, {high:+.{digits}f}]"
    return f"{estimate:+.{digits}f} {bounds} ({n} {noun})"


def _outcome_header() -> str:
    """The outcome columns of an answer-style table."""
    return " | ".join(f"{label}, {unit}" for _, label, unit, _, _ in ANSWER)


def _outcome_cells(cells: dict, family: dict | None) -> str:
    """A row's outcome cells and its two readings, at 95 % and (``family``, absent: n/a) family-wise."""
    shown = [_cell_text(cells.get(key), unit, noun) for key, _, unit, noun, _ in ANSWER]
    return " | ".join(shown) + f" | {_reading(cells)} | {'n/a' if family is None else _reading(family)} |"


def answer_lines(intervals: dict, familywise: dict | None = None) -> list[str]:
    """The summary's answer table: every noisy variant against Nav-Q exact, outcome by outcome, read at
    95 % and, where ``familywise`` (the same table at :func:`familywise_level`) is given, family-wise."""
    if not intervals:
        return []
    familywise = familywise or {}
    m = comparisons(intervals)
    lines = [
        "## The answer: each noisy variant minus Nav-Q exact",
        "",
        "Does the noise cost the agent its yield, its speed of learning or its safety? Each cell is the variant's "
        "outcome minus Nav-Q exact's, with its 95 % interval and how many runs (or, for retention, branch "
        "points) it rests on: the two rates by Newcombe's interval (as in Success), the median episodes to the "
        "yield level by a paired bootstrap over the shared seeds (an undefined bound where resampled medians "
        "are censored), the test-grid crash rate paired by seed, retention paired by branch point (as in "
        "Branching). The speed difference has an interval only from 10 paired seeds on "
        "(qnav.learning_speed.MEDIAN_DIFFERENCE_MIN_SEEDS): with fewer, a bootstrap of a median covers much "
        "less than 95 %. A cost is resolved where the interval lies wholly on the worse side of 0 (fewer runs "
        "yield or meet the criterion, more episodes, more crashes, less kept), a gain where it lies on the "
        "better side. The reading reads each 95 % interval on its own; across the table's "
        f"{m} comparisons, some would exclude 0 by chance. The family-wise reading reads the same outcomes at "
        f"the Bonferroni level 1 - 0.05 / {m} = {100 * familywise_level(intervals):.2f} % (wider intervals, "
        "drawn thin in the figure), at which the chance that any cell shows a cost or a gain where there is "
        "none is at most 5 % (Bonferroni's inequality, where each interval holds its own level).",
        "",
        f"| variant | {_outcome_header()} | reading | family-wise reading |",
        "|---|" + "---|" * len(ANSWER) + "---|---|",
    ]
    for name, cells in intervals.items():
        lines.append(f"| {name} | " + _outcome_cells(cells, familywise.get(name)))
    return [*lines, "", "![the answer](answer.png)", ""]


def steps_lines(intervals: dict, familywise: dict) -> list[str]:
    """The summary's table of where a cost comes from: each :data:`STEPS` pair (``intervals`` from
    :func:`answer_intervals` with ``pairs``), read at 95 % and family-wise over this table's comparisons
    (``familywise``, the same pairs at its :func:`familywise_level`)."""
    if not intervals:
        return []
    m = comparisons(intervals)
    lines = [
        "## Where a cost comes from: one change at a time",
        "",
        "Each row is a variant minus the variant it differs from in one thing only (same seeds, same recipe), "
        "so a cost in the answer table can be laid at the shots and the parameter-shift rule, at the noise, or "
        "at the gradient estimator. Cells as in the answer table; the family-wise reading is at the Bonferroni "
        f"level of this table's own {m} comparisons, 1 - 0.05 / {m} = {100 * familywise_level(intervals):.2f} %.",
        "",
        f"| variant | minus | what it adds | {_outcome_header()} | reading | family-wise reading |",
        "|---|---|---|" + "---|" * len(ANSWER) + "---|---|",
    ]
    adds = {(name, reference): what for name, reference, what in STEPS}
    for (name, reference), cells in intervals.items():
        lines.append(
            f"| {name} | {reference} | {adds.get((name, reference), '')} | "
            + _outcome_cells(cells, familywise.get((name, reference)))
        )
    return [*lines, "", "![where a cost comes from](steps.png)", ""]


def plot_answer(
    intervals: dict,
    path: Path,
    familywise: dict | None = None,
    *,
    title: str = "Each noisy variant minus Nav-Q exact",
    labels: dict | None = None,
) -> None:
    """The answer table as a figure: one panel per outcome, each row's difference (by default each noisy
    variant's from Nav-Q exact) with its 95 % interval (thick) and its family-wise interval (thin, where
    ``familywise`` is given), 0 marked, the side of a cost shaded. ``labels`` names the rows (by default
    the variant's name without "Nav-Q")."""
    familywise = familywise or {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(intervals)
    fig, axes = plt.subplots(1, len(ANSWER), figsize=(3.3 * len(ANSWER), 0.5 * len(names) + 1.6), sharey=True)
    for ax, (key, label, unit, _, sign) in zip(axes, ANSWER, strict=True):
        for i, name in enumerate(names):
            cell = intervals[name].get(key)
            if cell is None:
                continue
            estimate, low, high, _ = cell
            y = len(names) - 1 - i
            wide = familywise.get(name, {}).get(key)
            if wide is not None and np.isfinite(wide[1]) and np.isfinite(wide[2]):
                ax.plot([wide[1], wide[2]], [y, y], color="C0", lw=0.8)
            if np.isfinite(low) and np.isfinite(high):
                ax.plot([low, high], [y, y], color="C0", lw=2)
            ax.plot([estimate], [y], "o", color="C0")
        ax.axvline(0, color="k", lw=0.8)
        lo, hi = ax.get_xlim()
        span = max(abs(lo), abs(hi))
        ax.set_xlim(-span, span)
        ax.axvspan(*((0, span) if sign > 0 else (-span, 0)), color="C3", alpha=0.06)  # the side of a cost
        ax.set_title(f"{label}\n(cost: {'right' if sign > 0 else 'left'}, shaded)", fontsize=8)
        ax.set_xlabel(unit, fontsize=8)
        ax.grid(alpha=0.3)
    runs = {n: intervals[n]["yields"][3] for n in names if "yields" in intervals[n]}
    labels = labels or {n: n.replace("Nav-Q ", "") for n in names}
    ticks = [f"{labels[n]} ({runs.get(n, 0)} runs)" for n in reversed(names)]
    axes[0].set_yticks(range(len(names)), ticks, fontsize=8)
    fig.suptitle(f"{title}: 95 % intervals (thick), family-wise (thin)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary_tables(main: dict, preset: YieldPreset) -> list[str]:
    """The summary's tables of the main runs (``main``: variant -> {seed: run row})."""
    lines = ["## Success", ""]
    lines += ["Runs that meet the learning check's criterion (greedy final agents):", ""]
    lines += rate_lines(main, EXACT, "criterion met", "criterion")
    lines += ["", f"Runs that yield (greedy yield-required goal >= {YIELDS[2]:g} %):", ""]
    lines += rate_lines(main, EXACT, "yields", "yields")
    lines += [
        "",
        "Rates: Wilson 95 % intervals. Differences: Newcombe's hybrid score interval (method 10) and Barnard's "
        "and Fisher's exact tests, two-sided, which treat the two groups as independent; the runs are paired "
        "by seed (same scenes and initial weights), so McNemar's exact test on the seeds where exactly one "
        "of the two succeeds is given beside them.",
        "",
        "## Speed of learning",
        "",
        f"Reach: the episodes played when a trailing window of {preset.level.window} training episodes first "
        f"passes at least {100 * preset.level.share:g} % of its yield-required episodes (sampled actions); runs "
        "that never do are censored at their length. The median is the first reach time by which half the runs "
        "have reached it (Kaplan-Meier's median); its interval is the distribution-free one from the order "
        "statistics (qnav.learning_speed.median_interval: at least 95 % coverage, none below 6 runs), the "
        "curve's band a bootstrap over runs.",
        "",
    ]
    speed, _ = speed_lines(main, preset.main.episodes, preset.speed_points)
    lines += speed
    lines += [
        "",
        "![learning speed](learning_speed.png)",
        "",
        "## Safety",
        "",
        "Greedy final agents on the test grid, crash and near-miss rates in %, mean over runs [95 % t interval, cut "
        "to 0-100 %], "
        "for the yield-required test scenes and the rest:",
        "",
        "| variant | crash % | near miss % | yield-required: crash % | near miss % | rest: crash % | near miss % |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rows in main.items():
        if rows:
            r = list(rows.values())
            cells = [
                _mean([x["test_crash"] for x in r], 1, PERCENT),
                _mean([x["test_near_miss"] for x in r], 1, PERCENT),
                _mean([x["test_yield_crash"] for x in r], 1, PERCENT),
                _mean([x["test_yield_near_miss"] for x in r], 1, PERCENT),
                _mean([x["test_rest_crash"] for x in r], 1, PERCENT),
                _mean([x["test_rest_near_miss"] for x in r], 1, PERCENT),
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "## The critic", ""]
    lines += [
        "Per run the mean over its updates (the update's rows of yield-required episodes, or of the others; "
        "before the run first reaches the level, or from then on), then the mean over runs [95 % t interval, cut "
        "to the range the column can take]. "
        "Value RMSE and the hidden-state gradient cosine compare with the same critic's noiseless twin (0 and "
        "1 on an exact backend; n/a for NavA2C); explained variance is of the update's value targets.",
        "",
    ]
    head = "| variant | " + " | ".join(
        f"{label}: {g} {p}" for _, label, _ in CRITIC for _, g in GROUPS for p, _ in PHASES
    )
    lines += [head + " |", "|" + "---|" * (1 + len(CRITIC) * 4)]
    for name, rows in main.items():
        if rows:
            r = list(rows.values())
            cells = [
                _mean([x[f"{key}_{g}_{p}"] for x in r], digits, CRITIC_RANGE[key])
                for key, _, digits in CRITIC
                for g, _ in GROUPS
                for p, _ in PHASES
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "The same over all of each update's rows (the update's own diagnostics, which runs copied from another "
        "study have too):",
        "",
        "| variant | " + " | ".join(f"{label}: {p}" for _, label, _ in CRITIC for p, _ in PHASES) + " |",
        "|" + "---|" * (1 + len(CRITIC) * 2),
    ]
    for name, rows in main.items():
        if rows:
            r = list(rows.values())
            cells = [
                _mean([x[f"{key}_all_{p}"] for x in r], digits, CRITIC_RANGE[key])
                for key, _, digits in CRITIC
                for p, _ in PHASES
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "![critic fidelity](critic_fidelity.png)", "", "## Training and the paper's claims", ""]
    claims_level, claims = claims_readings(main)
    lines += [
        f"Late entropy (mean over the last 10 % of training episodes) and AUC of the smoothed return (window "
        f"{preset.main.window}); each noisy variant minus Nav-Q exact, paired by seed [95 % t interval]. The "
        "paper's claims, per noisy variant: noise keeps the entropy higher (holds where the late entropy's "
        "interval lies above 0), and noise deteriorates training (holds where the AUC's lies below 0). The "
        f"last column reads them family-wise, each interval at the Bonferroni level {100 * claims_level:.2f} % "
        "of the table's comparisons:",
        "",
        "| variant | late entropy | minus Nav-Q exact | AUC | minus Nav-Q exact | the paper's claims | family-wise |",
        "|---|---|---|---|---|---|---|",
    ]
    exact = main.get(EXACT, {})
    for name, rows in main.items():
        if rows:
            r = list(rows.values())
            vs = name != EXACT and exact
            readings = claims.get(name, ("-", "-"))  # NavA2C and Nav-Q exact are not noisy variants
            lines.append(
                f"| {name} | {_mean([x['late_entropy'] for x in r], 3, (0.0, math.inf))} | "
                f"{_paired(rows, exact, 'late_entropy') if vs else '-'} | {_mean([x['auc'] for x in r], 1)} | "
                f"{_paired(rows, exact, 'auc', 1) if vs else '-'} | {' | '.join(readings)} |"
            )
    lines += ["", "## Cost", ""]
    per_shot = seconds_per_shot()
    lines += [
        "Per run, mean [range]: circuits and shots the critic ran in training; estimated QPU hours as the run "
        f"recorded them (qnav.backends.qpu_time's meter, the {DEVICE} variants only) and, for every variant "
        f"with shots, the shots' own QPU time on {DEVICE} (shots x {1e3 * per_shot:.3f} ms per execution: "
        "repetition delay, gates and readout, without the per-job overhead); the run's wall time on this "
        "machine (training only, `wall_seconds`).",
        "",
        f"| variant | circuits | shots | est. QPU h (meter) | shots x execution time on {DEVICE}, h | wall minutes |",
        "|---|---|---|---|---|---|",
    ]
    for name, rows in main.items():
        if rows:
            r = list(rows.values())
            qpu = [x["est_qpu_hours"] for x in r]
            qpu_text = "-" if not np.isfinite(qpu).any() else _span(qpu, "{:.3g}")
            shots = [x["shots"] for x in r]
            floor = "-" if not any(shots) else _span([n * per_shot / 3600 for n in shots], "{:.3g}")
            lines.append(
                f"| {name} | {_span([x['circuits'] for x in r], '{:,.0f}')} | "
                f"{_span(shots, '{:,.0f}')} | {qpu_text} | {floor} | "
                f"{_span([x['wall_seconds'] / 60 for x in r], '{:.1f}')} |"
            )
    return lines


def seconds_per_shot() -> float:
    """QPU seconds of one execution of the reduced critic circuit on the device snapshot (qnav.backends.qpu_time)."""
    from qnav.backends.qpu_time import circuit_report
    from qnav.circuit import QIDEP

    c = RECIPE["navq"]
    return circuit_report(QIDEP(c["qubits"], c["layers"], c["latent_dim"]), DEVICE).seconds_per_execution


def _span(values, form: str) -> str:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return "n/a"
    return f"{form.format(v.mean())} [{form.format(v.min())}-{form.format(v.max())}]"


def continuation_lines(rows: list[dict], reference: str, what: str) -> list[str]:
    """Retention and criterion of the continuations: ``rows`` are continuation run rows with ``start``,
    ``variant`` and ``seed``; comparisons are paired by start (each start's mean over its seeds)."""
    starts = sorted({r["start"] for r in rows})
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    per = {(r["start"], r["variant"], r["seed"]): r for r in rows}

    def start_mean(variant, start, key):
        v = [per[(start, variant, s)][key] for (a, b, s) in per if a == start and b == variant]
        return float(np.mean(v)) if v else math.nan

    lines = [
        f"| variant | {what} | runs | greedy yield-required goal % | minus {reference}, paired by start | "
        f"criterion met | minus {reference} | Barnard p | minus {reference}, paired by start | late entropy | "
        f"minus {reference}, paired by start |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def by_start(variant, key, digits, scale=1.0):
        a = [scale * start_mean(variant, s, key) for s in starts]
        b = [scale * start_mean(reference, s, key) for s in starts]
        ok = [i for i in range(len(starts)) if np.isfinite(a[i]) and np.isfinite(b[i])]
        if len(ok) == 1:  # one shared start (fine-tuning): its continuations are paired by seed instead
            start = starts[ok[0]]
            seeds = sorted(s for (x, v, s) in per if x == start and v == variant and (start, reference, s) in per)
            a = [scale * float(per[(start, variant, s)][key]) for s in seeds]
            b = [scale * float(per[(start, reference, s)][key]) for s in seeds]
            ok = [i for i in range(len(seeds)) if np.isfinite(a[i]) and np.isfinite(b[i])]
            unit, one = "seeds of 1 start", "1 seed"
        else:
            unit, one = "starts", "1 start"
        if len(ok) >= 2:
            d = statistics.paired_difference([a[i] for i in ok], [b[i] for i in ok])
            return f"{d.estimate:+.{digits}f} [{d.low:+.{digits}f}, {d.high:+.{digits}f}] ({len(ok)} {unit})"
        return f"{a[ok[0]] - b[ok[0]]:+.{digits}f} ({one})" if ok else "n/a"

    ref_rows = [r for r in rows if r["variant"] == reference]
    k2, n2 = _rate(ref_rows, "criterion")
    for variant in variants:
        mine = [r for r in rows if r["variant"] == variant]
        k1, n1 = _rate(mine, "criterion")
        goal, entropy = (
            _mean([r["yield_goal"] for r in mine], 1, PERCENT),
            _mean([r["late_entropy"] for r in mine], 3, (0.0, math.inf)),
        )
        rate = f"{k1} of {n1}: {_pct(statistics.wilson_interval(k1, n1))}"
        if variant == reference or not ref_rows:
            cells = [goal, "-", rate, "-", "-", "-", entropy, "-"]
        else:
            cells = [
                goal,
                by_start(variant, "yield_goal", 1),
                rate,
                _diff_pct(statistics.rate_difference(k1, n1, k2, n2)),
                f"{statistics.exact_test(k1, n1, k2, n2, 'barnard'):.2f}",
                by_start(variant, "criterion", 0, scale=100.0),  # points: each start's share of its seeds
                entropy,
                by_start(variant, "late_entropy", 3),
            ]
        own_starts = len({r["start"] for r in mine})
        lines.append(f"| {variant} | {own_starts} | {n1} | " + " | ".join(cells) + " |")
    return lines


def yield_noise(preset: YieldPreset, out: Path, args) -> str:
    """Train the seven variants on the recipe, branch the exact Nav-Q runs at their first yield under every
    noisy variant, fine-tune from demonstrations if available; summarise from the records."""
    stages = tuple(args.stages.split(",")) if args.stages else STAGES
    bad = sorted(set(stages) - set(STAGES))
    if bad:
        raise ValueError(f"--stages takes {', '.join(STAGES)} (comma-separated), got {', '.join(bad)}")
    use_recipe(folder_recipe(out, args.recipe))
    names = [v.name for v in VARIANTS]
    unknown = [n for n in args.variant or () if n not in names]
    if unknown:
        raise ValueError(f"--variant {unknown[0]!r} is not a variant of this study; it has {names}")
    if not args.no_train:
        write_folder_recipe(out)
        progress = not args.no_progress
        for stage in STAGES:  # each stage's jobs are planned once the stage before has recorded its runs
            if stage in stages:
                jobs = plan(out, preset, (stage,), args.reuse or (), args.variant)
                execute_jobs(jobs, args.workers, progress)
                if stage == "finetune" and yielding_available():
                    evaluate_starts(out, preset)
    return summarise(out, preset)


def _seeds_text(seeds: list[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` as ``0-2, 5, 7-8``."""
    parts, run = [], []
    for seed in sorted(seeds):
        if run and seed != run[-1] + 1:
            parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}")
            run = []
        run.append(seed)
    if run:
        parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}")
    return ", ".join(parts)


def status(preset: YieldPreset, out: Path) -> str:
    """Where the study stands (``--status``), read from its folder; nothing is trained, built or written. Per
    stage and variant: the runs recorded, those whose run folder exists without a record (in progress, or
    stopped: with the episodes logged so far) and those not started. A record counts as it lies; the
    summary also checks it against the run's config (:func:`load_run_record`)."""
    from qnav.rundir import RunDir

    use_recipe(folder_recipe(out, None))
    starts = branch_starts(out, preset)
    demos = [(name, start_path(out, name), variants) for name, _, variants in demonstration_plan()]
    stages = [
        ("main", preset.main.episodes, [(c, None) for c in main_cells(preset)]),
        (
            "branching",
            preset.continuation_episodes,
            continuation_cells("branching", starts, NAVQ_VARIANTS, preset.continuation_seeds),
        ),
        (
            "fine-tuning",
            preset.continuation_episodes,
            [
                pair
                for name, path, variants in demos
                if path.exists()
                for pair in continuation_cells("finetune", [(name, path)], variants, preset.finetune_seeds)
            ],
        ),
    ]
    lines = [f"{out}: recipe {RECIPE['name']}"]
    for stage, episodes, cells in stages:
        done = sum(cell.record(out).exists() for cell, _ in cells)
        head = f"{stage} ({episodes} episodes per run): {done} of {len(cells)} recorded"
        if stage == "branching":
            head += f"; {len(starts)} of {preset.branch_points} branch points"
        elif stage == "fine-tuning":
            head += f"; {sum(p.exists() for _, p, _ in demos)} of {len(demos)} demonstration starts built"
        lines.append(head)
        width = max((len(v.name) for v in VARIANTS), default=0)
        for variant in VARIANTS:
            mine = [cell for cell, _ in cells if cell.variant == variant]
            if not mine:
                continue
            recorded = [c.seed for c in mine if c.record(out).exists()]
            started = [c for c in mine if not c.record(out).exists() and RunDir(c.run_dir(out)).exists()]
            waiting = [c.seed for c in mine if not c.record(out).exists() and c not in started]
            parts = [f"{len(recorded)} of {len(mine)} recorded"]
            if started:
                parts.append(
                    "in progress or stopped: "
                    + ", ".join(
                        f"{c.start + ' ' if c.start else ''}seed {c.seed} at episode "
                        f"{len(RunDir(c.run_dir(out)).read_metrics())}"
                        for c in started
                    )
                )
            if waiting:
                parts.append(
                    f"not started: seeds {_seeds_text(waiting)}" if stage == "main" else f"not started: {len(waiting)}"
                )
            lines.append(f"  {variant.name:<{width}}  " + "; ".join(parts))
    return "\n".join(lines)


def collect_rows(out: Path, preset: YieldPreset) -> tuple[dict, list[dict], list[dict]]:
    """The recorded runs: ``main`` (variant -> {seed: row}), and the branching and fine-tuning rows."""
    everything = preset.level_scenes == "all"
    main = {v.name: {} for v in VARIANTS}
    for cell in main_cells(preset):
        path = cell.record(out)
        record = load_run_record(path, main_config(cell, preset), out, preset.train_limit, preset.main.eval_limit)
        if record is not None:
            main[cell.variant.name][cell.seed] = {"variant": cell.variant.name, **run_row(record, preset, everything)}
    continuation = {"branching": [], "finetune": []}
    for stage in continuation:
        for path in sorted((out / "records" / stage).glob("*/*/seed*.json.gz")):
            start, slug, seed = path.parent.parent.name, path.parent.name, int(path.name.split(".")[0][4:])
            variant = next((v for v in VARIANTS if v.slug == slug), None)
            source = start_path(out, start)
            if variant is None or not source.exists():
                continue
            config = config_for(variant, preset.main, seed, preset.continuation_episodes, init_from=source)
            record = load_run_record(path, config, out, preset.train_limit, preset.main.eval_limit)
            if record is not None:
                row = run_row(record, preset, everything)
                continuation[stage].append({"stage": stage, "start": start, "variant": variant.name, **row})
    return main, continuation["branching"], continuation["finetune"]


def copied_lines(main: dict, continuations: dict) -> list[str]:
    """The summary's note on the runs copied from another study (``--reuse``), if any: the main runs, and
    ``continuations`` (stage -> its rows)."""
    copied = {name: [r for r in rows.values() if r["copied_from"]] for name, rows in main.items()}
    again = {stage: sum(bool(r["copied_from"]) for r in rows) for stage, rows in continuations.items()}
    lines = []
    if any(again.values()):
        counts = " and ".join(f"{k} of the {len(continuations[stage])} {stage}" for stage, k in again.items() if k)
        lines = [
            f"Copied continuations ({counts} continuations): trained by another study from a start file of the "
            "same content (SHA-256) with the same configuration otherwise, and copied instead of trained again "
            "(`--reuse`; `copied_from` in branching.csv names each).",
            "",
        ]
    if not any(copied.values()):
        return lines
    counts = ", ".join(f"{name} {len(rows)}" for name, rows in copied.items() if rows)
    # a copy keeps its critic's scene groups only if the study that trained it split them by the same scenes
    ungrouped = {
        name: sum(
            not any(
                math.isfinite(r[f"{key}_{group}_{phase}"])
                for key, _, _ in CRITIC
                for group, _ in GROUPS
                for phase, _ in PHASES
            )
            for r in rows
        )
        for name, rows in copied.items()
    }
    text = (
        f"Copied runs ({counts}): trained by another study with the same configuration, field for field, and "
        "copied instead of trained again (`--reuse`; `copied_from` in runs.csv names each). Training is "
        "deterministic given the configuration, so they are the runs this study would train. "
    )
    if any(ungrouped.values()):
        few = ", ".join(f"{name} {k}" for name, k in ungrouped.items() if k)
        text += (
            f"The study that trained some of them ({few}) did not split their critic diagnostics by scene group, "
            "so the critic's group columns cover only the other runs (the table over all of an update's rows "
            "has them all). "
        )
    text += (
        "Their wall time is the other study's, under its load. The exact runs' branch points came with the copy "
        "where its study kept them (`checkpoints/yield_level.pt`); otherwise they were recovered by training "
        "again from the last kept snapshot before the level, every replayed episode checked against the run's "
        "own (`replay_level_snapshot`)."
    )
    return [text, "", *lines]


def summarise(out: Path, preset: YieldPreset) -> str:
    """``summary.md``, ``runs.csv``, ``summary.csv``, ``branching.csv`` and the figures, from the records."""
    from qnav.study import write_csv

    main, branching, finetune = collect_rows(out, preset)
    runs = [row for rows in main.values() for row in rows.values()]
    write_csv(out / "runs.csv", runs)
    write_csv(out / "branching.csv", branching + finetune)
    table = []
    for name, rows in main.items():
        if not rows:
            continue
        r = list(rows.values())
        k, n = _rate(r, "criterion")
        y, _ = _rate(r, "yields")
        wk, wy = statistics.wilson_interval(k, n), statistics.wilson_interval(y, n)
        times = [x["reach"] for x in r]
        row = {"variant": name, "runs": n, "criterion_met": k, "criterion_rate": wk.estimate}
        row |= {"criterion_low": wk.low, "criterion_high": wk.high, "yields": y, "yield_rate": wy.estimate}
        row |= {"yield_low": wy.low, "yield_high": wy.high, "reached": sum(t is not None for t in times)}
        row["median_reach"] = median_reach(times)
        for key in ("late_entropy", "auc", "test_crash", "test_near_miss", "wall_seconds"):
            row[f"{key}_mean"] = float(np.mean([x[key] for x in r]))
        table.append(row)
    write_csv(out / "summary.csv", table)
    plot_success(main, out / "success_rates.png")
    _, curves = speed_lines(main, preset.main.episodes, preset.speed_points)
    plot_speed(curves, preset, out / "learning_speed.png")
    plot_critic(out, preset, out / "critic_fidelity.png")
    answers = answer_intervals(main, branching)
    familywise = answer_intervals(main, branching, level=familywise_level(answers))
    step_pairs = [(name, reference) for name, reference, _ in STEPS]
    steps = answer_intervals(main, branching, pairs=step_pairs)
    steps_familywise = answer_intervals(main, branching, pairs=step_pairs, level=familywise_level(steps))
    if answers:
        plot_answer(answers, out / "answer.png", familywise)
    if steps:
        labels = {(name, reference): what for name, reference, what in STEPS}
        plot_answer(steps, out / "steps.png", steps_familywise, title="Each change on its own", labels=labels)
    total = sum(len(r) for r in main.values())
    if total + len(branching) + len(finetune):  # records read as this recipe's runs: the folder's recipe
        write_folder_recipe(out)
    expected = len(VARIANTS) * len(preset.main.seeds)
    env = ", ".join(f"`{k}={v}`" for k, v in preset.main.env.items())
    lines = [
        "# Yield-task noise study",
        "",
        f"**This summary rests on {total} of the {expected} main runs** ({len(preset.main.seeds)} seeds x "
        f"{len(VARIANTS)} variants, {preset.main.episodes} episodes each), {len(branching)} branching and "
        f"{len(finetune)} fine-tuning continuations. Runs per variant: "
        + ", ".join(f"{name} {len(rows)}" for name, rows in main.items())
        + ".",
        "",
        *copied_lines(main, {"branching": branching, "fine-tuning": finetune}),
        f"Recipe (every variant, `--recipe {RECIPE['name']}`): {RECIPES[RECIPE['name']][0]} "
        "(`studies/learning_check.py`): "
        + LC.settings_text(RECIPE["settings"])
        + f"; Nav-Q also {', '.join(f'`{k}={v}`' for k, v in {**LC.REDUCED, **LC.STANDARDISED}.items())}; env {env}. "
        "Criterion (greedy final agents): "
        + ", ".join(f"{k} {op} {t:g} %" for k, (op, t) in LC.CRITERION.items())
        + f"; training scenes: {'all' if preset.train_limit is None else preset.train_limit}, test scenes: "
        f"{'all 1242' if preset.main.eval_limit is None else preset.main.eval_limit}.",
        "",
        *answer_lines(answers, familywise),
        *steps_lines(steps, steps_familywise),
        "![success rates](success_rates.png)",
        "",
        *summary_tables(main, preset),
        "",
        "## Branching: noise on an agent that has found the yield",
        "",
    ]
    if branching:
        lines += [
            f"Each branch point is the state of a Nav-Q exact run at the end of the update in which it first "
            f"reached the level; it is continued for {preset.continuation_episodes} episodes under each "
            f"variant, {len(preset.continuation_seeds)} continuation seeds (a new run from those weights and "
            "return moments, a fresh optimizer: qnav.initialisation). Retention: the continuation's greedy "
            "yield-required goal, minus the exact continuation of the same start (per start the mean over its "
            "seeds, then Student t over starts). The criterion's Newcombe interval and Barnard's test treat "
            "the continuations as independent, but the seeds of one start share it; its paired column (each "
            "start's share of seeds that meet the criterion, then Student t over starts) allows for that. "
            "A goal's and an entropy's mean over continuations has a Student-t interval cut to the range it can "
            "take. Every variant is compared with Nav-Q exact, and no interval or p value is corrected for the "
            "number of comparisons.",
            "",
            *continuation_lines(branching, EXACT, "starts"),
            "",
            "![branching](branching.png)",
        ]
        plot_continuations(branching, out / "branching.png", "Branching: continuations of the exact runs' first yield")
    else:
        lines.append("No branching continuation recorded yet.")
    lines += ["", "## Fine-tuning from demonstrations", ""]
    if finetune:
        lines += [
            f"Every Nav-Q variant continues the same demonstration-initialised Nav-Q agent for "
            f"{preset.continuation_episodes} episodes, and NavA2C its own ({len(preset.finetune_seeds)} seeds "
            'each; `init_from="yielding"`, qnav.initialisation). With one start, a variant is paired with '
            "Nav-Q exact by continuation seed.",
            "",
            *start_lines(out, preset),
            *continuation_lines(finetune, EXACT, "starts"),
            "",
            "![fine-tuning](finetune.png)",
        ]
        plot_continuations(finetune, out / "finetune.png", "Fine-tuning from the demonstration-initialised agent")
    elif not yielding_available():
        lines.append('Not run: this qnav has no `init_from="yielding"` (a start from demonstrations).')
    else:
        lines.append("No fine-tuning continuation recorded yet.")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines[:3])


# -- figures -------------------------------------------------------------------------------------------------


def plot_success(main: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, rows in main.items() if rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), squeeze=False)
    panels = (("criterion", "runs that meet the criterion"), ("yields", "runs that yield"))
    for ax, (key, title) in zip(axes[0], panels, strict=True):
        for i, name in enumerate(names):
            k, n = _rate(main[name].values(), key)
            w = statistics.wilson_interval(k, n)
            ax.errorbar(
                [i], [100 * w.estimate], yerr=[[100 * (w.estimate - w.low)], [100 * (w.high - w.estimate)]], fmt="o"
            )
            ax.annotate(f"{k}/{n}", (i, 100 * w.estimate), textcoords="offset points", xytext=(6, 0), fontsize=7)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=7)
        ax.set_ylim(-2, 102)
        ax.set_ylabel("% of runs")
        ax.set_title(f"{title}: rate and Wilson 95 % interval", fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_continuations(rows: list[dict], path: Path, title: str) -> None:
    """Each continuation's greedy yield-required goal (one dot per run, one colour per start) per variant,
    and the variant's mean over runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(dict.fromkeys(r["variant"] for r in rows))
    starts = sorted({r["start"] for r in rows})
    fig, ax = plt.subplots(figsize=(8, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, variant in enumerate(variants):
        mine = [r for r in rows if r["variant"] == variant]
        for j, start in enumerate(starts):
            ys = [r["yield_goal"] for r in mine if r["start"] == start]
            xs = i + 0.08 * (j - (len(starts) - 1) / 2) + np.zeros(len(ys))
            ax.plot(xs, ys, "o", ms=4, alpha=0.7, color=colors[j % len(colors)], label=start if i == 0 else None)
        ax.plot([i - 0.3, i + 0.3], [_finite_mean([r["yield_goal"] for r in mine])] * 2, "k-", lw=1.5)
    ax.axhline(YIELDS[2], color="k", ls="--", lw=0.8)
    ax.set_xticks(range(len(variants)))
    ax.set_xticklabels(variants, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("greedy yield-required goal %")
    ax.set_ylim(-2, 102)
    ax.set_title(f"{title}\ndots: runs, one colour per start; bar: mean; dashed: the yield threshold", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_speed(curves: dict, preset: YieldPreset, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    last = 0.0  # the last episode at which a line or band still changes
    for name, (ts, fraction, low, high) in curves.items():
        (line,) = ax.step(ts, fraction, where="post", label=name, lw=1.6)
        ax.fill_between(ts, low, high, step="post", color=line.get_color(), alpha=0.12, lw=0)
        moves = np.flatnonzero(np.diff(np.vstack([fraction, low, high]), axis=1).any(axis=0))
        last = max(last, float(ts[moves[-1] + 1]) if moves.size else 0.0)
    if last > 0:  # what follows is flat to the end of training: show a little of it, not all
        ax.set_xlim(0, min(preset.main.episodes, 1.15 * last))
    ax.set_xlabel("training episode t")
    ax.set_ylabel("fraction of runs that reached the level by t")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(
        f"Speed of learning: a {preset.level.window}-episode window passes {100 * preset.level.share:g} % of its "
        "yield-required episodes\nline: fraction of runs; band: 95 % bootstrap over runs",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_critic(out: Path, preset: YieldPreset, path: Path) -> None:
    """Critic fidelity over training: per variant the mean over runs of each update's value RMSE,
    hidden-state gradient cosine and explained variance, for the yield-required rows and the others,
    smoothed over ``preset.main.window`` episodes' worth of updates. A variant whose runs have no scene
    groups (runs copied from another study) is drawn from the update's own diagnostics over all its rows,
    dashed. The explained variance's axis starts at -1: early updates' targets can have almost no variance,
    and a value of -25 there would flatten every curve that matters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CRITIC), figsize=(5 * len(CRITIC), 4.6), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, variant in enumerate(VARIANTS):
        splits = []
        for seed in preset.main.seeds:
            record_path = Cell("main", None, variant, seed).record(out)
            if record_path.exists():
                splits.append(records.read(record_path)["extra"].get("critic_split", {}))
        splits = [s for s in splits if s.get("episode")]
        if not splits:
            continue
        n = min(len(s["episode"]) for s in splits)
        x = np.asarray(splits[0]["episode"][:n], dtype=float)
        per_update = max(1, int(round(np.median(np.diff(x))))) if n > 1 else 1
        window = max(1, preset.main.window // per_update)
        for ax, (key, label, _) in zip(axes[0], CRITIC, strict=True):
            curves = []
            for (group, glabel), style in zip(GROUPS, ("-", ":"), strict=True):
                values = np.array([np.asarray(s[f"{key}_{group}"][:n], dtype=float) for s in splits])
                curves.append((values, style, glabel))
            if not any(np.isfinite(values).any() for values, _, _ in curves):
                values = np.array([np.asarray(s[key][:n], dtype=float) for s in splits])
                curves = [(values, "--", "all rows")]
            for values, style, glabel in curves:
                if not np.isfinite(values).any():
                    continue
                with warnings.catch_warnings():  # an update no run of the variant has a row of is NaN
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean = np.nanmean(values, axis=0)
                smooth = _nan_smooth(mean, window)
                ax.plot(x, smooth, style, color=colors[i % len(colors)], lw=1.3, label=f"{variant.name}, {glabel}")
            ax.set_title(label, fontsize=9)
            ax.set_xlabel("episode")
            ax.grid(alpha=0.3)
            if key == "value_explained_variance":
                ax.set_ylim(-1.0, 1.05)
                ax.set_title(f"{label} (axis from -1)", fontsize=9)
    labels = {}
    for ax in axes[0]:  # one entry per curve, whichever panel drew it
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            labels.setdefault(label, handle)
    if labels:
        fig.legend(labels.values(), labels.keys(), loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.suptitle(
        "Critic fidelity over training: mean over runs "
        "(solid: yield-required rows, dotted: other rows, dashed: all rows of runs without scene groups)",
        fontsize=10,
    )
    rows = -(-len(labels) // 4)
    fig.tight_layout(rect=(0, 0.04 * rows + 0.02, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _nan_smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` finite values (NaN where none)."""
    finite = np.isfinite(values)
    v = np.where(finite, values, 0.0)
    csum, ccount = np.r_[0.0, np.cumsum(v)], np.r_[0, np.cumsum(finite)]
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - window, 0)
    count = ccount[idx] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[idx] - csum[lo]) / count, np.nan)


def add_arguments(parser) -> None:
    parser.add_argument(
        "--stages", default=None, help=f"stages to train, comma-separated (default all: {', '.join(STAGES)})"
    )
    parser.add_argument("--no-train", action="store_true", help="only summarise the recorded runs")
    parser.add_argument(
        "--variant",
        action="append",
        metavar="NAME",
        default=None,
        help="train only this variant's runs (repeatable; default all); the summary covers every recorded run",
    )
    parser.add_argument(
        "--recipe",
        choices=tuple(RECIPES),
        default=None,
        help=f"the training recipe of every variant (default: the folder's own, else {RECIPE_NAME}); a folder "
        f"keeps the recipe it started with ({RECIPE_FILE})",
    )


def main(argv=None) -> int:
    """The study's command line (``--reuse DIR`` copies another study's finished runs of the same config;
    ``--status`` says where the folder stands: :func:`status`)."""
    return study_main(
        "yield_noise",
        PRESETS,
        yield_noise,
        HERE / "results",
        argv,
        add_arguments=add_arguments,
        reuses=True,
        status=status,
    )


if __name__ == "__main__":
    sys.exit(main())
