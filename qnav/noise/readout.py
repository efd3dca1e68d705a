"""Readout (measurement) error: each measured bit flips independently.

``ReadoutError(p01, p10)``: a qubit in ``|0>`` reads 1 with probability ``p01``,
one in ``|1>`` reads 0 with probability ``p10`` (``ReadoutError(p)``: both ``p``).
Per qubit this is the stochastic matrix ``M[prepared, read] = [[1 - p01, p01],
[p10, 1 - p10]]`` (Qiskit's ``ReadoutError`` convention), applied to the outcome
probabilities. Since it acts on probabilities it is exact on every engine, with
or without shots, and it maps ``<Z> -> (1 - p01 - p10) <Z> + (p10 - p01)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import check_number


@dataclass(frozen=True)
class ReadoutError:
    """Independent bit flips at measurement: ``p01`` (0 read as 1), ``p10`` (1 read as 0)."""

    p01: float
    p10: float | None = None

    def __post_init__(self):
        p01 = check_number("readout_error p01", self.p01, 0.0, 1.0)
        p10 = p01 if self.p10 is None else check_number("readout_error p10", self.p10, 0.0, 1.0)
        object.__setattr__(self, "p01", p01)
        object.__setattr__(self, "p10", p10)

    @classmethod
    def of(cls, value) -> ReadoutError:
        """From ``p``, ``(p,)`` or ``(p01, p10)``."""
        if isinstance(value, ReadoutError):
            return value
        if isinstance(value, (tuple, list)):
            if len(value) not in (1, 2):
                raise ValueError(f"readout_error must be p or (p01, p10): 1 or 2 numbers, got {len(value)}: {value!r}")
            return cls(*value)
        return cls(value)

    @property
    def matrix(self) -> np.ndarray:
        """``[2, 2]`` probabilities ``M[prepared, read]``."""
        return np.array([[1 - self.p01, self.p01], [self.p10, 1 - self.p10]])
