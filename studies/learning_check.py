"""Learning check: do NavA2C and Nav-Q (backprop) learn scenario 1 within 2500 episodes?

Criterion (issue "training loop"): over the last 200 training episodes at least 80 % reach the goal
and at most 10 % collide, and ``qnav eval`` on the test grid reports the same order of performance.

    python studies/learning_check.py --preset {smoke,quick,paper} [--out DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from qnav.study import (
    Preset,
    Variant,
    evaluate_on_test_grid,
    executor_options,
    plot_curves,
    run_dir_for,
    run_study,
    study_main,
)

PRESETS = {
    "smoke": Preset(episodes=3, seeds=(0,), window=2, eval_limit=2, env={"max_steps": 25}, checkpoint_every=2),
    "quick": Preset(episodes=2500, seeds=(0, 1, 2), window=100, eval_limit=200),
    "paper": Preset(episodes=2500, seeds=(0, 1, 2), window=100, eval_limit=None),
}
VARIANTS = [
    Variant("NavA2C", {"model": "nava2c"}),
    Variant("Nav-Q backprop", {"model": "navq", "diff_method": "backprop"}),
]
LAST = 200
SCENE_WINDOW = 500  # episodes over which collisions are matched to the scripted driver's scenes
REFERENCE_SPEED_KMH = 50


def reference_rows(preset: Preset) -> tuple[list[str], list[str], set, int]:
    """Both scripted drivers (cruise at 50 km/h, which ignores the pedestrian, and the yielding driver) on
    the training scenes (the distribution training draws from; an even spread of ``eval_limit`` of them
    for presets under 100 episodes, to keep smoke runs short) and on the same test scenes as the agents:
    their table rows, their split rows, the yield-required training scenes, and how many training scenes
    were played."""
    from qnav.config import TrainConfig
    from qnav.envs import cruise, paper_test_scenes, yield_required_scenes, yielding
    from qnav.evaluation import driving_metrics, run_policy_episodes, split_metrics, spread
    from qnav.factory import make_env

    env = make_env(TrainConfig(env=preset.env))
    dt = 1.0 / env.config["policy_frequency"]
    train_scenes = spread(env.train_scenes(), None if preset.episodes >= 100 else preset.eval_limit)
    test = spread(paper_test_scenes(), preset.eval_limit)
    required = {"train": set(yield_required_scenes(train_scenes, env.config))}
    required["test"] = set(yield_required_scenes(test, env.config))
    rows, split_rows = [], []
    for name, driver in (
        (f"scripted: cruise {REFERENCE_SPEED_KMH:g} km/h", cruise(REFERENCE_SPEED_KMH, env.config)),
        ("scripted: yielding", yielding(env.config)),
    ):
        grids = (("train", train_scenes), ("test", test))
        outcomes = {grid: run_policy_episodes(driver, env, scenes) for grid, scenes in grids}
        train, tst = (driving_metrics(outcomes[k], dt) for k in ("train", "test"))
        rows.append(
            f"| {name} | - | {train['goal_rate_pct']:.1f} | {train['crash_rate_pct']:.1f} | (reference) | "
            f"{tst['goal_rate_pct']:.1f} | {tst['crash_rate_pct']:.1f} | {tst['near_miss_rate_pct']:.1f} | "
            f"{tst['time_to_goal_s']:.2f} | - | - |"
        )
        for grid in ("train", "test"):
            split_rows.append(split_row(name, "-", grid, split_metrics(outcomes[grid], required[grid], dt)))
    env.close()
    return rows, split_rows, required["train"], len(train_scenes)


def split_row(name: str, seed, grid: str, split: dict) -> str:
    """One row of the yield-required / other scenes table."""
    cells = []
    for part in ("yield_required", "rest"):
        m = split[part]
        cells += [
            f"{m['episodes']}",
            f"{m['goal_rate_pct']:.1f}",
            f"{m['collision_rate_pct']:.1f}",
            f"{m['near_miss_rate_pct']:.1f}",
            f"{m['time_to_goal_s']:.2f}",
        ]
    return f"| {name} | {seed} | {grid} | " + " | ".join(cells) + " |"


def scripted_scene_counts(run_dir: Path, scenes: set, last: int) -> dict:
    """Over a run's last ``last`` training episodes: collisions, those in ``scenes``, episodes
    played in ``scenes`` and goals reached there."""
    from qnav.rundir import RunDir

    rows = RunDir(run_dir).read_metrics()[-last:]
    inside = [r for r in rows if (float(r["ped_speed"]), float(r["ped_distance"])) in scenes]
    return {
        "collisions": sum(int(r["collision"]) for r in rows),
        "collisions_inside": sum(int(r["collision"]) for r in inside),
        "inside": len(inside),
        "goals_inside": sum(int(r["goal"]) for r in inside),
    }


def learning_check(preset: Preset, out: Path, args) -> str:
    """Train NavA2C and Nav-Q (backprop) and check the learning criterion."""
    result = run_study(VARIANTS, preset, out, **executor_options(args))
    plot_curves(
        result,
        "return",
        preset.window,
        out / "return_vs_episodes.png",
        "return (smoothed)",
        f"Learning check: return, window {preset.window}",
    )
    for key, label in (("goal", "goal rate"), ("collision", "collision rate")):
        plot_curves(
            result,
            key,
            preset.window,
            out / f"{key}_vs_episodes.png",
            f"{label} (smoothed)",
            f"Learning check: {label} of the training episodes, window {preset.window}",
        )
    lines = [
        "# Learning check",
        "",
        f"Scenario 1, {preset.episodes} episodes, seed(s) {list(preset.seeds)}, training defaults of "
        f"`qnav train`. Criterion: over the last {LAST} training episodes >= 80 % goal and <= 10 % collisions.",
        "",
        "| variant | seed | last-200 goal % | last-200 collision % | criterion | eval goal % | eval crash % | "
        "eval near-miss % | eval TTG s | greedy eval goal % | greedy eval crash % |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    met = {}
    references, reference_splits, scripted_collisions, n_train = reference_rows(preset)
    split_rows = []
    counts = {"collisions": 0, "collisions_inside": 0, "inside": 0, "goals_inside": 0}
    for variant in VARIANTS:
        curves = result.curves[variant.name]
        for i, seed in enumerate(preset.seeds):
            goal = 100 * float(np.mean(curves["goal"][i][-LAST:]))
            coll = 100 * float(np.mean(curves["collision"][i][-LAST:]))
            ok = goal >= 80 and coll <= 10
            met.setdefault(variant.name, []).append(ok)
            run_dir = run_dir_for(out, variant, seed)
            for key, value in scripted_scene_counts(run_dir, scripted_collisions, SCENE_WINDOW).items():
                counts[key] += value
            e = evaluate_on_test_grid(run_dir, preset.eval_limit)
            greedy = evaluate_on_test_grid(run_dir, preset.eval_limit, deterministic=True)
            if "split" in greedy:  # evaluations saved before the split was reported have none
                split_rows.append(split_row(variant.name, seed, "test (greedy)", greedy["split"]))
            lines.append(
                f"| {variant.name} | {seed} | {goal:.1f} | {coll:.1f} | {'met' if ok else 'NOT met'} | "
                f"{e['goal_rate_pct']:.1f} | {e['crash_rate_pct']:.1f} | {e['near_miss_rate_pct']:.1f} | "
                f"{e['time_to_goal_s']:.2f} | {greedy['goal_rate_pct']:.1f} | {greedy['crash_rate_pct']:.1f} |"
            )
    lines += references
    table_end = len(lines)
    scenes = "all 1242" if preset.eval_limit is None else f"an even spread of {preset.eval_limit}"
    lines += [
        "",
        "Criterion met: " + "; ".join(f"{name} {sum(oks)} of {len(oks)} seeds" for name, oks in met.items()) + ".",
        "",
        f"Over the last {SCENE_WINDOW} training episodes of every run: {counts['collisions_inside']} of "
        f"{counts['collisions']} collisions happened in the {len(scripted_collisions)} training scenes where "
        f"the scripted cruise at {REFERENCE_SPEED_KMH:g} km/h collides too; the agents played those scenes "
        f"{counts['inside']} times and reached the goal {counts['goals_inside']} times.",
        "",
        f"Training columns: the last {LAST} training episodes (sampled actions, scenes drawn from the "
        f"training grid); for the scripted row, all {n_train} training-grid scenes. Eval columns: `qnav eval` on "
        f"{scenes} test scenes with sampled actions, and greedy (`--deterministic`: the most likely action). "
        "The test grid is harder by construction: faster "
        "pedestrians (up to 2.85 m/s, training 2.0) that start farther away (up to 49.75 m, beyond the "
        "40 m the grid shows ahead), and no scene where the pedestrian stays put; the scripted driver "
        "shows how much of the gap that alone explains.",
        "",
        "Yield-required scenes (those where the cruise at 50 km/h collides, found by playing them in this "
        "env) and the others: episodes, goal %, collision %, near-miss %, time to goal s.",
        "",
        "| driver | seed | scenes | yield-required: n | goal % | collision % | near miss % | TTG s | "
        "other: n | goal % | collision % | near miss % | TTG s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *split_rows,
        *reference_splits,
        "",
        "![goal rate](goal_vs_episodes.png)",
        "![collision rate](collision_vs_episodes.png)",
        "![return](return_vs_episodes.png)",
    ]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines[4:table_end])


if __name__ == "__main__":
    sys.exit(study_main("learning_check", PRESETS, learning_check, Path(__file__).resolve().parent / "results"))
