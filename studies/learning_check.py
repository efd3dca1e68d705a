"""Learning check: do NavA2C and the reduced Nav-Q learn to yield to the pedestrian, and how often?

Trains NavA2C, Nav-Q (2 qubits, 1 layer, latent 6, exact backend) and the paper's noisy Nav-Q
(parameter-shift, depolarizing p1 0.001 / p2 0.01, gate error 0.01, 1000 shots) on the same seeds, both
Nav-Q variants with the critic's input standardised (``critic_input_norm="batch"``), then evaluates
every FINAL agent greedily (the most likely action):

- on all training scenes (615 by default), split into the yield-required scenes (those where a
  cruise at 50 km/h collides, ``qnav.envs.yield_required``) and the rest;
- on an even spread of the authors' test grid (``eval_limit`` scenes; all 1242 for ``paper``).

Criterion (per model and seed): training scenes goal >= 97 % and collisions <= 3 %, yield-required
training scenes goal >= 60 %, test crashes <= 10 % (the cruise: 22 %). Both scripted drivers (cruise
and yielding, ``qnav.envs.scripted``) are evaluated on the same scenes as reference rows. Each variant's
criterion rate over its seeds comes with its Wilson 95 % interval.

Presets (``--preset``): ``smoke`` (tests), ``quick`` and ``paper`` (the three models on the learning
check's recipe, :data:`VARIANTS`); ``candidates`` (NavA2C, 10 seeds, one variant per candidate recipe:
PPO, PPO + shaping, A2C + shaping, :data:`CANDIDATES`); ``screen`` (the candidates' first 3000 episodes
on 10 seeds, in the same run folders, so ``candidates`` continues them; the screen's results go to
``screen/`` in that folder); ``rate`` (the chosen recipe
on 20 seeds, NavA2C and Nav-Q) and ``rate-noisy`` (the noisy Nav-Q on the same seeds); ``finetune``
(``--init-from yielding``: behaviour cloning on the scripted yielding driver, then 2000 episodes of A2C
or PPO; the pretrained agent, ``checkpoints/episode_000000.pt``, is evaluated beside the final one);
``annealed`` (PPO with its learning rate annealed to 0 over the last fifth, :data:`ANNEALED`, 10 NavA2C seeds,
each run a fork of the ``candidates`` PPO run of its seed at episode 8008, where the schedules part, :data:`FORKS`).
Runs are trained seed by seed (every variant's seed 0 first), so a study cut short holds whole seeds;
``--summary-only`` summarises the finished runs without training the others.

Outputs in the study folder: ``summary.md``; ``summary.csv`` (one row per run: ``model, algo, seed,
episodes, train_goal, train_collision, yield_goal, yield_collision, test_goal, test_crash,
test_near_miss, ttg_s``, percentages and seconds, plus ``criterion``); ``variants.csv`` (the shared
study table: training curves aggregated per variant); ``runs.csv``; the figures; and
``agents/<model>-seed<k>/`` with ``config.json`` and ``final.pt`` (the trained weights without the
optimizer state; the first 3 seeds of each variant), which ``qnav eval DIR`` evaluates.

    python studies/learning_check.py --preset {smoke,quick,paper,candidates,screen,rate,rate-noisy,finetune,annealed}
        [--seeds N] [--workers N] [--summary-only] [--variant NAME ...] [--out DIR]
"""

from __future__ import annotations

import csv
import dataclasses
import sys
from pathlib import Path

import numpy as np

from qnav.study import (
    REDUCED,
    Preset,
    StudyResult,
    Variant,
    collect,
    execute,
    plot_curves,
    run_dir_for,
    run_is_finished,
    study_config,
    study_main,
    write_csv,
)

# The training settings under test, on top of TrainConfig's defaults (every variant alike): decisions
# every 0.5 s with 10 km/h speed steps (the scripted yielding driver passes all 615 training scenes
# there, against 95.6 % at 0.2 s / 5 km/h), the pedestrian-speed channel, failure replay, 16 envs per
# update and a constant entropy bonus (docs/learning-check.md#round-2). The third round's
# prioritized level replay and feature-reading actor (`scene_sampling="plr"`, `actor_input=
# "hidden+features"`) did no better there (1 of 3 NavA2C seeds, Nav-Q seed 0 not), so these stay.
#
# the env settings under test, in the presets (the scripted reference rows play the preset's env)
ENV = {"policy_frequency": 2, "max_steps": 50, "speed_step_kmh": 10.0, "ped_speed_channel": True}
# The discount per decision that keeps the paper's discount per second: 0.99 per 0.05 s step (the paper's
# and authors' gamma, TrainConfig's default) is 0.99 ** 10 = 0.904 per 0.5 s decision. With 0.99 per
# decision, waiting at the start cost so little that greedy agents stood still (docs/learning-check.md#round-6).
PAPER_GAMMA_PER_DECISION = 0.99 ** (20 / ENV["policy_frequency"])
TRAINING: dict = {
    "num_envs": 16,
    "scene_sampling": "failures",
    "failure_fraction": 0.5,
    "entropy_coef": 0.005,
    "entropy_coef_final": 0.005,
    "gamma": PAPER_GAMMA_PER_DECISION,
}
NOISY = {"diff_method": "parameter-shift", "backend": "depolarizing", "p1": 0.001, "p2": 0.01}
NOISY |= {"gate_error": 0.01, "shots": 1000}
# The quantum critic reads its input standardised per dimension (BatchNorm statistics): without it every
# Nav-Q critic stayed a constant (explained variance <= 0.08; the atan-encoded LSTM state moved <Z> by about
# 0.02), with it every seed's critic learnt (docs/learning-check.md#round-3). NavA2C's classical
# critic already starts with a LayerNorm.
STANDARDISED = {"critic_input_norm": "batch"}
NAVA2C = {"model": "nava2c", "latent_dim": 6}
NAVQ = {"model": "navq", **REDUCED, **STANDARDISED}


