"""An independent density-matrix simulator in plain numpy, used as the truth in tests.

It reads only the gate list of a QIDEP circuit and applies textbook matrices
and the depolarizing *definition* ``rho -> (1 - lam) rho + lam Tr_q(rho) (x) I/d``
(a partial trace, not Kraus operators), so it shares no code with the engines.
Relaxation channels are written from their textbook Kraus operators (Nielsen &
Chuang, section 8.3): amplitude damping ``[[1, 0], [0, sqrt(1-g)]]``,
``[[0, sqrt(g)], [0, 0]]``; phase damping ``[[1, 0], [0, sqrt(1-l)]]``,
``[[0, 0], [0, sqrt(l)]]``; thermal relaxation for a time ``t`` at zero temperature
as amplitude damping with ``g = 1 - exp(-t/T1)`` then phase damping with
``l = 1 - exp(t/T1 - 2t/T2)`` (populations decay as ``exp(-t/T1)``, coherences as
``exp(-t/T2)``). Readout error flips each measured bit: ``P(read 1 | 0) = p01``,
``P(read 0 | 1) = p10``.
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
    """``(name, wires, angle column)`` in order, built from
    docs/conventions.md#1-the-qidep-circuit-the-critics-quantum-part alone (not from ``QIDEP.gates``), so a
    wrong gate order or entangler in qnav shows up as a mismatch."""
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


def amplitude_damping(g: float) -> list[np.ndarray]:
    return [np.array([[1, 0], [0, np.sqrt(1 - g)]], dtype=complex), np.array([[0, np.sqrt(g)], [0, 0]], dtype=complex)]


def phase_damping(lam: float) -> list[np.ndarray]:
    return [
        np.array([[1, 0], [0, np.sqrt(1 - lam)]], dtype=complex),
        np.array([[0, 0], [0, np.sqrt(lam)]], dtype=complex),
    ]


def thermal_relaxation(t1: float, t2: float, t: float) -> list[list[np.ndarray]]:
    """Two channels, applied in turn: amplitude then phase damping (see the module docstring)."""
    return [amplitude_damping(1 - np.exp(-t / t1)), phase_damping(1 - np.exp(t / t1 - 2 * t / t2))]


def kraus_channel(rho: np.ndarray, ops: list[np.ndarray], wires: tuple[int, ...], n: int) -> np.ndarray:
    """rho -> sum_k K rho K^dagger with the K acting on ``wires`` (big-endian in ``wires`` order)."""
    return sum(_apply(rho, k, wires, n) for k in ops)


def z_from_probs(diag: np.ndarray, n: int) -> np.ndarray:
    out = []
    for j in range(n):
        bits = (np.arange(2**n) >> (n - 1 - j)) & 1
        out.append(float(np.sum(diag * (1 - 2 * bits))))
    return np.array(out)


def flip_bits(diag: np.ndarray, n: int, readout) -> np.ndarray:
    """Outcome probabilities after independent readout flips; ``readout[j] = (p01, p10)`` or None."""
    p = diag.reshape((2,) * n)
    for j, flips in enumerate(readout):
        if flips is None:
            continue
        p01, p10 = flips
        p0, p1 = np.take(p, 0, axis=j), np.take(p, 1, axis=j)
        p = np.stack([p0 * (1 - p01) + p1 * p10, p0 * p01 + p1 * (1 - p10)], axis=j)
    return p.reshape(-1)


def expvals(
    circuit,
    angles: np.ndarray,
    p1: float = 0.0,
    p2: float = 0.0,
    *,
    thermal: tuple | None = None,
    amplitude: float = 0.0,
    dephasing: float = 0.0,
    readout: tuple | None = None,
) -> np.ndarray:
    """``<Z_j>`` for one row of gate angles (columns as in :func:`angles`), with optional noise after
    every gate, on its qubits, in this order: depolarizing ``p1``/``p2``; thermal relaxation
    ``thermal = (t1, t2, (one-qubit time, two-qubit time))``; amplitude damping; phase damping.
    ``readout = (p01, p10)`` flips every measured bit."""
    n = circuit.n_qubits
    rho = np.zeros((2**n, 2**n), dtype=complex)
    rho[0, 0] = 1
    for name, wires, col in gate_sequence(n, circuit.n_layers, circuit.num_sublayers):
        u = rot(name, angles[col]) if col is not None else CZ
        rho = _apply(rho, u, wires, n)
        lam = p1 if len(wires) == 1 else p2
        if lam:
            rho = _depolarize(rho, lam, wires, n)
        channels = []
        if thermal is not None:
            t1, t2, times = thermal
            channels += thermal_relaxation(t1, t2, times[0] if len(wires) == 1 else times[1])
        if amplitude:
            channels.append(amplitude_damping(amplitude))
        if dephasing:
            channels.append(phase_damping(dephasing))
        for ops in channels:
            for w in wires:
                rho = kraus_channel(rho, ops, (w,), n)
    diag = np.real(np.diag(rho))
    if readout is not None:
        diag = flip_bits(diag, n, [readout] * n)
    return z_from_probs(diag, n)


QISKIT_GATES = {
    "sx": np.array([[1 + 1j, 1 - 1j], [1 - 1j, 1 + 1j]]) / 2,
    "x": np.array([[0, 1], [1, 0]], dtype=complex),
    "id": np.eye(2, dtype=complex),
    # control first (big-endian in the listed qubits)
    "cx": np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], dtype=complex),
}


def run_instructions(instructions, values, measured, channels, flips=None) -> np.ndarray:
    """``<Z_j>`` of a transpiled circuit: ``instructions`` as ``(name, qubits, params)`` with a param
    either a column of ``values`` or a constant; after each gate the ``(kraus ops, qubits)`` that
    ``channels(name, qubits)`` lists; ``measured[j]`` is wire j's qubit; ``flips[j] = (p01, p10)``."""
    qubits = sorted({q for _, qs, _ in instructions for q in qs} | set(measured))
    pos = {q: i for i, q in enumerate(qubits)}
    n = len(qubits)
    rho = np.zeros((2**n, 2**n), dtype=complex)
    rho[0, 0] = 1
    for name, qs, params in instructions:
        if name == "barrier":
            continue
        args = [values[p] if isinstance(p, int) else p for p in params]
        u = rot("RZ", args[0]) if name == "rz" else QISKIT_GATES[name]
        rho = _apply(rho, u, tuple(pos[q] for q in qs), n)
        for ops, on in channels(name, qs):
            rho = kraus_channel(rho, ops, tuple(pos[q] for q in on), n)
    # keep the measured qubits in wire order, trace out the rest
    t = rho.reshape((2,) * (2 * n))
    keep = [pos[q] for q in measured]
    rest = [i for i in range(n) if i not in keep]
    t = np.transpose(t, keep + rest + [n + i for i in keep] + [n + i for i in rest])
    m, r = 2 ** len(keep), 2 ** len(rest)
    reduced = np.einsum("arbr->ab", t.reshape(m, r, m, r))
    diag = np.real(np.diag(reduced))
    if flips is not None:
        diag = flip_bits(diag, len(measured), flips)
    return z_from_probs(diag, len(measured))


def angles(circuit, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Gate angles for one input, straight from docs/conventions.md#1-the-qidep-circuit-the-critics-quantum-part
    (not from QIDEP.angles)."""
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
