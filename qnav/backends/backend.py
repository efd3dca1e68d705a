"""The middle layer: :class:`Backend`, an engine plus the shots and seed that define what "running
the circuit" means; the angle errors of its noise (gate error) perturb each batch before the engine runs it.

The split follows PennyLane's tapes-vs-devices idea: :class:`qnav.QIDEP`
describes the circuit once, an :class:`Engine` only executes batches of angles,
and the parameter-shift rule (:mod:`qnav.gradients`) is written once on top of
:meth:`Backend.execute`, so it works unchanged for every engine. Which gradient
methods are valid is the engine's answer (:meth:`Engine.supports`); a backend
holds no per-engine tables.
"""

from __future__ import annotations

import numpy as np
import torch

from ..circuit import QIDEP
from ..gradients import Rule, make_rule, rule_expvals
from .engine import CIRCUIT_METHODS, DIFF_METHODS, Engine, Stats


def method_reason(engine: type[Engine] | Engine, method: str, *, shots: int | None, noisy: bool) -> str | None:
    """Why ``method`` is invalid on ``engine`` with these shots and noise, or None if it is valid."""
    if method not in DIFF_METHODS:
        return f"unknown diff_method {method!r}; valid: {', '.join(DIFF_METHODS)}"
    return engine.supports(method, shots=shots, noisy=noisy)


class Backend:
    """A ready-to-run configuration: engine (with its :class:`~qnav.noise.Noise`), shots and random stream.

    Build one with :func:`qnav.make_backend`. All random draws (gate error,
    shot sampling) come from one ``numpy`` generator seeded by ``seed``.
    """

    def __init__(self, name: str, engine: Engine, *, shots: int | None = None, seed: int | None = None):
        self.name = name
        self.engine = engine
        self.shots = shots
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.stats = Stats()
        self.meter = None  # estimated QPU time of what ran (make_backend sets one for backend 'device')

    @property
    def noise(self):
        """The :class:`~qnav.noise.Noise` the engine simulates and the angle errors this backend applies."""
        return self.engine.noise

    @property
    def gate_error(self):
        """The paper's over-rotation (:class:`qnav.noise.GateError`), or None."""
        return self.noise.gate_error

    # -- validity ------------------------------------------------------------------
    @property
    def noisy(self) -> bool:
        """Channel noise makes the state mixed (gate error keeps it pure: it only changes angles)."""
        return self.engine.noise.noisy

    def invalid_reason(self, diff_method: str) -> str | None:
        """Why ``diff_method`` cannot be used on this backend, or None if it can."""
        return method_reason(self.engine, diff_method, shots=self.shots, noisy=self.noisy)

    @property
    def diff_methods(self) -> tuple[str, ...]:
        return tuple(m for m in DIFF_METHODS if self.invalid_reason(m) is None)

    def check_diff_method(self, diff_method):
        """``diff_method`` (a name, or a :class:`qnav.gradients.Rule`) if valid here, else ``ValueError``."""
        if isinstance(diff_method, Rule):
            return diff_method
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
        return self.execute_many([(circuit, angles)], diff_method)[0]

    def execute_many(self, items, diff_method: str | None = None) -> list[torch.Tensor]:
        """Run several ``(circuit, angles)`` batches in ONE engine call (one submission; on a QPU one
        job up to the job limits): a ``[B_i, n]`` result per item. Counted as one call in ``stats``,
        and costed by ``meter`` (a :class:`qnav.backends.qpu_time.QPUMeter`, set for backend ``device`` with shots)."""
        items = [(c, self.perturb_angles(c, a)) for c, a in items]
        outs = self.engine.run_many(items, shots=self.shots, rng=self.rng, diff_method=diff_method)
        batch = sum(a.shape[0] for _, a in items)
        self.stats.calls += 1
        self.stats.circuits += batch
        self.stats.shots += batch * (self.shots or 0)
        if self.meter is not None:
            self.meter.record([(c, a.shape[0]) for c, a in items], self.shots)
        return [o.reshape(a.shape[0], c.n_qubits).to(a.dtype) for o, (c, a) in zip(outs, items, strict=True)]

    def perturb_angles(self, circuit: QIDEP, angles: torch.Tensor) -> torch.Tensor:
        """The angles ``[B, G]`` as executed: each angle error of the noise in turn (gate error), each row
        drawn independently from the backend's generator, so each row is one circuit execution."""
        for error in self.noise.angle_errors:
            angles = error.perturb_angles(circuit, angles, self.rng)
        return angles

    def expvals(self, circuit: QIDEP, x: torch.Tensor, w: torch.Tensor, diff_method="parameter-shift") -> torch.Tensor:
        """``<Z_j>`` for each input row: ``[B, n]``, differentiable in ``x`` and ``w``.

        ``diff_method``: a name of :data:`DIFF_METHODS`, or a :class:`qnav.gradients.Rule`
        with options (``qnav.gradients.SPSA(directions=4, epsilon=0.05)``).

        NaN or infinite inputs or weights are refused with ``ValueError`` on every
        engine (they would give NaN values on exact engines and fail inside the
        sampler with shots).
        """
        self.check_diff_method(diff_method)
        self.engine.check_circuit(circuit)
        x, w = circuit.check_inputs(x, w)
        for label, t in (("inputs x", x), ("weights w", w)):
            if not bool(torch.isfinite(t.detach()).all()):
                raise ValueError(f"critic {label} contain NaN or infinite values; a finite tensor is needed")
        angles = circuit.angles(x, w)
        if isinstance(diff_method, Rule) or diff_method in CIRCUIT_METHODS:
            rule = make_rule(diff_method)
            return rule_expvals(self, circuit, angles, x.requires_grad, w.requires_grad, rule)
        needs_grad = torch.is_grad_enabled() and angles.requires_grad
        return self.execute(circuit, angles, diff_method if needs_grad else None)

    # -- description ---------------------------------------------------------------
    def config(self) -> dict:
        """Every setting: name, engine, shots, each noise setting (:meth:`qnav.noise.Noise.settings`), seed,
        and the engine options that differ from their defaults."""
        head = {"backend": self.name, "engine": self.engine.name, "shots": self.shots}
        return {**head, **self.noise.settings(), "seed": self.seed, **self.engine.option_values}

    def describe(self) -> str:
        extras = [f"shots={self.shots}"] if self.shots is not None else []
        extras += self.noise.labels()
        return f"backend {self.name!r} on engine {self.engine.name!r}" + (f" ({', '.join(extras)})" if extras else "")

    def __repr__(self) -> str:
        return f"Backend({', '.join(f'{k}={v!r}' for k, v in self.config().items() if v is not None)})"


__all__ = ["Backend", "method_reason"]
