"""A small batched density-matrix simulator in torch (real Pauli transfer matrices), for the PennyLane
engine's noisy circuits.

Why: on ``default.mixed`` every gate and every channel of a broadcast batch is a
complex ``torch.einsum`` over the whole batch, and for the reduced critic those
einsums were most of a noisy update (``benchmarks/critic_update.py``).

How: the state is kept in the Pauli basis, ``v_P = Tr(P rho)`` for every Pauli
string ``P`` (real numbers; ``rho = 2^-n sum_P v_P P``), and every gate or channel
acts by its Pauli transfer matrix ``R_PQ = 2^-k Tr(P E(Q))`` (Greenbaum,
"Introduction to quantum gate set tomography", arXiv:1509.02921, section 2; exact
linear algebra, no approximation). Three things make it cheap:

- a rotation ``R_A(t) = exp(-i t A / 2)`` turns the Bloch components of its wire
  by ``t`` about axis ``A`` (``RX``: ``(y, z) -> (c y - s z, s y + c z)``, ``RY``:
  ``(z, x) -> (c z - s x, s z + c x)``, ``RZ``: ``(x, y) -> (c x - s y, s x + c y)``,
  ``c, s = cos t, sin t``): a few elementwise products per gate, no matrices;
- wires that no multi-qubit gate has joined yet are separate ``[B, 4]`` Bloch
  vectors (the circuit starts in the product state ``|0...0>``); a multi-qubit
  gate joins their groups by an outer product;
- fixed gates and channels that follow each other on a wire are multiplied into
  one ``4 x 4`` matrix before they touch the batch, and a multi-qubit gate with
  the channels after it is one fixed ``4^k x 4^k`` matrix.

Outcome probabilities come from the ``I``/``Z`` components: ``p(0) = (v_I + v_Z) / 2``
per wire (and a wire summed out is its ``I`` component). Everything is torch and
real ``float64``, so backprop flows through it. Results equal the independent numpy
density-matrix reference (``tests/reference_sim.py``) to 1e-12 (measured: a few 1e-15) and
``default.mixed`` to 1e-10, values and backprop gradients (``default.mixed`` is itself up to about 1e-12
off the reference; ``tests/test_noise.py``).

Index conventions: wire 0 is the most significant bit (PennyLane's order); a
matrix on wires ``(a, b)`` is big-endian in that order, as PennyLane's
``QubitUnitary(U, wires=(a, b))``; Pauli index ``0, 1, 2, 3 = I, X, Y, Z``.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from ..noise import PAULIS

SX = 0.5 * np.array([[1 + 1j, 1 - 1j], [1 - 1j, 1 + 1j]])
X = np.array([[0, 1], [1, 0]], dtype=complex)
CZ = np.diag([1, 1, 1, -1]).astype(complex)
CNOT = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], dtype=complex)  # control first
# Bloch components each rotation turns: (first, second) with first' = c first - s second, second' = s first + c second
_ROTATES = {"RX": (2, 3), "RY": (3, 1), "RZ": (1, 2)}


def amplitude_damping_kraus(gamma: float) -> list[np.ndarray]:
    """Kraus ``[[1, 0], [0, sqrt(1 - g)]]``, ``[[0, sqrt(g)], [0, 0]]`` (Nielsen & Chuang 8.3.5)."""
    return [np.array([[1, 0], [0, np.sqrt(1 - gamma)]], complex), np.array([[0, np.sqrt(gamma)], [0, 0]], complex)]


def phase_damping_kraus(lam: float) -> list[np.ndarray]:
    """Kraus ``[[1, 0], [0, sqrt(1 - l)]]``, ``[[0, 0], [0, sqrt(l)]]`` (Nielsen & Chuang 8.3.6)."""
    return [np.array([[1, 0], [0, np.sqrt(1 - lam)]], complex), np.array([[0, 0], [0, np.sqrt(lam)]], complex)]


@functools.cache
def _paulis(k: int) -> np.ndarray:
    """``[4^k, 2^k, 2^k]`` Pauli strings on ``k`` qubits, big-endian (the first wire's Pauli most significant)."""
    out = [np.array([[1.0]], dtype=complex)]
    for _ in range(k):
        out = [np.kron(a, b) for a in out for b in PAULIS]
    return np.stack(out)


def transfer_matrix(kraus) -> np.ndarray:
    """Pauli transfer matrix ``R_PQ = 2^-k Tr(P E(Q))`` of the channel ``E(rho) = sum_k K rho K^dagger``."""
    ks = [np.asarray(k, dtype=complex) for k in kraus]
    d = ks[0].shape[0]
    p = _paulis(int(round(np.log2(d))))
    image = sum(np.einsum("ab,qbc,dc->qad", k, p, k.conj()) for k in ks)  # E(Q) for every Q
    return np.einsum("pab,qba->pq", p, image).real / d


def _swap_transfer(r: np.ndarray) -> np.ndarray:
    """A two-qubit transfer matrix with its two qubits swapped."""
    return r.reshape(4, 4, 4, 4).transpose(1, 0, 3, 2).reshape(16, 16)


class Program:
    """A noisy circuit on ``n`` wires, simulated for a batch of ``batch`` rows as it is built.

    :meth:`rotation` (a batch of angles or one), :meth:`channel` (a one-qubit
    Kraus channel or fixed gate, as its Kraus list), :meth:`multi` (a fixed
    multi-qubit gate and the channels after it), then :meth:`probs`.
    """

    def __init__(self, n: int, batch: int, dtype=torch.float64):
        self.n, self.batch, self.dtype = n, batch, dtype
        zero = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=dtype)  # |0><0| = (I + Z) / 2
        # Groups of wires joined by multi-qubit gates: wires -> tensor [B, 4, ..., 4] (one axis per wire).
        self.groups: list[tuple[list[int], torch.Tensor]] = [([w], zero.expand(batch, 4)) for w in range(n)]
        self._fixed: dict[int, np.ndarray] = {}  # wire -> pending fixed transfer matrix

    def _group(self, wire: int) -> int:
        return next(i for i, (wires, _) in enumerate(self.groups) if wire in wires)

    def rotation(self, wire: int, name: str, angle) -> None:
        """``RX``/``RY``/``RZ`` by ``angle`` (a ``[B]`` tensor or a number) on ``wire``."""
        self._apply_fixed(wire)
        g = self._group(wire)
        wires, t = self.groups[g]
        axis = 1 + wires.index(wire)
        angle = torch.as_tensor(angle, dtype=self.dtype)
        c, s = torch.cos(angle), torch.sin(angle)
        if c.dim() == 1:  # one angle per row: broadcast over the group's other axes
            c, s = (v.reshape((-1,) + (1,) * (t.dim() - 2)) for v in (c, s))
        comps = list(t.unbind(axis))
        a, b = _ROTATES[name]
        comps[a], comps[b] = c * comps[a] - s * comps[b], s * comps[a] + c * comps[b]
        self.groups[g] = (wires, torch.stack(comps, dim=axis))

    def channel(self, wire: int, kraus) -> None:
        """A fixed one-qubit channel (or gate: one Kraus operator) on ``wire``, merged with the next ones."""
        r = transfer_matrix(kraus)
        prev = self._fixed.get(wire)
        self._fixed[wire] = r if prev is None else r @ prev

    def multi(self, wires: tuple[int, ...], u: np.ndarray, channels=()) -> None:
        """A fixed two-qubit gate ``u`` on ``wires``, then each ``(sub-wires, Kraus)`` of ``channels``."""
        if len(wires) != 2:
            raise NotImplementedError(f"only two-qubit gates are simulated here, got one on wires {wires}")
        for w in wires:
            self._apply_fixed(w)
        r = transfer_matrix([u])
        for sub, kraus in channels:
            c = transfer_matrix(kraus)
            if len(sub) == 1:
                eye = np.eye(4)
                c = np.kron(c, eye) if sub[0] == wires[0] else np.kron(eye, c)
            elif tuple(sub) != tuple(wires):
                c = _swap_transfer(c)
            r = c @ r
        self._join(wires)
        self._apply_matrix(wires, r)

    # -- state updates ------------------------------------------------------------------
    def _apply_fixed(self, wire: int) -> None:
        r = self._fixed.pop(wire, None)
        if r is not None:
            self._apply_matrix((wire,), r)

    def _join(self, wires) -> None:
        while len({self._group(w) for w in wires}) > 1:
            i, j = sorted({self._group(w) for w in wires})[:2]
            (wi, ti), (wj, tj) = self.groups[i], self.groups[j]
            joined = (ti.reshape(self.batch, -1, 1) * tj.reshape(self.batch, 1, -1)).reshape(
                (self.batch,) + (4,) * (len(wi) + len(wj))
            )
            self.groups[i] = (wi + wj, joined)
            del self.groups[j]

    def _apply_matrix(self, wires, r: np.ndarray) -> None:
        """Apply a fixed transfer matrix on ``wires`` (all in one group)."""
        g = self._group(wires[0])
        gw, t = self.groups[g]
        axes = [1 + gw.index(w) for w in wires]
        moved = torch.movedim(t, axes, list(range(t.dim() - len(axes), t.dim())))
        shape = moved.shape
        out = moved.reshape(*shape[: -len(axes)], 4 ** len(axes)) @ torch.from_numpy(r).to(self.dtype).T
        self.groups[g] = (gw, torch.movedim(out.reshape(shape), list(range(t.dim() - len(axes), t.dim())), axes))

    def probs(self, measured: list[int]) -> torch.Tensor:
        """Outcome probabilities ``[B, 2^m]`` of the ``measured`` wires (big-endian in that order)."""
        for w in range(self.n):
            self._apply_fixed(w)
        factors = []
        for wires, t in self.groups:
            keep = [w for w in wires if w in measured]
            # Summing a wire out of the probabilities is its I component; a kept wire's I and Z
            # components give p(0) = (I + Z) / 2, p(1) = (I - Z) / 2.
            index = [slice(None)] + [slice(0, 4, 3) if w in keep else 0 for w in wires]
            t = t[tuple(index)]
            for axis in range(1, t.dim()):
                i, z = t.unbind(axis)
                t = torch.stack([(i + z) / 2, (i - z) / 2], dim=axis)
            factors.append((keep, t))
        wires, p = factors[0]
        for keep, t in factors[1:]:
            p = (p.reshape(self.batch, -1, 1) * t.reshape(self.batch, 1, -1)).reshape(
                (self.batch,) + (2,) * (len(wires) + len(keep))
            )
            wires = wires + keep
        p = p.reshape((self.batch,) + (2,) * len(wires))
        p = p.permute(0, *[1 + wires.index(w) for w in measured])
        return p.reshape(self.batch, 2 ** len(measured))


__all__ = ["CNOT", "CZ", "SX", "X", "Program", "amplitude_damping_kraus", "phase_damping_kraus", "transfer_matrix"]
