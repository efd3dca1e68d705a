"""``qnav budget``: what a training run would cost on an IBM QPU, from the trainer's own update.

The time model (job limits, per-execution time, :class:`~qnav.backends.qpu_time.QPUMeter`) lives below
the engines in :mod:`qnav.backends.qpu_time`; this module sits above the trainer and applies it.

Budget (:func:`budget`): circuits per episode are not a formula here: the trainer's own update
(:func:`qnav.a2c.update`: the replay, the critic's one batched call, the loss and its backward
pass) runs on a dummy episode of ``steps`` decisions with a counting engine that records every
engine call; ``backend.stats`` gives the circuits, and the recorded call sizes give the jobs.
Every gradient method that can run on hardware (those a shot-based backend without autodiff
accepts, :attr:`Backend.diff_methods`) is costed. The critic runs once per episode (training only;
the rollout uses the actor alone). With mitigation (``mitigation``, ``zne_scales``: TrainConfig's
settings) the same update runs through :func:`qnav.mitigation.mitigate`: ZNE's folded circuits in
the same engine call, readout calibration circuits once per run (the update runs twice; what only
the first one ran is the once-per-run cost).

Costing is one object, :class:`~qnav.backends.qpu_time.QPUMeter`: ``make_backend`` gives every
``device`` backend with shots one, ``Backend.execute_many`` reports each engine call to it, the
trainer logs its per-episode difference as ``est_qpu_seconds``, and the budget reads the same meter
on its counting backend, so the two cannot drift apart.
"""

from __future__ import annotations

import dataclasses

import torch

from .backends import Backend, Engine
from .backends.layout import check_layout
from .backends.qpu_time import (
    JOB_OVERHEAD_SECONDS,
    MAX_EXECUTIONS_PER_JOB,
    MAX_JOB_SECONDS,
    QPUMeter,
    check_positive_int,
    circuit_report,
    load_device,
)
from .circuit import QIDEP

# The trainer's episode cap (TRAINING_ENV: 125 decisions of 0.2 s = 25 s); every timeout is this long.
# A policy driving at the limiter reaches the goal in 60 decisions
# (docs/learning-check.md#why-the-defaults-differ-from-the-paper).
DEFAULT_STEPS = 125


# -- the trainer's own accounting ------------------------------------------------------------


class CountingEngine(Engine):
    """Executes nothing: records the size of every engine call and returns ``<Z_j> = 0``."""

    name = "counting"

    def __init__(self):
        super().__init__()
        self.calls: list[int] = []

    def run(self, circuit, angles, *, shots, rng, diff_method):
        return self.run_many([(circuit, angles)], shots=shots, rng=rng, diff_method=diff_method)[0]

    def run_many(self, items, *, shots, rng, diff_method):
        from .mitigation.readout import PrepCircuit

        self.calls.append(sum(int(a.shape[0]) for _, a in items))
        # readout calibration circuits (RX(a_j) on each wire) get their noiseless cos(a_j), so the
        # calibration finds no flips and the correction is defined; the values count for nothing else
        return [
            torch.cos(a.detach().double()) if isinstance(c, PrepCircuit) else torch.zeros(a.shape[0], c.n_qubits)
            for c, a in items
        ]


def counting_backend(shots: int, device=None, layout: str = "default") -> Backend:
    """A backend that runs nothing but counts (and, given ``device``, costs with a :class:`QPUMeter`
    that places the circuits by ``layout``)."""
    backend = Backend("shots", CountingEngine(), shots=shots)
    if device is not None:
        backend.meter = QPUMeter(device, layout)
    return backend


def hardware_diff_methods(shots: int = 1000) -> tuple[str, ...]:
    """Gradient methods a QPU can run: those valid on a shot-based backend without autodiff."""
    return counting_backend(shots).diff_methods


def counting_config(
    *,
    diff_method: str,
    steps: int,
    shots: int,
    qubits: int,
    layers: int,
    latent_dim: int,
    mitigation: str = "none",
    zne_scales: str = "1,3,5",
    num_envs: int = 1,
    algo: str = "a2c",
    ppo_epochs: int = 4,
    ppo_minibatches: int = 4,
):
    """The ``TrainConfig`` of the budget's counting update: shots backend, ``steps``-decision episodes, no
    critic diagnostics (the noiseless twin runs on its own simulator, never on the QPU); PPO's settings
    only with ``algo="ppo"``. Not validated here."""
    from .config import TrainConfig

    return TrainConfig(
        qubits=qubits,
        layers=layers,
        latent_dim=latent_dim,
        backend="shots",
        shots=shots,
        diff_method=diff_method,
        mitigation=mitigation,
        zne_scales=zne_scales,
        critic_diagnostics="off",
        algo=algo,
        num_envs=num_envs,
        env={"max_steps": steps},
        **({"ppo_epochs": ppo_epochs, "ppo_minibatches": ppo_minibatches} if algo == "ppo" else {}),
    )


