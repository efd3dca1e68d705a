"""Noise models as data, independent of any engine.

- :class:`Depolarizing`: depolarizing error after every gate (Qiskit's convention).
- :class:`ThermalRelaxation`, :class:`AmplitudeDamping`, :class:`PhaseDamping`: relaxation after every gate.
- :class:`ReadoutError`: independent bit flips at measurement, on the outcome probabilities.
- :class:`GateError`: the Nav-Q paper's angle over-rotation, applied to the angle batch.
- :class:`Noise`: the noise one backend carries, composed; what engines read; :attr:`Noise.PARTS` lists
  the parts, each declaring its settings once (:class:`Part`, :class:`Option`).

Conventions and sources: ``docs/conventions.md#2-noise-and-hardware-realism``.
"""

from .depolarizing import PAULIS, Depolarizing
from .device import DEVICE_NOISE, check_device_noise
from .gate_error import GateError
from .model import Noise
from .part import Option, Part
from .readout import ReadoutError, parse_readout
from .relaxation import GATE_TIMES, AmplitudeDamping, PhaseDamping, ThermalRelaxation

__all__ = [
    "DEVICE_NOISE",
    "GATE_TIMES",
    "PAULIS",
    "AmplitudeDamping",
    "Depolarizing",
    "GateError",
    "Noise",
    "Option",
    "Part",
    "PhaseDamping",
    "ReadoutError",
    "ThermalRelaxation",
    "check_device_noise",
    "parse_readout",
]
