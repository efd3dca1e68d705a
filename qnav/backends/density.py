"""A small batched density-matrix simulator in torch (real Pauli transfer matrices), for the PennyLane
engine's noisy circuits.

Why: on ``default.mixed`` every gate and every channel of a broadcast batch is a
complex ``torch.einsum`` over the whole batch, and for the reduced critic those
einsums were most of a noisy update (``benchmarks/critic_update.py``).

How: the state is kept in the Pauli basis, ``v_P = Tr(P rho)`` for every Pauli
string ``P`` (real numbers; ``rho = 2^-n sum_P v_P P``), and every gate or channel
acts by its Pauli transfer matrix ``R_PQ = 2^-k Tr(P E(Q))`` (Greenbaum,
"Introduction to quantum gate set tomography", arXiv:1509.02921, section 2; exact
linear algebra, no approximation). What makes it cheap:

- the batch is the LAST, contiguous axis of every tensor (a state is ``[4, ..., 4, B]``):
  a per-row coefficient ``[B]`` then broadcasts over the leading axes, and a fixed
  matrix is one ``[4^k, 4^k] @ [4^k, B]`` product. With the batch first, the same
  broadcasts over inner axes of size 4 ran several times slower in torch on a CPU;
- a rotation ``R_A(t) = exp(-i t A / 2)`` turns the Bloch components of its wire
  by ``t`` about axis ``A`` (``RX``: ``(y, z) -> (c y - s z, s y + c z)``, ``RY``:
  ``(z, x) -> (c z - s x, s z + c x)``, ``RZ``: ``(x, y) -> (c x - s y, s x + c y)``,
  ``c, s = cos t, sin t``): a few elementwise products per gate, no matrices;
- wires that no multi-qubit gate has joined yet are separate ``[4, B]`` Bloch
  vectors (the circuit starts in the product state ``|0...0>``); a multi-qubit
  gate joins their groups by an outer product;
- on a joined wire a run of rotations waits and is composed as ONE unitary per row,
  a unit quaternion ``q = (w, x, y, z)`` for ``U = w I - i (x X + y Y + z Z)``: each
  rotation ``R_A(t) = cos(t/2) I - i sin(t/2) A`` updates ``q`` by three ``[4, B]``
  operations (``q -> cos(t/2) q + sin(t/2) K_A q``, ``K_A`` a fixed signed permutation
  from the Pauli product rule), and the run touches the joined state once, as the 3 x 3
  rotation of ``q`` (quadratic in ``q``), at the next multi-qubit gate on the wire, a
  fixed channel followed by a rotation, or the measurement. One-qubit operations on
  different wires commute, so holding them back per wire is exact. A run of one
  rotation is applied directly;
- fixed gates and channels that follow each other on a wire are multiplied into
  one ``4 x 4`` matrix before they touch the batch, and a multi-qubit gate with
  the fixed matrices still pending on its wires and the channels after it is one
  fixed ``4^k x 4^k`` matrix (computed once per distinct gate and channels).

Outcome probabilities come from the ``I``/``Z`` components: ``p(0) = (v_I + v_Z) / 2``
per wire (and a wire summed out is its ``I`` component). Everything is torch and
real ``float64``, so backprop flows through it. Results equal the independent numpy
density-matrix reference (``tests/reference_sim.py``) to 1e-12 (measured: a few 1e-15) and
``default.mixed`` to 1e-10, values and backprop gradients (``default.mixed`` is itself up to about 1e-12
off the reference; ``tests/test_noise.py``, folded ZNE circuits in ``tests/test_mitigation.py``).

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


# Quaternion of a unitary w I - i (x X + y Y + z Z): q = (w, x, y, z). R_A(t) = c I - i s A
# (c, s = cos t/2, sin t/2) times it is c q + s K_A q, with K_A from the Pauli product rule
# (-i a.P)(-i b.P) = -(a.b) I - i (a x b).P.
_QUATERNION_STEP = {
    "RX": np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, -1], [0, 0, 1, 0]], dtype=np.float64),
    "RY": np.array([[0, 0, -1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [0, -1, 0, 0]], dtype=np.float64),
    "RZ": np.array([[0, 0, 0, -1], [0, 0, -1, 0], [0, 1, 0, 0], [1, 0, 0, 0]], dtype=np.float64),
}


@functools.cache
def _quaternion_rotation() -> np.ndarray:
    """``L [9, 16]`` with ``vec(M) = L @ vec(q q^T)``: the 3 x 3 block (X, Y, Z rows and columns) of the
    transfer matrix of ``rho -> U rho U^dagger``, ``U = w I - i (x X + y Y + z Z)``, i.e. the rotation matrix
    of the unit quaternion ``q`` (Kuipers, "Quaternions and Rotation Sequences", 1999, section 7.6;
    the I row and column of a unitary's transfer matrix are ``(1, 0, 0, 0)``)."""
    w, x, y, z = range(4)
    terms = {  # M[row, col] = sum of coefficient * q_i q_j (rows and columns: X, Y, Z)
        (0, 0): [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)],
        (1, 1): [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)],
        (2, 2): [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)],
        (0, 1): [(2, x, y), (-2, w, z)],
        (1, 0): [(2, x, y), (2, w, z)],
        (0, 2): [(2, x, z), (2, w, y)],
        (2, 0): [(2, x, z), (-2, w, y)],
        (1, 2): [(2, y, z), (-2, w, x)],
        (2, 1): [(2, y, z), (2, w, x)],
    }
    out = np.zeros((9, 16))
    for (row, col), parts in terms.items():
        for coef, i, j in parts:
            out[3 * row + col, 4 * i + j] += coef
    return out