def _training_update(diff_method, *, steps: int, device=None, layout: str = "default", **settings):
    """A function running the trainer's own update (:func:`qnav.a2c.update`, or :func:`qnav.ppo.update` for
    ``algo="ppo"``: every epoch's minibatch calls and the old-policy pass, without early stopping) on
    ``num_envs`` ``steps``-decision dummy episodes (one update, as ``--num-envs`` runs it) on a counting
    backend (with the run's mitigation), and that backend."""
    import warnings

    from .factory import make_env
    from .mitigation import mitigate, parse_scales
    from .rollout import Batch, Episode
    from .trainer import ALGORITHMS, TrainState

    check_positive_int("steps", steps)
    # ``settings``: the rest of counting_config's (shots, qubits, layers, latent_dim, mitigation, ...)
    config = counting_config(diff_method=diff_method, steps=steps, **settings).validate(
        memory=False
    )  # TrainConfig's own rules and bounds; a counting engine simulates no state:
    config._check_memory(simulated=False)  # its memory is the angles, the replay's encoder and the weights
    env = make_env(config)
    with warnings.catch_warnings():
        # mitigation on a backend without noise warns (it only costs circuits): here that is the point
        warnings.filterwarnings("ignore", message=".*(no gate noise|no readout error).*", category=UserWarning)
        state = TrainState.start(config, env)  # leaves torch's global generator alone
        backend = counting_backend(config.shots, device, layout)
        scales = parse_scales(config.zne_scales) if "zne" in config.mitigation else None
        # readout on a QPU: calibration circuits (the runtime engine has no readout model to read)
        state.agent.critic.backend = mitigate(backend, config.mitigation, zne_scales=scales, readout="calibrate")
    env.close()
    spaces = env.observation_space
    # dummy episodes of `steps` decisions: what the update runs depends on their lengths only
    episode = Episode(
        torch.zeros((steps, *spaces["grid"].shape)),
        torch.zeros((steps, spaces["scalars"].shape[0])),
        torch.zeros(steps, dtype=torch.long),
        torch.linspace(-0.01, 0.2, steps),
        {"goal_reached": False, "collision": False},
        False,
    )
    n = config.num_envs
    batch = Batch(0, [episode] * n, [0] * n, [(0.0, 0.0)] * n, [0] * n)
    step = ALGORITHMS[config.algo].update
    return (lambda: step(batch, state)), state.agent.critic.backend


def episode_calls(diff_method: str, **settings):
    """Run the trainer's update of one ``steps``-decision episode on a counting backend.

    ``settings``: ``steps``, ``shots``, ``qubits``, ``layers``, ``latent_dim`` and optionally
    ``mitigation``, ``zne_scales`` (as :func:`budget` takes them). Returns ``(calls, stats)``: the
    circuits of each engine call and ``backend.stats``.
    """
    update, backend = _training_update(diff_method, device=None, **settings)
    update()
    engine = backend.engine
    assert sum(engine.calls) == backend.stats.circuits and len(engine.calls) == backend.stats.calls
    return list(engine.calls), backend.stats


def episode_costs(diff_method: str, device, *, num_envs: int = 1, **settings) -> tuple[dict, dict]:
    """``(update, once)``: what every update of ``num_envs`` episodes runs on ``device`` (calls,
    circuits, shots, executions, jobs, qpu_seconds, from the same :class:`QPUMeter` a training run's
    ``est_qpu_seconds`` comes from), and what only the first one adds (readout calibration
    circuits: calibrated once per run and checkpointed, see :mod:`qnav.mitigation.readout`).
    ``settings`` as :func:`episode_calls`."""
    check_positive_int("num_envs", num_envs)
    shots = settings["shots"]
    update, backend = _training_update(diff_method, device=device, num_envs=num_envs, **settings)

    def snapshot():
        stats, meter = backend.stats, backend.meter
        return {"calls": stats.calls, "circuits": stats.circuits, "jobs": meter.jobs, "qpu_seconds": meter.seconds}

    before = snapshot()
    update()
    first = snapshot()
    update()
    second = snapshot()
    episode = {k: second[k] - first[k] for k in second}
    once = {k: (first[k] - before[k]) - episode[k] for k in second}
    for row in (episode, once):
        row["shots"] = row["executions"] = row["circuits"] * shots
    return episode, once


