"""Noise models as data, independent of any engine.

- :class:`Depolarizing`: after every gate, on that gate's qubits,
  ``rho -> (1 - lam) rho + lam I/d`` with ``lam = p1`` (one-qubit gates, d = 2)
  or ``p2`` (CZ, d = 4). This is Qiskit's ``depolarizing_error(lam, n)``
  convention; PennyLane's ``DepolarizingChannel(p)`` uses ``p = 3 lam / 4``.
  Engines execute it (PennyLane inserts channels, Aer attaches errors).
- :class:`GateError`: the paper's "quantum gate error": a rotation angle ``t``
  is executed as ``t + eps * t * delta``, ``delta ~ Uniform(0, 1)`` drawn
  independently for each gate in each circuit execution. It acts on the angle
  batch before any engine sees it, so it is the same on every engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

PAULIS = (
    np.eye(2, dtype=complex),
    np.array([[0, 1], [1, 0]], dtype=complex),
    np.array([[0, -1j], [1j, 0]], dtype=complex),
    np.array([[1, 0], [0, -1]], dtype=complex),
)


def _check_probability(name: str, value, maximum: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise TypeError(f"{name} must be a number in [0, {maximum:g}], got {value!r}")
    if not 0.0 <= value <= maximum:
        raise ValueError(f"{name} must be in [0, {maximum:g}], got {value}")
    return float(value)


@dataclass(frozen=True)
class Depolarizing:
    """Depolarizing error after every gate (Qiskit's ``lam`` convention)."""

    p1: float = 0.001
    p2: float = 0.01

    def __post_init__(self):
        # lam may go up to 4^n / (4^n - 1) (the fully depolarizing point is lam = 1).
        _check_probability("p1", self.p1, 4 / 3)
        _check_probability("p2", self.p2, 16 / 15)

    def lam(self, num_wires: int) -> float:
        return self.p1 if num_wires == 1 else self.p2

    @staticmethod
    def kraus(lam: float, num_wires: int) -> list[np.ndarray]:
        """Kraus operators of ``rho -> (1 - lam) rho + lam I/d`` on ``num_wires`` qubits:
        ``sqrt(1 - lam (d^2-1)/d^2) I`` and ``sqrt(lam/d^2) P`` for every non-identity Pauli P."""
        d2 = 4**num_wires
        paulis = [np.array([[1.0]], dtype=complex)]
        for _ in range(num_wires):
            paulis = [np.kron(a, b) for a in paulis for b in PAULIS]
        ops = [math.sqrt(1 - lam * (d2 - 1) / d2) * paulis[0]]
        ops += [math.sqrt(lam / d2) * p for p in paulis[1:]]
        return ops


@dataclass(frozen=True)
class GateError:
    """Angle-proportional over-rotation ``t -> t + eps * t * delta``, ``delta ~ U(0, 1)``.

    ``targets="ansatz"`` perturbs the trainable rotations only (as the authors'
    code does); ``"all"`` perturbs the encoding rotations too.
    """

    eps: float = 0.01
    targets: str = "ansatz"

    TARGETS = ("ansatz", "all")

    def __post_init__(self):
        if isinstance(self.eps, bool) or not isinstance(self.eps, (int, float)) or math.isnan(self.eps):
            raise TypeError(f"gate_error must be a number >= 0, got {self.eps!r}")
        if self.eps < 0:
            raise ValueError(f"gate_error must be >= 0, got {self.eps}")
        if self.targets not in self.TARGETS:
            raise ValueError(f"gate_error_targets must be one of {self.TARGETS}, got {self.targets!r}")

    def perturb(self, angles: torch.Tensor, mask: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        """Executed angles for a batch ``[B, G]``; ``mask [G]`` marks the perturbed gates.
        Multiplying by a constant keeps the result differentiable in ``angles``."""
        delta = torch.from_numpy(rng.random(angles.shape)).to(angles.dtype)
        factor = 1 + self.eps * delta * mask.to(angles.dtype)
        return angles * factor


__all__ = ["Depolarizing", "GateError"]
