"""Noise sweep: final return, AUC and late-training entropy of Nav-Q (parameter-shift) as functions of
depolarizing strength, gate-error strength and shots, and on a device-calibrated noise model (Qiskit
Aer, FakeManilaV2). Tests the paper's claim that noise raises exploration (entropy).

    python studies/noise_sweep.py --preset {smoke,quick,paper} [--executor ray] [--out DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from qnav.study import Preset, Variant, compare, executor_options, markdown_table, run_study, study_main

PRESETS = {
    "smoke": Preset(episodes=3, seeds=(0,), window=2, eval_limit=2, env={"max_steps": 25}, checkpoint_every=2),
    "quick": Preset(episodes=500, seeds=(0, 1), window=30, eval_limit=40),
    "paper": Preset(episodes=2500, seeds=(0, 1, 2, 3, 4, 5), window=100, eval_limit=None),
}

BASE = {"model": "navq", "qubits": 2, "layers": 1, "latent_dim": 6, "diff_method": "parameter-shift"}
# (axis, label, strength, overrides); strength 0 is the noiseless reference on every axis
DEPOLARIZING = (0.01, 0.05, 0.2)  # p2, with p1 = p2 / 10 (the authors' ratio)
GATE_ERROR = (0.01, 0.05, 0.2)
SHOTS = (100, 1000, 10000)
SWEEP = [("reference", "exact", 0.0, {})]
SWEEP += [
    ("depolarizing", f"depolarizing p2={p}", p, {"backend": "depolarizing", "p1": p / 10, "p2": p})
    for p in DEPOLARIZING
]
SWEEP += [("gate error", f"gate error eps={e}", e, {"backend": "gate-error", "gate_error": e}) for e in GATE_ERROR]
SWEEP += [("shots", f"{s} shots", s, {"backend": "shots", "shots": s}) for s in SHOTS]
SWEEP += [
    (
        "device",
        "device FakeManilaV2, 1000 shots",
        1.0,
        {"backend": "device", "engine": "aer", "device": "FakeManilaV2", "shots": 1000},
    )
]
VARIANTS = [Variant(label, {**BASE, **over}) for _, label, _, over in SWEEP]
METRICS = (("final_return", "final return"), ("auc", "AUC (smoothed return)"), ("late_entropy", "late entropy"))


def plot_sweep(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = {r["variant"]: r for r in result.table}
    ref = rows["exact"]
    axes_names = ("depolarizing", "gate error", "shots")
    fig, axes = plt.subplots(len(METRICS), len(axes_names), figsize=(11, 8), squeeze=False)
    for j, axis in enumerate(axes_names):
        points = [(s, label) for a, label, s, _ in SWEEP if a == axis]
        for i, (key, name) in enumerate(METRICS):
            ax = axes[i][j]
            xs = np.array([s for s, _ in points], dtype=float)
            ys = np.array([rows[label][f"{key}_mean"] for _, label in points])
            es = np.array([rows[label][f"{key}_std"] for _, label in points])
            ax.errorbar(xs, ys, yerr=es, fmt="o-", capsize=3, label=axis)
            ax.axhline(ref[f"{key}_mean"], color="k", lw=0.8, ls="--", label="noiseless exact")
            ax.axhspan(
                ref[f"{key}_mean"] - ref[f"{key}_std"], ref[f"{key}_mean"] + ref[f"{key}_std"], color="k", alpha=0.08
            )
            dev = rows["device FakeManilaV2, 1000 shots"]
            ax.axhline(dev[f"{key}_mean"], color="tab:red", lw=0.8, ls=":", label="device FakeManilaV2")
            ax.set_xscale("log")
            ax.set_xlabel({"depolarizing": "p2 (p1 = p2/10)", "gate error": "eps", "shots": "shots"}[axis])
            if j == 0:
                ax.set_ylabel(name)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(axis, fontsize=10)
                ax.legend(fontsize=7)
    fig.suptitle(
        f"Noise sweep (mean ± std over {len(result.table and result.runs) and result.table[0]['seeds']} seeds)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def noise_sweep(preset: Preset, out: Path, args) -> str:
    """Sweep noise strengths and shots; plot final return, AUC and late entropy with error bars."""
    result = run_study(VARIANTS, preset, out, **executor_options(args))
    plot_sweep(result, out / "noise_sweep.png")
    strongest = {
        "depolarizing": f"depolarizing p2={DEPOLARIZING[-1]}",
        "gate error": f"gate error eps={GATE_ERROR[-1]}",
        "shots": f"{SHOTS[0]} shots",
        "device": "device FakeManilaV2, 1000 shots",
    }
    lines = (
        [
            "# Noise sweep",
            "",
            f"Nav-Q parameter-shift (2 qubits, 1 layer, latent 6), scenario 1, {preset.episodes} episodes, seeds "
            f"{list(preset.seeds)}, window {preset.window}; final return and late entropy over the last 10 % of "
            "training.",
            "",
            markdown_table(result),
            "",
            "![sweep](noise_sweep.png)",
            "",
            "## Does noise raise exploration (entropy)?",
            "",
        ]
        + [
            f"- Strongest {axis}: " + compare(result, label, "exact", "late_entropy")
            for axis, label in strongest.items()
        ]
        + [
            "",
            "## Does noise hurt trainability (AUC)?",
            "",
        ]
        + [f"- Strongest {axis}: " + compare(result, label, "exact", "auc") for axis, label in strongest.items()]
    )
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines[lines.index("## Does noise raise exploration (entropy)?") :])


if __name__ == "__main__":
    sys.exit(study_main("noise_sweep", PRESETS, noise_sweep, Path(__file__).resolve().parent / "results"))
