"""Backends: engines that execute the circuit, with noise, shots and seed."""

from .base import BACKENDS, DIFF_METHODS, Backend, Engine, Stats, capabilities, make_backend

__all__ = ["BACKENDS", "DIFF_METHODS", "Backend", "Engine", "Stats", "capabilities", "make_backend"]
