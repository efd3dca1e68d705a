"""Does parameter-shift learn slower than backprop? The controlled version of the paper's question.

Same seeds, exact backend: backprop, adjoint and parameter-shift (which compute the same gradient,
so their curves should coincide up to floating-point effects); then parameter-shift with 100, 1000
and 10000 shots, to show what shot noise alone changes. Also measures the variance of the critic's
parameter-shift gradient per shot count against the exact gradient.

    python studies/gradient_methods.py --preset {smoke,quick,paper} [--executor ray] [--out DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from qnav.study import (
    REDUCED,
    Preset,
    Variant,
    compare,
    divergence_text,
    executor_options,
    first_divergence,
    markdown_table,
    plot_curves,
    plot_profiles,
    robust_lines,
    run_study,
    study_main,
    write_csv,
)

PRESETS = {
    "smoke": Preset(episodes=3, seeds=(0,), window=2, eval_limit=2, env={"max_steps": 25}, checkpoint_every=2),
    "quick": Preset(episodes=400, seeds=(0, 1), window=40, eval_limit=30),
    "paper": Preset(episodes=2500, seeds=(0, 1, 2, 3, 4, 5), window=100, eval_limit=None),
}
VARIANCE_REPEATS = {"smoke": 8, "quick": 200, "paper": 500}

NAVQ = {"model": "navq", **REDUCED}
SHOTS = (100, 1000, 10000)
VARIANTS = [
    Variant("backprop", {**NAVQ, "diff_method": "backprop"}),
    Variant("adjoint", {**NAVQ, "diff_method": "adjoint"}),
    Variant("parameter-shift", {**NAVQ, "diff_method": "parameter-shift"}),
] + [
    Variant(f"parameter-shift, {s} shots", {**NAVQ, "diff_method": "parameter-shift", "backend": "shots", "shots": s})
    for s in SHOTS
]


def gradient_variance(repeats: int, seed: int = 0, env: dict | None = None) -> list[dict]:
    """Variance of the parameter-shift gradient of the critic (w.r.t. its circuit weights and its
    inputs h) over ``repeats`` shot seeds, on one episode's hidden states of a freshly initialised
    agent; compared with the exact gradient. Shot noise predicts variance proportional to 1/shots."""
    from scipy import stats  # installed with PennyLane

    from qnav import QuantumCritic, make_backend
    from qnav.config import TrainConfig
    from qnav.factory import make_agent, make_env
    from qnav.rollout import collect_episode

    torch.set_num_threads(1)
    config = TrainConfig(**{**NAVQ, "diff_method": "parameter-shift", "seed": seed, "env": env or {}})
    env_ = make_env(config)
    agent = make_agent(config, env_)
    episode = collect_episode(env_, agent, (1.2, 20.0), torch.Generator().manual_seed(seed), seed=seed)
    with torch.no_grad():
        _, h = agent.unroll(episode.grids, episode.scalars)
    state = agent.critic.state_dict()

    def grads(backend):
        critic = QuantumCritic(agent.critic.circuit, backend, "parameter-shift")
        critic.load_state_dict(state)
        x = h.clone().double().requires_grad_()
        critic.double()(x).mean().backward()
        return torch.cat([critic.weights.grad.flatten(), x.grad.flatten()]).numpy()

    exact = grads(make_backend("exact"))
    rows = []
    for shots in SHOTS:
        samples = np.stack([grads(make_backend("shots", shots=shots, seed=1000 * shots + r)) for r in range(repeats)])
        var = samples.var(0, ddof=1).mean()
        # per component: (mean - exact) in standard errors of that component's mean, t-distributed
        # with repeats - 1 degrees of freedom if the estimator is unbiased
        z = (samples.mean(0) - exact) / np.sqrt(samples.var(0, ddof=1) / repeats + 1e-300)
        rows.append(
            {
                "shots": shots,
                "repeats": repeats,
                "mean_variance": float(var),
                "variance_x_shots": float(var * shots),
                "components": int(z.size),
                "beyond_3se": int((np.abs(z) > 3).sum()),
                "expected_beyond_3se": float(z.size * 2 * stats.t.sf(3, repeats - 1)),
                # Kolmogorov-Smirnov test of all components against that t distribution
                "unbiased_p": float(stats.kstest(z, stats.t(repeats - 1).cdf).pvalue),
                "relative_error": float(np.linalg.norm(samples - exact, axis=1).mean() / np.linalg.norm(exact)),
            }
        )
    return rows


def plot_variance(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    shots = np.array([r["shots"] for r in rows])
    var = np.array([r["mean_variance"] for r in rows])
    ax.loglog(shots, var, "o-", label="measured")
    ax.loglog(shots, var[0] * shots[0] / shots, "k--", lw=0.8, label="1/shots")
    ax.set_xlabel("shots")
    ax.set_ylabel("mean gradient variance")
    ax.set_title("Critic parameter-shift gradient variance", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def gradient_methods(preset: Preset, out: Path, args) -> str:
    """Backprop vs adjoint vs parameter-shift on exact simulation, then parameter-shift with shots."""
    result = run_study(VARIANTS, preset, out, **executor_options(args))
    plot_profiles(
        result,
        [("final_return", "final return"), ("late_goal_pct", "late goal %")],
        out / "profiles.png",
        f"Gradient methods: performance profiles over {len(preset.seeds)} seeds",
    )
    plot_curves(
        result,
        "return",
        preset.window,
        out / "return_vs_episodes.png",
        "return (smoothed)",
        f"Gradient methods: return, {len(preset.seeds)} seeds, window {preset.window}",
    )
    plot_curves(
        result,
        "entropy",
        preset.window,
        out / "entropy_vs_episodes.png",
        "policy entropy (smoothed)",
        f"Gradient methods: entropy, {len(preset.seeds)} seeds, window {preset.window}",
    )
    variance = gradient_variance(VARIANCE_REPEATS[args.preset], env=preset.env)
    write_csv(out / "gradient_variance.csv", variance)
    plot_variance(variance, out / "gradient_variance.png")

    exact = [result.curves[n]["return"] for n in ("backprop", "adjoint", "parameter-shift")]
    gap = max(float(np.abs(c - exact[0]).max()) for c in exact[1:])
    # first episode (per seed) where adjoint or parameter-shift returns differ from backprop's
    diverge_text = divergence_text(first_divergence(result, "backprop", ["adjoint", "parameter-shift"]))
    lines = (
        [
            "# Gradient methods: does parameter-shift learn slower than backprop?",
            "",
            f"Reduced Nav-Q (2 qubits, 1 layer, latent 6), scenario 1, {preset.episodes} episodes, seeds "
            f"{list(preset.seeds)} (the same seeds for every method), smoothing window {preset.window}.",
            "",
            markdown_table(result),
            "",
            *robust_lines(result, "profiles.png"),
            "![return](return_vs_episodes.png)",
            "",
            "![entropy](entropy_vs_episodes.png)",
            "",
            "## What the numbers show",
            "",
            f"- Exact simulation: the largest per-episode return difference between backprop, adjoint and "
            f"parameter-shift over all seeds is {gap:.3g}; the first episode whose return differs (by more than "
            f"1e-6) from backprop's: {diverge_text}. "
            + (
                "The curves coincide: on an exact simulator the three methods are the same gradient, so the paper's "
                "slower parameter-shift curve cannot come from the method itself."
                if gap < 1e-3
                else "The curves separate: the gradients agree to about 1e-6 per update (tests), but those differences "
                "can flip a sampled action, after which the trajectories differ (floating-point divergence, "
                "not a slower method)."
            ),
            "- " + compare(result, "parameter-shift", "backprop"),
        ]
        + [
            f"- Shot noise, {s} shots: " + compare(result, f"parameter-shift, {s} shots", "parameter-shift")
            for s in SHOTS
        ]
        + [
            "",
            "## Gradient variance per shot count",
            "",
            "| shots | repeats | mean variance | variance x shots | components beyond 3 SE (expected) | "
            "unbiased: KS p-value | mean relative error |",
            "|---|---|---|---|---|---|---|",
        ]
        + [
            f"| {r['shots']} | {r['repeats']} | {r['mean_variance']:.3e} | {r['variance_x_shots']:.3e} | "
            f"{r['beyond_3se']} of {r['components']} ({r['expected_beyond_3se']:.1f}) | {r['unbiased_p']:.2f} | "
            f"{r['relative_error']:.3f} |"
            for r in variance
        ]
        + [
            "",
            "![variance](gradient_variance.png)",
            "",
            "Variance x shots stays constant when shot noise is the only error source (variance proportional to "
            "1/shots). Bias: each gradient component's mean over the repeats minus the exact gradient, in standard "
            "errors, follows a t distribution with repeats - 1 degrees of freedom if the estimator is unbiased; "
            "the table counts components beyond 3 standard errors against the count that distribution expects, "
            "and gives the Kolmogorov-Smirnov p-value of all components against it (a small p-value, say below "
            "0.01, would point to a bias).",
        ]
    )
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines[lines.index("## What the numbers show") :])


if __name__ == "__main__":
    sys.exit(
        study_main(
            "gradient_methods",
            PRESETS,
            gradient_methods,
            Path(__file__).resolve().parent / "results",
            variants=VARIANTS,
        )
    )
