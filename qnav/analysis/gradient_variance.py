"""Gradient statistics of the quantum critic: barren plateaus with qubits, and with depth under noise.

For a critic ``V(x) = a . z(x, w) + b`` with ``z_j = <Z_j>`` of ``QIDEP(n, L, 3n)`` (one sublayer per
layer, so the layer count is the depth), this draws ``samples`` independent (parameter, input) pairs:
circuit weights uniform in ``[0, 2 pi)`` (qnav's initialisation), head weights uniform in
``(-1/sqrt(n), 1/sqrt(n))`` (PyTorch's ``nn.Linear`` initialisation), inputs standard normal, and
computes ``dV/dw_i`` for every circuit weight exactly (backprop through :mod:`.simulator`, exact or
depolarizing). Reported per (qubits, layers, noise): ``Var[dV/dw_i]`` averaged over the weights ``i``,
with a bootstrap standard error over the samples. McClean et al. (2018) predict an exponential decay
with qubits for deep random circuits; Wang et al. (2021, "Noise-induced barren plateaus") an
exponential decay with depth under local Pauli noise, at a rate growing with the noise strength.
:func:`fit_decay` fits ``log Var = c - r * x`` by weighted least squares and gives ``r`` with its
standard error.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..backends.sampling import z_signs
from ..circuit import QIDEP
from ..noise import Depolarizing
from .jacobians import angle_to_weight_jacobian, weight_columns
from .simulator import outcome_probabilities


def weight_gradients(
    qubits: int,
    layers: int,
    samples: int,
    depolarizing: Depolarizing | None = None,
    seed: int = 0,
    chunks: int = 1,
) -> np.ndarray:
    """``[samples, num_weights]``: ``dV/dw`` at independent random (parameters, input) pairs."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
        raise ValueError(f"samples must be an int >= 2, got {samples!r}")
    circuit = QIDEP(qubits, layers, 3 * qubits)
    gen = torch.Generator().manual_seed(seed)
    w = torch.rand((samples, circuit.num_weights), generator=gen, dtype=torch.float64) * 2 * math.pi
    head = (torch.rand((samples, qubits), generator=gen, dtype=torch.float64) * 2 - 1) / math.sqrt(qubits)
    x = torch.randn((samples, circuit.input_dim), generator=gen, dtype=torch.float64)
    angles = torch.cat([circuit.angles(x[i : i + 1], w[i].reshape(circuit.weight_shape)) for i in range(samples)])
    columns, _ = weight_columns(circuit)
    signs = torch.from_numpy(z_signs(qubits))
    grads = []
    for rows, a in zip(torch.tensor_split(angles, chunks), torch.tensor_split(head, chunks), strict=True):
        leaf = rows.clone().requires_grad_()
        value = ((outcome_probabilities(circuit, leaf, depolarizing) @ signs) * a).sum()
        (g,) = torch.autograd.grad(value, leaf)
        grads.append(angle_to_weight_jacobian(g[:, columns, None], circuit)[:, 0])
    return torch.cat(grads).numpy()


def variance_summary(grads: np.ndarray, bootstrap: int = 200, seed: int = 0) -> dict:
    """Mean over weights of the per-weight gradient variance, with a bootstrap standard error (the
    samples resampled with replacement)."""
    rng = np.random.default_rng(seed)
    mean_var = float(grads.var(0, ddof=1).mean())
    boot = [grads[rng.integers(0, len(grads), len(grads))].var(0, ddof=1).mean() for _ in range(bootstrap)]
    return {
        "mean_variance": mean_var,
        "se": float(np.std(boot, ddof=1)),
        "first_weight_variance": float(grads[:, 0].var(ddof=1)),
        "samples": int(len(grads)),
        "num_weights": int(grads.shape[1]),
    }


def fit_decay(x, variance, se) -> dict:
    """Weighted least squares of ``log Var = c - r x`` (weights ``(Var / SE)^2``, the delta method):
    ``rate`` ``r`` (per unit of ``x``) and its standard error, scaled by the reduced chi-square when
    that exceeds 1 (scatter beyond the sampling error)."""
    x, v, s = (np.asarray(a, dtype=np.float64) for a in (x, variance, se))
    if len(x) < 3:
        raise ValueError(f"a decay fit needs at least 3 points, got {len(x)}")
    y = np.log(v)
    wts = (v / np.maximum(s, 1e-300)) ** 2
    design = np.stack([np.ones_like(x), x], 1)
    cov = np.linalg.inv(design.T @ (design * wts[:, None]))
    coef = cov @ design.T @ (wts * y)
    resid = y - design @ coef
    chi2 = float((wts * resid**2).sum() / (len(x) - 2))
    scale = max(chi2, 1.0)
    return {
        "rate": float(-coef[1]),
        "rate_se": float(math.sqrt(cov[1, 1] * scale)),
        "intercept": float(coef[0]),
        "reduced_chi2": chi2,
        "points": int(len(x)),
    }
