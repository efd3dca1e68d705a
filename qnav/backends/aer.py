"""The Qiskit Aer engine: the same backends as PennyLane, plus ``device``
(calibrated noise from an IBM device snapshot in ``qiskit_ibm_runtime.fake_provider``).

Each QIDEP circuit is built once as a parameterized ``QuantumCircuit`` (for
``device``: transpiled once to the device's basis gates and coupling map) and
every batch of angles is ONE ``AerSimulator.run`` with one parameter binding
per row (``runtime_parameter_bind_enable``: Aer binds inside the simulator
instead of building a circuit per row). We call ``AerSimulator`` directly rather
than the V2 primitives: Aer's ``EstimatorV2`` post-processes a binding array in
quadratic time (seconds for 10,500 rows) and its ``precision`` adds Gaussian,
not shot, noise; ``SamplerV2`` returns every shot as a bitstring.

Results:

- ``shots=None``: exact ``<Z_j>`` from the outcome probabilities (statevector;
  density matrix under noise). For ``device`` the calibrated readout error is
  folded into those probabilities, so the value is what infinitely many
  measurements would average to.
- ``shots=N``, ``sampling="multinomial"`` (default): N samples per row drawn from
  those probabilities with the backend's ``rng``; statistically the same as
  sampling the circuit and far cheaper (see :mod:`qnav.backends.sampling`).
- ``shots=N``, ``sampling="aer"``: Aer measures and samples itself (applying its
  own readout error): slower, useful to cross-check the multinomial path.

Qubit order: PennyLane wire ``j`` is Qiskit qubit ``j`` (on a device, the
physical qubit that logical qubit ``j`` ends on after routing).
"""

from __future__ import annotations

import numpy as np
import torch
from qiskit import ClassicalRegister, QuantumCircuit, transpile
from qiskit.circuit import Parameter, ParameterExpression
from qiskit_aer import AerSimulator
from qiskit_aer.noise import NoiseModel, depolarizing_error

from ..circuit import QIDEP
from ..noise import Noise
from .engine import Engine
from .sampling import expvals_from_probs, sample_expvals
from .snapshot import load_snapshot

SAMPLINGS = ("multinomial", "aer")
# Gate names the QIDEP circuit is built from (and the depolarizing errors attach to).
ONE_QUBIT_GATES = ("rx", "ry", "rz")
TWO_QUBIT_GATES = ("cz",)
# Aer binds every row inside the simulator: about twice as fast as one circuit per row.
# One thread: for a few qubits Aer's OpenMP threads gain nothing here, and on a busy
# machine they stall each other (we measured 10x slowdowns with 2 threads under load).
RUN_OPTIONS = {"runtime_parameter_bind_enable": True, "max_parallel_threads": 1}


class _Program:
    """One QIDEP circuit compiled for Aer, with the affine map from angle rows to binding values.

    Transpiling rewrites angles into expressions such as ``a[3] + pi``. Aer binds
    a plain ``Parameter`` from an array directly but evaluates an expression row
    by row in Python, so every parameterized slot gets its own fresh
    ``Parameter`` whose values we compute in one matrix product:
    ``values = angles @ coef.T + offset``.
    """

    def __init__(self, qc: QuantumCircuit, angle_params, qubits: list[int]):
        column = {p: i for i, p in enumerate(angle_params)}
        # Probabilities do not depend on the global phase, and a parameterized one
        # would again be bound row by row.
        out = qc.copy_empty_like()
        out.global_phase = 0.0
        self.params, coef, offset = [], [], []
        for inst in qc.data:
            op = inst.operation
            if op.is_parameterized():
                op = op.copy()
                new_params = []
                for value in op.params:
                    if isinstance(value, ParameterExpression) and value.parameters:
                        row, const = _affine(value, column)
                        p = Parameter(f"_b{len(self.params)}")
                        self.params.append(p)
                        coef.append(row)
                        offset.append(const)
                        value = p
                    new_params.append(value)
                op.params = new_params
            out.append(op, inst.qubits, inst.clbits, copy=False)
        self.qubits = qubits  # qubit that carries wire j, in wire order
        # Two endings of the same body: exact probabilities, or measurements for Aer to sample.
        self.qc = out.copy()
        self.qc.save_probabilities(qubits)
        self.measured = out.copy()
        self.measured.add_register(ClassicalRegister(len(qubits), "z"))
        self.measured.measure(qubits, range(len(qubits)))
        self.coef = np.array(coef, dtype=np.float64).reshape(len(coef), len(column))
        self.offset = np.array(offset, dtype=np.float64)

    def binds(self, angles: np.ndarray) -> list[dict]:
        values = angles @ self.coef.T + self.offset
        return [{p: values[:, i] for i, p in enumerate(self.params)}]


