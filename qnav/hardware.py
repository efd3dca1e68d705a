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

Budget (:func:`budget`): circuits per episode are not a formula here: the real trainer's update
(the loop's replay, the critic's one batched call, :func:`qnav.trainer.a2c_loss` and its backward
pass) runs on a dummy episode of ``steps`` decisions with a counting engine that records every
engine call; ``backend.stats`` gives the circuits, and the recorded call sizes give the jobs.
Every gradient method that can run on hardware (those a shot-based backend without autodiff
accepts, :attr:`Backend.diff_methods`) is costed. The critic runs once per episode (training only;
the rollout uses the actor alone).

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
        ops=dict(isa.count_ops()),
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


# -- the trainer's own accounting ------------------------------------------------------------


class CountingEngine(Engine):
    """Executes nothing: records the size of every batch and returns ``<Z_j> = 0``."""

    name = "counting"

    def __init__(self):
        super().__init__()
        self.calls: list[int] = []

    def run(self, circuit, angles, *, shots, rng, diff_method):
        self.calls.append(int(angles.shape[0]))
        return torch.zeros(angles.shape[0], circuit.n_qubits, dtype=torch.float64)


def counting_backend(shots: int) -> Backend:
    return Backend("shots", CountingEngine(), shots=shots)


def hardware_diff_methods(shots: int = 1000) -> tuple[str, ...]:
    """Gradient methods a QPU can run: those valid on a shot-based backend without autodiff."""
    return counting_backend(shots).diff_methods


def episode_calls(diff_method: str, *, steps: int, shots: int, qubits: int, layers: int, latent_dim: int):
    """Run the trainer's update of one ``steps``-decision episode on a counting backend.

    Returns ``(calls, stats)``: the circuits of each engine call and ``backend.stats``.
    """
    from .config import TrainConfig
    from .factory import make_agent, make_env
    from .trainer import a2c_loss

    _check_positive_int("steps", steps)
    config = TrainConfig(
        qubits=qubits, layers=layers, latent_dim=latent_dim, backend="shots", shots=shots, diff_method=diff_method
    ).validate()
    env = make_env(config)
    agent = make_agent(config, env)  # leaves torch's global generator alone
    env.close()
    backend = counting_backend(shots)
    agent.critic.backend = backend
    spaces = env.observation_space
    # the loop's replay of a dummy episode: the actor on every step, the critic in one backend call
    logits, h = agent.unroll(
        torch.zeros((steps, *spaces["grid"].shape)), torch.zeros((steps, spaces["scalars"].shape[0]))
    )
    values = agent.critic(h).squeeze(1)
    targets = torch.linspace(-0.01, 0.2, steps, dtype=values.dtype)
    loss, _ = a2c_loss(
        logits,
        values,
        torch.zeros(steps, dtype=torch.long),
        targets - values.detach(),
        targets,
        value_coef=config.value_coef,
        entropy_coef=config.entropy_coef_at(0),
    )
    loss.backward()
    engine = backend.engine
    assert sum(engine.calls) == backend.stats.circuits and len(engine.calls) == backend.stats.calls
    return list(engine.calls), backend.stats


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
) -> dict:
    """QPU budget of a training run: per episode and per run, for each hardware gradient method.

    Returns ``{"device", "shots", "episodes", "steps", "circuit": CircuitReport.as_dict(),
    "rows": [...]}``; each row has ``diff_method``, ``calls``, ``circuits``, ``shots``,
    ``executions``, ``jobs``, ``qpu_seconds`` per episode and the same with ``run_`` for the run.
    """
    _check_positive_int("shots", shots)
    _check_positive_int("episodes", episodes)
    _check_positive_int("steps", steps)
    usable = hardware_diff_methods(shots)
    if diff_methods is None:
        diff_methods = usable
    for m in diff_methods:
        if m not in usable:
            reason = counting_backend(shots).invalid_reason(m)
            raise ValueError(f"diff_method {m!r} cannot run on hardware ({reason}); usable: {', '.join(usable)}")
    report = circuit_report(QIDEP(qubits, layers, latent_dim), device)
    t_exec = report.seconds_per_execution
    rows = []
    for method in diff_methods:
        calls, stats = episode_calls(
            method, steps=steps, shots=shots, qubits=qubits, layers=layers, latent_dim=latent_dim
        )
        jobs, seconds = qpu_seconds(calls, shots, t_exec)
        row = {
            "diff_method": method,
            "calls": stats.calls,
            "circuits": stats.circuits,
            "shots": stats.shots,
            "executions": stats.circuits * shots,
            "jobs": jobs,
            "qpu_seconds": seconds,
        }
        row.update({f"run_{k}": v * episodes for k, v in row.items() if k != "diff_method"})
        row["run_qpu_hours"] = row["run_qpu_seconds"] / 3600
        rows.append(row)
    return {
        "device": report.device,
        "shots": shots,
        "episodes": episodes,
        "steps": steps,
        "qubits": qubits,
        "layers": layers,
        "latent_dim": latent_dim,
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
        f"{result['shots']} shots per circuit, {result['steps']}-decision episodes, {result['episodes']} episodes;"
        f" jobs <= {result['max_executions_per_job']:,} executions and <= {result['max_job_seconds'] / 3600:g} h",
        "",
    ]
    head = (
        f"  {'method':<18}{'circuits/ep':>12}{'executions/ep':>15}{'jobs/ep':>9}{'QPU s/ep':>11}"
        f"{'circuits/run':>15}{'executions/run':>17}{'jobs/run':>10}{'QPU h/run':>11}"
    )
    lines += [head, "  " + "-" * (len(head) - 2)]
    for r in result["rows"]:
        mark = "*" if r["diff_method"] == selected else " "
        lines.append(
            f"{mark} {r['diff_method']:<18}{r['circuits']:>12,}{r['executions']:>15,}{r['jobs']:>9,}"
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
    "CountingEngine",
    "QubitCalibration",
    "budget",
    "circuit_report",
    "circuits_per_job",
    "episode_calls",
    "format_budget",
    "hardware_diff_methods",
    "qpu_seconds",
    "report_from_isa",
    "split_jobs",
    "transpile_for_device",
]
