"""Learning per QPU hour: which gradient estimator and which error mitigation buy the most learning
for the QPU time a hardware run would take?

The reduced Nav-Q (2 qubits, 1 layer, latent 6) trained under the noise of the FakeManilaV2 device
snapshot with 1000 shots per circuit, every combination of

- gradient: parameter-shift (``1 + 2S = 21`` circuits per input), SPSA with K = 1 and K = 4 random
  directions (``1 + 2K`` = 3 and 9 circuits per input; ``qnav.gradients``);
- mitigation: none, readout (the snapshot's readout model inverted per qubit, no extra circuits), ZNE
  (global folding at scales 1, 3, 5: three times the circuits), readout + ZNE (``qnav.mitigation``).

Per variant: the learning curve, its AUC, the final return, the driving metrics on the test grid (also
on its yield-required scenes, where a 50 km/h cruise collides), the critic gradient's agreement with
the noiseless one (the critic diagnostics, ``qnav.study.fidelity_table``), circuits, shots and the
estimated QPU hours of the run (:func:`qpu_seconds_per_episode`). "Learning" is the gain in training
return, the mean over the last 10 % of the episodes minus the mean over the first 10 % (seed ``k`` of
every variant starts from the same weights and scenes), and "learning per QPU hour" is that gain
divided by the run's QPU hours.

Engine: PennyLane (``default.mixed`` with the snapshot's Kraus channels). Both engines run the device
model; one critic update of a 125-decision episode (FakeManilaV2, 1000 shots, CPU time, one thread)
measured 0.12 s (PennyLane) against 0.36 s (Aer) for parameter-shift, 0.88 s against 2.54 s with ZNE,
0.04 s against 0.08 s for SPSA K = 1.

    python studies/hardware_budget.py --preset {smoke,quick,paper} [--executor ray] [--workers N] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from qnav import statistics
from qnav.rundir import RunDir
from qnav.study import (
    REDUCED,
    Preset,
    Variant,
    auc,
    executor_options,
    fidelity_table,
    plot_curves,
    run_dir_for,
    run_study,
    smooth,
    study_main,
    write_csv,
)

PRESETS = {
    "smoke": Preset(episodes=2, seeds=(0,), window=1, eval_limit=1, env={"max_steps": 8}, checkpoint_every=1),
    # sized to about 50 minutes of one core (docs/studies.md#studies)
    "quick": Preset(episodes=150, seeds=(0, 1, 2), window=15, eval_limit=40),
    "paper": Preset(episodes=2500, seeds=(0, 1, 2, 3, 4, 5), window=100, eval_limit=None),
}

DEVICE = "FakeManilaV2"
SHOTS = 1000
BASE = {
    "model": "navq",
    **REDUCED,
    "backend": "device",
    "engine": "pennylane",
    "device": DEVICE,
    "shots": SHOTS,
}
GRADIENTS = (
    ("parameter-shift", {"diff_method": "parameter-shift"}),
    ("SPSA K=1", {"diff_method": "spsa", "spsa_directions": 1}),
    ("SPSA K=4", {"diff_method": "spsa", "spsa_directions": 4}),
)
MITIGATIONS = ("none", "readout", "zne", "readout+zne")
VARIANTS = [
    Variant(f"{gradient}, {mitigation}", {**BASE, **over, "mitigation": mitigation})
    for gradient, over in GRADIENTS
    for mitigation in MITIGATIONS
]


# -- the cost model ---------------------------------------------------------------------------------


def qpu_seconds_per_episode(config: dict, shots_per_episode) -> np.ndarray:
    """Estimated QPU seconds of each episode of a run, from the executions it recorded (``metrics.csv``'s
    ``shots``: circuits x shots per circuit), by the trainer's own QPU-time model
    (:class:`qnav.backends.qpu_time.QPUMeter`, the one behind ``metrics.csv``'s ``est_qpu_seconds``): an
    episode's critic update is one engine call, packed into Sampler jobs; with ZNE that call holds every
    scale's folded copy of the batch (equal numbers of circuits, each folded circuit costed with its own
    duration). Readout mitigation from the device's readout model adds no circuits; any calibration
    circuits are in the shots already, costed as critic circuits.

    From the shots rather than the ``est_qpu_seconds`` column: the quick study's runs started before the
    trainer logged it, and every run has its shots."""
    from qnav import QIDEP
    from qnav.backends.qpu_time import QPUMeter
    from qnav.mitigation import FoldedCircuit, parse_scales

    circuit = QIDEP(config["qubits"], config["layers"], config["latent_dim"])
    scales = parse_scales(config["zne_scales"]) if "zne" in config["mitigation"] else (1,)
    folded = [circuit if s == 1 else FoldedCircuit(circuit, s) for s in scales]
    meter, shots = QPUMeter(config["device"]), int(config["shots"])
    out = []
    for executions in np.asarray(shots_per_episode, dtype=np.int64):
        circuits, rest = divmod(int(executions), shots * len(scales))
        if rest:
            raise ValueError(f"{executions} executions are not {len(scales)} equal batches of {shots}-shot circuits")
        out.append(meter.call_cost([(c, circuits) for c in folded], shots)[1] if circuits else 0.0)
    return np.array(out)


# -- per run and per variant ------------------------------------------------------------------------


def budget_run(out: Path, variant: Variant, seed: int, preset: Preset) -> tuple[dict, np.ndarray, np.ndarray]:
    """One run's learning, cost and driving metrics (its row of ``budget_runs.csv``), its cumulative
    QPU hours after each episode and its returns."""
    from qnav.config import TrainConfig
    from qnav.study import evaluate_on_test_grid

    run_dir = run_dir_for(out, variant, seed)
    config = TrainConfig.from_dict(RunDir(run_dir).read_config()).to_dict()
    rows = RunDir(run_dir).read_metrics()
    returns = np.array([float(r["return"]) for r in rows])
    seconds = qpu_seconds_per_episode(config, [int(float(r["shots"])) for r in rows])
    tail = max(1, len(rows) // 10)
    initial, final = float(returns[:tail].mean()), float(returns[-tail:].mean())
    hours = float(seconds.sum()) / 3600
    metrics = evaluate_on_test_grid(run_dir, preset.eval_limit)
    split = metrics.get("split", {})
    row = {
        "variant": variant.name,
        "seed": seed,
        "episodes": len(rows),
        "circuits": int(sum(float(r["circuits"]) for r in rows)),
        "shots": int(sum(float(r["shots"]) for r in rows)),
        "qpu_hours": hours,
        "initial_return": initial,
        "final_return": final,
        "gain": final - initial,
        "gain_per_qpu_hour": (final - initial) / hours if hours > 0 else math.nan,
        "auc": auc(returns, preset.window),
        "eval_goal_pct": metrics["goal_rate_pct"],
        "eval_crash_pct": metrics["crash_rate_pct"],
        "eval_near_miss_pct": metrics["near_miss_rate_pct"],
        "eval_time_to_goal_s": metrics["time_to_goal_s"],
    }
    for part, label in (("yield_required", "yield"), ("rest", "other")):
        m = split.get(part, {})
        row[f"{label}_scenes"] = m.get("episodes", 0)
        row[f"{label}_goal_pct"] = m.get("goal_rate_pct", math.nan)
        row[f"{label}_collision_pct"] = m.get("collision_rate_pct", math.nan)
    return row, np.cumsum(seconds) / 3600, returns


def return_at_budget(hours: np.ndarray, returns: np.ndarray, window: int, budget: float) -> float:
    """The smoothed training return at the last episode finished within ``budget`` QPU hours
    (NaN if even the first episode costs more)."""
    within = np.flatnonzero(np.asarray(hours) <= budget * (1 + 1e-12))
    return float(smooth(returns, window)[within[-1]]) if within.size else math.nan


def add_return_at_budget(runs: list[dict], curves: dict, window: int) -> float:
    """Adds ``return_at_budget`` to every run row: its smoothed return once it has used as many QPU
    hours as the cheapest variant's whole runs (their mean). Returns that budget in hours."""
    means = {name: np.mean([h[-1] for h in hours]) for name, (hours, _) in curves.items()}
    budget = float(min(means.values()))
    for row in runs:
        hours, returns = curves[row["variant"]]
        i = [r["seed"] for r in runs if r["variant"] == row["variant"]].index(row["seed"])
        row["return_at_budget"] = return_at_budget(hours[i], returns[i], window, budget)
    return budget


