"""Reproduce the paper's noisy-training experiment (figure "training performance under different
optimisation settings"): NavA2C, Nav-Q with backprop, Nav-Q with parameter-shift, and Nav-Q with
parameter-shift under depolarizing noise + gate error + 1000 shots, on the reduced setting
(2 qubits, 1 layer, latent 6, scenario 1), each over several seeds.

    python studies/noisy_training.py --preset {smoke,quick,paper} [--executor ray] [--out DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

from qnav.study import (
    REDUCED,
    Preset,
    Variant,
    compare,
    divergence_text,
    executor_options,
    fidelity_table,
    first_divergence,
    markdown_table,
    plot_curves,
    plot_profiles,
    robust_lines,
    run_study,
    study_main,
)

PRESETS = {
    "smoke": Preset(episodes=3, seeds=(0, 1), window=2, eval_limit=2, env={"max_steps": 25}, checkpoint_every=2),
    "quick": Preset(episodes=500, seeds=(0, 1, 2), window=50, eval_limit=50),
    # the paper's main experiments used 6 seeds; 10 give intervals that separate the variants or say they do not
    "paper": Preset(episodes=2500, seeds=tuple(range(10)), window=100, eval_limit=None),
}

VARIANTS = [
    Variant("NavA2C", {"model": "nava2c", "latent_dim": 6}),
    Variant("Nav-Q backprop", {"model": "navq", "diff_method": "backprop", **REDUCED}),
    Variant("Nav-Q parameter-shift", {"model": "navq", "diff_method": "parameter-shift", **REDUCED}),
    Variant(
        "Nav-Q parameter-shift + noise",
        {
            "model": "navq",
            "diff_method": "parameter-shift",
            "backend": "depolarizing",
            "gate_error": 0.01,
            "shots": 1000,
            **REDUCED,
        },
    ),
]


def noisy_training(preset: Preset, out: Path, args) -> str:
    """Reproduce the paper's noisy-training experiment: return and entropy curves, AUC, driving metrics."""
    result = run_study(VARIANTS, preset, out, **executor_options(args))
    plot_profiles(
        result,
        [("final_return", "final return"), ("late_goal_pct", "late goal %")],
        out / "profiles.png",
        f"Noisy training: performance profiles over {len(preset.seeds)} seeds",
    )
    plot_curves(
        result,
        "return",
        preset.window,
        out / "return_vs_episodes.png",
        "return (smoothed)",
        f"Return vs episodes, {len(preset.seeds)} seeds, window {preset.window}",
    )
    plot_curves(
        result,
        "entropy",
        preset.window,
        out / "entropy_vs_episodes.png",
        "policy entropy (smoothed)",
        f"Entropy vs episodes, {len(preset.seeds)} seeds, window {preset.window}",
    )
    names = [v.name for v in VARIANTS]
    rows = {r["variant"]: r for r in result.table}
    text = [
        "# Noisy training (the paper's parameter-shift and noise experiment)",
        "",
        f"Reduced Nav-Q (2 qubits, 1 layer, latent 6), scenario 1, {preset.episodes} episodes, "
        f"seeds {list(preset.seeds)}, curves smoothed over {preset.window} episodes. Noise: depolarizing "
        "p1 = 0.001, p2 = 0.01, gate error eps = 0.01 on the ansatz rotations, 1000 shots. Driving metrics "
        f"from `qnav eval` on {preset.eval_limit or 1242} test scenes (sampled actions).",
        "",
        markdown_table(result),
        "",
        *robust_lines(result, "profiles.png"),
        "Critic fidelity (the values and gradients each update used against the same critic's noiseless "
        "values and analytic gradients on the same hidden states):",
        "",
        fidelity_table(result),
        "",
        "![return](return_vs_episodes.png)",
        "",
        "![entropy](entropy_vs_episodes.png)",
        "",
        "## What the numbers show",
        "",
        "- Trainability (AUC of the smoothed return): " + compare(result, names[2], names[1]),
        "- Noise on top of parameter-shift: " + compare(result, names[3], names[2]),
        "- Late-training entropy, noisy vs noiseless parameter-shift (the paper: noise keeps entropy high): "
        + compare(result, names[3], names[2], "late_entropy"),
        "- Nav-Q backprop vs NavA2C: " + compare(result, names[1], names[0]),
        f"- Quantum cost: parameter-shift ran {rows[names[2]]['circuits']:,} circuits over all seeds, "
        f"backprop {rows[names[1]]['circuits']:,}; the noisy variant took {rows[names[3]]['shots']:,} shots.",
        "",
        "On an exact simulator parameter-shift and backprop compute the same gradient (tests/test_train.py "
        "checks the first update), so any gap between those two curves comes from floating-point differences "
        "that eventually flip a sampled action, not from the method. First episode whose return differs (by "
        "more than 1e-6) between the two: " + divergence_text(first_divergence(result, names[1], [names[2]])) + ".",
    ]
    (out / "summary.md").write_text("\n".join(text) + "\n")
    return "\n".join(text[text.index("## What the numbers show") :])


if __name__ == "__main__":
    sys.exit(
        study_main(
            "noisy_training", PRESETS, noisy_training, Path(__file__).resolve().parent / "results", variants=VARIANTS
        )
    )
