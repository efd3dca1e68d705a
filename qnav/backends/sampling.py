"""Shot sampling from exact outcome probabilities.

Sampling ``N`` shots of a circuit and counting outcomes is statistically the
same as one multinomial draw of size ``N`` from the circuit's exact outcome
probabilities, and far cheaper for a few qubits (``2^n`` outcomes) than
sampling through a simulator, so engines that can produce probabilities use
this for ``shots``.
"""

from __future__ import annotations

import numpy as np
import torch


def z_signs(n_qubits: int) -> np.ndarray:
    """``[2^n, n]`` eigenvalue of ``Z_j`` for each computational basis outcome.

    Outcome index bits are big-endian in wire order (wire 0 is the most
    significant bit), as in PennyLane's ``qml.probs``.
    """
    outcomes = np.arange(2**n_qubits)[:, None]
    bits = (outcomes >> (n_qubits - 1 - np.arange(n_qubits))[None, :]) & 1
    return 1.0 - 2.0 * bits


def expvals_from_probs(probs: np.ndarray, n_qubits: int) -> np.ndarray:
    return probs @ z_signs(n_qubits)


def sample_expvals(probs: torch.Tensor | np.ndarray, n_qubits: int, shots: int, rng: np.random.Generator) -> np.ndarray:
    """Estimate ``<Z_j>`` ``[B, n]`` from ``shots`` samples of each row of ``probs [B, 2^n]``."""
    p = np.asarray(probs.detach().cpu() if isinstance(probs, torch.Tensor) else probs, dtype=np.float64)
    p = np.clip(p.reshape(-1, 2**n_qubits), 0.0, None)
    p /= p.sum(axis=1, keepdims=True)  # float round-off must not make multinomial refuse
    counts = rng.multinomial(shots, p)
    return counts @ z_signs(n_qubits) / shots


def apply_readout(probs, matrices: list, n_qubits: int):
    """Outcome probabilities ``[B, 2^n]`` after independent readout flips: wire ``j``'s bit goes
    through the stochastic matrix ``matrices[j]`` (``M[prepared, read]``; None: no flip).

    Works on numpy arrays and on torch tensors (differentiably, for backprop).
    """
    if all(m is None for m in matrices):
        return probs
    is_torch = isinstance(probs, torch.Tensor)
    p = probs.reshape((-1,) + (2,) * n_qubits)
    for j, m in enumerate(matrices):
        if m is None:
            continue
        if is_torch:
            m = torch.as_tensor(m, dtype=p.dtype, device=p.device)
            p = torch.movedim(torch.tensordot(p, m, dims=([1 + j], [0])), -1, 1 + j)
        else:
            p = np.moveaxis(np.tensordot(p, m, axes=([1 + j], [0])), -1, 1 + j)
    return p.reshape(-1, 2**n_qubits)


def readout_expvals(z, matrices: list):
    """``<Z_j>`` ``[B, n]`` after readout flips: ``(1 - p01 - p10) <Z_j> + (p10 - p01)`` per wire
    (exact: ``<Z_j>`` depends only on wire j's marginal, which its own flips map affinely)."""
    scale = [1.0 if m is None else 1 - m[0][1] - m[1][0] for m in matrices]
    shift = [0.0 if m is None else m[1][0] - m[0][1] for m in matrices]
    if isinstance(z, torch.Tensor):
        return z * torch.tensor(scale, dtype=z.dtype) + torch.tensor(shift, dtype=z.dtype)
    return z * np.array(scale) + np.array(shift)