SUMMARY_KEYS = (
    "qpu_hours",
    "gain",
    "gain_per_qpu_hour",
    "return_at_budget",
    "final_return",
    "auc",
    "eval_goal_pct",
    "eval_crash_pct",
    "yield_goal_pct",
    "yield_collision_pct",
    "other_goal_pct",
    "other_collision_pct",
)


def summarise_variants(runs: list[dict]) -> list[dict]:
    """Per variant: every column's mean over seeds with its 95 % Student-t interval, and the IQM of
    learning per QPU hour with rliable's stratified-bootstrap interval."""
    table = []
    for name in dict.fromkeys(r["variant"] for r in runs):
        rows = [r for r in runs if r["variant"] == name]
        agg = {"variant": name, "seeds": len(rows), "circuits": sum(r["circuits"] for r in rows)}
        agg["shots"] = sum(r["shots"] for r in rows)
        for key in SUMMARY_KEYS:
            values = np.array([r[key] for r in rows], dtype=float)
            ci = (
                statistics.mean_interval(values)
                if np.isfinite(values).any()
                else statistics.Interval(math.nan, math.nan, math.nan, 0)
            )
            agg[f"{key}_mean"], agg[f"{key}_ci_low"], agg[f"{key}_ci_high"] = ci.estimate, ci.low, ci.high
        iqm = statistics.aggregate_interval([r["gain_per_qpu_hour"] for r in rows], "iqm")
        agg["gain_per_qpu_hour_iqm"], agg["gain_per_qpu_hour_iqm_low"] = iqm.estimate, iqm.low
        agg["gain_per_qpu_hour_iqm_high"] = iqm.high
        table.append(agg)
    return table


