"""Critic diagnostics: how far the values and gradients a noisy backend produced in an update are from
the same critic's noiseless ones, on the same hidden states and parameters.

Noise acts on the critic, and reaches learning through two links: the values that enter the value loss,
and the gradients that the value loss sends to the circuit weights, to the linear head and back into the
hidden states (which train the LSTM and the encoder). :func:`critic_diagnostics` measures both links in
every update:

- ``value_rmse``, ``value_bias``: root-mean-square and mean signed difference between the values used in
  the update and the noiseless values (exact expectation values: no noise channels, no gate error, no
  shots) of the same critic on the same hidden states.
- ``grad_cos_<part>``, ``grad_relerr_<part>`` for ``part`` in ``weights`` (circuit weights), ``head``
  (the ``Linear(n, 1)``) and ``hidden`` (d loss / d h, the part that trains LSTM and encoder): cosine
  similarity and relative norm error ``|g - g0| / |g0|`` between the gradient of the value loss actually
  used (whatever estimator the critic uses: parameter-shift, SPSA, backprop through noise) and the
  noiseless analytic gradient ``g0`` (backprop on the exact statevector) at the same parameters.
- ``value_explained_variance``: ``1 - Var(targets - values) / Var(targets)`` of the values used against
  the update's value targets (1: the critic explains the targets; 0: no better than their mean). Also for
  the classical critic.

The noiseless twin runs on its own exact PennyLane backend (one forward and one backward pass over
the episode's states, a few milliseconds for the reduced critic); its circuits are diagnostics, not
training cost, and are not counted in the run's ``circuits``/``shots``. It draws no random numbers, so a
run's curve is the same with and without diagnostics.
"""

from __future__ import annotations

import math

import torch

PARTS = ("weights", "head", "hidden")
COLUMNS = (
    "value_rmse",
    "value_bias",
    *(f"grad_{kind}_{part}" for part in PARTS for kind in ("cos", "relerr")),
    "value_explained_variance",
)

_EXACT = {}


def _exact_backend():
    # one noiseless backend per process; it holds no state that matters (no shots, no random draws)
    if "backend" not in _EXACT:
        from .backends import make_backend

        _EXACT["backend"] = make_backend("exact")
    return _EXACT["backend"]


def noiseless_values(critic, h: torch.Tensor) -> torch.Tensor:
    """The critic's values ``[B]`` on an exact statevector, differentiable (backprop) in ``h`` and in the
    critic's own parameter tensors."""
    z = _exact_backend().expvals(critic.circuit, critic.normalized(h, update=False), critic.weights, "backprop")
    return critic.linear(z.to(critic.linear.weight.dtype)).squeeze(-1)


def explained_variance(values: torch.Tensor, targets: torch.Tensor) -> float:
    var = float(targets.detach().var(unbiased=False))
    if var == 0.0:
        return math.nan
    return 1.0 - float((targets.detach() - values.detach()).var(unbiased=False)) / var


def _compare(g: torch.Tensor, g0: torch.Tensor) -> tuple[float, float]:
    g, g0 = g.detach().reshape(-1).double(), g0.detach().reshape(-1).double()
    n, n0 = float(g.norm()), float(g0.norm())
    cos = float(g @ g0) / (n * n0) if n > 0 and n0 > 0 else math.nan
    relerr = float((g - g0).norm()) / n0 if n0 > 0 else math.nan
    return cos, relerr


def critic_diagnostics(
    critic, h: torch.Tensor, values: torch.Tensor, targets: torch.Tensor, value_loss, rows: int | None = None
) -> dict:
    """Every column of :data:`COLUMNS` for one update (NaN where it does not apply).

    ``h``: the critic's inputs ``[B, latent]``, in the autograd graph of ``values`` (``[B]``, what the
    critic returned in the update); ``targets``: the value targets ``[B]`` (no graph); ``value_loss``: the
    loss function of ``(values, targets)`` the update uses. Call it before the update's own backward pass:
    it differentiates ``value_loss(values, targets)`` with ``retain_graph=True``. ``rows``: only the first
    ``rows`` of ``h`` and ``values`` are described (``targets`` has that many); the others came from the
    same critic call (the trainer's self-imitation replays) and stay out of every column.
    """
    out = dict.fromkeys(COLUMNS, math.nan)
    n = len(values) if rows is None else rows
    values = values[:n]  # still in the graph of h: the gradients below reach every row of h
    out["value_explained_variance"] = explained_variance(values, targets)
    from .critic import QuantumCritic

    if not isinstance(critic, QuantumCritic) or not values.requires_grad:
        return out
    targets = targets.detach()
    params = [critic.weights, critic.linear.weight, critic.linear.bias]
    inputs = params + ([h] if h.requires_grad else [])
    used = torch.autograd.grad(value_loss(values, targets), inputs, retain_graph=True, allow_unused=True)
    h0 = h.detach().requires_grad_(True)
    v0 = noiseless_values(critic, h0)[:n]
    exact = torch.autograd.grad(value_loss(v0, targets), params + [h0])

    diff = values.detach().double() - v0.detach().double()
    out["value_rmse"] = float(diff.pow(2).mean().sqrt())
    out["value_bias"] = float(diff.mean())

    def zero_if_none(g, like):
        return torch.zeros_like(like) if g is None else g

    used = [zero_if_none(g, x) for g, x in zip(used, inputs, strict=True)]
    pairs = {
        "weights": (used[0], exact[0]),
        "head": (torch.cat([used[1].reshape(-1), used[2].reshape(-1)]), torch.cat([exact[1].reshape(-1), exact[2]])),
    }
    if h.requires_grad:
        pairs["hidden"] = (used[3], exact[3])
    for part, (g, g0) in pairs.items():
        out[f"grad_cos_{part}"], out[f"grad_relerr_{part}"] = _compare(g, g0)
    return out


__all__ = ["COLUMNS", "critic_diagnostics", "explained_variance", "noiseless_values"]
