"""A small differentiable torch simulator of the QIDEP circuit, for the analysis.

Fisher spectra need derivatives of many circuits at many parameter samples; under depolarizing noise
PennyLane's ``default.mixed`` spends most of its time in generic Kraus-channel application (about 35 s
for 100 six-qubit three-layer circuits here). For depolarizing noise the channel has a closed form,
``rho -> (1 - lam) rho + lam (I/d)_wires (x) Tr_wires(rho)`` (:class:`qnav.noise.Depolarizing`, Qiskit's
``lam`` convention), so this simulator applies it as a partial trace. Gates follow ``circuit.gates``:
``RX(t) = exp(-i t X/2)``, ``RY``, ``RZ`` likewise, ``CZ`` a diagonal sign; a depolarizing channel after
every gate on its qubits (``p1`` one-qubit, ``p2`` CZ), as the PennyLane and Aer engines place it.
Without noise it evolves a statevector. Everything is torch (complex128), so autograd gives exact
gradients (backprop). The tests check it against the PennyLane engine's ``<Z_j>``.
"""

from __future__ import annotations

import torch

from ..circuit import QIDEP
from ..noise import Depolarizing


def _rotation(name: str, t: torch.Tensor) -> torch.Tensor:
    """``[B, 2, 2]`` complex matrices of a batch of rotation angles."""
    c, s = torch.cos(t / 2).to(torch.complex128), torch.sin(t / 2).to(torch.complex128)
    if name == "RX":
        rows = [[c, -1j * s], [-1j * s, c]]
    elif name == "RY":
        rows = [[c, -s], [s, c]]
    else:
        e = torch.exp(-0.5j * t.to(torch.complex128))
        zero = torch.zeros_like(e)
        rows = [[e, zero], [zero, e.conj()]]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