def _affine(expr: ParameterExpression, column: dict) -> tuple[np.ndarray, float]:
    """``expr`` as ``row @ angles + const``; transpiling rotations only ever yields affine angles."""
    row = np.zeros(len(column))
    for p in expr.parameters:
        grad = expr.gradient(p)
        if isinstance(grad, ParameterExpression):
            raise NotImplementedError(f"non-affine gate angle {expr} after transpiling")
        row[column[p]] = float(grad)
    const = float(expr.bind({p: 0.0 for p in expr.parameters}))
    return row, const


def build_circuit(circuit: QIDEP) -> tuple[QuantumCircuit, list[Parameter]]:
    """The QIDEP circuit as a ``QuantumCircuit`` with one ``Parameter`` per gate angle."""
    params = [Parameter(f"a{i:03d}") for i in range(circuit.num_angles)]
    qc = QuantumCircuit(circuit.n_qubits)
    # A folded circuit (qnav.mitigation) marks where each copy ends: the transpiler must not cancel across.
    barriers = set(getattr(circuit, "barriers", ()))
    for i, g in enumerate(circuit.gates):
        if i in barriers:
            qc.barrier()
        if g.is_rotation:
            getattr(qc, g.name.lower())(params[g.angle], g.wires[0])
        else:
            qc.cz(*g.wires)
    return qc, params


