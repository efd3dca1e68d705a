"""Backends: an engine (the simulator that executes batches of gate angles)
plus the noise, shots and seed that define what "running the circuit" means.

The split follows PennyLane's tapes-vs-devices idea: :class:`qnav.QIDEP`
describes the circuit once, an :class:`Engine` only executes batches of angles,
and the parameter-shift rule (:mod:`qnav.gradients`) is written once on top of
:meth:`Backend.execute`, so it works unchanged for every engine.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..circuit import QIDEP
from ..noise import Depolarizing, GateError

BACKENDS = ("exact", "shots", "depolarizing", "gate-error", "device")
DIFF_METHODS = ("backprop", "adjoint", "parameter-shift")
NOISY_BACKENDS = ("depolarizing", "gate-error", "device")


class Engine(ABC):
    """Executes batches of gate angles of a :class:`QIDEP` circuit.

    Subclasses declare which backends they can run (``backends``) and which
    autodiff gradient methods they offer (``autodiff``: a subset of
    ``("backprop", "adjoint")``); parameter-shift needs nothing from an engine.
    """

    name: str = "?"
    backends: tuple[str, ...] = ()
    autodiff: tuple[str, ...] = ()
    # Autodiff methods that also work under noise (adjoint never does).
    autodiff_noisy: tuple[str, ...] = ()

    def __init__(self, backend: str = "exact", depolarizing: Depolarizing | None = None, **options):
        if options:
            raise ValueError(
                f"engine {self.name!r} takes no options {sorted(options)} (device= applies to "
                "backend 'device' on engine 'aer')"
            )
        self.backend = backend
        self.depolarizing = depolarizing
        self.options: dict = {}

    @abstractmethod
    def run(
        self,
        circuit: QIDEP,
        angles: torch.Tensor,
        *,
        shots: int | None,
        rng: np.random.Generator,
        diff_method: str | None,
    ) -> torch.Tensor:
        """``<Z_j>`` for each row of ``angles [B, num_angles]`` as ``[B, n_qubits]``.

        ``diff_method`` is ``"backprop"``/``"adjoint"`` when the result must be
        differentiable through the engine, ``None`` when no gradient is needed
        (forward passes and parameter-shift batches). Exact when ``shots`` is
        None, else estimated from ``shots`` samples drawn with ``rng``.
        """

    def check_circuit(self, circuit: QIDEP) -> None:  # noqa: B027 (optional hook: most engines run every circuit)
        """Raise ``ValueError`` if this engine cannot run ``circuit``."""


@dataclass
class Stats:
    """What a backend ran: engine calls, circuits executed, shots taken."""

    calls: int = 0
    circuits: int = 0
    shots: int = 0

    def reset(self) -> None:
        self.calls = self.circuits = self.shots = 0

    def as_dict(self) -> dict:
        return asdict(self)


class Backend:
    """A ready-to-run configuration: engine, noise, shots and random stream.

    Build one with :func:`qnav.make_backend`. All random draws (gate error,
    shot sampling) come from one ``numpy`` generator seeded by ``seed``.
    """

    def __init__(
        self,
        name: str,
        engine: Engine,
        *,
        shots: int | None = None,
        gate_error: GateError | None = None,
        seed: int | None = None,
    ):
        self.name = name
        self.engine = engine
        self.shots = shots
        self.gate_error = gate_error
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.stats = Stats()

    # -- validity ------------------------------------------------------------------
    @property
    def noisy(self) -> bool:
        return self.name in NOISY_BACKENDS or self.gate_error is not None

    def invalid_reason(self, diff_method: str) -> str | None:
        """Why ``diff_method`` cannot be used on this backend, or None if it can."""
        if diff_method not in DIFF_METHODS:
            return f"unknown diff_method {diff_method!r}"
        if diff_method == "parameter-shift":
            return None
        if diff_method not in self.engine.autodiff:
            return f"{diff_method} is not available on engine {self.engine.name!r}"
        if self.shots is not None:
            return f"{diff_method} needs exact expectation values, not shots"
        if self.noisy and diff_method not in self.engine.autodiff_noisy:
            return f"{diff_method} needs a noiseless statevector"
        return None

    @property
    def diff_methods(self) -> tuple[str, ...]:
        return tuple(m for m in DIFF_METHODS if self.invalid_reason(m) is None)

    def check_diff_method(self, diff_method: str) -> str:
        reason = self.invalid_reason(diff_method)
        if reason is not None:
            raise ValueError(
                f"diff_method {diff_method!r} is not valid for {self.describe()}: {reason}; "
                f"valid: {', '.join(self.diff_methods)}"
            )
        return diff_method

    # -- execution -----------------------------------------------------------------
    def execute(self, circuit: QIDEP, angles: torch.Tensor, diff_method: str | None = None) -> torch.Tensor:
        """Run every row of ``angles [B, G]`` in one engine call: ``[B, n]``, dtype of ``angles``.

        Gate error (if any) perturbs each row's angles independently, so each
        row is one independent circuit execution.
        """
        if self.gate_error is not None and self.gate_error.eps > 0:
            angles = self.gate_error.perturb(angles, circuit.angle_mask(self.gate_error.targets), self.rng)
        out = self.engine.run(circuit, angles, shots=self.shots, rng=self.rng, diff_method=diff_method)
        batch = angles.shape[0]
        self.stats.calls += 1
        self.stats.circuits += batch
        self.stats.shots += batch * (self.shots or 0)
        return out.reshape(batch, circuit.n_qubits).to(angles.dtype)

    def expvals(
        self, circuit: QIDEP, x: torch.Tensor, w: torch.Tensor, diff_method: str = "parameter-shift"
    ) -> torch.Tensor:
        """``<Z_j>`` for each input row: ``[B, n]``, differentiable in ``x`` and ``w``."""
        self.check_diff_method(diff_method)
        self.engine.check_circuit(circuit)
        angles = circuit.angles(x, w)
        if diff_method == "parameter-shift":
            from ..gradients import parameter_shift_expvals

            return parameter_shift_expvals(self, circuit, angles, x.requires_grad, w.requires_grad)
        needs_grad = torch.is_grad_enabled() and angles.requires_grad
        return self.execute(circuit, angles, diff_method if needs_grad else None)

    # -- description ---------------------------------------------------------------
    def config(self) -> dict:
        dep = self.engine.depolarizing
        ge = self.gate_error
        return {
            "backend": self.name,
            "engine": self.engine.name,
            "shots": self.shots,
            "p1": dep.p1 if dep else None,
            "p2": dep.p2 if dep else None,
            "gate_error": ge.eps if ge else None,
            "gate_error_targets": ge.targets if ge else None,
            "seed": self.seed,
            **self.engine.options,
        }

    def describe(self) -> str:
        extras = []
        if self.shots is not None:
            extras.append(f"shots={self.shots}")
        if self.gate_error is not None:
            extras.append(f"gate_error={self.gate_error.eps}")
        return f"backend {self.name!r} on engine {self.engine.name!r}" + (f" ({', '.join(extras)})" if extras else "")

    def __repr__(self) -> str:
        return f"Backend({', '.join(f'{k}={v!r}' for k, v in self.config().items() if v is not None)})"


def _engines() -> dict[str, type[Engine]]:
    from .pennylane import PennyLaneEngine

    engines = {"pennylane": PennyLaneEngine}
    try:
        from .aer import AerEngine

        engines["aer"] = AerEngine
    except ImportError:  # the Aer engine is optional until qiskit-aer is installed
        pass
    return engines


def make_backend(
    name: str,
    *,
    engine: str = "pennylane",
    shots: int | None = None,
    p1: float | None = None,
    p2: float | None = None,
    gate_error: float | None = None,
    gate_error_targets: str = "ansatz",
    seed: int | None = None,
    **engine_options,
) -> Backend:
    """Build a backend.

    ``name`` is the base model: ``exact``, ``shots`` (needs ``shots``),
    ``depolarizing`` (``p1=0.001``, ``p2=0.01`` by default), ``gate-error``
    (``gate_error=0.01`` by default) or ``device`` (Aer only, calibrated noise).
    Modifiers compose: ``make_backend("depolarizing", shots=1000,
    gate_error=0.01)`` is depolarizing plus gate error, sampled with 1000 shots.
    """
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; valid: {', '.join(BACKENDS)}")
    engines = _engines()
    if engine not in engines:
        if engine == "aer":
            raise ValueError("engine 'aer' needs qiskit-aer, which is not installed (pip install qiskit-aer)")
        raise ValueError(f"unknown engine {engine!r}; valid: {', '.join(engines)}")
    engine_cls = engines[engine]
    if name not in engine_cls.backends:
        supporting = [e for e, cls in engines.items() if name in cls.backends]
        raise ValueError(
            f"backend {name!r} is not available on engine {engine!r}; "
            f"engines that run it: {', '.join(supporting) or 'none installed'}"
        )
    if shots is not None:
        if isinstance(shots, bool) or not isinstance(shots, (int, np.integer)) or shots < 1:
            raise ValueError(f"shots must be a positive integer or None (exact), got {shots!r}")
        shots = int(shots)
    if name == "shots" and shots is None:
        raise ValueError("backend 'shots' needs shots=N (a positive integer)")
    if name == "exact" and shots is not None:
        raise ValueError(
            f"backend 'exact' means no shots; for {shots} shots use backend 'shots' "
            f"(make_backend('shots', shots={shots}), or --backend shots --shots {shots})"
        )
    if (p1 is not None or p2 is not None) and name != "depolarizing":
        raise ValueError(f"p1/p2 set the depolarizing strength and apply only to backend 'depolarizing', not {name!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")

    depolarizing = None
    if name == "depolarizing":
        defaults = Depolarizing()
        depolarizing = Depolarizing(defaults.p1 if p1 is None else p1, defaults.p2 if p2 is None else p2)
    if name == "gate-error" and gate_error is None:
        gate_error = GateError().eps
    error = GateError(gate_error, gate_error_targets) if gate_error is not None else None
    return Backend(name, engine_cls(name, depolarizing, **engine_options), shots=shots, gate_error=error, seed=seed)


def capabilities() -> list[dict]:
    """Every backend x engine x gradient method, with ``valid`` and, if not, ``reason``.

    Backends are built with their default settings (``shots=1000`` for ``shots``).
    """
    rows = []
    for engine, cls in _engines().items():
        for name in BACKENDS:
            if name not in cls.backends:
                for method in DIFF_METHODS:
                    rows.append(
                        {
                            "backend": name,
                            "engine": engine,
                            "diff_method": method,
                            "valid": False,
                            "reason": f"backend {name!r} is not available on engine {engine!r}",
                        }
                    )
                continue
            backend = _default_backend(name, engine)
            for method in DIFF_METHODS:
                reason = backend.invalid_reason(method)
                rows.append(
                    {
                        "backend": name,
                        "engine": engine,
                        "diff_method": method,
                        "valid": reason is None,
                        "reason": reason,
                    }
                )
    return rows


def _default_backend(name: str, engine: str) -> Backend:
    return make_backend(name, engine=engine, shots=1000 if name == "shots" else None)


__all__ = ["BACKENDS", "DIFF_METHODS", "Backend", "Engine", "Stats", "make_backend", "capabilities"]