class Simulator:
    """Outcome probabilities ``[B, 2^n]`` of angle batches ``[B, num_angles]`` (float64, differentiable)."""

    def __init__(self, circuit: QIDEP, depolarizing: Depolarizing | None = None):
        if not isinstance(circuit, QIDEP):
            raise TypeError(f"circuit must be a qnav.QIDEP, got {type(circuit).__name__}")
        if depolarizing is not None and not isinstance(depolarizing, Depolarizing):
            raise TypeError(f"depolarizing must be a qnav.Depolarizing or None, got {depolarizing!r}")
        if circuit.n_qubits > 10:
            raise ValueError(f"the analysis simulator runs up to 10 qubits, got {circuit.n_qubits}")
        self.circuit = circuit
        self.depolarizing = depolarizing
        self.n = circuit.n_qubits
        # density matrices carry row and column indices per wire; a statevector only rows
        self.axes = 2 * self.n if depolarizing else self.n

    def _apply(self, state: torch.Tensor, u: torch.Tensor, axis: int, conj: bool) -> torch.Tensor:
        # view the state as [B, left, 2, right] around the axis: a batched 2x2 matmul, no permutation
        b = state.shape[0]
        shape = state.shape
        view = state.reshape(b, 2**axis, 2, -1)
        out = torch.einsum("bxy,blyr->blxr", u.conj() if conj else u, view)
        return out.reshape(shape)

    def _cz_sign(self, wires) -> torch.Tensor:
        sign = torch.ones([2] * self.n, dtype=torch.complex128)
        index = [slice(None)] * self.n
        index[wires[0]], index[wires[1]] = 1, 1
        sign[tuple(index)] = -1
        return sign

    def _trace_out(self, rho: torch.Tensor, w: int, scale: float = 1.0) -> torch.Tensor:
        """``scale (I/2)_w (x) Tr_w(rho)``: rho viewed as ``[B, left, 2 (row w), middle, 2 (column w), right]``."""
        shape = rho.shape
        v = rho.reshape(shape[0], 2**w, 2, 2 ** (self.n - 1), 2, -1)
        half = (v[:, :, 0, :, 0, :] + v[:, :, 1, :, 1, :]) * (scale / 2)
        zero = torch.zeros_like(half)
        # stacked, not (eye * half) broadcast: the broadcast's backward is a slow strided sum
        rows = [torch.stack([half, zero], 3), torch.stack([zero, half], 3)]  # [B, left, middle, 2 (column), right]
        return torch.stack(rows, 2).reshape(shape)

    def _depolarize(self, rho: torch.Tensor, wires, lam: float) -> torch.Tensor:
        # (I/d)_wires (x) Tr_wires(rho) is the one-wire map applied on each wire in turn
        if lam == 0:
            return rho
        mixed = rho
        for i, w in enumerate(wires):
            mixed = self._trace_out(mixed, w, lam if i == len(wires) - 1 else 1.0)
        return torch.add(mixed, rho, alpha=1 - lam)

    def probabilities(self, angles: torch.Tensor) -> torch.Tensor:
        c, n = self.circuit, self.n
        if angles.ndim != 2 or angles.shape[1] != c.num_angles:
            raise ValueError(f"angles must have shape [B, {c.num_angles}], got {tuple(angles.shape)}")
        batch = angles.shape[0]
        state = torch.zeros([batch] + [2] * self.axes, dtype=torch.complex128)
        state[(slice(None),) + (0,) * self.axes] = 1.0
        dep = self.depolarizing
        # A run of one-qubit gates on a wire is applied as one matrix, and (under noise) its
        # depolarizing channels as one: a one-qubit depolarizing channel commutes with every one-qubit
        # unitary and two of them compose to (1 - lam1)(1 - lam2) survival; the same state, far fewer ops.
        pending: list = [None] * n
        survival = [1.0] * n

        def flush(state, w):
            if pending[w] is not None:
                state = self._apply(state, pending[w], w, conj=False)
                if dep:
                    state = self._apply(state, pending[w], n + w, conj=True)
                pending[w] = None
            if dep and survival[w] < 1.0:
                state = self._depolarize(state, (w,), 1 - survival[w])
                survival[w] = 1.0
            return state

        for g in c.gates:
            if g.is_rotation:
                u = _rotation(g.name, angles[:, g.angle].double())
                w = g.wires[0]
                pending[w] = u if pending[w] is None else u @ pending[w]
                if dep:
                    survival[w] *= 1 - dep.p1
            else:
                for w in g.wires:
                    state = flush(state, w)
                sign = self._cz_sign(g.wires)
                if dep:  # CZ rho CZ: the row sign times the column sign, one multiplication
                    both = sign.reshape([2] * n + [1] * n) * sign.reshape([1] * n + [2] * n)
                    state = self._depolarize(state * both, g.wires, dep.p2)
                else:
                    state = state * sign
        for w in range(n):
            state = flush(state, w)
        if dep:
            d = 2**n
            return torch.diagonal(state.reshape(batch, d, d), dim1=1, dim2=2).real
        return (state.abs() ** 2).reshape(batch, 2**n)


_SIMULATORS: dict = {}


def outcome_probabilities(circuit: QIDEP, angles: torch.Tensor, depolarizing: Depolarizing | None = None):
    """``[B, 2^n]`` outcome probabilities (float64) of each row of gate angles ``[B, num_angles]``;
    outcome index bits big-endian in wire order (wire 0 most significant), as ``qml.probs``."""
    key = (id(circuit), depolarizing)
    if key not in _SIMULATORS:
        _SIMULATORS[key] = (Simulator(circuit, depolarizing), circuit)  # circuit kept alive: id() stays unique
    return _SIMULATORS[key][0].probabilities(torch.as_tensor(angles, dtype=torch.float64))


def simulator_reason(backend) -> str | None:
    """Why the analysis simulator cannot stand in for ``backend``, or None if it can (exact or
    depolarizing, no shots, no gate error)."""
    if backend.name not in ("exact", "depolarizing"):
        return f"it simulates backends 'exact' and 'depolarizing' only, not {backend.name!r}"
    if backend.shots is not None:
        return "it computes exact values, not shots"
    if backend.gate_error is not None and backend.gate_error.eps > 0:
        return "it has no gate error"
    return None
