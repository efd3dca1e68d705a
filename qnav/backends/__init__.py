"""Backends: engines that execute the circuit, with noise, shots and seed.

Layers, each importing only the ones below it: :mod:`.engine` (``Engine``,
``Stats``) < the engines (:mod:`.pennylane`, :mod:`.aer`, loaded on demand) and
:mod:`.backend` (``Backend``) < :mod:`.registry` (``make_backend``,
``check_backend``, ``capabilities``).
"""

from .backend import Backend
from .engine import DIFF_METHODS, Engine, Stats
from .registry import BACKENDS, BASES, BackendSpec, capabilities, check_backend, make_backend

__all__ = [
    "BACKENDS",
    "BASES",
    "DIFF_METHODS",
    "Backend",
    "BackendSpec",
    "Engine",
    "Stats",
    "capabilities",
    "check_backend",
    "make_backend",
]