def budget(
    device,
    *,
    shots: int,
    episodes: int,
    steps: int = DEFAULT_STEPS,
    qubits: int = 2,
    layers: int = 1,
    latent_dim: int = 6,
    diff_methods: tuple[str, ...] | None = None,
    mitigation: str = "none",
    zne_scales: str = "1,3,5",
    num_envs: int = 1,
    layout: str = "default",
    algo: str = "a2c",
    ppo_epochs: int = 4,
    ppo_minibatches: int = 4,
) -> dict:
    """QPU budget of a training run: per episode and per run, for each hardware gradient method.

    ``layout``: the qubits the critic is placed on (:mod:`qnav.backends.layout`: ``default`` or
    ``best``); the report states them and the ISA circuit's expected error.

    ``algo="ppo"`` costs PPO's update as the trainer runs it (:mod:`qnav.ppo`): ``ppo_epochs`` epochs of
    ``ppo_minibatches`` minibatch calls (at most one per episode), each with its forward and gradient
    circuits, plus the old policy's forward call; early stopping (``target_kl``) can only run fewer. Each row
    then also has ``a2c_circuits``, A2C's circuits per episode on the same episodes, and ``fold``, the ratio.

    ``num_envs`` as ``--num-envs`` trains: each update replays ``num_envs`` episodes with one critic
    call, so a run has ``ceil(episodes / num_envs)`` updates (the last one shorter if ``num_envs`` does
    not divide ``episodes``; costed as such) and fewer, larger engine calls and jobs. Per-episode
    ``calls``, ``jobs`` and ``qpu_seconds`` are then an update's divided by ``num_envs``.

    ``mitigation`` and ``zne_scales`` as :class:`qnav.config.TrainConfig` takes them: ZNE runs every
    circuit at each scale (folded circuits are longer, costed with their own duration), readout
    mitigation adds two calibration circuits once per run. Returns ``{"device", "shots",
    "episodes", "steps", "mitigation", "circuit": CircuitReport.as_dict(), "rows": [...]}``; each row
    has ``diff_method``, ``calls``, ``circuits``, ``shots``, ``executions``, ``jobs``,
    ``qpu_seconds`` per episode, ``once_circuits`` / ``once_qpu_seconds`` (calibration), and the
    run totals with ``run_``.
    """
    from .config import MAX_EPISODES, ConfigError, TrainConfig
    from .envs.env_config import MAX_STEPS

    check_positive_int("shots", shots)
    check_positive_int("episodes", episodes)
    check_positive_int("steps", steps)
    check_positive_int("num_envs", num_envs)
    for name, value, most in (("episodes", episodes, MAX_EPISODES), ("steps", steps, MAX_STEPS)):
        if value > most:
            raise ValueError(f"{name} must be in [1, {most}], got {value!r}")
    check_layout(layout)
    # every setting by TrainConfig's own rules and bounds (PPO's need algo "ppo"), and the memory the
    # counting update allocates, before anything is built
    common = dict(
        steps=steps,
        shots=shots,
        qubits=qubits,
        layers=layers,
        latent_dim=latent_dim,
        mitigation=mitigation,
        zne_scales=zne_scales,
    )
    ppo = dict(algo=algo, ppo_epochs=ppo_epochs, ppo_minibatches=ppo_minibatches)
    config = counting_config(diff_method="parameter-shift", num_envs=num_envs, **common, **ppo)
    if algo != "ppo":
        TrainConfig(algo=algo, ppo_epochs=ppo_epochs, ppo_minibatches=ppo_minibatches)._check_algo()
    config.validate(memory=False)
    usable = hardware_diff_methods(shots)
    if diff_methods is None:
        diff_methods = usable
    for m in diff_methods:
        if m not in usable:
            reason = counting_backend(shots).invalid_reason(m)
            raise ValueError(f"diff_method {m!r} cannot run on hardware ({reason}); usable: {', '.join(usable)}")
        dataclasses.replace(config, diff_method=m)._check_memory(simulated=False)
    name, device = device, load_device(device)
    if qubits > device.num_qubits:
        raise ConfigError(
            "qubits", f"the circuit needs {qubits} qubits; device {name!s} has {device.num_qubits} qubits"
        )
    report = circuit_report(QIDEP(qubits, layers, latent_dim), device, layout)
    t_exec = report.seconds_per_execution
    rows = []
    keys = ("calls", "circuits", "shots", "executions", "jobs", "qpu_seconds")
    full, rest = divmod(episodes, num_envs)
    for method in diff_methods:
        costs = {**common, "layout": layout}
        if algo == "ppo":
            a2c_circuits = episode_costs(method, device, num_envs=num_envs, **costs)[0]["circuits"] / num_envs
            costs.update(ppo)
        update, once = episode_costs(method, device, num_envs=num_envs, **costs)
        last = episode_costs(method, device, num_envs=rest, **costs)[0] if rest else dict.fromkeys(keys, 0)
        row = {"diff_method": method}
        for k in keys:  # per episode; whole numbers stay whole (circuits, shots, executions always do)
            per = update[k] / num_envs
            row[k] = int(per) if float(per).is_integer() and k != "qpu_seconds" else per
        row.update({f"once_{k}": once[k] for k in ("circuits", "jobs", "qpu_seconds")})
        for k in keys:
            row[f"run_{k}"] = update[k] * full + last[k] + once.get(k, 0)
        row["run_qpu_hours"] = row["run_qpu_seconds"] / 3600
        if algo == "ppo":
            row["a2c_circuits"] = a2c_circuits
            row["fold"] = row["circuits"] / a2c_circuits
        rows.append(row)
    return {
        "device": report.device,
        "shots": shots,
        "episodes": episodes,
        "steps": steps,
        "num_envs": num_envs,
        "algo": algo,
        "ppo_epochs": ppo_epochs if algo == "ppo" else None,
        "ppo_minibatches": ppo_minibatches if algo == "ppo" else None,
        "qubits": qubits,
        "layers": layers,
        "latent_dim": latent_dim,
        "mitigation": mitigation,
        "zne_scales": zne_scales if "zne" in mitigation else None,
        "layout": layout,
        "seconds_per_execution": t_exec,
        "job_overhead_seconds": JOB_OVERHEAD_SECONDS,
        "max_executions_per_job": MAX_EXECUTIONS_PER_JOB,
        "max_job_seconds": MAX_JOB_SECONDS,
        "circuit": report.as_dict(),
        "rows": rows,
    }


