"""Learnability under noise: the paper's effective-dimension table, Fisher spectra, gradient scaling.

1. The Nav-Q paper's table "ED" (p = 32 critic inputs): the six Nav-Q critics (4 and 6 qubits, 1-3
   layers) and NavA2C's critic, exact. The paper states neither the input distribution, the number of
   input samples N, nor n and gamma; this study uses standard-normal inputs (qiskit-machine-learning's
   default), fits n and gamma to the paper's seven ED values (least squares in log ED) and reports how
   the numbers move with n, gamma, N and a uniform(-1, 1) input distribution (the LSTM state range).
2. The same critics under depolarizing noise (p2 = 0.01, 0.05, 0.2), shots (100, 1000) and the
   FakeManilaV2 device model (5 qubits: the 4-qubit critics only), at the fitted n and gamma, with the
   same weight and input samples as the exact row.
3. Fisher spectra (top 50 eigenvalues of the average normalised Fisher, log scale), exact vs noisy.
4. Gradient variance vs depth and qubits, exact and depolarizing, with fitted decay rates.

The Fisher is the regression Fisher over all critic parameters (:mod:`qnav.analysis.fisher`).

    python studies/learnability.py --preset {smoke,quick,paper} [--out DIR]
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from qnav.study import REDUCED, study_main, write_csv

# The paper's table "ED": (qubits, layers) -> (d, ED, normalised ED); (0, 0) is NavA2C.
PAPER = {
    (4, 1): (29, 8.14, 0.28),
    (4, 2): (53, 10.79, 0.20),
    (4, 3): (77, 13.30, 0.17),
    (6, 1): (31, 6.76, 0.22),
    (6, 2): (55, 9.11, 0.17),
    (6, 3): (79, 12.97, 0.16),
    (0, 0): (2305, 56.65, 0.02),
}
INPUT_DIM = 32


# The agents section 5 trains when --agents names none: the reduced Nav-Q critic (2 qubits, 1 layer,
# latent 6, the training default) and a 4-qubit critic on the paper's p = 32 latent (the table's 4q 1L).
AGENTS = (
    ("Nav-Q 2q 1L latent 6", {"model": "navq", **REDUCED}),
    ("Nav-Q 4q 1L latent 32", {"model": "navq", "qubits": 4, "layers": 1, "latent_dim": 32}),
)


@dataclass(frozen=True)
class LearnPreset:
    critics: tuple  # (qubits, layers); (0, 0) is NavA2C
    inputs: int  # N input samples of the main table
    weight_samples: int  # M parameter samples
    noisy_weight_samples: int  # M for the noisy rows (density matrices, parameter-shift)
    depolarizing: tuple  # p2 values
    shots: tuple
    device: tuple  # critics run on the FakeManilaV2 model (Aer density matrices: slow)
    device_weight_samples: int
    sensitivity_inputs: tuple  # other N for the sensitivity table (exact)
    grad_qubits: tuple  # exact gradient grid
    grad_noisy_qubits: tuple
    grad_layers: tuple
    grad_noise: tuple  # p2 values
    grad_samples: int
    # trained critics (section 5): agents trained here when --agents names none
    agents: tuple = ()  # (name, TrainConfig overrides)
    agent_episodes: int = 0  # training episodes of each agent
    agent_env: tuple = ()  # env overrides of the agents' training, as (key, value) pairs
    trained_episodes: int = 0  # episodes played to collect the hidden states


PRESETS = {
    "smoke": LearnPreset(
        critics=((4, 1), (0, 0)),
        inputs=8,
        weight_samples=2,
        noisy_weight_samples=2,
        depolarizing=(0.05,),
        shots=(100,),
        device=(),
        device_weight_samples=1,
        sensitivity_inputs=(),
        grad_qubits=(2, 3),
        grad_noisy_qubits=(2,),
        grad_layers=(1, 2, 3),
        grad_noise=(0.05,),
        grad_samples=10,
        agents=AGENTS[:1],
        agent_episodes=2,
        agent_env=(("max_steps", 10),),
        trained_episodes=2,
    ),
    "quick": LearnPreset(
        critics=tuple(PAPER),
        inputs=32,
        weight_samples=20,
        noisy_weight_samples=4,
        depolarizing=(0.01, 0.05, 0.2),
        shots=(100, 1000),
        device=((4, 1),),
        device_weight_samples=4,
        sensitivity_inputs=(),
        grad_qubits=(2, 3, 4, 5, 6, 7, 8),
        grad_noisy_qubits=(2, 3, 4, 5),
        grad_layers=(1, 2, 3, 4, 5, 6, 7, 8),
        grad_noise=(0.01, 0.05),
        grad_samples=100,
        agents=AGENTS,
        agent_episodes=200,
        trained_episodes=20,
    ),
    "paper": LearnPreset(
        critics=tuple(PAPER),
        inputs=32,
        weight_samples=100,
        noisy_weight_samples=50,
        depolarizing=(0.01, 0.05, 0.2),
        shots=(100, 1000),
        device=((4, 1), (4, 2), (4, 3)),
        device_weight_samples=20,
        sensitivity_inputs=(100, 1000),
        grad_qubits=(2, 3, 4, 5, 6, 7, 8),
        grad_noisy_qubits=(2, 3, 4, 5, 6),
        grad_layers=(1, 2, 3, 4, 5, 6, 7, 8),
        grad_noise=(0.01, 0.05),
        grad_samples=500,
        agents=AGENTS,
        agent_episodes=2500,
        trained_episodes=100,
    ),
}
N_GRID = np.unique(np.round(np.logspace(2, 6, 33)))  # data-set sizes n searched
GAMMAS = (1.0, 0.5, 0.1)


def critic_name(key) -> str:
    return "NavA2C" if key == (0, 0) else f"Nav-Q {key[0]}q {key[1]}L"


def make_critic(key, noise: dict | None = None):
    import qnav

    if key == (0, 0):
        return qnav.ClassicalCritic(INPUT_DIM)
    noise = noise or {"name": "exact"}
    backend = qnav.make_backend(**noise, seed=0)
    return qnav.QuantumCritic(qnav.QIDEP(*key, INPUT_DIM), backend, backend.diff_methods[0])


def draw_inputs(n: int, dist: str, seed: int = 0, dim: int = INPUT_DIM) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    if dist == "normal":
        return torch.randn(n, dim, generator=gen, dtype=torch.float64)
    return torch.rand(n, dim, generator=gen, dtype=torch.float64) * 2 - 1


def fisher_for(key, x, m, noise=None):
    from qnav.analysis import fisher_samples, sample_weights

    critic = make_critic(key, noise)
    ws = sample_weights(critic, m, seed=0)
    t = time.perf_counter()
    fs = fisher_samples(critic, x, ws)
    return fs, time.perf_counter() - t


def ed_se(fs, n, gamma, boots: int = 200) -> float:
    """Bootstrap standard error of ED over the weight samples (inputs fixed)."""
    from qnav.analysis import effective_dimension_from_eigenvalues

    rng = np.random.default_rng(0)
    lam = fs.normalised_eigenvalues()
    m = len(lam)
    if m < 2:
        return float("nan")
    return float(
        np.std([effective_dimension_from_eigenvalues(lam[rng.integers(0, m, m)], n, gamma) for _ in range(boots)])
    )


def fit_n_gamma(fishers: dict) -> tuple[float, float, float]:
    """(n, gamma, rms log error) minimising the squared log error against the paper's ED values."""
    best = None
    for gamma in GAMMAS:
        ns = N_GRID[gamma * N_GRID / (2 * math.pi * np.log(N_GRID)) > 1]
        err = np.zeros(len(ns))
        for key, fs in fishers.items():
            err += (np.log(fs.effective_dimension(ns, gamma)) - math.log(PAPER[key][1])) ** 2
        i = int(np.argmin(err))
        rms = math.sqrt(err[i] / len(fishers))
        if best is None or rms < best[2]:
            best = (float(ns[i]), gamma, rms)
    return best


