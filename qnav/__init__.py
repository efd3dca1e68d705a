"""qnav: noise and hardware realism for quantum-supported RL in self-driving (Nav-Q)."""

from . import envs  # noqa: F401  (registers qnav/PedestrianCrossing-v0 with Gymnasium)
from .backends import BACKENDS, DIFF_METHODS, Backend, capabilities, check_backend, make_backend
from .circuit import QIDEP
from .critic import ClassicalCritic, QuantumCritic, num_parameters
from .noise import Depolarizing, GateError

__version__ = "0.1.0"

__all__ = [
    "BACKENDS",
    "DIFF_METHODS",
    "Backend",
    "ClassicalCritic",
    "Depolarizing",
    "GateError",
    "QIDEP",
    "QuantumCritic",
    "capabilities",
    "check_backend",
    "make_backend",
    "num_parameters",
]