_CACHE: dict = {}


def _kraus_key(kraus) -> tuple:
    return tuple((k.shape, k.tobytes()) for k in (np.asarray(k, dtype=complex) for k in kraus))


def _remember(key, r: np.ndarray) -> np.ndarray:
    if len(_CACHE) > 4096:  # bounded: a long-lived engine with ever new channels
        _CACHE.clear()
    _CACHE[key] = r
    return r


def _cached_transfer(kraus) -> np.ndarray:
    """:func:`transfer_matrix`, computed once per distinct Kraus list (shared: never modified in place)."""
    key = _kraus_key(kraus)
    r = _CACHE.get(key)
    return r if r is not None else _remember(key, transfer_matrix(kraus))


def _multi_matrix(wires: tuple[int, ...], u: np.ndarray, channels) -> np.ndarray:
    """The 16 x 16 transfer matrix of the gate ``u`` on ``wires`` and the ``channels`` after it (cached:
    the same fixed matrices come back at every multi-qubit gate of every call)."""
    key = (wires, _kraus_key([u]), tuple((tuple(sub), _kraus_key(kraus)) for sub, kraus in channels))
    r = _CACHE.get(key)
    if r is not None:
        return r
    r = _cached_transfer([u])
    for sub, kraus in channels:
        c = _cached_transfer(kraus)
        if len(sub) == 1:
            eye = np.eye(4)
            c = np.kron(c, eye) if sub[0] == wires[0] else np.kron(eye, c)
        elif tuple(sub) != tuple(wires):
            c = _swap_transfer(c)
        r = c @ r
    return _remember(key, r)


