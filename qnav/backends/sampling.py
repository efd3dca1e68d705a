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
