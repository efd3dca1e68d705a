"""qnav's hardware-style gradient rules, written once for every engine.

Each rule follows PennyLane's gradient-transform style (``qml.gradients.param_shift``,
``spsa_grad``, ``finite_diff``): :meth:`Rule.tape` returns the angle rows to run
plus a function that combines their results; it never calls the executor. One
autograd function runs those rows in ONE :meth:`Backend.execute` call and chains
the per-angle Jacobian to the inputs and weights (an angle that is an
``atan``-scaled input, re-uploaded in every layer, collects all its uses). Only
angles that need a gradient are varied: weight angles when ``w`` requires grad,
input angles when ``x`` does; zero-padding angles never.

Rules, for ``B`` inputs and ``S`` angles that need a gradient:

- ``"parameter-shift"``: for every rotation ``exp(-i t P / 2)``,
  ``d<O>/dt = (<O>(t + pi/2) - <O>(t - pi/2)) / 2`` exactly: ``B (1 + 2S)`` circuits.
- ``"spsa"`` (simultaneous perturbation, Spall 1992; PennyLane's ``spsa_grad`` with
  ``approx_order=2, strategy="center"``): per input ``K`` Rademacher directions
  ``d_k in {-1, +1}^S``, ``g = (1/K) sum_k d_k (f(a + eps d_k) - f(a - eps d_k)) / (2 eps)``:
  ``B (1 + 2K)`` circuits, whatever ``S``. Since ``E[d d^T] = I`` its mean over the
  directions is the gradient up to the central difference's ``O(eps^2)`` error:
  along a direction, ``phi(t) = f(a + t d)``, the error is at most
  ``eps^2 / 6 max |phi'''|``, and ``|phi'''| <= S^3`` because every mixed partial
  derivative of ``<Z_j>`` in the rotation angles is itself a combination of
  shifted expectation values bounded by 1 (apply the shift rule repeatedly).
- ``"finite-diff"``: central differences with one step ``h`` per angle:
  ``B (1 + 2S)`` circuits. ``<Z_j>`` is ``A cos t + B sin t + C`` in each rotation
  angle, so the central difference is exactly ``sin(h) / h`` times the derivative:
  a known, uniform shrinkage (0.17 % at the default ``h = 0.1``).

Default ``epsilon = h = 0.1`` rad. The central difference's error grows as
``eps^2`` (relative ``eps^2 nu^2 / 6`` for a component of frequency ``nu`` along the
direction: 0.17 % at ``nu = 1``, 1.5 % at ``nu = 3``), while its shot noise falls
as ``1 / eps`` (``sigma sqrt(2) / (2 eps)`` for expectation values of standard
deviation ``sigma``; 0.2 at 1000 shots). 0.1 keeps the bias small against the
1000-shot noise of one direction, and so against the estimator's total error,
while ``1e-5`` (PennyLane's default, made for exact simulators) would make one
1000-shot estimate 10^4 times noisier. Pass ``epsilon`` for other trade-offs.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch

SHIFT = math.pi / 2
DEFAULT_EPSILON = 0.1
# <Z_j> is 2 pi-periodic in every angle: a step beyond pi is a smaller step in the other direction
MAX_EPSILON = math.pi

Combine = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def _check_step(name: str, value) -> float:
    """A perturbation step in radians: a finite number in ``(0, MAX_EPSILON]``."""
    number = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    if not number or not math.isfinite(value) or not 0 < value <= MAX_EPSILON:
        raise ValueError(
            f"{name} must be a finite number in (0, pi] radians (the angles are 2 pi-periodic), got {value!r}"
        )
    return float(value)


def shifted_batch(angles: torch.Tensor, columns: torch.Tensor, shift: float = SHIFT) -> torch.Tensor:
    """``[B, 2S, G]``: row ``b`` with column ``columns[s]`` shifted by ``+shift`` (s < S) or ``-shift``."""
    s = len(columns)
    shifted = angles[:, None, :].repeat(1, 2 * s, 1)
    rows = torch.arange(s)
    shifted[:, rows, columns] += shift
    shifted[:, s + rows, columns] -= shift
    return shifted


class Rule:
    """A gradient rule: which circuits to run, and how to combine their results."""

    name: str = "?"

    def circuits_per_input(self, num_columns: int) -> int:
        raise NotImplementedError

    def tape(
        self, angles: torch.Tensor, columns: torch.Tensor, rng: np.random.Generator
    ) -> tuple[torch.Tensor, Combine]:
        """Rows ``[B * circuits_per_input, G]`` to execute, and ``fn(results [rows, n]) ->
        (values [B, n], jacobian [B, S, n])`` (``d<Z_j>/d angle`` for each column)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({opts})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and vars(self) == vars(other)

    def __hash__(self) -> int:
        return hash((type(self), tuple(sorted(vars(self).items()))))


class _Differences(Rule):
    """Central differences of one step along each column (shift rule: step pi/2, divided by 2 sin)."""

    def __init__(self, step: float, divisor: float):
        self._step, self._divisor = step, divisor

    def circuits_per_input(self, num_columns: int) -> int:
        return 1 + 2 * num_columns

    def tape(self, angles, columns, rng):
        batch, num_cols = angles.shape
        s = len(columns)
        rows = torch.cat([angles, shifted_batch(angles, columns, self._step).reshape(batch * 2 * s, num_cols)])

        def fn(out):
            pm = out[batch:].reshape(batch, 2 * s, -1)
            return out[:batch], (pm[:, :s] - pm[:, s:]) / self._divisor

        return rows, fn

    def __repr__(self) -> str:
        return f"{type(self).__name__}()" if self.name == "parameter-shift" else f"FiniteDiff(step={self._step!r})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self._step == other._step

    def __hash__(self) -> int:  # defining __eq__ alone would leave the class unhashable
        return hash((type(self), self._step))


