"""An independent density-matrix simulator in plain numpy, used as the truth in tests.

It reads only the gate list of a QIDEP circuit and applies textbook matrices
and the depolarizing *definition* ``rho -> (1 - lam) rho + lam Tr_q(rho) (x) I/d``
(a partial trace, not Kraus operators), so it shares no code with the engines.
"""

from __future__ import annotations

import numpy as np


def rot(name: str, t: float) -> np.ndarray:
    c, s = np.cos(t / 2), np.sin(t / 2)
    if name == "RX":
        return np.array([[c, -1j * s], [-1j * s, c]])
    if name == "RY":
        return np.array([[c, -s], [s, c]], dtype=complex)
    if name == "RZ":
        return np.array([[np.exp(-1j * t / 2), 0], [0, np.exp(1j * t / 2)]])
    raise ValueError(name)


CZ = np.diag([1, 1, 1, -1]).astype(complex)


def _apply(rho: np.ndarray, u: np.ndarray, wires: tuple[int, ...], n: int) -> np.ndarray:
    """rho -> U rho U^dagger with U acting on ``wires`` (wire 0 = most significant)."""
    k = len(wires)
    t = rho.reshape((2,) * (2 * n))
    u = u.reshape((2,) * (2 * k))
    # left multiply on row indices
    t = np.tensordot(u, t, axes=(list(range(k, 2 * k)), list(wires)))
    t = np.moveaxis(t, list(range(k)), list(wires))
    # right multiply by U^dagger on column indices
    t = np.tensordot(t, u.conj(), axes=([n + w for w in wires], list(range(k, 2 * k))))
    t = np.moveaxis(t, list(range(2 * n - k, 2 * n)), [n + w for w in wires])
    return t.reshape(2**n, 2**n)


def _depolarize(rho: np.ndarray, lam: float, wires: tuple[int, ...], n: int) -> np.ndarray:
    """(1 - lam) rho + lam * (Tr_wires rho) (x) I/d on ``wires``."""
    k = len(wires)
    t = rho.reshape((2,) * (2 * n))
    traced = t
    # trace out each wire (highest first so axis numbers stay valid)
    for w in sorted(wires, reverse=True):
        m = traced.ndim // 2
        traced = np.trace(traced, axis1=w, axis2=m + w)
    # re-insert the identity/d on the traced wires
    rest = [q for q in range(n) if q not in wires]
    eye = np.eye(2**k).reshape((2,) * (2 * k)) / 2**k
    full = np.tensordot(traced, eye, axes=0)  # axes: rest_rows, rest_cols, wires_rows, wires_cols
    r = len(rest)
    rows = {q: i for i, q in enumerate(rest)}
    cols = {q: r + i for i, q in enumerate(rest)}
    for i, q in enumerate(sorted(wires)):
        rows[q] = 2 * r + i
        cols[q] = 2 * r + k + i
    perm = [rows[q] for q in range(n)] + [cols[q] for q in range(n)]
    full = np.transpose(full, perm).reshape(2**n, 2**n)
    return (1 - lam) * rho + lam * full


def gate_sequence(n: int, layers: int, sublayers: int):
    """``(name, wires, angle column)`` in order, built from docs/conventions.md section 1 alone (not from
    ``QIDEP.gates``), so a wrong gate order or entangler in qnav shows up as a mismatch."""
    seq, col = [], 0
    for _ in range(layers):
        for _ in range(sublayers):
            for j in range(n):
                for name in ("RX", "RY", "RZ"):
                    seq.append((name, (j,), col))
                    col += 1
            for name in ("RY", "RZ"):
                for j in range(n):
                    seq.append((name, (j,), col))
                    col += 1
            if n == 2:
                seq.append(("CZ", (0, 1), None))
            elif n > 2:
                seq += [("CZ", (j, (j + 1) % n), None) for j in range(n)]
    return seq


def expvals(circuit, angles: np.ndarray, p1: float = 0.0, p2: float = 0.0) -> np.ndarray:
    """``<Z_j>`` for one row of gate angles (columns as in :func:`angles`), with optional
    depolarizing after every gate."""
    n = circuit.n_qubits
    rho = np.zeros((2**n, 2**n), dtype=complex)
    rho[0, 0] = 1
    for name, wires, col in gate_sequence(n, circuit.n_layers, circuit.num_sublayers):
        u = rot(name, angles[col]) if col is not None else CZ
        rho = _apply(rho, u, wires, n)
        lam = p1 if len(wires) == 1 else p2
        if lam:
            rho = _depolarize(rho, lam, wires, n)
    diag = np.real(np.diag(rho))
    out = []
    for j in range(n):
        bits = (np.arange(2**n) >> (n - 1 - j)) & 1
        out.append(float(np.sum(diag * (1 - 2 * bits))))
    return np.array(out)


def angles(circuit, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Gate angles for one input, straight from docs/conventions.md section 1 (not from QIDEP.angles)."""
    n, k = circuit.n_qubits, circuit.num_sublayers
    xs = np.arctan(x) if circuit.input_scaling == "atan" else np.asarray(x, dtype=float)
    xs = np.concatenate([xs, np.zeros(3 * n * k - len(xs))])
    out = []
    for layer in range(circuit.n_layers):
        for m in range(k):
            for j in range(n):
                out += [xs[3 * n * m + 3 * j], xs[3 * n * m + 3 * j + 1], xs[3 * n * m + 3 * j + 2]]
            out += [w[layer, m, j, 0] for j in range(n)]
            out += [w[layer, m, j, 1] for j in range(n)]
    return np.array(out)