def models(recipe: dict, suffix: str = "", noisy: bool = True) -> list[Variant]:
    """NavA2C, Nav-Q and (``noisy``) the noisy Nav-Q on ``recipe``; ``suffix`` ends their names."""
    out = [Variant(f"NavA2C{suffix}", {**NAVA2C, **recipe}), Variant(f"Nav-Q{suffix}", {**NAVQ, **recipe})]
    return out + ([Variant(f"Nav-Q noisy{suffix}", {**NAVQ, **NOISY, **recipe})] if noisy else [])


VARIANTS = models(TRAINING)  # the learning check's recipe (quick, paper; the yield-noise study follows it)

# The candidate recipes (issue 31), each on TRAINING's env, replay, envs per update and discount.
# PPO: CleanRL's ppo.py defaults where they apply (4 epochs, 4 minibatches, clip 0.2, GAE lambda 0.95,
# grad-norm clip 0.5, minibatch advantage normalisation) and lr 3e-4 (CleanRL 2.5e-4, HighwayEnv's SB3
# script 5e-4); the entropy bonus stays TRAINING's 0.005, constant. A2C + shaping takes GAE too: with
# Monte Carlo advantages the shaping only adds the baseline -Phi(s) (qnav.shaping), so it cannot change
# the expected gradient; A2C with GAE alone met the criterion on 0 of 3 NavA2C seeds (seventh round).
PPO = {"algo": "ppo", "gae_lambda": 0.95, "lr": 3e-4, "ppo_epochs": 4, "ppo_minibatches": 4, "clip_range": 0.2}
PPO["max_grad_norm"] = 0.5
SHAPING = {"shaping": "ttc"}
CANDIDATES = {
    "PPO": {**TRAINING, **PPO},
    "PPO + shaping": {**TRAINING, **PPO, **SHAPING},
    "A2C + shaping": {**TRAINING, "gae_lambda": 0.95, **SHAPING},
}
CANDIDATE_VARIANTS = [Variant(f"NavA2C {name}", {**NAVA2C, **recipe}) for name, recipe in CANDIDATES.items()]
# The annealed recipe (eleventh round): PPO with its learning rate constant to episode 0.801 * 9999 = 8009, then
# linear to 0 at the last (CleanRL's --anneal-lr, over the last fifth): the PPO candidates' greedy agents swung
# across the criterion's bounds between snapshots 500 episodes apart (docs/learning-check.md#eleventh-round).
# Its runs start as forks of the PPO candidates' runs at their episode-8008 snapshots (RunDir.fork): every episode
# before has the same learning rate, so each continued fork is the candidate run as this schedule goes on.
ANNEALED = {**CANDIDATES["PPO"], "lr_final": 0.0, "lr_decay_start": 0.801}
ANNEALED_VARIANTS = [Variant("NavA2C PPO annealed", {**NAVA2C, **ANNEALED})]
# preset: (the preset whose runs it forks, the variant there, the episode of the snapshot forked); the source runs
# are that preset's folder beside this preset's (``learning_check-candidates`` next to ``--out``)
FORKS = {"annealed": ("candidates", "NavA2C PPO", 8008)}
# the recipe the 20-seed rate runs use: the best candidate of the 10-seed rounds, PPO annealed (9 of 10 NavA2C seeds
# against PPO's 5 of 10 on the same seeds: docs/learning-check.md#eleventh-round)
RATE_RECIPE = ANNEALED
RATE_VARIANTS = models(RATE_RECIPE, noisy=False)
RATE_NOISY_VARIANTS = [Variant("Nav-Q noisy", {**NAVQ, **NOISY, **RATE_RECIPE})]
# a start from demonstrations, then 2000 episodes of A2C (TRAINING) or PPO
DEMONSTRATIONS = {"init_from": "yielding"}
FINETUNE_VARIANTS = [
    *models({**TRAINING, **DEMONSTRATIONS}, " A2C from demonstrations", noisy=False),
    *models({**CANDIDATES["PPO"], **DEMONSTRATIONS}, " PPO from demonstrations", noisy=False),
]
PRESETS = {
    "smoke": Preset(episodes=3, seeds=(0,), window=2, eval_limit=4, env={**ENV, "max_steps": 10}, checkpoint_every=2),
    "quick": Preset(episodes=10000, seeds=(0, 1, 2), window=100, eval_limit=414, env=ENV),
    "paper": Preset(episodes=10000, seeds=(0, 1, 2), window=200, eval_limit=None, env=ENV),
    "candidates": Preset(episodes=10000, seeds=tuple(range(10)), window=100, eval_limit=414, env=ENV),
    "screen": Preset(episodes=3000, seeds=tuple(range(10)), window=100, eval_limit=414, env=ENV),
    "rate": Preset(episodes=10000, seeds=tuple(range(20)), window=100, eval_limit=414, env=ENV),
    "rate-noisy": Preset(episodes=10000, seeds=tuple(range(20)), window=100, eval_limit=414, env=ENV),
    "finetune": Preset(episodes=2000, seeds=(0, 1, 2), window=100, eval_limit=414, env=ENV),
    "annealed": Preset(episodes=10000, seeds=tuple(range(10)), window=100, eval_limit=414, env=ENV),
}
PRESET_VARIANTS = {
    "candidates": CANDIDATE_VARIANTS,
    "screen": CANDIDATE_VARIANTS,
    "rate": RATE_VARIANTS,
    "rate-noisy": RATE_NOISY_VARIANTS,
    "finetune": FINETUNE_VARIANTS,
    "annealed": ANNEALED_VARIANTS,
}
# the screen's runs live in the candidates' folder: the candidates continue them to 10,000 episodes; its
# results (summary, tables, figures, agents) go to the subfolder ``screen/`` there, beside the candidates'
PRESET_FOLDERS = {"screen": "candidates"}
AGENT_SEEDS = 3  # final agents copied per variant


def variants_for(preset_name: str) -> list[Variant]:
    return PRESET_VARIANTS.get(preset_name, VARIANTS)


# column: (comparison, threshold) -- the criterion, percentages
CRITERION = {"train_goal": (">=", 97.0), "train_collision": ("<=", 3.0), "yield_goal": (">=", 60.0)}
CRITERION["test_crash"] = ("<=", 10.0)
COLUMNS = (
    "model",
    "algo",
    "seed",
    "episodes",
    "train_goal",
    "train_collision",
    "yield_goal",
    "yield_collision",
    "test_goal",
    "test_crash",
    "test_near_miss",
    "ttg_s",
)
REFERENCE_SPEED_KMH = 50
PROBE_EPISODES = 48
LATE_EPISODES = 1000  # the summary's "last training episodes" window