class ParameterShift(_Differences):
    """The exact two-term shift rule for rotations: ``(f(t + pi/2) - f(t - pi/2)) / 2``."""

    name = "parameter-shift"

    def __init__(self):
        super().__init__(SHIFT, 2 * math.sin(SHIFT))


class FiniteDiff(_Differences):
    """Central finite differences ``(f(t + h) - f(t - h)) / (2 h)``: exactly ``sin(h)/h`` times the derivative."""

    name = "finite-diff"

    def __init__(self, step: float = DEFAULT_EPSILON):
        step = _check_step("finite-diff step", step)
        super().__init__(step, 2 * step)

    @property
    def step(self) -> float:
        return self._step


class SPSA(Rule):
    """Simultaneous perturbation: ``K = directions`` Rademacher directions per input, step ``epsilon``."""

    name = "spsa"

    def __init__(self, directions: int = 1, epsilon: float = DEFAULT_EPSILON):
        if isinstance(directions, bool) or not isinstance(directions, (int, np.integer)) or directions < 1:
            raise ValueError(f"spsa_directions must be an integer >= 1, got {directions!r}")
        self.directions = int(directions)
        self.epsilon = _check_step("spsa_epsilon", epsilon)

    def circuits_per_input(self, num_columns: int) -> int:
        return 1 + 2 * self.directions

    def sample_directions(self, rng: np.random.Generator, batch: int, num_columns: int) -> torch.Tensor:
        """``[B, K, S]`` independent Rademacher signs (+-1 with probability 1/2) from ``rng``."""
        return torch.from_numpy(rng.integers(0, 2, size=(batch, self.directions, num_columns)) * 2.0 - 1.0)

    def tape(self, angles, columns, rng, directions: torch.Tensor | None = None):
        batch, num_cols = angles.shape
        k = self.directions
        d = self.sample_directions(rng, batch, len(columns)) if directions is None else directions
        d = d.to(angles.dtype)
        step = torch.zeros(batch, k, num_cols, dtype=angles.dtype)
        step[:, :, columns] = self.epsilon * d
        plus, minus = angles[:, None, :] + step, angles[:, None, :] - step
        rows = torch.cat([angles, plus.reshape(batch * k, num_cols), minus.reshape(batch * k, num_cols)])

        def fn(out):
            fp = out[batch : batch + batch * k].reshape(batch, k, -1)
            fm = out[batch + batch * k :].reshape(batch, k, -1)
            # d_k^{-1} = d_k for +-1 entries; average over the K directions.
            jac = torch.einsum("bks,bkn->bsn", d.to(out.dtype), (fp - fm) / (2 * self.epsilon)) / k
            return out[:batch], jac

        return rows, fn


RULES: dict[str, type[Rule]] = {"parameter-shift": ParameterShift, "spsa": SPSA, "finite-diff": FiniteDiff}


def make_rule(diff_method: str | Rule, **options) -> Rule:
    """The rule for a method name (``options``: ``directions``/``epsilon`` for spsa, ``step`` for
    finite-diff), or ``diff_method`` itself if it is already a :class:`Rule`."""
    if isinstance(diff_method, Rule):
        if options:
            raise ValueError(f"options {sorted(options)} given with a ready-made rule {diff_method!r}")
        return diff_method
    if diff_method not in RULES:
        raise ValueError(f"unknown gradient rule {diff_method!r}; valid: {', '.join(RULES)}")
    return RULES[diff_method](**options)


def gradient_columns(circuit, x_grad: bool, w_grad: bool) -> torch.Tensor:
    """Angle columns that need a gradient: weight angles if ``w_grad``, real-input angles if ``x_grad``."""
    mask = torch.zeros(circuit.num_angles, dtype=torch.bool)
    if w_grad:
        mask |= circuit.angle_mask("ansatz")
    if x_grad:
        mask |= circuit.angle_mask("input")
    return torch.nonzero(mask).flatten()


class _RuleGradient(torch.autograd.Function):
    @staticmethod
    def forward(ctx, angles, backend, circuit, columns, rule):
        rows, fn = rule.tape(angles.detach(), columns, backend.rng)
        value, jac = fn(backend.execute(circuit, rows))  # every circuit of the update in one call
        ctx.save_for_backward(jac, columns)
        ctx.num_cols = angles.shape[1]
        return value

    @staticmethod
    def backward(ctx, grad_out):
        jac, columns = ctx.saved_tensors
        grad = grad_out.new_zeros(grad_out.shape[0], ctx.num_cols)
        grad[:, columns] = torch.einsum("bsn,bn->bs", jac.to(grad_out.dtype), grad_out)
        return grad, None, None, None, None


def rule_expvals(backend, circuit, angles: torch.Tensor, x_grad: bool, w_grad: bool, rule: Rule) -> torch.Tensor:
    """``<Z_j>`` ``[B, n]`` whose backward pass uses ``rule``; a plain execution if no gradient is needed."""
    if not (torch.is_grad_enabled() and angles.requires_grad):
        return backend.execute(circuit, angles)
    return _RuleGradient.apply(angles, backend, circuit, gradient_columns(circuit, x_grad, w_grad), rule)


def parameter_shift_expvals(backend, circuit, angles: torch.Tensor, x_grad: bool, w_grad: bool) -> torch.Tensor:
    """``<Z_j>`` ``[B, n]`` whose backward pass uses the parameter-shift rule."""
    return rule_expvals(backend, circuit, angles, x_grad, w_grad, ParameterShift())


__all__ = ["RULES", "SPSA", "FiniteDiff", "ParameterShift", "Rule", "make_rule", "rule_expvals"]