def ordering(rows) -> dict:
    """The paper's ordering: every Nav-Q above NavA2C (normalised ED), normalised ED falling with layers."""
    by = {(r["qubits"] or 0, r["layers"] or 0): r["normalised_ed"] for r in rows}
    out = {}
    if (0, 0) in by:
        out["every Nav-Q above NavA2C"] = all(v > by[(0, 0)] for k, v in by.items() if k != (0, 0))
    for q in (4, 6):
        vals = [by[(q, layer)] for layer in (1, 2, 3) if (q, layer) in by]
        if len(vals) > 1:
            out[f"{q} qubits: falls with layers"] = bool(np.all(np.diff(vals) < 0))
    return out


def table_rows(fishers, times, noise_label, n, gamma, n_inputs, dist, m):
    rows = []
    for key, fs in fishers.items():
        ed = fs.effective_dimension(n, gamma)
        d, paper_ed, paper_norm = PAPER[key]
        rows.append(
            {
                "critic": critic_name(key),
                "qubits": key[0] or "",
                "layers": key[1] or "",
                "d": fs.d,
                "noise": noise_label,
                "inputs": dist,
                "N": n_inputs,
                "M": m,
                "n": n,
                "gamma": gamma,
                "ed": round(ed, 3),
                "ed_se": round(ed_se(fs, n, gamma), 3),
                "normalised_ed": round(ed / fs.d, 4),
                "paper_ed": paper_ed,
                "paper_normalised": paper_norm,
                "seconds": round(times[key], 2),
            }
        )
    return rows


