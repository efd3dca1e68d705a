"""What a run would cost on an IBM QPU: a per-circuit resource report and a QPU-time budget.

Resource report (:func:`circuit_report`): the QIDEP circuit transpiled to a device snapshot's
target (``qiskit_ibm_runtime.fake_provider``, e.g. ``FakeManilaV2``, ``FakeTorino``) exactly as
the Aer ``device`` engine transpiles it (``optimization_level=1``, ``seed_transpiler=0``):
Qiskit's ``count_ops()`` and ``depth()``, the gate duration from the target's instruction
durations (``QuantumCircuit.estimate_duration``), the physical qubits the wires land on, and
their calibration (T1, T2, readout error, the errors of the gates the circuit uses there).

QPU time model (an estimate, not IBM's accounting)::

    seconds per execution  t_exec = rep_delay + t_gates + t_measure
    seconds per job        t_job  = JOB_OVERHEAD_SECONDS + executions_in_job * t_exec
    executions             = circuits x shots

- ``rep_delay``: the snapshot's ``default_rep_delay`` (250 us on FakeManilaV2 and FakeTorino).
  IBM QPUs run a job's circuits column-wise over the circuits x shots matrix and insert the
  repetition delay between circuits, so every shot pays it (IBM Quantum documentation,
  "Qubit initialization" / "Dynamic repetition rate execution"). For these short circuits it is
  98-99 % of ``t_exec``.
- ``t_gates``: the longest path through the transpiled circuit, with the target's durations.
- ``t_measure``: the longest readout (``measure`` duration) among the measured qubits; all wires
  are measured together at the end.
- ``JOB_OVERHEAD_SECONDS``: an ASSUMED fixed cost per job (loading, compiling the binding
  array, result transfer); IBM publishes no such figure. Calibrate it, and the model, against
  real jobs: ``job.usage()`` (quantum seconds a finished job used; the same number as
  ``job.metrics()["usage"]["quantum_seconds"]``) and ``job.usage_estimation["quantum_seconds"]``
  (IBM's own estimate once a job is queued).

Job limits (IBM Quantum documentation, "Job limits" and "Maximum execution time"): a Sampler
job runs at most ``MAX_EXECUTIONS_PER_JOB`` = 10 million executions (circuits x shots, counted
after PUB broadcasting), and no job runs longer than ``MAX_JOB_SECONDS`` = 3 hours of QPU time.
An engine call (one batch of circuits) is split into as few jobs as respect both.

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

Costing is one object, :class:`QPUMeter`: ``make_backend`` gives every ``device`` backend with
shots one, ``Backend.execute_many`` reports each engine call to it, the trainer logs its
per-episode difference as ``est_qpu_seconds``, and the budget reads the same meter on its
counting backend, so the two cannot drift apart.

Local testing mode (checked against qiskit-ibm-runtime 0.45.1): ``SamplerV2(mode=FakeManilaV2())``
runs through ``QiskitRuntimeLocalService`` on qiskit-aer's ``AerSimulator`` with the noise model
built from the snapshot's calibration (``FakeBackendV2._setup_sim``); options that only mean
something on the service (``resilience_level``, error mitigation, twirling, dynamical
decoupling) have no effect there and raise a warning, and a local job reports 0 quantum seconds
(``LocalRuntimeJob.usage()``). So local runs check the code path and the noise, not the cost:
cost is what this module estimates.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from .backends import Backend, Engine
from .circuit import QIDEP

# IBM Quantum documentation, "Job limits": at most 10 million executions per Sampler job.
MAX_EXECUTIONS_PER_JOB = 10_000_000
# IBM Quantum documentation, "Maximum execution time": a job's QPU time is capped at 3 hours.
MAX_JOB_SECONDS = 3 * 3600
# ASSUMED fixed QPU time per job (not a published figure): calibrate with job.usage().
JOB_OVERHEAD_SECONDS = 2.0
# The trainer's episode cap (TRAINING_ENV: 125 decisions of 0.2 s = 25 s); every timeout is this long.
# A policy driving at the limiter reaches the goal in 60 decisions (README, "Learning check").
DEFAULT_STEPS = 125


def load_device(device):
    """A device snapshot by name (``"FakeTorino"``) or as given (a ``BackendV2``)."""
    if isinstance(device, str):
        from .backends.snapshot import load_snapshot

        return load_snapshot(device)
    if not hasattr(device, "target"):
        raise TypeError(f"device must be a snapshot name such as 'FakeManilaV2' or a BackendV2, got {device!r}")
    return device


def transpile_for_device(circuit: QIDEP, device):
    """``(isa_circuit, angle_params, qubits)``: the parameterized QIDEP circuit transpiled to
    ``device``'s target (no measurements), its angle parameters in angle-column order, and the
    physical qubit each wire ends on (measure those): the same compilation both engines run."""
    from .backends.transpiled import transpile_to

    return transpile_to(circuit, device)


@dataclass(frozen=True)
class QubitCalibration:
    wire: int
    physical: int
    t1_s: float | None
    t2_s: float | None
    readout_error: float | None
    measure_s: float | None
    gate_errors: dict  # one-qubit gate name -> error on this qubit, for the gates the circuit uses


@dataclass(frozen=True)
class CircuitReport:
    """Resources of one circuit execution on a device snapshot (durations in seconds)."""

    device: str
    n_qubits: int
    ops: dict  # count_ops() of the transpiled circuit, measurements excluded
    depth: int
    gate_seconds: float
    measure_seconds: float
    rep_delay_seconds: float
    qubits: list[QubitCalibration]
    two_qubit_gates: list[dict] = field(default_factory=list)  # {"gate", "qubits", "error", "seconds"}

    @property
    def seconds_per_execution(self) -> float:
        """``rep_delay + t_gates + t_measure``: QPU time of one shot of one circuit."""
        return self.rep_delay_seconds + self.gate_seconds + self.measure_seconds

    def as_dict(self) -> dict:
        out = asdict(self)
        out["seconds_per_execution"] = self.seconds_per_execution
        return out


def circuit_report(circuit: QIDEP, device) -> CircuitReport:
    """The resource report of ``circuit`` on ``device`` (a snapshot name or a ``BackendV2``)."""
    device = load_device(device)
    isa, _, qubits = transpile_for_device(circuit, device)
    return report_from_isa(circuit, device, isa, qubits)


def report_from_isa(circuit: QIDEP, device, isa, qubits: list[int]) -> CircuitReport:
    """The report of an already transpiled ``isa`` circuit whose wires end on ``qubits``."""
    target = device.target
    one_qubit: dict[int, dict] = {q: {} for q in qubits}
    two_qubit: dict[tuple, dict] = {}
    for inst in isa.data:
        if inst.operation.name == "barrier":  # a folded ZNE circuit's copy boundaries: no QPU time
            continue
        qargs = tuple(isa.find_bit(q).index for q in inst.qubits)
        props = target[inst.operation.name].get(qargs)
        if len(qargs) == 1:
            one_qubit.setdefault(qargs[0], {})[inst.operation.name] = props.error if props else None
        else:
            two_qubit[(inst.operation.name, qargs)] = {
                "gate": inst.operation.name,
                "qubits": list(qargs),
                "error": props.error if props else None,
                "seconds": props.duration if props else None,
            }
    calibration = []
    for wire, q in enumerate(qubits):
        qp = device.qubit_properties(q)
        meas = target["measure"].get((q,))
        calibration.append(
            QubitCalibration(
                wire=wire,
                physical=q,
                t1_s=getattr(qp, "t1", None),
                t2_s=getattr(qp, "t2", None),
                readout_error=meas.error if meas else None,
                measure_s=meas.duration if meas else None,
                gate_errors=one_qubit.get(q, {}),
            )
        )
    rep_delay = device.configuration().default_rep_delay  # seconds (the configuration converts from us)
    return CircuitReport(
        device=device.name if isinstance(device.name, str) else str(device.name),
        n_qubits=circuit.n_qubits,
        ops={k: v for k, v in isa.count_ops().items() if k != "barrier"},
        depth=isa.depth(),
        gate_seconds=float(isa.estimate_duration(target, unit="s")),
        measure_seconds=max(c.measure_s or 0.0 for c in calibration),
        rep_delay_seconds=float(rep_delay),
        qubits=calibration,
        two_qubit_gates=list(two_qubit.values()),
    )


# -- jobs and QPU time ------------------------------------------------------------------------


def circuits_per_job(shots: int, seconds_per_execution: float) -> int:
    """The most circuits (of ``shots`` shots each) one Sampler job may hold under both limits."""
    _check_positive_int("shots", shots)
    by_executions = MAX_EXECUTIONS_PER_JOB // shots
    by_time = math.floor((MAX_JOB_SECONDS - JOB_OVERHEAD_SECONDS) / (shots * seconds_per_execution))
    most = min(by_executions, by_time)
    if most < 1:
        raise ValueError(
            f"one circuit of {shots} shots exceeds a job's limits ({MAX_EXECUTIONS_PER_JOB:,} executions, "
            f"{MAX_JOB_SECONDS} s); use fewer shots"
        )
    return most


def split_jobs(circuits: int, shots: int, seconds_per_execution: float) -> list[int]:
    """Circuits in each job when one batch of ``circuits`` is split at the job limits."""
    per_job = circuits_per_job(shots, seconds_per_execution)
    full, rest = divmod(circuits, per_job)
    return [per_job] * full + ([rest] if rest else [])


def qpu_seconds(calls: list[int], shots: int, seconds_per_execution: float) -> tuple[int, float]:
    """``(jobs, seconds)`` for engine calls of ``calls[i]`` circuits each, every call its own job(s)."""
    jobs, seconds = 0, 0.0
    for circuits in calls:
        for n in split_jobs(circuits, shots, seconds_per_execution):
            jobs += 1
            seconds += JOB_OVERHEAD_SECONDS + n * shots * seconds_per_execution
    return jobs, seconds


def pack_jobs(sizes: list[int], seconds_per_execution: list[float], shots: int) -> list[list[tuple[int, int, int]]]:
    """One engine call of several circuits (``sizes[i]`` rows of circuit ``i``, each
    ``seconds_per_execution[i]`` per shot) packed in order into as few jobs as respect both job
    limits: each job a list of ``(item, start, stop)`` row ranges (a PUB each on the runtime)."""
    _check_positive_int("shots", shots)
    jobs, job, executions, seconds = [], [], 0, JOB_OVERHEAD_SECONDS
    for item, (rows, t_exec) in enumerate(zip(sizes, seconds_per_execution, strict=True)):
        circuits_per_job(shots, t_exec)  # one circuit of this kind must fit a job at all
        start = 0
        while start < rows:
            fit = min(
                (MAX_EXECUTIONS_PER_JOB - executions) // shots,
                math.floor((MAX_JOB_SECONDS - seconds) / (shots * t_exec)),
                rows - start,
            )
            if fit < 1:
                jobs.append(job)
                job, executions, seconds = [], 0, JOB_OVERHEAD_SECONDS
                continue
            job.append((item, start, start + fit))
            executions += fit * shots
            seconds += fit * shots * t_exec
            start += fit
    if job:
        jobs.append(job)
    return jobs


class QPUMeter:
    """The estimated QPU time of everything a backend runs on ``device`` (this module's time model).

    :meth:`record` is called once per engine call (``Backend.execute_many``) with the circuits and
    row counts of that call: the call is packed into jobs (:func:`pack_jobs`), and each job costs
    ``JOB_OVERHEAD_SECONDS`` plus its executions times each circuit's own ``t_exec`` (a folded ZNE
    circuit is longer than the unfolded one; a calibration circuit shorter). ``seconds``, ``jobs``
    and ``calls`` accumulate; the trainer logs the difference per episode (``est_qpu_seconds``).
    """

    def __init__(self, device):
        self.device = load_device(device)
        self.seconds = 0.0
        self.jobs = 0
        self.calls = 0
        self._t_exec: dict = {}

    def seconds_per_execution(self, circuit) -> float:
        key = id(circuit)
        if key not in self._t_exec:  # keep the circuit alive with its entry so id() stays unique
            self._t_exec[key] = (circuit_report(circuit, self.device).seconds_per_execution, circuit)
        return self._t_exec[key][0]

    def call_cost(self, items, shots: int) -> tuple[int, float]:
        """``(jobs, seconds)`` of one engine call of ``items = [(circuit, rows), ...]``."""
        t_exec = [self.seconds_per_execution(c) for c, _ in items]
        jobs = pack_jobs([rows for _, rows in items], t_exec, shots)
        seconds = sum(
            JOB_OVERHEAD_SECONDS + sum((stop - start) * shots * t_exec[i] for i, start, stop in job) for job in jobs
        )
        return len(jobs), seconds

    def record(self, items, shots: int | None) -> None:
        if shots is None:
            raise ValueError("a QPU samples: the QPU-time estimate needs shots=N")
        jobs, seconds = self.call_cost(items, shots)
        self.calls += 1
        self.jobs += jobs
        self.seconds += seconds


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


def counting_backend(shots: int, device=None) -> Backend:
    """A backend that runs nothing but counts (and, given ``device``, costs with a :class:`QPUMeter`)."""
    backend = Backend("shots", CountingEngine(), shots=shots)
    if device is not None:
        backend.meter = QPUMeter(device)
    return backend


def hardware_diff_methods(shots: int = 1000) -> tuple[str, ...]:
    """Gradient methods a QPU can run: those valid on a shot-based backend without autodiff."""
    return counting_backend(shots).diff_methods


def _training_update(
    diff_method,
    *,
    steps: int,
    shots: int,
    qubits: int,
    layers: int,
    latent_dim: int,
    mitigation: str = "none",
    zne_scales: str = "1,3,5",
    device=None,
    num_envs: int = 1,
):
    """A function running the trainer's own update (:func:`qnav.a2c.update`) on ``num_envs``
    ``steps``-decision dummy episodes (one update, as ``--num-envs`` runs it) on a counting backend
    (with the run's mitigation), and that backend."""
    import warnings

    from .a2c import update
    from .config import TrainConfig
    from .factory import make_env
    from .mitigation import mitigate, parse_scales
    from .rollout import Batch, Episode
    from .trainer import TrainState

    _check_positive_int("steps", steps)
    config = TrainConfig(
        qubits=qubits,
        layers=layers,
        latent_dim=latent_dim,
        backend="shots",
        shots=shots,
        diff_method=diff_method,
        mitigation=mitigation,
        zne_scales=zne_scales,
        critic_diagnostics="off",  # the noiseless twin runs on its own simulator, never on the QPU
    ).validate()  # TrainConfig's own rules for the mitigation settings
    env = make_env(config)
    with warnings.catch_warnings():
        # mitigation on a backend without noise warns (it only costs circuits): here that is the point
        warnings.filterwarnings("ignore", message=".*(no gate noise|no readout error).*", category=UserWarning)
        state = TrainState.start(config, env)  # leaves torch's global generator alone
        backend = counting_backend(shots, device)
        scales = parse_scales(zne_scales) if "zne" in mitigation else None
        # readout on a QPU: calibration circuits (the runtime engine has no readout model to read)
        state.agent.critic.backend = mitigate(backend, mitigation, zne_scales=scales, readout="calibrate")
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
    batch = Batch(0, [episode] * num_envs, [0] * num_envs, [(0.0, 0.0)] * num_envs, [0] * num_envs)
    return (lambda: update(batch, state)), state.agent.critic.backend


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
    _check_positive_int("num_envs", num_envs)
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
) -> dict:
    """QPU budget of a training run: per episode and per run, for each hardware gradient method.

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
    _check_positive_int("shots", shots)
    _check_positive_int("episodes", episodes)
    _check_positive_int("steps", steps)
    _check_positive_int("num_envs", num_envs)
    usable = hardware_diff_methods(shots)
    if diff_methods is None:
        diff_methods = usable
    for m in diff_methods:
        if m not in usable:
            reason = counting_backend(shots).invalid_reason(m)
            raise ValueError(f"diff_method {m!r} cannot run on hardware ({reason}); usable: {', '.join(usable)}")
    device = load_device(device)
    report = circuit_report(QIDEP(qubits, layers, latent_dim), device)
    t_exec = report.seconds_per_execution
    rows = []
    keys = ("calls", "circuits", "shots", "executions", "jobs", "qpu_seconds")
    full, rest = divmod(episodes, num_envs)
    for method in diff_methods:
        costs = dict(
            steps=steps,
            shots=shots,
            qubits=qubits,
            layers=layers,
            latent_dim=latent_dim,
            mitigation=mitigation,
            zne_scales=zne_scales,
        )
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
        rows.append(row)
    return {
        "device": report.device,
        "shots": shots,
        "episodes": episodes,
        "steps": steps,
        "num_envs": num_envs,
        "qubits": qubits,
        "layers": layers,
        "latent_dim": latent_dim,
        "mitigation": mitigation,
        "zne_scales": zne_scales if "zne" in mitigation else None,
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
        f"device {result['device']}: {c['n_qubits']} qubits on physical {[q['physical'] for q in c['qubits']]}, "
        f"ops {c['ops']}, depth {c['depth']}",
        f"per execution: rep_delay {c['rep_delay_seconds'] * 1e6:.1f} us + gates {c['gate_seconds'] * 1e6:.3f} us"
        f" + measure {c['measure_seconds'] * 1e6:.3f} us = {result['seconds_per_execution'] * 1e6:.3f} us;"
        f" per job +{result['job_overhead_seconds']:g} s (assumed)",
        f"{result['shots']} shots per circuit, {result['steps']}-decision episodes, {result['episodes']} episodes"
        f" ({result['num_envs']} per update);"
        f" jobs <= {result['max_executions_per_job']:,} executions and <= {result['max_job_seconds'] / 3600:g} h",
    ]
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


def _check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


__all__ = [
    "DEFAULT_STEPS",
    "JOB_OVERHEAD_SECONDS",
    "MAX_EXECUTIONS_PER_JOB",
    "MAX_JOB_SECONDS",
    "CircuitReport",
    "QPUMeter",
    "CountingEngine",
    "QubitCalibration",
    "budget",
    "circuit_report",
    "circuits_per_job",
    "episode_calls",
    "episode_costs",
    "format_budget",
    "hardware_diff_methods",
    "pack_jobs",
    "qpu_seconds",
    "report_from_isa",
    "split_jobs",
    "transpile_for_device",
]
