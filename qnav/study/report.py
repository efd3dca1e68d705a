"""A study's tables and figures: the per-run and per-variant summaries (``runs.csv``, ``summary.csv``),
Markdown tables with confidence intervals, robust aggregates (rliable), curves and performance profiles,
and the sentences that compare variants."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import statistics
from ..rundir import atomic_write_bytes
from .curves import mean_std, smooth, summarise_run
from .design import Preset, Variant
from .records import run_data


@dataclass
class StudyResult:
    out_dir: Path
    variants: list[Variant]
    curves: dict  # variant name -> {"return", "entropy", "goal", "collision": [seeds x episodes]}
    runs: list[dict]  # one summary row per run
    table: list[dict]  # one row per variant: mean and std over seeds


def collect(variants: list[Variant], preset: Preset, out_dir: Path, records: bool = True) -> StudyResult:
    """Summarise a study's finished runs (from their records where ``records``, else their run
    directories): curves, one row per run, one row per variant; writes ``runs.csv`` and ``summary.csv``."""
    out_dir = Path(out_dir)
    curves, runs, table = {}, [], []
    for variant in variants:
        per_seed = [run_data(out_dir, variant, preset, s, records) for s in preset.seeds]
        curves[variant.name] = {
            key: np.stack([d[key] for d in per_seed]).astype(float)
            for key in ("return", "entropy", "goal", "collision")
        }
        rows = []
        for seed, data in zip(preset.seeds, per_seed, strict=True):
            row = {"variant": variant.name, "seed": seed, **summarise_run(data, preset.window)}
            rows.append(row)
            runs.append(row)
        agg = {"variant": variant.name, "seeds": len(rows)}
        for key in rows[0]:
            if key in ("variant", "seed", "episodes"):
                continue
            if key in ("circuits", "shots", "est_qpu_hours", "wall_seconds"):
                agg[key] = sum(r[key] for r in rows)  # the variant's total cost
            else:
                values = [r[key] for r in rows]
                agg[f"{key}_mean"], agg[f"{key}_std"] = mean_std(values)
                ci = mean_ci(values)
                agg[f"{key}_ci_low"], agg[f"{key}_ci_high"] = ci.low, ci.high
        table.append(agg)
    write_csv(out_dir / "runs.csv", runs)
    write_csv(out_dir / "summary.csv", table)
    return StudyResult(out_dir, variants, curves, runs, table)


def mean_ci(values) -> statistics.Interval:
    """The mean over seeds with its 95 % Student-t interval (NaN where there are no finite values)."""
    v = np.asarray(values, dtype=float)
    if np.isnan(v).all():
        return statistics.Interval(math.nan, math.nan, math.nan, 0)
    return statistics.mean_interval(v)


def write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    import io

    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(Path(path), out.getvalue().encode())


def plot_curves(result: StudyResult, key: str, window: int, path: Path, ylabel: str, title: str):
    """Smoothed curves: the mean over seeds, its 95 % confidence band (Student t over seeds, shown from
    2 seeds on), min/max dotted. (The paper draws a standard-deviation band instead.)"""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, variant in enumerate(result.variants):
        curves = np.stack([smooth(c, window) for c in result.curves[variant.name][key]])
        x = np.arange(1, curves.shape[1] + 1)
        n = curves.shape[0]
        mean = curves.mean(0)
        color = colors[i % len(colors)]
        ax.plot(x, mean, color=color, lw=1.8, label=variant.name)
        if n > 1:
            import scipy.stats

            half = scipy.stats.t.ppf(0.975, n - 1) * curves.std(0, ddof=1) / math.sqrt(n)
            ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.18, lw=0)
        ax.plot(x, curves.min(0), color=color, lw=0.7, ls=":")
        ax.plot(x, curves.max(0), color=color, lw=0.7, ls=":")
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title}\nline: mean over seeds; band: its 95 % CI; dotted: min / max", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return fig


# the per-run scores an IQM table and the performance profiles summarise: (key, label, digits)
AGGREGATES = (
    ("auc", "AUC (smoothed return)", 1),
    ("final_return", "final return", 3),
    ("late_goal_pct", "late goal %", 1),
    ("late_entropy", "late entropy", 3),
)


def _run_scores(result: StudyResult, variant: str, key: str) -> np.ndarray:
    values = np.array([r[key] for r in result.runs if r["variant"] == variant], dtype=float)
    return values[np.isfinite(values)]


def iqm_table(result: StudyResult, keys=AGGREGATES) -> str:
    """Per variant, each score's interquartile mean over the seeds with its 95 % stratified-bootstrap
    interval (rliable, :func:`qnav.statistics.aggregate_interval`). rliable's IQM is
    ``scipy.stats.trim_mean(scores, 0.25)``: it drops ``int(n / 4)`` runs at each end, so from 4 seeds on
    one collapsed run drags the mean but not the IQM, and below 4 seeds the IQM is the mean."""
    head = "| variant | seeds | " + " | ".join(label for _, label, _ in keys) + " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for variant in result.variants:
        seeds = sum(r["variant"] == variant.name for r in result.runs)
        cells = []
        for key, _, digits in keys:
            scores = _run_scores(result, variant.name, key)
            if scores.size == 0:
                cells.append("n/a")
                continue
            ci = statistics.aggregate_interval(scores, "iqm")
            cell = (
                f"{ci.estimate:.{digits}f}"
                if math.isnan(ci.low)
                else f"{ci.estimate:.{digits}f} [{ci.low:.{digits}f}, {ci.high:.{digits}f}]"
            )
            # a score some runs lack (an evaluation not made) says over how many it is
            cells.append(cell if scores.size == seeds else f"{cell} ({scores.size} seed{'s' * (scores.size != 1)})")
        lines.append(f"| {variant.name} | {seeds} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Cells: interquartile mean over seeds [95 % stratified bootstrap interval, rliable]: the mean after "
        "dropping int(n / 4) runs at each end (none below 4 seeds, where it is the mean; 2 of 10 at each end). "
        "A bootstrap interval never reaches beyond the runs' own range, so with few seeds it is narrower than "
        "the Student-t interval of the mean, and less to be trusted.",
    ]
    return "\n".join(lines)


def robust_lines(result: StudyResult, profiles: str | None = None) -> list[str]:
    """A summary's robust-aggregate block: the IQM table, the runs that stopped driving, and, when
    ``profiles`` names the figure, its image line."""
    lines = [
        "The same runs as robust aggregates (from 4 seeds on, one collapsed run drags the mean but not the IQM):",
        "",
        iqm_table(result),
        "",
        stopped_runs(result),
        "",
    ]
    return lines + ([f"![profiles]({profiles})", ""] if profiles else [])


def plot_profiles(result: StudyResult, keys, path: Path, title: str, points: int = 101):
    """Performance profiles (rliable's ``create_performance_profile``): for each score in ``keys``
    (``(key, label)`` pairs), the fraction of a variant's runs that score above each threshold, with
    its 95 % bootstrap band; one panel per score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 3.8), squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    # one colour per variant in every panel, also where a variant has no scores for a panel
    colors = {v.name: cycle[i % len(cycle)] for i, v in enumerate(result.variants)}
    for ax, (key, label) in zip(axes[0], keys, strict=True):
        scores = {v.name: _run_scores(result, v.name, key) for v in result.variants}
        scores = {name: s for name, s in scores.items() if s.size}
        if not scores:
            continue
        every = np.concatenate(list(scores.values()))
        taus = np.linspace(every.min(), every.max(), points)
        profiles, bands = statistics.performance_profile(scores, taus)
        for name in scores:
            color = colors[name]
            ax.plot(
                taus,
                profiles[name],
                color=color,
                lw=1.6,
                label=f"{name} ({scores[name].size} run{'s' * (scores[name].size != 1)})",
            )
            ax.fill_between(taus, bands[name][0], bands[name][1], color=color, alpha=0.15, lw=0)
        ax.set_xlabel(f"{label} threshold")
        ax.set_ylabel("fraction of runs above")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title}\nline: fraction of runs above the threshold; band: 95 % bootstrap CI", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig


def fmt(row: dict, key: str, digits: int = 3) -> str:
    """``mean [low, high]``: the mean over seeds and its 95 % interval (no interval for one seed)."""
    mean, low, high = row[f"{key}_mean"], row.get(f"{key}_ci_low", math.nan), row.get(f"{key}_ci_high", math.nan)
    if isinstance(mean, float) and math.isnan(mean):
        return "n/a"
    if isinstance(low, float) and math.isnan(low):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def qpu_hours(row: dict) -> str:
    """A variant's estimated QPU hours, or ``-`` where the runs were not on backend ``device``."""
    hours = row.get("est_qpu_hours", math.nan)
    if hours != hours:
        return "-"
    return f"{hours:,.1f}" if hours >= 10 else f"{hours:.3g}"


def markdown_table(result: StudyResult) -> str:
    """One row per variant: each metric as the mean over seeds with its 95 % confidence interval."""
    head = (
        "| variant | seeds | AUC (smoothed return) | final return | late entropy | late goal % | "
        "late collision % | eval crash % | eval near-miss % | eval TTG s | circuits | shots | est. QPU h |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in result.table:
        lines.append(
            f"| {r['variant']} | {r['seeds']} | {fmt(r, 'auc', 2)} | {fmt(r, 'final_return')} | "
            f"{fmt(r, 'late_entropy')} | {fmt(r, 'late_goal_pct', 1)} | {fmt(r, 'late_collision_pct', 1)} | "
            f"{fmt(r, 'eval_crash_rate_pct', 1)} | {fmt(r, 'eval_near_miss_rate_pct', 1)} | "
            f"{fmt(r, 'eval_time_to_goal_s', 2)} | {r['circuits']:,} | {r['shots']:,} | {qpu_hours(r)} |"
        )
    lines += [
        "",
        "Cells: mean over seeds [95 % confidence interval, Student t over seeds]. Circuits, shots and est. QPU h: "
        "totals over seeds; est. QPU h is qnav.hardware's estimate for backend 'device' ('-' for other backends).",
    ]
    return "\n".join(lines)


FIDELITY = (
    ("value_rmse", "value RMSE", 4),
    ("value_bias", "value bias", 4),
    ("grad_cos_weights", "grad cos: circuit weights", 3),
    ("grad_cos_head", "grad cos: head", 3),
    ("grad_cos_hidden", "grad cos: hidden states", 3),
    ("grad_relerr_hidden", "grad rel. error: hidden", 3),
    ("value_explained_variance", "explained variance", 3),
)


def fidelity_table(result: StudyResult) -> str:
    """The critic diagnostics per variant (each run's mean over its updates, then mean over seeds with
    the 95 % interval): how far the values and gradients the noisy critic used were from its noiseless
    twin's on the same states (docs/run-directory.md#critic-diagnostics)."""
    head = "| variant | seeds | " + " | ".join(name for _, name, _ in FIDELITY) + " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in result.table:
        cells = " | ".join(fmt(r, key, digits) for key, _, digits in FIDELITY)
        lines.append(f"| {r['variant']} | {r['seeds']} | {cells} |")
    lines += [
        "",
        "Cells: per run the mean over its updates, then the mean over seeds [95 % confidence interval]. "
        "On a noiseless backend RMSE is 0 and the cosines 1; NavA2C has only the explained variance.",
    ]
    return "\n".join(lines)


def stopped_runs(result: StudyResult) -> str:
    """Per variant, the seeds whose policy no longer reaches the goal at the end of training (late goal
    rate 0 %, the last 10 % of episodes): a run that stopped driving, which no mean over seeds shows by
    itself. One sentence, for a summary."""
    parts = []
    for variant in result.variants:
        rows = [r for r in result.runs if r["variant"] == variant.name]
        seeds = [r["seed"] for r in rows if r["late_goal_pct"] == 0.0]
        parts.append(f"{variant.name} {len(seeds)} of {len(rows)}" + (f" (seeds {seeds})" if seeds else ""))
    return "Runs that no longer reach the goal at the end (late goal rate 0 %): " + "; ".join(parts) + "."


def first_divergence(result: StudyResult, reference: str, others, tol: float = 1e-6) -> list[tuple[int, int | None]]:
    """Per seed, the first episode whose return differs by more than ``tol`` between ``reference`` and
    any of the ``others`` (None: never). Variants that compute the same gradient on an exact simulator
    train the same run until a floating-point difference flips one sampled action."""
    base = result.curves[reference]["return"]
    seeds = [r["seed"] for r in result.runs if r["variant"] == reference]
    out = []
    for i, seed in enumerate(seeds):
        differs = np.zeros(base.shape[1], dtype=bool)
        for name in others:
            differs |= np.abs(result.curves[name]["return"][i] - base[i]) > tol
        out.append((seed, int(np.argmax(differs)) if differs.any() else None))
    return out


def divergence_text(pairs: list[tuple[int, int | None]]) -> str:
    return ", ".join(f"seed {s}: {'never' if e is None else f'episode {e}'}" for s, e in pairs)


def per_seed(result: StudyResult, variant: str, key: str) -> dict[int, float]:
    """``{seed: value}`` of one summary column for one variant."""
    return {r["seed"]: float(r[key]) for r in result.runs if r["variant"] == variant}


def compare(result: StudyResult, a: str, b: str, key: str = "auc") -> str:
    """A sentence comparing two variants on ``key``, worded from the 95 % interval of the paired
    per-seed difference (seed ``k`` of both variants shares scenes and initial weights), with the
    probability of improvement ``P(a > b)`` and its bootstrap interval."""
    va, vb = per_seed(result, a, key), per_seed(result, b, key)
    seeds = sorted(set(va) & set(vb))
    if not seeds:
        raise ValueError(f"variants {a!r} and {b!r} share no seeds")
    xa, xb = np.array([va[s] for s in seeds]), np.array([vb[s] for s in seeds])
    diff = statistics.paired_difference(xa, xb)
    text = statistics.verdict(diff, a, b, key)
    if len(seeds) > 1:
        poi = statistics.probability_of_improvement(xa, xb)
        text += f" P({a} > {b}) = {poi.estimate:.2f} [{poi.low:.2f}, {poi.high:.2f}]."
    return text


__all__ = [
    "AGGREGATES",
    "FIDELITY",
    "StudyResult",
    "collect",
    "compare",
    "divergence_text",
    "fidelity_table",
    "first_divergence",
    "fmt",
    "iqm_table",
    "markdown_table",
    "mean_ci",
    "per_seed",
    "plot_curves",
    "plot_profiles",
    "qpu_hours",
    "robust_lines",
    "stopped_runs",
    "write_csv",
]