def slug(name: str) -> str:
    return name.lower().replace(" ", "-")


def train_limit(preset: Preset) -> int | None:
    """Training scenes evaluated: all of them, except in presets under 100 episodes (smoke runs),
    which play an even spread of ``eval_limit``."""
    return None if preset.episodes >= 100 else preset.eval_limit


def meets(row: dict) -> bool:
    return all(row[k] >= t if op == ">=" else row[k] <= t for k, (op, t) in CRITERION.items())


def row_from(model: str, seed, episodes, train: dict, test: dict, algo: str = "-") -> dict:
    """One summary.csv row from the train-grid and test-grid metrics (``driving_metrics`` + ``split``)."""
    required = train["split"]["yield_required"]
    return {
        "model": model,
        "algo": algo,
        "seed": seed,
        "episodes": episodes,
        "train_goal": round(train["goal_rate_pct"], 2),
        "train_collision": round(train["crash_rate_pct"], 2),
        "yield_goal": round(required["goal_rate_pct"], 2),
        "yield_collision": round(required["collision_rate_pct"], 2),
        "test_goal": round(test["goal_rate_pct"], 2),
        "test_crash": round(test["crash_rate_pct"], 2),
        "test_near_miss": round(test["near_miss_rate_pct"], 2),
        "ttg_s": round(test["time_to_goal_s"], 2),
    }


def late_training(rows: list[dict], required: set, last: int = 1000) -> dict:
    """What a run's last ``last`` training episodes did (sampled actions, replay-weighted scenes), from
    its ``metrics.csv`` rows: yield-required episodes played and passed, the goal rate of the other
    episodes (%, nan if none), the mean entropy, and the mean ``value_explained_variance`` over the
    episodes that have one (nan if none). ``required``: the yield-required ``(ped_speed, ped_distance)``
    scenes."""
    rows = rows[-last:]
    hit = [(float(r["ped_speed"]), float(r["ped_distance"])) in required for r in rows]
    goals = [int(r["goal"]) for r in rows]
    others = [g for g, h in zip(goals, hit, strict=True) if not h]
    ev = [float(r["value_explained_variance"]) for r in rows if r.get("value_explained_variance", "") != ""]
    ev = [v for v in ev if np.isfinite(v)]
    return {
        "yield_episodes": sum(hit),
        "yield_goals": sum(g for g, h in zip(goals, hit, strict=True) if h),
        "other_goal_pct": 100.0 * sum(others) / len(others) if others else float("nan"),
        "entropy": float(np.mean([float(r["entropy"]) for r in rows])) if rows else float("nan"),
        "explained_variance": float(np.mean(ev)) if ev else float("nan"),
    }


def best_window(rows: list[dict], required: set, window: int = 1000, step: int = 100) -> dict:
    """The trailing ``window``-episode stretch of training (ending every ``step`` episodes, sampled
    actions) in which the policy passed the largest share of its yield-required episodes (ties: the
    larger share of the others): where it ends and both goal rates (%, nan where none). A run whose best
    stretch stays low never found the yield in training, so no earlier agent of it yields either. The
    stretch that ends at the last episode is always among those compared; with fewer rows than
    ``window``, all rows are the one stretch. ``start``/``end``: its episodes ``start .. end - 1``."""
    hit = np.array([(float(r["ped_speed"]), float(r["ped_distance"])) in required for r in rows], dtype=bool)
    goal = np.array([int(r["goal"]) for r in rows], dtype=float)
    best = {"start": 0, "end": 0, "yield_goal_pct": float("nan"), "other_goal_pct": float("nan")}
    key = (-1.0, -1.0)
    ends = sorted({*range(min(window, len(rows)), len(rows) + 1, step), len(rows)})  # the last stretch too
    for end in ends:
        h, g = hit[max(0, end - window) : end], goal[max(0, end - window) : end]
        rates = [100.0 * g[m].mean() if m.any() else float("nan") for m in (h, ~h)]
        candidate = tuple(-1.0 if np.isnan(r) else r for r in rates)
        if candidate > key:
            key, best = (
                candidate,
                {
                    "start": max(0, end - window),
                    "end": end,
                    "yield_goal_pct": rates[0],
                    "other_goal_pct": rates[1],
                },
            )
    return best


def affine_explained_variance(features: np.ndarray, targets: np.ndarray) -> float:
    """``1 - Var(residual) / Var(targets)`` of the least-squares affine fit of ``targets`` on ``features``
    ``[N, k]``: how much of the return any affine read-out of these features could explain."""
    design = np.c_[features, np.ones(len(features))]
    coef, *_ = np.linalg.lstsq(design, targets, rcond=None)
    return float(1.0 - np.var(targets - design @ coef) / np.var(targets))