def _cell(row: dict, key: str, digits: int) -> str:
    mean, low, high = row[f"{key}_mean"], row[f"{key}_ci_low"], row[f"{key}_ci_high"]
    if math.isnan(mean):
        return "n/a"
    if math.isnan(low):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def pareto_front(points: list[tuple[float, float, str]]) -> list[str]:
    """Names of the points no other point dominates (at most the QPU hours and at least the
    performance, one of them strictly), ordered by QPU hours."""
    front = []
    for x, y, name in points:
        dominated = any((x2 <= x and y2 >= y) and (x2 < x or y2 > y) for x2, y2, _ in points)
        if not dominated:
            front.append((x, name))
    return [name for _, name in sorted(front)]


# -- figures ----------------------------------------------------------------------------------------

COLORS = {"parameter-shift": "tab:blue", "SPSA K=1": "tab:orange", "SPSA K=4": "tab:green"}
MARKERS = {"none": "o", "readout": "s", "zne": "^", "readout+zne": "D"}


def _style(name: str) -> tuple[str, str]:
    gradient, mitigation = name.rsplit(", ", 1)
    return COLORS.get(gradient, "k"), MARKERS.get(mitigation, "x")


def _dodge(name: str) -> float:
    """Horizontal display factor per mitigation: readout costs nothing extra, so "none" and "readout"
    (and "zne" and "readout+zne") share their QPU hours and would hide each other."""
    return (0.94, 1.06, 0.94, 1.06)[MITIGATIONS.index(name.rsplit(", ", 1)[1])]


