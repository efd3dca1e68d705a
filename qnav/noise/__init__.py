"""Noise models as data, independent of any engine.

- :class:`Depolarizing`: depolarizing error after every gate (Qiskit's convention).
- :class:`GateError`: the Nav-Q paper's angle over-rotation, applied to the angle batch.
- :class:`Noise`: the channel noise one backend carries, composed; what engines read.
"""

from .depolarizing import PAULIS, Depolarizing
from .gate_error import GateError
from .model import Noise

__all__ = ["PAULIS", "Depolarizing", "GateError", "Noise"]
