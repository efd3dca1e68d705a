"""The PennyLane engine: ``default.qubit`` (exact), ``default.mixed`` (noise),
``lightning.qubit`` (adjoint, where installed).

Every call runs the whole angle batch as one broadcast QNode execution. With
shots, the engine computes exact outcome probabilities and draws a multinomial
sample from them (statistically identical to sampling the circuit; see
:mod:`qnav.backends.sampling`).
"""

from __future__ import annotations

import importlib.util

import pennylane as qml
import torch

from ..circuit import QIDEP
from ..noise import Depolarizing, Noise
from .engine import CIRCUIT_METHODS, Engine
from .sampling import sample_expvals, z_signs

HAS_LIGHTNING = importlib.util.find_spec("pennylane_lightning") is not None


class PennyLaneEngine(Engine):
    name = "pennylane"
    bases = ("exact", "depolarizing")

    def __init__(self, noise: Noise | None = None, **options):
        super().__init__(noise, **options)
        self.depolarizing = self.noise.depolarizing
        self._qnodes: dict = {}
        self._kraus = {}
        if self.depolarizing is not None:
            dep = self.depolarizing
            self._kraus = {1: Depolarizing.kraus(dep.p1, 1), 2: Depolarizing.kraus(dep.p2, 2)}

    @classmethod
    def supports(cls, method: str, *, shots: int | None, noisy: bool) -> str | None:
        if method in CIRCUIT_METHODS:
            return None
        if method not in ("backprop", "adjoint"):
            return f"{method} is not available on engine {cls.name!r}"
        if shots is not None:
            return f"{method} needs exact expectation values, not shots"
        if noisy and method == "adjoint":
            # default.mixed has no adjoint method: it needs a statevector to run backwards.
            return "adjoint needs a noiseless statevector"
        return None

    def simulator_name(self, diff_method: str | None) -> str:
        """The PennyLane simulator (``qml.device`` name) for this noise and gradient method."""
        if self.depolarizing is not None:
            return "default.mixed"
        if diff_method == "adjoint" and HAS_LIGHTNING:
            return "lightning.qubit"  # its adjoint is several times faster than default.qubit's
        return "default.qubit"

    def _qnode(self, circuit: QIDEP, diff_method: str | None, measure: str):
        key = (id(circuit), diff_method, measure)
        if key not in self._qnodes:
            dev = qml.device(self.simulator_name(diff_method), wires=circuit.n_qubits)
            dep = self.depolarizing

            def body(angles):
                # One-qubit depolarizing commutes with every one-qubit unitary and composes as
                # (1 - lam1)(1 - lam2), so the channels of a run of one-qubit gates on a wire are
                # applied as one channel before the next CZ on that wire (or at the end): exactly
                # the same state, a third of the channel applications.
                survival = [1.0] * circuit.n_qubits

                def flush(wire):
                    if survival[wire] < 1.0:
                        # PennyLane's p is 3/4 of Qiskit's lam (docs/conventions.md section 2).
                        qml.DepolarizingChannel(3 * (1 - survival[wire]) / 4, wires=wire)
                        survival[wire] = 1.0

                for g in circuit.gates:
                    if g.is_rotation:
                        getattr(qml, g.name)(angles[..., g.angle], wires=g.wires)
                        if dep is not None:
                            survival[g.wires[0]] *= 1 - dep.p1
                    else:
                        if dep is not None:
                            for wire in g.wires:
                                flush(wire)
                        qml.CZ(wires=g.wires)
                        if dep is not None:
                            qml.QubitChannel(self._kraus[2], wires=g.wires)
                for wire in range(circuit.n_qubits):
                    flush(wire)
                if measure == "probs":
                    return qml.probs(wires=range(circuit.n_qubits))
                if measure == "density":
                    return qml.density_matrix(wires=range(circuit.n_qubits))
                return [qml.expval(qml.Z(j)) for j in range(circuit.n_qubits)]

            # Keep the circuit alive with its QNode so id() stays unique.
            self._qnodes[key] = (qml.QNode(body, dev, interface="torch", diff_method=diff_method), circuit)
        return self._qnodes[key][0]

    def run(self, circuit, angles, *, shots, rng, diff_method):
        if diff_method == "adjoint":  # adjoint differentiates expectation values only
            out = self._qnode(circuit, diff_method, "expval")(angles)
            return torch.stack([torch.as_tensor(o).reshape(-1) for o in out], dim=-1)
        if diff_method is None:
            angles = angles.detach()
        # One probability vector per row serves exact <Z_j> (probs @ signs, differentiable
        # for backprop) and shot sampling alike; on default.mixed it is also cheaper than
        # n separate expectation values.
        if self.depolarizing is not None:
            # default.mixed returns its density matrices about twice as fast as it post-processes
            # qml.probs over a broadcast batch; the diagonal is the same probabilities.
            rho = self._qnode(circuit, diff_method, "density")(angles)
            probs = torch.diagonal(rho, dim1=-2, dim2=-1).real.reshape(-1, 2**circuit.n_qubits)
        else:
            probs = self._qnode(circuit, diff_method, "probs")(angles).reshape(-1, 2**circuit.n_qubits)
        if shots is not None:
            return torch.from_numpy(sample_expvals(probs, circuit.n_qubits, shots, rng))
        return probs @ torch.from_numpy(z_signs(circuit.n_qubits)).to(probs.dtype)