def critic_probe(run_dir: Path, episodes: int = PROBE_EPISODES, seed: int = 0) -> dict:
    """What the final critic and its input carry about the return, on ``episodes`` training episodes
    played with sampled actions (scenes drawn uniformly, fixed seeds): the explained variance of the
    discounted return-to-go (the run's gamma, raw rewards) by an affine fit on the critic's values
    (``ev_values``) and on the LSTM state it reads (``ev_hidden``, the most any critic head on h could
    reach linearly), and the LSTM state's spread (``hidden_std``, mean over its dimensions of the
    per-dimension standard deviation over the steps).

    The result is saved in the run directory (``critic_probe_<episodes>_seed<seed>.json``, naming the agent
    it probed) and reused while the run's agent is the same: a summary rebuilt with ``--summary-only``
    probes only the runs finished since."""
    import json

    import torch

    from qnav.a2c import discounted_returns
    from qnav.factory import load_agent
    from qnav.rollout import collect_episode
    from qnav.rundir import RunDir, atomic_write_bytes

    run = RunDir(run_dir)
    path = Path(run_dir) / f"critic_probe_{episodes}_seed{seed}.json"
    agent_sha256 = run.agent_sha256()
    if path.exists():
        try:
            saved = json.loads(path.read_text())
        except ValueError:
            saved = {}  # a garbled file is probed again, and overwritten
        if saved.get("agent_sha256") == agent_sha256:
            return saved["probe"]
    agent, config, env = load_agent(run_dir)
    scenes = env.train_scenes()
    rng = np.random.default_rng(seed)
    hidden, values, returns = [], [], []
    for k in range(episodes):
        scene = tuple(scenes[rng.integers(len(scenes))])
        episode = collect_episode(env, agent, scene, torch.Generator().manual_seed(seed + k), seed=seed + k)
        with torch.no_grad():
            _, h = agent.unroll(episode.grids, episode.scalars)
            v = agent.critic(h).squeeze(-1)
        hidden.append(h.numpy())
        values.append(v.numpy())
        returns.append(discounted_returns(episode.rewards.double(), config.gamma).numpy())
    h, v, g = np.concatenate(hidden), np.concatenate(values), np.concatenate(returns)
    probe = {
        "ev_values": affine_explained_variance(v[:, None], g),
        "ev_hidden": affine_explained_variance(h, g),
        "hidden_std": float(h.std(axis=0).mean()),
    }
    saved = {"agent_sha256": agent_sha256, "episodes": episodes, "seed": seed, "probe": probe}
    atomic_write_bytes(path, (json.dumps(saved, indent=2) + "\n").encode())
    return probe


REGIONS = ("inside", "faster", "later", "both")  # where a test scene lies against the training grid's ranges


def region_line(model: str, seed, regions: dict) -> str:
    """One markdown row of :func:`crashes_by_region`'s counts: crashes of scenes (%) per region, then all."""
    cells = [f"{c} of {n} ({100 * c / n:.1f} %)" if n else "-" for c, n in regions.values()]
    crashes, n = (sum(x) for x in zip(*regions.values(), strict=True))
    return f"| {model} | {seed} | " + " | ".join(cells) + f" | {crashes} of {n} ({100 * crashes / n:.1f} %) |"


def crashes_by_region(episodes: list[dict], train_scenes) -> dict:
    """Crashes and scenes of a test evaluation's ``episodes``, by where each scene lies against the
    training grid's ranges: ``inside`` both ranges; ``faster`` (or slower) pedestrian only; ``later``
    (or earlier) start distance only; ``both`` outside. The authors' test grid is wider than their
    training grid on both axes (``qnav.envs.scenes``), so ``inside`` is the in-distribution part.
    Returns ``{region: (crashes, scenes)}``."""
    speeds = [float(s) for s, _ in train_scenes]
    distances = [float(d) for _, d in train_scenes]
    lo_s, hi_s, lo_d, hi_d = min(speeds), max(speeds), min(distances), max(distances)
    counts = {region: [0, 0] for region in REGIONS}
    for e in episodes:
        speed_out = not lo_s <= e["ped_speed"] <= hi_s
        distance_out = not lo_d <= e["ped_distance"] <= hi_d
        region = REGIONS[speed_out + 2 * distance_out]
        counts[region][0] += bool(e["collision"])
        counts[region][1] += 1
    return {region: tuple(c) for region, c in counts.items()}


def greedy_evaluation(run_dir: Path, grid: str, limit: int | None) -> dict:
    """``qnav eval RUN --deterministic`` metrics on a grid, reusing a saved evaluation."""
    from qnav.evaluation import evaluate_run
    from qnav.rundir import RunDir

    saved = RunDir(run_dir).saved_eval(grid, deterministic=True, limit=limit)  # None if of another agent
    if saved is not None:
        return saved["metrics"]
    return evaluate_run(run_dir, scenes=grid, deterministic=True, limit=limit, seed=0)["metrics"]


def training_scenes(preset: Preset) -> tuple[list, set]:
    """The training scenes of the preset's env, and the yield-required ones among them as a set of
    ``(ped_speed, ped_distance)`` floats."""
    from qnav.config import TrainConfig
    from qnav.envs import yield_required_scenes
    from qnav.factory import make_env

    env = make_env(TrainConfig(env=preset.env))
    scenes = env.train_scenes()
    required = {(float(a), float(b)) for a, b in yield_required_scenes(scenes, env.config)}
    env.close()
    return scenes, required


def reference_rows(preset: Preset) -> list[dict]:
    """Both scripted drivers on the same training and test scenes as the agents."""
    from qnav.config import TrainConfig
    from qnav.envs import cruise, paper_test_scenes, yield_required_scenes, yielding
    from qnav.evaluation import driving_metrics, run_policy_episodes, split_metrics, spread
    from qnav.factory import make_env

    env = make_env(TrainConfig(env=preset.env))
    dt = 1.0 / env.config["policy_frequency"]
    grids = {
        "train": spread(env.train_scenes(), train_limit(preset)),
        "test": spread(paper_test_scenes(), preset.eval_limit),
    }
    rows = []
    for name, driver in (
        (f"scripted: cruise {REFERENCE_SPEED_KMH:g} km/h", cruise(REFERENCE_SPEED_KMH, env.config)),
        ("scripted: yielding", yielding(env.config)),
    ):
        metrics = {}
        for grid, scenes in grids.items():
            outcomes = run_policy_episodes(driver, env, scenes)
            metrics[grid] = driving_metrics(outcomes, dt)
            metrics[grid]["split"] = split_metrics(outcomes, set(yield_required_scenes(scenes, env.config)), dt)
        rows.append(row_from(name, "-", "-", metrics["train"], metrics["test"]))
    env.close()
    return rows


def copy_agent(run_dir: Path, target: Path) -> None:
    """``config.json`` and a ``final.pt`` without optimizer state: what ``qnav eval`` needs, small."""
    import torch

    from qnav.rundir import RunDir

    run = RunDir(run_dir)
    state = run.load_checkpoint(final_first=True)
    slim = {**state, "optimizer": None}  # evaluation only: the copy cannot resume training
    target.mkdir(parents=True, exist_ok=True)
    (target / RunDir.CONFIG).write_text(run.config_path.read_text())
    torch.save(slim, target / RunDir.FINAL)


