"""Learning check: do NavA2C and Nav-Q (backprop) learn scenario 1 within 2500 episodes?

Criterion (issue "training loop"): over the last 200 training episodes at least 80 % reach the goal
and at most 10 % collide, and ``qnav eval`` on the test grid reports the same order of performance.

    python studies/learning_check.py --preset {smoke,quick,paper} [--out DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from qnav.study import Preset, Variant, plot_curves, read_run, run_dir_for, run_study, study_main

PRESETS = {
    "smoke": Preset(episodes=3, seeds=(0,), window=2, eval_limit=2, env={"max_steps": 25}, checkpoint_every=2),
    "quick": Preset(episodes=2500, seeds=(0,), window=100, eval_limit=200),
    "paper": Preset(episodes=2500, seeds=(0,), window=100, eval_limit=None),
}
VARIANTS = [
    Variant("NavA2C", {"model": "nava2c"}),
    Variant("Nav-Q backprop", {"model": "navq", "diff_method": "backprop"}),
]
LAST = 200


def learning_check(preset: Preset, out: Path, args) -> str:
    """Train NavA2C and Nav-Q (backprop) and check the learning criterion."""
    result = run_study(VARIANTS, preset, out, executor=args.executor, workers=args.workers, address=args.address,
                       progress=not args.no_progress)
    plot_curves(result, "return", preset.window, out / "return_vs_episodes.png", "return (smoothed)",
                f"Learning check: return, window {preset.window}")
    lines = ["# Learning check", "",
             f"Scenario 1, {preset.episodes} episodes, seed(s) {list(preset.seeds)}, training defaults of "
             "`qnav train`. Criterion: over the last 200 training episodes >= 80 % goal and <= 10 % collisions.",
             "", "| variant | seed | last-200 goal % | last-200 collision % | criterion | eval goal % | eval crash % | "
             "eval near-miss % | eval TTG s |", "|---|---|---|---|---|---|---|---|---|"]
    for variant in VARIANTS:
        for seed in preset.seeds:
            data = read_run(run_dir_for(out, variant, seed))
            goal = 100 * float(np.mean(data["goal"][-LAST:]))
            coll = 100 * float(np.mean(data["collision"][-LAST:]))
            ok = "met" if goal >= 80 and coll <= 10 else "NOT met"
            e = data["eval"]
            lines.append(f"| {variant.name} | {seed} | {goal:.1f} | {coll:.1f} | {ok} | {e['goal_rate_pct']:.1f} | "
                         f"{e['crash_rate_pct']:.1f} | {e['near_miss_rate_pct']:.1f} | {e['time_to_goal_s']:.2f} |")
    lines += ["", "![return](return_vs_episodes.png)"]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines[4:4 + 2 + len(VARIANTS) * len(preset.seeds)])


if __name__ == "__main__":
    sys.exit(study_main("learning_check", PRESETS, learning_check, Path(__file__).resolve().parent / "results"))
