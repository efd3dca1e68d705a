"""The top layer: the engine registry, :func:`make_backend`, :func:`check_backend` and :func:`capabilities`.

A backend is one base noise model plus modifiers, by one rule:

- base: ``exact`` (no channel noise), ``depolarizing`` (``p1``, ``p2``) or
  ``device`` (an IBM device snapshot's calibrated noise, ``device=NAME``);
- modifiers, on any base: ``shots=N`` (sample N shots per circuit instead of
  exact expectation values) and ``gate_error=eps`` (the paper's over-rotation).

``shots`` and ``gate-error`` are accepted names for ``exact`` plus that
modifier (``shots`` requires ``shots=N``; ``gate-error`` defaults to
``gate_error=0.01``). :func:`check_backend` applies every rule without building
an engine, so configuration code can validate a combination cheaply;
:func:`make_backend` builds what it returns.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

import numpy as np

from ..noise import Depolarizing, GateError, Noise
from .backend import Backend, method_reason
from .engine import DIFF_METHODS, Engine
from .snapshot import DEFAULT_SNAPSHOT, check_snapshot

BASES = ("exact", "depolarizing", "device")
# Accepted names that mean a base plus a modifier.
ALIASES = {"shots": "exact", "gate-error": "exact"}
BACKENDS = ("exact", "shots", "depolarizing", "gate-error", "device")
MODIFIERS = ("shots", "gate_error")
# Engine name -> (module, class); imported on first use (the Aer engine pulls in Qiskit).
ENGINES = {"pennylane": ("qnav.backends.pennylane", "PennyLaneEngine"), "aer": ("qnav.backends.aer", "AerEngine")}
# What `make_backend("shots")` samples when capabilities() describes it.
CAPABILITY_SHOTS = 1000


def engine_class(name: str) -> type[Engine]:
    """The engine class registered as ``name`` (``ValueError`` if unknown or not installed)."""
    if not isinstance(name, str) or name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; valid: {', '.join(ENGINES)}")
    module, cls = ENGINES[name]
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as err:
        raise ValueError(f"engine {name!r} needs {err.name}, which is not installed") from None


def installed_engines() -> dict[str, type[Engine]]:
    engines = {}
    for name in ENGINES:
        try:
            engines[name] = engine_class(name)
        except ValueError:  # the Aer engine is optional until qiskit-aer is installed
            pass
    return engines


@dataclass(frozen=True)
class BackendSpec:
    """A checked backend configuration: everything :func:`make_backend` needs, nothing built yet."""

    name: str
    base: str
    engine: str
    noise: Noise
    shots: int | None = None
    gate_error: GateError | None = None
    seed: int | None = None
    options: dict = field(default_factory=dict)

    def reason(self, diff_method: str) -> str | None:
        """Why ``diff_method`` is invalid for this configuration, or None if it is valid."""
        return method_reason(engine_class(self.engine), diff_method, shots=self.shots, noisy=self.noise.noisy)

    @property
    def diff_methods(self) -> tuple[str, ...]:
        return tuple(m for m in DIFF_METHODS if self.reason(m) is None)


def check_backend(
    name: str,
    *,
    engine: str = "pennylane",
    diff_method: str | None = None,
    shots: int | None = None,
    p1: float | None = None,
    p2: float | None = None,
    gate_error: float | None = None,
    gate_error_targets: str = "ansatz",
    device: str | None = None,
    seed: int | None = None,
    **engine_options,
) -> BackendSpec:
    """Check a backend configuration (and ``diff_method``, if given) without building any engine.

    Takes :func:`make_backend`'s arguments; raises ``ValueError`` (``TypeError`` for a
    non-number strength) naming the bad setting and what is accepted; returns the
    checked :class:`BackendSpec`.
    """
    if not isinstance(name, str) or name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; valid: {', '.join(BACKENDS)}")
    base = ALIASES.get(name, name)
    cls = engine_class(engine)
    if base not in cls.bases:
        supporting = [e for e, c in installed_engines().items() if base in c.bases]
        raise ValueError(
            f"backend {name!r} is not available on engine {engine!r}; "
            f"engines that run it: {', '.join(supporting) or 'none installed'}"
        )
    cls.check_options(engine_options)
    if shots is not None:
        if isinstance(shots, bool) or not isinstance(shots, (int, np.integer)) or shots < 1:
            raise ValueError(f"shots must be a positive integer or None (exact), got {shots!r}")
        shots = int(shots)
    if name == "shots" and shots is None:
        raise ValueError("backend 'shots' needs shots=N (a positive integer)")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")

    if (p1 is not None or p2 is not None) and base != "depolarizing":
        raise ValueError(f"p1/p2 set the depolarizing strength and apply only to backend 'depolarizing', not {name!r}")
    depolarizing = None
    if base == "depolarizing":
        defaults = Depolarizing()
        depolarizing = Depolarizing(defaults.p1 if p1 is None else p1, defaults.p2 if p2 is None else p2)
    if device is not None and base != "device":
        raise ValueError(f"device={device!r} applies only to backend 'device', not {name!r}")
    if base == "device":
        device = check_snapshot(DEFAULT_SNAPSHOT if device is None else device)
    if name == "gate-error" and gate_error is None:
        gate_error = GateError().eps
    error = GateError(gate_error, gate_error_targets) if gate_error is not None else None
    if error is None and gate_error_targets not in GateError.TARGETS:
        raise ValueError(f"gate_error_targets must be one of {GateError.TARGETS}, got {gate_error_targets!r}")

    spec = BackendSpec(name, base, engine, Noise(depolarizing, device), shots, error, seed, dict(engine_options))
    if diff_method is not None:
        reason = spec.reason(diff_method)
        if reason is not None:
            raise ValueError(
                f"diff_method {diff_method!r} is not valid for backend {name!r} on engine {engine!r}: {reason}; "
                f"valid: {', '.join(spec.diff_methods)}"
            )
    return spec


def make_backend(name: str, **settings) -> Backend:
    """Build a backend: base ``exact | depolarizing | device`` plus modifiers.

    Settings (all keyword): ``engine="pennylane"`` (or ``"aer"``), ``shots=None``,
    ``p1``/``p2`` (``depolarizing``: 0.001 / 0.01 by default), ``gate_error``
    (``gate-error``: 0.01 by default), ``gate_error_targets="ansatz"``,
    ``device="FakeManilaV2"`` (``device``), ``seed=None``, and engine options
    (Aer: ``sampling``). Modifiers compose: ``make_backend("depolarizing",
    shots=1000, gate_error=0.01)`` is depolarizing plus gate error, sampled with
    1000 shots. Every rule is :func:`check_backend`'s.
    """
    spec = check_backend(name, **settings)
    engine = engine_class(spec.engine)(spec.noise, **spec.options)
    return Backend(spec.name, engine, shots=spec.shots, gate_error=spec.gate_error, seed=spec.seed)


def capabilities() -> list[dict]:
    """Every backend x installed engine x gradient method, with ``valid`` and, if not, ``reason``.

    Backends are described with their default settings (``shots=1000`` for ``shots``);
    no engine is built.
    """
    rows = []
    for engine, cls in installed_engines().items():
        for name in BACKENDS:
            base = ALIASES.get(name, name)
            spec = None
            if base in cls.bases:
                spec = check_backend(name, engine=engine, shots=CAPABILITY_SHOTS if name == "shots" else None)
            for method in DIFF_METHODS:
                reason = spec.reason(method) if spec else f"backend {name!r} is not available on engine {engine!r}"
                row = {"backend": name, "engine": engine, "diff_method": method}
                rows.append({**row, "valid": reason is None, "reason": reason})
    return rows


__all__ = [
    "ALIASES",
    "BACKENDS",
    "BASES",
    "ENGINES",
    "MODIFIERS",
    "BackendSpec",
    "capabilities",
    "check_backend",
    "engine_class",
    "installed_engines",
    "make_backend",
]