def plot_final(rows: list[dict], path: Path) -> None:
    """Greedy final-agent metrics per model (one dot per seed) against the criterion's thresholds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("train_goal", "training scenes: goal %"),
        ("train_collision", "training scenes: collision %"),
        ("yield_goal", "yield-required scenes: goal %"),
        ("test_crash", "test scenes: crash %"),
    )
    models = list(dict.fromkeys(r["model"] for r in rows))
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.6), squeeze=False)
    for ax, (key, title) in zip(axes[0], panels, strict=True):
        for i, model in enumerate(models):
            ys = [r[key] for r in rows if r["model"] == model]
            ax.plot(np.full(len(ys), i, dtype=float), ys, "o", alpha=0.7)
        op, threshold = CRITERION[key]
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label=f"criterion {op} {threshold:g}")
        ax.set_xticks(range(len(models)))
        ax.set_xticklabels(models, rotation=30, ha="right", fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Learning check: greedy final agents (one dot per seed) and scripted references")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def settings_text(config: dict) -> str:
    """A variant's settings as inline code, floats to 6 significant digits."""
    return ", ".join(f"`{k}={v:.6g}`" if isinstance(v, float) else f"`{k}={v}`" for k, v in config.items())


def markdown(rows: list[dict]) -> list[str]:
    head = ["model", "algo", "seed", "episodes", "train goal %", "train collision %", "yield-required goal %"]
    head += ["yield-required collision %", "test goal %", "test crash %", "test near miss %", "TTG s", "criterion"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        verdict = "reference" if r["seed"] == "-" else ("met" if meets(r) else "NOT met")
        lines.append("| " + " | ".join(str(r[c]) for c in COLUMNS) + f" | {verdict} |")
    return lines


def rate_lines(rows: list[dict], planned: dict) -> list[str]:
    """Per variant: the runs evaluated (of those planned), how many meet the criterion, the rate and its
    Wilson 95 % interval (:func:`qnav.statistics.wilson_interval`)."""
    from qnav.statistics import wilson_interval

    lines = ["| variant | runs | criterion met | rate | Wilson 95 % interval |", "|---|---|---|---|---|"]
    for name, n_planned in planned.items():
        mine = [r for r in rows if r["model"] == name]
        if not mine:
            lines.append(f"| {name} | 0 of {n_planned} | - | - | - |")
            continue
        k = sum(meets(r) for r in mine)
        ci = wilson_interval(k, len(mine))
        lines.append(f"| {name} | {len(mine)} of {n_planned} | {k} | {ci.estimate:.2f} | {ci.low:.2f}-{ci.high:.2f} |")
    return lines


def run_finished(out: Path, variant: Variant, preset: Preset, seed: int) -> bool:
    """The run trained to the preset's episodes (its ``final.pt`` written; a run with another length is not)."""
    from qnav.rundir import RunDir

    run = RunDir(run_dir_for(out, variant, seed))
    return run.final_path.exists() and run.read_config()["episodes"] == preset.episodes


def train_runs(variants: list[Variant], preset: Preset, out: Path, args) -> None:
    """Train (or resume, or extend) every run not finished, seed by seed: every variant's seed 0 first."""
    from qnav.rundir import RunDir

    jobs = []
    for seed in preset.seeds:
        for variant in variants:
            config = study_config(variant, preset, seed)
            run_dir = run_dir_for(out, variant, seed)
            if args.preset in FORKS and not RunDir(run_dir).exists():  # the run starts as a fork of another
                folder, name, episode = FORKS[args.preset]
                source = next(v for v in variants_for(folder) if v.name == name)
                RunDir(run_dir).fork(run_dir_for(Path(out).parent / f"learning_check-{folder}", source, seed), episode)
            if not run_is_finished(run_dir, config, preset.eval_limit):
                jobs.append((str(run_dir), config, preset.eval_limit, tuple(args.reuse or ())))
    execute(jobs, executor=args.executor, workers=args.workers, address=args.address, progress=not args.no_progress)


def finished_result(variants: list[Variant], preset: Preset, out: Path, results: Path) -> tuple[StudyResult, dict]:
    """The study's curves and run tables (``runs.csv``, ``variants.csv``) over the finished runs only, and
    each variant's finished seeds."""
    curves, runs, table, kept, seeds = {}, [], [], [], {}
    for variant in variants:
        done = tuple(s for s in preset.seeds if run_finished(out, variant, preset, s))
        seeds[variant.name] = done
        if not done:
            continue
        part = collect([variant], dataclasses.replace(preset, seeds=done), out, records=False)
        curves.update(part.curves)
        runs += part.runs
        table += part.table
        kept.append(variant)
    write_csv(results / "runs.csv", runs)
    write_csv(results / "variants.csv", table)  # the shared per-variant table; summary.csv is per run
    return StudyResult(out, kept, curves, runs, table), seeds


def copy_snapshot_agent(run_dir: Path, episode: int, target: Path) -> None:
    """A kept snapshot (``checkpoints/episode_NNNNNN.pt``) as an evaluable agent folder, like :func:`copy_agent`."""
    import torch

    from qnav.rundir import RunDir

    run = RunDir(run_dir)
    state = run.read_checkpoint(run.snapshot_path(episode))
    target.mkdir(parents=True, exist_ok=True)
    (target / RunDir.CONFIG).write_text(run.config_path.read_text())
    torch.save({**state, "optimizer": None}, target / RunDir.FINAL)


# Other agents a finished run could hand in (twelfth round: the final agent's criterion swings between snapshots):
# the last snapshot before the learning-rate decay starts (the run as a constant-rate run of that length would end),
# and the weights averaged over the last CHOICE_SNAPSHOTS snapshots (stochastic weight averaging, Izmailov et al.,
# "Averaging Weights Leads to Wider Optima and Better Generalization", UAI 2018). Summarised for these presets.
CHOICE_PRESETS = ("rate", "rate-noisy")
CHOICE_SNAPSHOTS = 5
CHOICES = ("final", "before decay", f"mean of the last {CHOICE_SNAPSHOTS} snapshots")


def averaged_agent(run_dir: Path, episodes: list[int], target: Path) -> None:
    """An agent folder whose weights are the mean of the snapshots' at ``episodes`` (floating-point entries;
    integer buffers such as BatchNorm's batch count from the last), for :func:`greedy_evaluation`."""
    import torch

    from qnav.rundir import RunDir

    run = RunDir(run_dir)
    states = [run.read_checkpoint(run.snapshot_path(e)) for e in episodes]
    last = states[-1]["agent"]
    mean = {
        k: torch.stack([s["agent"][k] for s in states]).mean(0) if v.is_floating_point() else v for k, v in last.items()
    }
    target.mkdir(parents=True, exist_ok=True)
    (target / RunDir.CONFIG).write_text(run.config_path.read_text())
    torch.save({**states[-1], "agent": mean, "optimizer": None}, target / RunDir.FINAL)


def choice_folders(run_dir: Path) -> dict[str, Path]:
    """The agent folders of :data:`CHOICES` for a finished run (made once, in ``run_dir/choices``): the run
    itself, its last snapshot at or before the learning-rate decay's start, and the mean of its last
    :data:`CHOICE_SNAPSHOTS` snapshots. ValueError if the run has too few snapshots, or no decay."""
    from qnav.config import TrainConfig
    from qnav.rundir import RunDir

    config = TrainConfig.from_dict(RunDir(run_dir).read_config())
    kept = RunDir(run_dir).snapshot_episodes()
    if config.lr_final is None or len(kept) < CHOICE_SNAPSHOTS:
        raise ValueError(f"{run_dir}: the agent choices need a learning-rate decay and {CHOICE_SNAPSHOTS} snapshots")
    start = config.lr_decay_start * (config.episodes - 1)  # the schedule's last constant episode (qnav.config)
    before = max(e for e in kept if e <= start)
    folders = {CHOICES[0]: Path(run_dir)}
    folders[CHOICES[1]] = Path(run_dir) / "choices" / f"episode_{before:06d}"
    folders[CHOICES[2]] = Path(run_dir) / "choices" / f"mean_last{CHOICE_SNAPSHOTS}"
    if not (folders[CHOICES[1]] / RunDir.FINAL).exists():
        copy_snapshot_agent(run_dir, before, folders[CHOICES[1]])
    if not (folders[CHOICES[2]] / RunDir.FINAL).exists():
        averaged_agent(run_dir, kept[-CHOICE_SNAPSHOTS:], folders[CHOICES[2]])
    return folders


def choice_lines(met: dict) -> list[str]:
    """Per variant and agent choice: the criterion count with its Wilson interval, and McNemar's exact test
    against the final agent on the same runs. ``met``: ``{variant: {choice: [bool per run]}}``."""
    from qnav.statistics import paired_rate_test, wilson_interval

    lines = ["| variant | agent | criterion met | Wilson 95 % | against the final agent: gained, lost, McNemar p |"]
    lines.append("|---|---|---|---|---|")
    for name, by_choice in met.items():
        final = by_choice[CHOICES[0]]
        for choice, outcomes in by_choice.items():
            ci = wilson_interval(sum(outcomes), len(outcomes))
            gained, lost, p = paired_rate_test(outcomes, final)
            versus = "-" if choice == CHOICES[0] else f"{gained}, {lost}, {p:.2f}"
            lines.append(
                f"| {name} | {choice} | {sum(outcomes)} of {len(outcomes)} | {ci.low:.2f}-{ci.high:.2f} | {versus} |"
            )
    return lines


# A preset whose runs pair seed by seed with one variant of another preset: its summary compares them, read
# from that preset's committed summary.csv (so the comparison rebuilds on a clone without the run directories)
TWINS = {"rate-noisy": ("rate", "Nav-Q")}
TWIN_OUTCOMES = (("criterion met", meets), ("yields (yield-required goal >= 60 %)", lambda r: r["yield_goal"] >= 60.0))
TWIN_MEASURES = (
    ("training collision %", "train_collision"),
    ("yield-required goal %", "yield_goal"),
    ("test crash %", "test_crash"),
    ("test near miss %", "test_near_miss"),
)


def read_summary_rows(path: Path, model: str) -> dict:
    """The runs of ``model`` in a learning check's ``summary.csv``: ``{seed: row}``, numbers as floats."""
    numeric = [c for c in COLUMNS if c not in ("model", "algo", "seed")]
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["model"] == model and r["seed"] != "-"]
    return {int(r["seed"]): {**r, **{c: float(r[c]) for c in numeric}} for r in rows}