class AerEngine(Engine):
    name = "aer"
    bases = ("exact", "depolarizing", "device")
    options = {"sampling": SAMPLINGS}  # the first value is the default

    def __init__(self, noise: Noise | None = None, *, sampling: str = "multinomial"):
        super().__init__(noise, sampling=sampling)
        self.sampling = sampling
        self.depolarizing = self.noise.depolarizing
        # The IBM device snapshot (a qiskit FakeBackendV2) whose calibrated noise applies, if any.
        self.snapshot = load_snapshot(self.noise.device) if self.noise.device is not None else None
        self.readout: dict[int, np.ndarray] = {}
        self._simulator = None
        self._programs: dict = {}

    # -- simulator and noise -------------------------------------------------------
    @property
    def simulator(self) -> AerSimulator:
        if self._simulator is None:
            noise = self._noise_model()
            # Noise as superoperators on a density matrix: exact, and for a few
            # qubits far cheaper than averaging stochastic statevector trajectories.
            method = "statevector" if noise is None else "density_matrix"
            self._simulator = AerSimulator(method=method, noise_model=noise)
        return self._simulator

    def _noise_model(self) -> NoiseModel | None:
        if self.snapshot is not None:
            noise = NoiseModel.from_backend(self.snapshot)
            for err in noise.to_dict()["errors"]:
                if err["type"] == "roerror":
                    # rows: prepared 0/1, columns: probability of reading 0/1
                    ((qubit,),) = err["gate_qubits"]
                    self.readout[qubit] = np.asarray(err["probabilities"], dtype=np.float64)
            return noise
        dep = self.depolarizing
        if dep is None:
            return None
        noise = NoiseModel()
        noise.add_all_qubit_quantum_error(depolarizing_error(dep.p1, 1), list(ONE_QUBIT_GATES))
        noise.add_all_qubit_quantum_error(depolarizing_error(dep.p2, 2), list(TWO_QUBIT_GATES))
        return noise

    def _check_noise_applies(self, qc: QuantumCircuit) -> None:
        """Aer attaches errors by gate name and silently skips gates it has no error for
        (the authors' ``u1, u2, u3`` pitfall): insist that every gate in the
        executed circuit carries its depolarizing error."""
        dep = self.depolarizing
        if dep is None:
            return
        noisy = set(self.simulator.options.noise_model.noise_instructions)
        for name in qc.count_ops():
            if name == "barrier":
                continue
            lam = dep.lam(1 if name in ONE_QUBIT_GATES else 2)
            if lam > 0 and name not in noisy:
                raise RuntimeError(f"gate {name!r} of the executed circuit has no depolarizing error attached")

    # -- compilation -----------------------------------------------------------------
    def check_circuit(self, circuit: QIDEP) -> None:
        if self.snapshot is not None and circuit.n_qubits > self.snapshot.num_qubits:
            raise ValueError(
                f"circuit has {circuit.n_qubits} qubits but device {self.noise.device!r} "
                f"has only {self.snapshot.num_qubits}"
            )

    def program(self, circuit: QIDEP) -> _Program:
        """The compiled circuit (built and transpiled once, then bound many times)."""
        key = id(circuit)
        if key not in self._programs:
            self.check_circuit(circuit)
            qc, params = build_circuit(circuit)
            qubits = list(range(circuit.n_qubits))
            if self.snapshot is not None:
                # Fixed transpiler seed: the same device always gets the same qubits.
                qc = transpile(qc, self.snapshot, optimization_level=1, seed_transpiler=0)
                # Routing may move logical qubits; measure where each one ends up.
                qubits = list(qc.layout.final_index_layout())
            self._check_noise_applies(qc)
            # Keep the circuit alive with its program so id() stays unique.
            self._programs[key] = (_Program(qc, params, qubits), circuit)
        return self._programs[key][0]

    def layout(self, circuit: QIDEP) -> list[int]:
        """Simulator qubit measured for each wire (the device's physical qubits for ``device``)."""
        return self.program(circuit).qubits

    # -- execution -------------------------------------------------------------------
    def run(self, circuit, angles, *, shots, rng, diff_method):
        if diff_method is not None:
            raise ValueError(
                f"engine 'aer' cannot differentiate through the simulator ({diff_method}); "
                "use diff_method='parameter-shift'"
            )
        a = angles.detach().cpu().to(torch.float64).numpy()
        n = circuit.n_qubits
        if shots is not None and self.sampling == "aer":
            qc, kwargs = self.aer_call(circuit, a, shots, seed=int(rng.integers(2**31)))
            return torch.from_numpy(_counts_expvals(self.simulator.run(qc, **kwargs).result(), len(a), n, shots))
        probs = self.probabilities(circuit, a)
        if shots is None:
            return torch.from_numpy(expvals_from_probs(probs, n))
        return torch.from_numpy(sample_expvals(probs, n, shots, rng))

    def aer_call(
        self, circuit: QIDEP, angles: np.ndarray, shots: int | None = None, seed: int | None = None
    ) -> tuple[QuantumCircuit, dict]:
        """Arguments of the single ``simulator.run(qc, **kwargs)`` that executes every row of
        ``angles [B, num_angles]``: probabilities (one pass per row) unless Aer samples itself."""
        measure = shots is not None and self.sampling == "aer"
        prog = self.program(circuit)
        kwargs = {"parameter_binds": prog.binds(angles), "shots": shots if measure else 1, **RUN_OPTIONS}
        if measure:
            kwargs["seed_simulator"] = seed
        return (prog.measured if measure else prog.qc), kwargs

    def probabilities(self, circuit: QIDEP, angles: np.ndarray) -> np.ndarray:
        """``[B, 2^n]`` exact outcome probabilities (readout error included on a device),
        indexed big-endian in wire order like ``qml.probs``."""
        sim = self.simulator  # built first: it also fills the readout table
        qc, kwargs = self.aer_call(circuit, angles)
        result = sim.run(qc, **kwargs).result()
        probs = np.array([r.data.probabilities for r in _results(result, len(angles))], dtype=np.float64)
        n = circuit.n_qubits
        # Qiskit indexes outcomes little-endian (bit j = qubit j); reverse the axes to wire 0 first.
        probs = probs.reshape((-1,) + (2,) * n).transpose((0,) + tuple(range(n, 0, -1)))
        for j, q in enumerate(self.program(circuit).qubits):
            if q in self.readout:
                # Read-out flips act on each measured qubit independently.
                probs = np.moveaxis(np.tensordot(probs, self.readout[q], axes=([1 + j], [0])), -1, 1 + j)
        return probs.reshape(-1, 2**n)


def _counts_expvals(result, batch: int, n: int, shots: int) -> np.ndarray:
    counts = np.zeros((batch, 2**n))
    for b, r in enumerate(_results(result, batch)):
        for key, count in r.data.counts.items():
            counts[b, int(key, 16)] = count
    # Counts keys are little-endian in the classical bits, and clbit j holds wire j.
    signs = 1.0 - 2.0 * ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1)
    return counts @ signs / shots


def _results(result, expected: int) -> list:
    if not result.success or len(result.results) != expected:
        raise RuntimeError(
            f"Aer run failed or returned {len(result.results)} of {expected} results: {getattr(result, 'status', '')}"
        )
    return result.results


__all__ = ["AerEngine", "SAMPLINGS", "build_circuit"]