class Program:
    """A noisy circuit on ``n`` wires, simulated for a batch of ``batch`` rows as it is built.

    :meth:`rotation` (a batch of angles or one), :meth:`channel` (a one-qubit
    Kraus channel or fixed gate, as its Kraus list) or :meth:`transfer` (the same
    as a transfer matrix), :meth:`multi` (a fixed multi-qubit gate and the
    channels after it), then :meth:`probs`.

    What is pending on a wire is ``F o R``: a run ``R`` of rotations (on a joined
    wire only; see the module docstring) and then a fixed transfer matrix ``F``.
    """

    def __init__(self, n: int, batch: int, dtype=torch.float64):
        self.n, self.batch, self.dtype = n, batch, dtype
        zero = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=dtype)  # |0><0| = (I + Z) / 2
        # Groups of wires joined by multi-qubit gates: wires -> tensor [4, ..., 4, B] (one axis per wire).
        self.groups: list[tuple[list[int], torch.Tensor]] = [([w], zero[:, None].expand(4, batch)) for w in range(n)]
        self._run: dict[int, list] = {}  # joined wire -> pending rotations [(name, angle)]
        self._fixed: dict[int, np.ndarray] = {}  # wire -> pending fixed transfer matrix, after the run

    def _group(self, wire: int) -> int:
        return next(i for i, (wires, _) in enumerate(self.groups) if wire in wires)

    def rotation(self, wire: int, name: str, angle) -> None:
        """``RX``/``RY``/``RZ`` by ``angle`` (a ``[B]`` tensor or a number) on ``wire``."""
        if wire in self._fixed:  # the pending fixed matrix acts before this rotation
            self._flush(wire)
        angle = torch.as_tensor(angle, dtype=self.dtype)
        if len(self.groups[self._group(wire)][0]) == 1:
            self._rotate(wire, name, angle)  # a lone Bloch vector: turning it directly is cheapest
        else:
            self._run.setdefault(wire, []).append((name, angle))

    def channel(self, wire: int, kraus) -> None:
        """A fixed one-qubit channel (or gate: one Kraus operator) on ``wire``, merged with the next ones."""
        self.transfer(wire, _cached_transfer(kraus))

    def transfer(self, wire: int, r: np.ndarray) -> None:
        """A fixed one-qubit transfer matrix ``r [4, 4]`` on ``wire``, after what is pending there."""
        prev = self._fixed.get(wire)
        self._fixed[wire] = r if prev is None else r @ prev

    def multi(self, wires: tuple[int, ...], u: np.ndarray, channels=()) -> None:
        """A fixed two-qubit gate ``u`` on ``wires``, then each ``(sub-wires, Kraus)`` of ``channels``."""
        if len(wires) != 2:
            raise NotImplementedError(f"only two-qubit gates are simulated here, got one on wires {wires}")
        for w in wires:
            self._flush_run(w)
        r = _multi_matrix(tuple(wires), u, channels)
        before = [self._fixed.pop(w, None) for w in wires]  # act before the gate: r @ (F_a (x) F_b)
        if any(f is not None for f in before):
            r = r @ np.kron(*(np.eye(4) if f is None else f for f in before))
        self._join(wires)
        self._apply_matrix(wires, r)

    # -- state updates ------------------------------------------------------------------
    def _flush_run(self, wire: int) -> None:
        """Apply the wire's pending rotations (not its pending fixed matrix)."""
        run = self._run.pop(wire, None)
        if not run:
            return
        merged = [run[0]]
        for name, angle in run[1:]:  # R_A(a) R_A(b) = R_A(a + b): one step fewer
            if name == merged[-1][0]:
                merged[-1] = (name, merged[-1][1] + angle)
            else:
                merged.append((name, angle))
        if len(merged) == 1:
            self._rotate(wire, *merged[0])
            return
        half = torch.stack(torch.broadcast_tensors(*(a for _, a in merged)), dim=0) * 0.5  # [K, B] (or [K])
        cos, sin = torch.cos(half), torch.sin(half)
        consts = _constants(self.dtype)
        q = None
        for k, (name, _) in enumerate(merged):
            step = consts[name]
            if q is None:  # R_A alone: c e_0 + s K_A e_0
                q = torch.addcmul(cos[k] * consts["e0"], sin[k], step[:, :1])
            else:
                q = torch.addcmul(cos[k] * q, sin[k], step @ q)
        outer = (q[:, None] * q[None, :]).reshape(16, -1)
        m = consts["rotation"] @ outer  # [9, B]: M[row, col] at 3 row + col
        g = self._group(wire)
        gw, t = self.groups[g]
        axis = gw.index(wire)
        comps = list(t.unbind(axis))
        xyz = comps[1:]
        for row in range(3):
            out = m[3 * row] * xyz[0]
            out = torch.addcmul(out, m[3 * row + 1], xyz[1])
            comps[1 + row] = torch.addcmul(out, m[3 * row + 2], xyz[2])
        self.groups[g] = (gw, torch.stack(comps, dim=axis))

    def _flush(self, wire: int) -> None:
        """Apply everything pending on ``wire``."""
        self._flush_run(wire)
        r = self._fixed.pop(wire, None)
        if r is not None:
            self._apply_matrix((wire,), r)

    def _rotate(self, wire: int, name: str, angle: torch.Tensor) -> None:
        """Turn ``wire``'s Bloch components by ``angle`` now."""
        g = self._group(wire)
        wires, t = self.groups[g]
        axis = wires.index(wire)
        c, s = torch.cos(angle), torch.sin(angle)
        comps = list(t.unbind(axis))
        a, b = _ROTATES[name]
        comps[a], comps[b] = (
            torch.addcmul(c * comps[a], s, comps[b], value=-1),
            torch.addcmul(c * comps[b], s, comps[a]),
        )
        self.groups[g] = (wires, torch.stack(comps, dim=axis))

    def _join(self, wires) -> None:
        while len({self._group(w) for w in wires}) > 1:
            i, j = sorted({self._group(w) for w in wires})[:2]
            (wi, ti), (wj, tj) = self.groups[i], self.groups[j]
            joined = (ti.reshape(-1, 1, ti.shape[-1]) * tj.reshape(1, -1, tj.shape[-1])).reshape(
                (4,) * (len(wi) + len(wj)) + (-1,)
            )
            self.groups[i] = (wi + wj, joined)
            del self.groups[j]

    def _apply_matrix(self, wires, r: np.ndarray) -> None:
        """Apply a fixed transfer matrix on ``wires`` (all in one group)."""
        g = self._group(wires[0])
        gw, t = self.groups[g]
        axes = [gw.index(w) for w in wires]
        front = list(range(len(axes)))
        moved = torch.movedim(t, axes, front)
        out = torch.from_numpy(r).to(self.dtype) @ moved.reshape(4 ** len(axes), -1)
        self.groups[g] = (gw, torch.movedim(out.reshape(moved.shape), front, axes))

    def probs(self, measured: list[int]) -> torch.Tensor:
        """Outcome probabilities ``[B, 2^m]`` of the ``measured`` wires (big-endian in that order)."""
        for w in range(self.n):
            self._flush(w)
        factors = []
        for wires, t in self.groups:
            keep = [w for w in wires if w in measured]
            # Summing a wire out of the probabilities is its I component; a kept wire's I and Z
            # components give p(0) = (I + Z) / 2, p(1) = (I - Z) / 2.
            index = [slice(0, 4, 3) if w in keep else 0 for w in wires] + [slice(None)]
            t = t[tuple(index)]
            for axis in range(t.dim() - 1):
                i, z = t.unbind(axis)
                t = torch.stack([(i + z) / 2, (i - z) / 2], dim=axis)
            factors.append((keep, t))
        wires, p = factors[0]
        for keep, t in factors[1:]:
            p = (p.reshape(-1, 1, self.batch) * t.reshape(1, -1, self.batch)).reshape(
                (2,) * (len(wires) + len(keep)) + (self.batch,)
            )
            wires = wires + keep
        p = p.reshape((2,) * len(wires) + (self.batch,))
        p = p.permute(*[wires.index(w) for w in measured], len(wires))
        return p.reshape(2 ** len(measured), self.batch).T


@functools.cache
def _constants(dtype) -> dict:
    """The fixed tensors of the rotation runs, once per dtype."""
    out = {name: torch.from_numpy(k).to(dtype) for name, k in _QUATERNION_STEP.items()}
    out["e0"] = torch.tensor([[1.0], [0.0], [0.0], [0.0]], dtype=dtype)
    out["rotation"] = torch.from_numpy(_quaternion_rotation()).to(dtype)
    return out


__all__ = ["CNOT", "CZ", "SX", "X", "Program", "amplitude_damping_kraus", "phase_damping_kraus", "transfer_matrix"]