def noise_settings(preset: LearnPreset):
    settings = [(f"depolarizing p2={p}", {"name": "depolarizing", "p2": p}) for p in preset.depolarizing]
    settings += [(f"shots={s}", {"name": "shots", "shots": s}) for s in preset.shots]
    if preset.device:
        settings.append(("device FakeManilaV2, shots=1000", {"name": "device", "engine": "aer", "shots": 1000}))
    # the device model has 5 qubits: the 6-qubit critics do not fit on it
    return settings


def plot_spectra(spectra: dict, critics, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 4
    rows_ = math.ceil(len(critics) / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(3.2 * cols, 2.6 * rows_), squeeze=False)
    for ax, key in zip(axes.flat, critics, strict=False):
        for label, spec in spectra[key].items():
            top = spec[:50]
            top = top[top > 1e-10 * top[0]]  # numerically zero (rank deficient) eigenvalues left out
            ax.semilogy(np.arange(1, len(top) + 1), np.maximum(top, 1e-12), ".-", ms=3, lw=0.8, label=label)
        ax.set_title(critic_name(key), fontsize=9)
        ax.set_xlabel("eigenvalue index", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(critics) :]:
        ax.axis("off")
    axes.flat[0].set_ylabel("normalised Fisher eigenvalue", fontsize=8)
    axes.flat[0].legend(fontsize=6)
    fig.suptitle("Fisher spectra: top 50 eigenvalues of the average normalised Fisher", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_gradients(rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    styles = {"exact": "-", "depolarizing p2=0.01": "--", "depolarizing p2=0.05": ":"}
    qubits = sorted({r["qubits"] for r in rows})
    colors = dict(zip(qubits, plt.cm.viridis(np.linspace(0, 0.9, len(qubits))), strict=True))
    for (noise, q), group in _groups(rows, ("noise", "qubits")).items():
        layers = [r["layers"] for r in group]
        var = np.array([r["mean_variance"] for r in group])
        se = np.array([r["se"] for r in group])
        a.errorbar(
            layers,
            var,
            yerr=se,
            ls=styles.get(noise, "-."),
            color=colors[q],
            marker="o",
            ms=3,
            lw=1,
            label=f"{q}q {noise}",
        )
    a.set_yscale("log")
    a.set_xlabel("layers")
    a.set_ylabel("mean Var[dV/dw]")
    a.set_title("gradient variance vs depth", fontsize=10)
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=5, ncol=2)
    deepest = max(r["layers"] for r in rows)
    for noise, group in _groups([r for r in rows if r["layers"] == deepest], ("noise",)).items():
        b.errorbar(
            [r["qubits"] for r in group],
            [r["mean_variance"] for r in group],
            yerr=[r["se"] for r in group],
            ls=styles.get(noise[0], "-."),
            marker="o",
            ms=3,
            label=noise[0],
        )
    b.set_yscale("log")
    b.set_xlabel("qubits")
    b.set_title(f"gradient variance vs qubits, {deepest} layers", fontsize=10)
    b.grid(alpha=0.3, which="both")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _groups(rows, keys):
    """Rows grouped by the values of ``keys`` (a tuple key), in first-seen order."""
    out: dict = {}
    for r in rows:
        out.setdefault(tuple(r[key] for key in keys), []).append(r)
    return out


def gradient_study(preset: LearnPreset):
    from qnav.analysis.gradient_variance import fit_decay, variance_summary, weight_gradients
    from qnav.noise import Depolarizing

    rows, fits = [], []
    settings = [("exact", None, preset.grad_qubits)] + [
        (f"depolarizing p2={p}", Depolarizing(p2=p), preset.grad_noisy_qubits) for p in preset.grad_noise
    ]
    for label, dep, qubits in settings:
        for q in qubits:
            group = []
            for layers in preset.grad_layers:
                grads = weight_gradients(q, layers, preset.grad_samples, dep, seed=q * 100 + layers, chunks=4)
                row = {"noise": label, "qubits": q, "layers": layers, **variance_summary(grads)}
                rows.append(row)
                group.append(row)
            if len(group) >= 3:
                fit = fit_decay(
                    [r["layers"] for r in group], [r["mean_variance"] for r in group], [r["se"] for r in group]
                )
                fits.append({"noise": label, "versus": "layers", "qubits": q, "layers": "", **fit})
        deepest = [r for r in rows if r["noise"] == label and r["layers"] == max(preset.grad_layers)]
        if len(deepest) >= 3:
            fit = fit_decay(
                [r["qubits"] for r in deepest], [r["mean_variance"] for r in deepest], [r["se"] for r in deepest]
            )
            fits.append({"noise": label, "versus": "qubits", "qubits": "", "layers": max(preset.grad_layers), **fit})
    return rows, fits


def train_agents(preset: LearnPreset, out: Path) -> list[Path]:
    """The preset's agents, trained under ``out/agents/`` (resumed if interrupted, reused if finished)."""
    import re

    from qnav.config import TrainConfig
    from qnav.rundir import RunDir
    from qnav.trainer import train

    dirs = []
    for name, overrides in preset.agents:
        config = TrainConfig(**overrides, episodes=preset.agent_episodes, seed=0, env=dict(preset.agent_env)).validate()
        run_dir = out / "agents" / re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
        run = RunDir(run_dir)
        if run.exists():  # another configuration in this folder is refused, not silently reused
            checkpoint = run.load_checkpoint()
            config.check_resume(TrainConfig.from_dict(run.read_config()), checkpoint["episode"] if checkpoint else 0)
        if not run.final_path.exists() or TrainConfig.from_dict(run.read_config()).episodes != config.episodes:
            train(config, run_dir, resume=run.exists(), progress=False)
        dirs.append(run_dir)
    return dirs


def single_point_eds(fs, n, gamma) -> np.ndarray:
    """ED of each weight sample alone (its Fisher normalised by its own trace, M = 1): the numbers a single
    trained parameter vector is compared with."""
    from qnav.analysis import effective_dimension_from_eigenvalues

    lam = fs.eigenvalues * fs.d / np.maximum(fs.eigenvalues.sum(1, keepdims=True), 1e-300)
    return np.array([effective_dimension_from_eigenvalues(row[None], n, gamma) for row in lam])


def trained_study(run_dirs, preset: LearnPreset, n, gamma):
    """Fisher and ED of each trained critic over its agent's hidden states, beside random inputs and
    random weights (2 x 2: inputs random/trained x weights random/trained)."""
    from qnav.analysis import fisher_samples, sample_weights
    from qnav.analysis.trained import agent_inputs, trained_parameters
    from qnav.rundir import RunDir

    rows, spectra = [], {}
    for run_dir in run_dirs:
        collected = agent_inputs(run_dir, preset.trained_episodes, seed=0)
        critic, config = collected.critic, collected.config
        x_trained = collected.sample(preset.inputs, seed=0)
        x_random = draw_inputs(len(x_trained), "normal", seed=0, dim=config.latent_dim)
        ws = sample_weights(critic, preset.weight_samples, seed=0)
        theta = trained_parameters(critic)
        metrics = RunDir(run_dir).read_metrics()
        late = metrics[-min(50, len(metrics)) :]
        label = Path(run_dir).name
        for inputs_label, x in (("normal(0,1)", x_random), ("agent hidden states", x_trained)):
            random_fs = fisher_samples(critic, x, ws)
            trained_fs = fisher_samples(critic, x, theta)
            single = single_point_eds(random_fs, n, gamma)
            trained_ed = trained_fs.effective_dimension(n, gamma)
            spectra[label, inputs_label] = {"random weights": random_fs.spectrum(), "trained": trained_fs.spectrum()}
            rows.append(
                {
                    "agent": label,
                    "model": config.model,
                    "qubits": config.qubits if config.model == "navq" else "",
                    "layers": config.layers if config.model == "navq" else "",
                    "latent_dim": config.latent_dim,
                    "backend": critic.backend.describe() if hasattr(critic, "backend") else "classical",
                    "d": random_fs.d,
                    "trained_episodes": len(metrics),
                    "late_return": round(float(np.mean([float(r["return"]) for r in late])), 3),
                    "late_goal_rate": round(float(np.mean([float(r["goal"]) for r in late])), 3),
                    "inputs": inputs_label,
                    "N": len(x),
                    "pooled_states": len(collected.inputs),
                    "input_std": round(float(x.std(0).mean()), 4),
                    "M": len(ws),
                    "n": n,
                    "gamma": gamma,
                    "ed_random_weights": round(random_fs.effective_dimension(n, gamma), 3),
                    "ed_random_weights_se": round(ed_se(random_fs, n, gamma), 3),
                    "single_point_ed_mean": round(float(single.mean()), 3),
                    "single_point_ed_sd": round(float(single.std(ddof=1)), 3) if len(single) > 1 else float("nan"),
                    "ed_trained": round(trained_ed, 3),
                    "trained_percentile": round(float(np.mean(single < trained_ed)) * 100, 1),
                    "normalised_random": round(random_fs.effective_dimension(n, gamma) / random_fs.d, 4),
                    "normalised_trained": round(trained_ed / random_fs.d, 4),
                    "fisher_trace_random": float(random_fs.trace),
                    "fisher_trace_trained": float(trained_fs.trace),
                }
            )
    return rows, spectra


def load_average() -> str:
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg()) + " (1, 5, 15 min)"
    except OSError:
        return "unknown"


def trained_section(rows, preset: LearnPreset, args) -> list[str]:
    if not rows:
        return []
    given = bool(getattr(args, "agents", None))
    source = (
        "the runs named by --agents"
        if given
        else f"{preset.agent_episodes} training episodes each (seed 0, training defaults), trained by this study"
    )
    lines = [
        "## Trained critics: the agent's hidden states as inputs",
        "",
        f"Agents: {source}. Inputs: N = {preset.inputs} LSTM hidden states drawn from all states of "
        f"{preset.trained_episodes} episodes the trained actor played on training scenes (the states the "
        "critic is trained on), beside N standard-normal inputs of the same size. `random weights`: ED over "
        f"M = {preset.weight_samples} weight samples (+- bootstrap SE); `single-point`: the ED of each weight "
        "sample alone (its Fisher normalised by its own trace), mean +- sd over the M samples; `trained`: the "
        "single-point ED at the trained parameters, and the share of random single-point EDs below it.",
        "",
    ]
    lines += md_table(
        rows,
        [
            ("agent", lambda r: r["agent"]),
            ("d", lambda r: str(r["d"])),
            ("late return / goal", lambda r: f"{r['late_return']:.2f} / {r['late_goal_rate']:.2f}"),
            ("inputs", lambda r: r["inputs"]),
            ("input std", lambda r: f"{r['input_std']:.3f}"),
            ("random weights", lambda r: f"{r['ed_random_weights']:.2f} +- {r['ed_random_weights_se']:.2f}"),
            ("single-point", lambda r: f"{r['single_point_ed_mean']:.2f} +- {r['single_point_ed_sd']:.2f}"),
            ("trained", lambda r: f"{r['ed_trained']:.2f}"),
            ("trained above", lambda r: f"{r['trained_percentile']:.0f} %"),
            ("tr F random / trained", lambda r: f"{r['fisher_trace_random']:.3g} / {r['fisher_trace_trained']:.3g}"),
        ],
    )
    note = "`late return / goal`: mean over the last 50 training episodes. Rows in trained_critics.csv."
    return lines + ["", note, ""]


def md_table(rows, cols) -> list[str]:
    lines = ["| " + " | ".join(c for c, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(f(r) for _, f in cols) + " |")
    return lines


def add_arguments(parser) -> None:
    parser.add_argument(
        "--agents",
        nargs="+",
        metavar="DIR",
        default=None,
        help="trained run directories whose critics are analysed over their agents' hidden states "
        "(default: train the preset's agents under OUT/agents/)",
    )


def check_agents(dirs) -> None:
    """Refuse --agents folders that hold no trained run before any computing starts."""
    from qnav.rundir import RunDir

    for d in dirs or ():
        run = RunDir(d)
        if not run.exists() or run.load_checkpoint(final_first=True) is None:
            raise ValueError(f"--agents {d}: not a qnav run directory with a checkpoint")


def sensitivity(exact: dict, preset: LearnPreset, n: float, gamma: float) -> tuple[list[dict], list[dict]]:
    """The exact ED around the fit: per critic at n / 10, 10 n and the other gammas of ``GAMMAS`` (same
    Fisher samples), and on new inputs (uniform, and the preset's other N). Returns the table (one row
    per critic) and every new input set's own rows (``ed_sensitivity_rows.csv``)."""
    table = []
    for key, fs in exact.items():
        row = {
            "critic": critic_name(key),
            "d": fs.d,
            "paper_ed": PAPER[key][1],
            "fitted": round(fs.effective_dimension(n, gamma), 2),
        }
        for other_n in (n / 10, n * 10):
            valid = gamma * other_n / (2 * math.pi * math.log(other_n)) > 1
            row[f"n={other_n:g}"] = round(fs.effective_dimension(other_n, gamma), 2) if valid else ""
        for other_gamma in GAMMAS:
            if other_gamma != gamma:
                row[f"gamma={other_gamma}"] = round(fs.effective_dimension(n, other_gamma), 2)
        table.append(row)
    input_sets = [("uniform(-1,1)", preset.inputs, "uniform")]
    input_sets += [(f"N={k}", k, "normal") for k in preset.sensitivity_inputs]
    rows = []
    for label, count, dist in input_sets:
        inputs = draw_inputs(count, dist, seed=1)
        fishers = {key: fisher_for(key, inputs, preset.weight_samples)[0] for key in preset.critics}
        for row, key in zip(table, preset.critics, strict=True):
            row[label] = round(fishers[key].effective_dimension(n, gamma), 2)
        new = table_rows(fishers, dict.fromkeys(fishers, 0.0), "exact", n, gamma, count, dist, preset.weight_samples)
        rows += [dict(r, variant=label) for r in new]
    return table, rows


def noisy_tables(exact: dict, x, preset: LearnPreset, n: float, gamma: float) -> tuple[list[dict], dict]:
    """The quantum critics' ED under each noise setting at the fitted n, gamma (NavA2C has no noise), each
    row with ``exact_same_m``: the exact ED over the same first M weight samples, for a paired comparison.
    Returns the rows and the Fisher spectra (exact, and under depolarizing noise)."""
    from qnav.analysis import FisherSamples

    spectra = {key: {"exact": fs.spectrum()} for key, fs in exact.items()}
    rows = []
    quantum = [k for k in preset.critics if k != (0, 0)]
    for label, noise in noise_settings(preset):
        device = noise["name"] == "device"
        keys = [k for k in quantum if k in preset.device] if device else quantum
        m = preset.device_weight_samples if device else preset.noisy_weight_samples
        fishers, seconds = {}, {}
        for key in keys:
            fishers[key], seconds[key] = fisher_for(key, x, m, noise)
            if noise["name"] == "depolarizing":
                spectra[key][label] = fishers[key].spectrum()
        rows += table_rows(fishers, seconds, label, n, gamma, preset.inputs, "normal", m)
    same_m = {}
    for key in quantum:
        fs = exact[key]
        for m in {preset.noisy_weight_samples, preset.device_weight_samples}:
            first = FisherSamples(fs.kind, fs.d, fs.num_inputs, fs.eigenvalues[:m], fs.rows)
            same_m[key, m] = first.effective_dimension(n, gamma)
    rows = [dict(r, exact_same_m=round(same_m[(r["qubits"], r["layers"]), r["M"]], 3)) for r in rows]
    return rows, spectra


def learnability(preset: LearnPreset, out: Path, args) -> str:
    """Effective dimension (the paper's table, exact and noisy), Fisher spectra, gradient variance."""
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    check_agents(getattr(args, "agents", None))
    clock = Clock()
    x = draw_inputs(preset.inputs, "normal")

    # 1. exact table, n and gamma fitted to the paper; the sensitivity around the fit
    exact, times = {}, {}
    for key in preset.critics:
        exact[key], times[key] = fisher_for(key, x, preset.weight_samples)
    clock.lap("exact")
    n, gamma, rms = fit_n_gamma(exact)
    main_rows = table_rows(exact, times, "exact", n, gamma, preset.inputs, "normal", preset.weight_samples)
    sens, sens_rows = sensitivity(exact, preset, n, gamma)
    clock.lap("sensitivity")

    # 2. noisy tables at the fitted n, gamma
    noisy_rows, spectra = noisy_tables(exact, x, preset, n, gamma)
    clock.lap("noisy")
    write_csv(out / "ed_table.csv", [dict(r, exact_same_m=r["ed"]) for r in main_rows] + noisy_rows)
    write_csv(out / "ed_sensitivity.csv", sens)
    write_csv(out / "ed_sensitivity_rows.csv", sens_rows)
    spec_rows = [
        {"critic": critic_name(k), "noise": label, "index": i + 1, "eigenvalue": float(v)}
        for k, by in spectra.items()
        for label, spec in by.items()
        for i, v in enumerate(spec[:50])
    ]
    write_csv(out / "fisher_spectra.csv", spec_rows)
    plot_spectra(spectra, list(preset.critics), out / "fisher_spectra.png")
    clock.lap("spectra")

    # 3. trained critics over their agents' hidden states (agents trained here unless --agents names them)
    run_dirs = [Path(d) for d in args.agents] if getattr(args, "agents", None) else train_agents(preset, out)
    clock.lap("agents")
    trained_rows, _ = trained_study(run_dirs, preset, n, gamma) if run_dirs and preset.trained_episodes else ([], {})
    write_csv(out / "trained_critics.csv", trained_rows)
    clock.lap("trained")

    # 4. gradient statistics
    grad_rows, fits = gradient_study(preset)
    write_csv(out / "gradient_variance.csv", grad_rows)
    write_csv(out / "gradient_decay_fits.csv", fits)
    plot_gradients(grad_rows, out / "gradient_variance.png")
    clock.lap("gradients")

    fit = {"n": n, "gamma": gamma, "rms": rms}
    lines = summary_lines(preset, args, fit, main_rows, sens, noisy_rows, trained_rows, fits, clock)
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines[:8] + lines[8 : 8 + len(main_rows) + 4])


class Clock:
    """Wall and CPU seconds of each stage of the study (``lap(name)`` ends a stage)."""

    def __init__(self):
        self.start_wall, self.start_cpu = time.perf_counter(), time.process_time()
        self.wall, self.cpu = {}, {}
        self._wall, self._cpu = self.start_wall, self.start_cpu

    def lap(self, name: str) -> None:
        wall, cpu = time.perf_counter(), time.process_time()
        self.wall[name], self.cpu[name] = wall - self._wall, cpu - self._cpu
        self._wall, self._cpu = wall, cpu

    @property
    def total(self) -> float:
        return time.perf_counter() - self.start_wall


def summary_lines(preset, args, fit, main_rows, sens, noisy_rows, trained_rows, fits, clock: Clock) -> list[str]:
    """``summary.md``: the paper's table, the sensitivity, the noisy tables, the trained critics, the
    gradient variance, and where the time went."""
    n, gamma = fit["n"], fit["gamma"]

    def fmt(v, d=2):
        return f"{v:.{d}f}"

    lines = [
        "# Learnability: effective dimension, Fisher spectra, gradient scaling",
        "",
        f"Regression Fisher over all critic parameters (unit Gaussian output noise), critic input size "
        f"{INPUT_DIM}, N = {preset.inputs} standard-normal input samples, M = {preset.weight_samples} parameter "
        f"samples (circuit weights uniform in [0, 2 pi), linear layers PyTorch's default initialisation), "
        f"n = {n:g} and gamma = {gamma} fitted to the paper's seven ED values (rms log error {fit['rms']:.3f}). "
        f"ED standard error: bootstrap over the weight samples (inputs fixed).",
        "",
        "## The paper's table, exact",
        "",
    ]
    lines += md_table(
        main_rows,
        [
            ("critic", lambda r: r["critic"]),
            ("d", lambda r: str(r["d"])),
            ("ED", lambda r: f"{r['ed']:.2f} +- {r['ed_se']:.2f}"),
            ("normalised", lambda r: fmt(r["normalised_ed"], 3)),
            ("paper ED", lambda r: fmt(r["paper_ed"])),
            ("paper normalised", lambda r: fmt(r["paper_normalised"])),
        ],
    )
    verdicts = "; ".join(f"{k}: {'reproduced' if v else 'NOT reproduced'}" for k, v in ordering(main_rows).items())
    lines += ["", f"Ordering (normalised ED): {verdicts or 'needs NavA2C or two layer counts'}", ""]
    lines += ["## Sensitivity (exact ED)", ""]
    sens_cols = [c for c in sens[0] if c not in ("critic",)]
    lines += md_table(sens, [("critic", lambda r: r["critic"])] + [(c, lambda r, c=c: str(r[c])) for c in sens_cols])
    lines += [
        "",
        f"`fitted`: N = {preset.inputs} normal inputs at the fitted n, gamma; `n=`, `gamma=`: the same Fisher "
        "samples at another n or gamma; `uniform(-1,1)`, `N=`: new input samples.",
        "",
        f"## Under noise (M = {preset.noisy_weight_samples}, device M = {preset.device_weight_samples}; "
        "`exact, same M`: the exact ED over the same first M weight samples; the device model has 5 qubits, "
        f"critics run on it: {', '.join(critic_name(k) for k in preset.device) or 'none'})",
        "",
    ]
    lines += md_table(
        noisy_rows,
        [
            ("critic", lambda r: r["critic"]),
            ("noise", lambda r: r["noise"]),
            ("M", lambda r: str(r["M"])),
            ("ED", lambda r: f"{r['ed']:.2f} +- {r['ed_se']:.2f}"),
            ("normalised", lambda r: fmt(r["normalised_ed"], 3)),
            ("exact, same M", lambda r: fmt(r["exact_same_m"])),
            ("wall s", lambda r: fmt(r["seconds"], 1)),
        ],
    )
    lines += ["", "![spectra](fisher_spectra.png)", ""]
    lines += trained_section(trained_rows, preset, args)
    lines += ["## Gradient variance", ""]
    lines += md_table(
        fits,
        [
            ("noise", lambda r: r["noise"]),
            ("versus", lambda r: r["versus"]),
            ("at", lambda r: f"{r['qubits']} qubits" if r["versus"] == "layers" else f"{r['layers']} layers"),
            ("decay rate per unit", lambda r: f"{r['rate']:.3f} +- {r['rate_se']:.3f}"),
            ("reduced chi2", lambda r: fmt(r["reduced_chi2"], 1)),
        ],
    )
    wall, cpu = clock.wall, clock.cpu
    table_seconds = wall["exact"] + wall["noisy"]
    with_spectra = sum(wall[k] for k in ("exact", "sensitivity", "noisy", "spectra"))
    lines += [
        "",
        f"Var[dV/dw] averaged over the circuit weights of QIDEP(n, L, 3n), {preset.grad_samples} random "
        "(parameter, input) pairs per point, bootstrap standard errors; fit log Var = c - rate x, weighted, "
        "standard error scaled by the reduced chi-square when above 1. Rows in gradient_variance.csv.",
        "",
        "![gradients](gradient_variance.png)",
        "",
        f"Wall time: the ED table ({len(preset.critics)} critics, exact and {len(noise_settings(preset))} noise "
        "settings) "
        f"{table_seconds:.0f} s (exact {wall['exact']:.0f} s, noisy {wall['noisy']:.0f} s; "
        f"CPU time of this process {cpu['exact'] + cpu['noisy']:.0f} s, the measure a shared machine distorts least), "
        f"{with_spectra:.0f} s with sensitivity and spectra; training the agents {wall['agents']:.0f} s (0 when "
        f"reused), trained critics {wall['trained']:.0f} s; {clock.total:.0f} s in all. Load average at the end: "
        f"{load_average()}.",
    ]
    return lines


RESULTS = Path(__file__).resolve().parent / "results"

if __name__ == "__main__":
    sys.exit(study_main("learnability", PRESETS, learnability, RESULTS, add_arguments=add_arguments))
