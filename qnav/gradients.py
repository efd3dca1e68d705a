"""qnav's parameter-shift rule, written once for every engine.

For a gate ``exp(-i t P / 2)`` (every rotation here),
``d<O>/dt = (<O>(t + pi/2) - <O>(t - pi/2)) / 2``. For a batch of ``B``
inputs and ``S`` gate angles that need a gradient, the forward circuits and
all ``2 B S`` shifted circuits go to the engine in ONE call; autograd then
chains the per-angle Jacobian to the inputs and weights (an angle that is an
``atan``-scaled input, re-uploaded in every layer, collects all its uses).

Only angles that need a gradient are shifted: weight angles when ``w``
requires grad, input angles when ``x`` does; zero-padding angles never.
"""

from __future__ import annotations

import math

import torch

SHIFT = math.pi / 2


def shifted_batch(angles: torch.Tensor, columns: torch.Tensor) -> torch.Tensor:
    """``[B, 2S, G]``: row ``b`` with column ``columns[s]`` shifted by ``+pi/2`` (s < S) or ``-pi/2``."""
    batch, num_cols = angles.shape
    s = len(columns)
    shifted = angles[:, None, :].repeat(1, 2 * s, 1)
    rows = torch.arange(s)
    shifted[:, rows, columns] += SHIFT
    shifted[:, s + rows, columns] -= SHIFT
    return shifted


class _ParameterShift(torch.autograd.Function):
    @staticmethod
    def forward(ctx, angles, backend, circuit, columns):
        batch, num_cols = angles.shape
        s = len(columns)
        a = angles.detach()
        shifted = shifted_batch(a, columns).reshape(batch * 2 * s, num_cols)
        out = backend.execute(circuit, torch.cat([a, shifted]))
        value = out[:batch]
        pm = out[batch:].reshape(batch, 2 * s, -1)
        jac = (pm[:, :s] - pm[:, s:]) / 2  # [B, S, n]: d<Z_j>/d angle
        ctx.save_for_backward(jac, columns)
        ctx.num_cols = num_cols
        return value

    @staticmethod
    def backward(ctx, grad_out):
        jac, columns = ctx.saved_tensors
        grad = grad_out.new_zeros(grad_out.shape[0], ctx.num_cols)
        grad[:, columns] = torch.einsum("bsn,bn->bs", jac.to(grad_out.dtype), grad_out)
        return grad, None, None, None


def parameter_shift_expvals(backend, circuit, angles: torch.Tensor, x_grad: bool, w_grad: bool) -> torch.Tensor:
    """``<Z_j>`` ``[B, n]`` whose backward pass uses the parameter-shift rule."""
    if not (torch.is_grad_enabled() and angles.requires_grad):
        return backend.execute(circuit, angles)
    mask = torch.zeros(circuit.num_angles, dtype=torch.bool)
    if w_grad:
        mask |= circuit.angle_mask("ansatz")
    if x_grad:
        mask |= circuit.angle_mask("input")
    columns = torch.nonzero(mask).flatten()
    return _ParameterShift.apply(angles, backend, circuit, columns)