def format_budget(result: dict, selected: str | None = None) -> str:
    """``result`` of :func:`budget` as a plain-text table (``*`` marks ``selected``)."""
    c = result["circuit"]
    lines = [
        f"device {result['device']}: {c['n_qubits']} qubits on physical {[q['physical'] for q in c['qubits']]} "
        f"(layout {result.get('layout', 'default')}), ops {c['ops']}, depth {c['depth']}, "
        f"expected error {c['expected_error']:.4f}",
        f"per execution: rep_delay {c['rep_delay_seconds'] * 1e6:.1f} us + gates {c['gate_seconds'] * 1e6:.3f} us"
        f" + measure {c['measure_seconds'] * 1e6:.3f} us = {result['seconds_per_execution'] * 1e6:.3f} us;"
        f" per job +{result['job_overhead_seconds']:g} s (assumed)",
        f"{result['shots']} shots per circuit, {result['steps']}-decision episodes, {result['episodes']} episodes"
        f" ({result['num_envs']} per update);"
        f" jobs <= {result['max_executions_per_job']:,} executions and <= {result['max_job_seconds'] / 3600:g} h",
    ]
    if result.get("algo", "a2c") == "ppo":
        folds = ", ".join(f"{r['diff_method']} x{r['fold']:.2f}" for r in result["rows"])
        lines.append(
            f"algo ppo: {result['ppo_epochs']} epochs x {result['ppo_minibatches']} minibatches per update (at most one"
            " per episode): every epoch runs the forward and gradient circuits of all steps, plus one forward pass"
            f" for the old policy; circuits against A2C's: {folds} (fewer if --target-kl stops epochs early)"
        )
    if result.get("mitigation", "none") != "none":
        zne = f", ZNE scales {result['zne_scales']} (every circuit at each scale)" if result["zne_scales"] else ""
        once = result["rows"][0]["once_circuits"] if result["rows"] else 0
        lines.append(
            f"mitigation {result['mitigation']}{zne}; readout calibration once per run: {once} circuits"
            " (in the run totals)"
        )
    lines.append("")
    head = (
        f"  {'method':<18}{'circuits/ep':>12}{'executions/ep':>15}{'jobs/ep':>9}{'QPU s/ep':>11}"
        f"{'circuits/run':>15}{'executions/run':>17}{'jobs/run':>10}{'QPU h/run':>11}"
    )
    lines += [head, "  " + "-" * (len(head) - 2)]
    for r in result["rows"]:
        mark = "*" if r["diff_method"] == selected else " "
        lines.append(
            f"{mark} {r['diff_method']:<18}{r['circuits']:>12,}{r['executions']:>15,}{r['jobs']:>9,.3g}"
            f"{r['qpu_seconds']:>11.1f}{r['run_circuits']:>15,}{r['run_executions']:>17,}{r['run_jobs']:>10,}"
            f"{r['run_qpu_hours']:>11.1f}"
        )
    lines.append("")
    lines.append("An estimate: calibrate against a real job's job.usage() (quantum seconds) and job.usage_estimation.")
    return "\n".join(lines)


__all__ = [
    "DEFAULT_STEPS",
    "CountingEngine",
    "budget",
    "counting_backend",
    "episode_calls",
    "episode_costs",
    "format_budget",
    "hardware_diff_methods",
]