def twin_lines(mine: dict, twin: dict, name: str, twin_name: str) -> list[str]:
    """``mine`` and ``twin`` (``{seed: row}``) paired by seed, over the seeds both have: each yes/no outcome's
    rates (Wilson), their difference (Newcombe), Barnard's, Fisher's and McNemar's p; then each measure's
    per-seed difference ``mine - twin`` with its Student-t interval."""
    from qnav import statistics

    seeds = sorted(set(mine) & set(twin))
    if not seeds:
        return [f"No seed of {name} has a finished twin in {twin_name} yet."]
    n = len(seeds)
    lines = [
        f"| outcome ({n} paired seeds) | {name} | {twin_name} | difference [Newcombe 95 %] | Barnard p | Fisher p "
        f"| only {name} / only {twin_name}, McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    for what, test in TWIN_OUTCOMES:
        a, b = [test(mine[s]) for s in seeds], [test(twin[s]) for s in seeds]
        k1, k2 = sum(a), sum(b)
        d = statistics.rate_difference(k1, n, k2, n)
        only_a, only_b, p = statistics.paired_rate_test(a, b)
        barnard, fisher = (statistics.exact_test(k1, n, k2, n, method) for method in ("barnard", "fisher"))
        lines.append(
            f"| {what} | {k1} of {n} | {k2} of {n} | {d.estimate:+.2f} [{d.low:+.2f}, {d.high:+.2f}] | "
            f"{barnard:.2f} | {fisher:.2f} | {only_a} / {only_b}, {p:.2f} |"
        )
    lines += ["", f"| measure | {name}: mean | {twin_name}: mean | per-seed difference [95 % t] |", "|---|---|---|---|"]
    for what, key in TWIN_MEASURES:
        a, b = [mine[s][key] for s in seeds], [twin[s][key] for s in seeds]
        if n < 2:
            diff = f"{a[0] - b[0]:+.2f} (1 seed)"
        else:
            d = statistics.paired_difference(a, b)
            diff = f"{d.estimate:+.2f} [{d.low:+.2f}, {d.high:+.2f}]"
        lines.append(f"| {what} | {np.mean(a):.2f} | {np.mean(b):.2f} | {diff} |")
    return lines


def twin_section(preset_name: str, rows: list[dict], out: Path) -> list[str]:
    """The summary's comparison of a :data:`TWINS` preset's runs with their twins (none for other presets)."""
    if preset_name not in TWINS:
        return []
    twin_preset, twin_model = TWINS[preset_name]
    path = out.parent / f"learning_check-{twin_preset}" / "summary.csv"
    head = f"Against `{twin_preset}`'s {twin_model}, the same recipe and seeds ({path.parent.name}/summary.csv)"
    if not path.exists():
        return [f"{head}: not found, so no paired comparison.", ""]
    twin = read_summary_rows(path, twin_model)
    lines = []
    for name in dict.fromkeys(r["model"] for r in rows):
        mine = {int(r["seed"]): r for r in rows if r["model"] == name}
        lines += twin_lines(mine, twin, name, f"{twin_model} ({twin_preset})")
    return [f"{head}, paired by seed:", "", *lines, ""]


def learning_check(preset: Preset, out: Path, args) -> str:
    """Train the preset's variants; evaluate the final agents greedily against the criterion."""
    from qnav.rundir import RunDir

    variants = variants_for(args.preset)
    names = [v.name for v in variants]
    chosen = getattr(args, "variant", None) or names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ValueError(f"--variant {unknown[0]!r} is not a variant of preset {args.preset!r}; it has {names}")
    # greedy evaluations and agent copies read each run's directory: no summaries from records
    if not getattr(args, "summary_only", False):
        train_runs([v for v in variants if v.name in chosen], preset, out, args)
    results = out / args.preset if args.preset in PRESET_FOLDERS else out  # where this preset's results go
    results.mkdir(parents=True, exist_ok=True)
    result, finished = finished_result(variants, preset, out, results)
    if not result.variants:
        raise ValueError(f"no run of preset {args.preset!r} has finished in {out}; train some first")
    for key, label in (("return", "return"), ("goal", "goal rate"), ("collision", "collision rate")):
        plot_curves(
            result,
            key,
            preset.window,
            results / f"{key}_vs_episodes.png",
            f"{label} (smoothed)",
            f"Learning check: {label} of the training episodes, window {preset.window}",
        )
    rows, pretrained_rows = [], []
    for variant in result.variants:
        algo = study_config(variant, preset, 0)["algo"]
        for seed in finished[variant.name]:
            run_dir = run_dir_for(out, variant, seed)
            train = greedy_evaluation(run_dir, "train", train_limit(preset))
            test = greedy_evaluation(run_dir, "test", preset.eval_limit)
            rows.append(row_from(variant.name, seed, preset.episodes, train, test, algo))
            if seed in preset.seeds[:AGENT_SEEDS]:
                copy_agent(run_dir, results / "agents" / f"{slug(variant.name)}-seed{seed}")
            if variant.config.get("init_from") == "yielding":  # the pretrained agent, before RL
                folder = results / "agents" / f"{slug(variant.name)}-seed{seed}-pretrained"
                copy_snapshot_agent(run_dir, 0, folder)
                before = [
                    greedy_evaluation(folder, g, lim)
                    for g, lim in (("train", train_limit(preset)), ("test", preset.eval_limit))
                ]
                pretrained_rows.append(row_from(f"{variant.name} (pretrained)", seed, 0, *before, algo))
    references = reference_rows(preset)
    rows = rows + pretrained_rows
    with open(results / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*COLUMNS, "criterion"])
        writer.writeheader()
        for r in rows + references:
            writer.writerow({**r, "criterion": "reference" if r["seed"] == "-" else meets(r)})
    plot_final(rows + references, results / "final_agents.png")
    planned = {v.name: len(preset.seeds) for v in variants}
    planned |= {f"{v.name} (pretrained)": len(preset.seeds) for v in variants if v.config.get("init_from")}
    n_train = "all" if train_limit(preset) is None else f"an even spread of {train_limit(preset)}"
    n_test = "all 1242" if preset.eval_limit is None else f"an even spread of {preset.eval_limit}"
    env = ", ".join(f"`{k}={v}`" for k, v in preset.env.items()) or "none"
    table = markdown(rows + references)
    choice_met, choice_rows = {}, []
    if args.preset in CHOICE_PRESETS:
        for v in result.variants:
            choice_met[v.name] = {c: [] for c in CHOICES}
            for seed in finished[v.name]:
                cells = []
                for choice, folder in choice_folders(run_dir_for(out, v, seed)).items():
                    evaluated = [
                        greedy_evaluation(folder, g, lim)
                        for g, lim in (("train", train_limit(preset)), ("test", preset.eval_limit))
                    ]
                    row = row_from(v.name, seed, preset.episodes, *evaluated)
                    choice_met[v.name][choice].append(meets(row))
                    cells.append(
                        f"{'met' if meets(row) else 'not met'}: {row['train_collision']:.2f} / {row['yield_goal']:.1f}"
                        f" / {row['test_crash']:.2f}"
                    )
                choice_rows.append(f"| {v.name} | {seed} | " + " | ".join(cells) + " |")
    probe_lines, late_lines, region_lines = [], [], []
    scenes, required = training_scenes(preset)
    for v in result.variants:
        variant_regions = {region: [0, 0] for region in REGIONS}
        for seed in finished[v.name]:
            run_dir = run_dir_for(out, v, seed)
            test = RunDir(run_dir).saved_eval("test", deterministic=True, limit=preset.eval_limit)
            regions = crashes_by_region(test["episodes"], scenes)
            for region, (crashes, n) in regions.items():
                variant_regions[region][0] += crashes
                variant_regions[region][1] += n
            region_lines.append(region_line(v.name, seed, regions))
            with open(run_dir / "metrics.csv") as f:
                history = list(csv.DictReader(f))
            late = late_training(history, required, LATE_EPISODES)
            best = best_window(history, required, LATE_EPISODES)
            probe = critic_probe(run_dir)
            probe_lines.append(
                f"| {v.name} | {seed} | {late['explained_variance']:.3f} | {probe['ev_values']:.3f} | "
                f"{probe['ev_hidden']:.3f} | {probe['hidden_std']:.3f} |"
            )
            late_lines.append(
                f"| {v.name} | {seed} | {late['yield_goals']} of {late['yield_episodes']} | "
                f"{late['other_goal_pct']:.1f} | {late['entropy']:.3f} | {best['yield_goal_pct']:.1f} / "
                f"{best['other_goal_pct']:.1f} (episodes {best['start']}-{best['end'] - 1}) |"
            )
        if finished[v.name]:
            region_lines.append(region_line(v.name, "all", variant_regions))
    lines = [
        "# Learning check: learning to yield",
        "",
        f"Scenario 1, {preset.episodes} episodes, seeds {list(preset.seeds)}; env settings {env}. Every final "
        f"agent is evaluated greedily on {n_train} training scenes and on {n_test} test scenes. Criterion: "
        + ", ".join(f"{k} {op} {t:g} %" for k, (op, t) in CRITERION.items())
        + ". Yield-required: the training scenes where a cruise at 50 km/h collides. The variants' settings "
        "beyond `qnav train`'s defaults:",
        "",
        *[f"- {v.name}: " + settings_text(v.config) for v in variants],
        "",
        "Criterion rate per variant (Wilson 95 % interval; runs not finished yet are not counted):",
        "",
        *rate_lines(rows, planned),
        "",
        *twin_section(args.preset, rows, out),
        *table,
        "",
        "What the critics learnt. Late EV: the critic's explained variance of its value targets "
        "(`value_explained_variance` in metrics.csv), mean over the last 1000 training episodes (0: the values "
        "carry no information about the return, and the critic is a constant baseline). Probe (final agent, "
        f"{PROBE_EPISODES} training episodes with sampled actions, `critic_probe`): EV of the discounted "
        "return-to-go by an affine fit on the critic's values and on the LSTM state the critic reads (the most "
        "any linear head on that state could explain), and the LSTM state's spread (mean per-dimension "
        "standard deviation over the steps).",
        "",
        "| model | seed | late EV | probe EV, values | probe EV, LSTM state | LSTM state spread |",
        "|---|---|---|---|---|---|",
        *probe_lines,
        "",
        f"The last {LATE_EPISODES} training episodes (sampled actions, scenes as the replay drew them): "
        "yield-required episodes passed, the goal rate of the others, and the policy's mean entropy (uniform "
        "over the 3 actions: ln 3 = 1.10). A greedy final agent turns a policy that still explores into its "
        "most likely action at every step, which can differ from what these sampled episodes did. Best "
        f"stretch: the {LATE_EPISODES} consecutive training episodes (ending every 100) with the highest "
        "yield-required goal rate, and the others' goal rate there (`best_window`): a run whose best stretch "
        "stays low never found the yield while training.",
        "",
        "| model | seed | yield-required goals | other scenes goal % | entropy | best stretch: yield-required / "
        "others goal % |",
        "|---|---|---|---|---|---|",
        *late_lines,
        "",
        "Where the greedy final agents crash on the test grid: crashes of test scenes, by where a scene lies "
        "against the training grid's ranges (`crashes_by_region`). The test grid is wider on both axes: "
        "pedestrian speed (faster or slower than any training scene) and start distance (later or earlier). "
        "Crashes outside the ranges are extrapolation; the criterion's bound is on all of them together.",
        "",
        "| model | seed | inside both ranges | speed outside only | distance outside only | both outside | all |",
        "|---|---|---|---|---|---|---|",
        *region_lines,
        "",
        *(
            [
                "Which agent of a run to hand in (`choice_folders`): the final agent; the last snapshot before the "
                "learning rate starts to decay (the run as a constant-rate run of that length would end); and the "
                f"weights averaged over the last {CHOICE_SNAPSHOTS} snapshots (stochastic weight averaging). Each is "
                "evaluated greedily as the criterion asks; the same runs, so the comparison is paired.",
                "",
                *choice_lines(choice_met),
                "",
                "| model | seed | "
                + " | ".join(f"{c}: training collisions / yield-required goal / test crashes %" for c in CHOICES)
                + " |",
                "|---|---|" + "---|" * len(CHOICES),
                *choice_rows,
                "",
            ]
            if choice_met
            else []
        ),
        "Training curves (sampled actions; with scene replay (`failures`, `plr`) a share of the episodes replays "
        "failed scenes, so training rates are lower than on the uniform grid):",
        "",
        "![final agents](final_agents.png)",
        "![goal rate](goal_vs_episodes.png)",
        "![collision rate](collision_vs_episodes.png)",
        "![return](return_vs_episodes.png)",
    ]
    (results / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(table)


def add_arguments(parser) -> None:
    parser.add_argument(
        "--summary-only", action="store_true", help="summarise the finished runs; train nothing (for progress)"
    )
    parser.add_argument(
        "--variant",
        action="append",
        metavar="NAME",
        default=None,
        help="train only this variant of the preset (repeatable; default all); the summary covers every finished run",
    )


def main(argv=None) -> int:
    """The study's command line; the preset picks the variants (``--status`` lists the preset's runs)."""
    import argparse

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default="quick")
    pre.add_argument("--out", default=None)
    known, _ = pre.parse_known_args(argv)
    argv = list(sys.argv[1:] if argv is None else argv)
    folder = PRESET_FOLDERS.get(known.preset)
    if known.out is None and folder is not None:  # the screen's runs are the candidates' first episodes
        argv += ["--out", str(RESULTS / f"learning_check-{folder}")]
    return study_main(
        "learning_check",
        PRESETS,
        learning_check,
        RESULTS,
        argv,
        add_arguments=add_arguments,
        variants=variants_for(known.preset),
    )


RESULTS = Path(__file__).resolve().parent / "results"

if __name__ == "__main__":
    sys.exit(main())