def _error_bar(row: dict, key: str):
    """matplotlib's asymmetric error bar of ``row``'s 95 % interval of ``key`` (none for one seed)."""
    mean, low, high = row[f"{key}_mean"], row[f"{key}_ci_low"], row[f"{key}_ci_high"]
    return None if math.isnan(low) else [[mean - low], [high - mean]]


def plot_pareto(table: list[dict], path: Path, seeds: int) -> None:
    """Final performance against estimated QPU hours (log x), one point per variant: the mean over
    seeds with its 95 % interval on both axes; the Pareto front joined by a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    panels = (("final_return", "final training return (last 10 %)"), ("eval_goal_pct", "test-grid goal %"))
    fig, axes = plt.subplots(1, len(panels), figsize=(12, 4.8))
    for ax, (key, label) in zip(axes, panels, strict=True):
        points = []
        for r in table:
            color, marker = _style(r["variant"])
            x, y = r["qpu_hours_mean"], r[f"{key}_mean"]
            shift = _dodge(r["variant"])

            ax.errorbar(
                x * shift,
                y,
                xerr=_error_bar(r, "qpu_hours"),
                yerr=_error_bar(r, key),
                fmt=marker,
                color=color,
                ms=7,
                capsize=3,
                label=r["variant"],
            )
            points.append((x, y, r["variant"]))
        front = pareto_front([p for p in points if not math.isnan(p[1])])
        xy = {name: (x * _dodge(name), y) for x, y, name in points}
        ax.plot([xy[n][0] for n in front], [xy[n][1] for n in front], "k--", lw=0.8, label="Pareto front")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(f"estimated QPU hours per run ({DEVICE}, {SHOTS} shots)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(
        f"Performance against QPU time: mean over {seeds} seed(s), bars: 95 % CI (Student t); "
        "color: gradient, marker: mitigation\n(variants of equal cost drawn up to 6 % apart on the x axis "
        "so that they do not hide each other)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_return_vs_qpu_hours(curves: dict, window: int, path: Path) -> None:
    """Smoothed training return against cumulative estimated QPU hours (log x), mean over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for name, (hours, returns) in curves.items():
        color, marker = _style(name)
        n = min(len(r) for r in returns)
        x = np.mean([h[:n] for h in hours], axis=0)
        y = np.mean([smooth(r[:n], window) for r in returns], axis=0)
        ax.plot(x, y, color=color, lw=1.3, marker=marker, markevery=max(1, n // 6), ms=5, label=name)
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("cumulative estimated QPU hours")
    ax.set_ylabel(f"training return (smoothed, window {window})")
    ax.set_title("Learning against QPU time (mean over seeds)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- the study --------------------------------------------------------------------------------------


def hardware_budget(preset: Preset, out: Path, args) -> str:
    """Parameter-shift vs SPSA (K = 1, 4) x mitigation none / readout / ZNE / readout+zne under
    FakeManilaV2 device noise: learning per estimated QPU hour."""
    # Seed-major: every variant's seed 0 first, then seed 1, ..., so that an interrupted study already
    # holds complete seeds of all variants (run_study skips the finished runs of the earlier passes).
    for k in range(1, len(preset.seeds)):
        run_study(
            VARIANTS,
            dataclasses.replace(preset, seeds=preset.seeds[:k]),
            out,
            records=False,  # budget_run reads each run's directory
            **executor_options(args),
        )
    result = run_study(VARIANTS, preset, out, records=False, **executor_options(args))
    runs, curves = [], {}
    for variant in VARIANTS:
        hours, returns = [], []
        for seed in preset.seeds:
            row, h, r = budget_run(out, variant, seed, preset)
            runs.append(row)
            hours.append(h)
            returns.append(r)
        curves[variant.name] = (hours, returns)
    budget = add_return_at_budget(runs, curves, preset.window)
    table = summarise_variants(runs)
    write_csv(out / "budget_runs.csv", runs)
    write_csv(out / "budget_summary.csv", table)
    plot_pareto(table, out / "pareto_qpu_hours.png", len(preset.seeds))
    plot_return_vs_qpu_hours(curves, preset.window, out / "return_vs_qpu_hours.png")
    plot_curves(
        result,
        "return",
        preset.window,
        out / "return_vs_episodes.png",
        "return (smoothed)",
        f"Hardware budget: return, {len(preset.seeds)} seed(s), window {preset.window}",
    )
    lines = [
        "# Learning per QPU hour",
        "",
        f"Reduced Nav-Q (2 qubits, 1 layer, latent 6) under {DEVICE} device noise (gate, readout, thermal), "
        f"{SHOTS} shots per circuit, PennyLane engine; scenario 1, {preset.episodes} episodes, seeds "
        f"{list(preset.seeds)} (seed k of every variant: the same initial weights and scenes), smoothing "
        f"window {preset.window}. QPU hours: the trainer's QPU-time model (`qnav.backends.qpu_time.QPUMeter`: 250 us "
        "repetition delay per shot, 2 s assumed per job, each critic update one engine call packed into jobs), "
        "from each run's recorded shots.",
        "",
        *findings(table, runs, budget),
        "",
        "## Per variant",
        "",
        "Gain: training return over the last 10 % of episodes minus that over the first 10 %. Cells: mean over "
        "seeds [95 % CI, Student t]; learning per QPU hour also as the IQM [95 % stratified-bootstrap CI, rliable].",
        "",
        f"Return at equal QPU time: the smoothed return once a run has used {budget:.2f} QPU hours (the "
        "cheapest variant's mean per run).",
        "",
        "| variant | QPU h | circuits | gain | gain per QPU h | IQM gain per QPU h | return at equal QPU time | "
        "final return | AUC |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        lines.append(
            f"| {r['variant']} | {_cell(r, 'qpu_hours', 2)} | {r['circuits']:,} | {_cell(r, 'gain', 3)} | "
            f"{_cell(r, 'gain_per_qpu_hour', 4)} | {_iqm_cell(r)} | {_cell(r, 'return_at_budget', 3)} | "
            f"{_cell(r, 'final_return', 3)} | "
            f"{_cell(r, 'auc', 2)} |"
        )
    scenes = "all 1242" if preset.eval_limit is None else f"an even spread of {preset.eval_limit}"
    lines += [
        "",
        f"Driving on the test grid ({scenes} scenes, sampled actions) and on its yield-required scenes (where "
        "a 50 km/h cruise collides) and the others.",
        "",
        "| variant | goal % | crash % | yield-required: goal % | collision % | other: goal % | collision % |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table:
        lines.append(
            f"| {r['variant']} | {_cell(r, 'eval_goal_pct', 1)} | {_cell(r, 'eval_crash_pct', 1)} | "
            f"{_cell(r, 'yield_goal_pct', 1)} | {_cell(r, 'yield_collision_pct', 1)} | "
            f"{_cell(r, 'other_goal_pct', 1)} | {_cell(r, 'other_collision_pct', 1)} |"
        )
    n_yield = sorted({r["yield_scenes"] for r in runs})
    lines += [
        "",
        f"Yield-required scenes among the evaluated ones: {', '.join(map(str, n_yield))}.",
        "",
        "Critic fidelity: the values and gradients each update used against the noiseless twin's on the same "
        "states (docs/run-directory.md#critic-diagnostics); what mitigation and the gradient estimator change in them.",
        "",
        fidelity_table(result),
        "",
        "![Pareto](pareto_qpu_hours.png)",
        "",
        "![return vs QPU hours](return_vs_qpu_hours.png)",
        "",
        "![return](return_vs_episodes.png)",
    ]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(findings(table, runs, budget))


def findings(table: list[dict], runs: list[dict], budget: float) -> list[str]:
    """The answer, worded from the intervals: the variant with the highest IQM learning per QPU hour,
    compared with the runner-up and with unmitigated parameter-shift on paired seeds; then which
    variant has the highest return once every variant has used the cheapest variant's QPU hours."""
    ranked = sorted(table, key=lambda r: -np.nan_to_num(r["gain_per_qpu_hour_iqm"], nan=-np.inf))
    best, second = ranked[0], ranked[1]
    front = pareto_front([(r["qpu_hours_mean"], r["final_return_mean"], r["variant"]) for r in table])
    lines = ["## Finding", ""]
    if not best["gain_mean"] > 0:
        lines.append(
            "- No variant gained training return on average over these episodes, so learning per QPU hour "
            "ranks nothing; the numbers below are listed for completeness."
        )
    lines += [
        f"- Most learning per QPU hour: **{best['variant']}**, IQM "
        f"{_iqm_text(best)} return gain per QPU hour; its runs took {_cell(best, 'qpu_hours', 2)} QPU hours "
        f"and gained {_cell(best, 'gain', 3)} in return (mean [95 % CI]).",
        "- Against the runner-up " + _paired(runs, best["variant"], second["variant"]),
    ]
    reference = "parameter-shift, none"
    if reference not in (best["variant"], second["variant"]):
        lines.append("- Against " + _paired(runs, best["variant"], reference))
    at_budget = sorted(table, key=lambda r: -np.nan_to_num(r["return_at_budget_mean"], nan=-np.inf))
    top, runner = at_budget[0], at_budget[1]
    lines += [
        f"- At equal QPU time ({budget:.2f} h, the cheapest variant's whole runs): the highest smoothed return "
        f"is {top['variant']}'s, {_cell(top, 'return_at_budget', 3)}; against the next, "
        + _paired(runs, top["variant"], runner["variant"], (("return_at_budget", "return at equal QPU time"),)),
        "- Pareto front (final return against QPU hours, means): " + " -> ".join(front) + ".",
    ]
    return lines


def _iqm_cell(r: dict) -> str:
    low, high = r["gain_per_qpu_hour_iqm_low"], r["gain_per_qpu_hour_iqm_high"]
    if math.isnan(low):
        return f"{r['gain_per_qpu_hour_iqm']:.4f}"
    return f"{r['gain_per_qpu_hour_iqm']:.4f} [{low:.4f}, {high:.4f}]"


def _iqm_text(r: dict) -> str:
    if math.isnan(r["gain_per_qpu_hour_iqm_low"]):
        return f"{r['gain_per_qpu_hour_iqm']:.4f} (one seed: no interval)"
    return (
        f"{r['gain_per_qpu_hour_iqm']:.4f} [{r['gain_per_qpu_hour_iqm_low']:.4f}, "
        f"{r['gain_per_qpu_hour_iqm_high']:.4f}] (95 % stratified-bootstrap CI, {r['seeds']} seeds)"
    )


def _paired(runs: list[dict], a: str, b: str, keys=None) -> str:
    """``a`` against ``b`` on ``keys`` (default: learning per QPU hour and gain), paired seeds, with
    the probability of improvement P(a > b) and its bootstrap interval."""
    text = []
    keys = keys or (("gain_per_qpu_hour", "learning per QPU hour"), ("gain", "gain (per run)"))
    for key, what in keys:
        va = {r["seed"]: r[key] for r in runs if r["variant"] == a}
        vb = {r["seed"]: r[key] for r in runs if r["variant"] == b}
        seeds = sorted(set(va) & set(vb))
        xa, xb = np.array([va[s] for s in seeds]), np.array([vb[s] for s in seeds])
        sentence = statistics.verdict(statistics.paired_difference(xa, xb), a, b, what)
        if len(seeds) > 1:
            poi = statistics.probability_of_improvement(xa, xb)
            sentence += f" P({a} > {b}) = {poi.estimate:.2f} [{poi.low:.2f}, {poi.high:.2f}]."
        text.append(sentence)
    return f"{b}: " + " ".join(text)


if __name__ == "__main__":
    sys.exit(
        study_main(
            "hardware_budget", PRESETS, hardware_budget, Path(__file__).resolve().parent / "results", variants=VARIANTS
        )
    )
