"""Abbas et al.'s effective dimension and the normalised Fisher spectrum.

Abbas et al. (2021), "The power of quantum neural networks", eq. 2: with ``M`` parameter samples
``theta_m`` drawn uniformly from the parameter space, the normalised Fisher

    F^(theta) = d F(theta) / E_theta[tr F(theta)]        (so that E_theta[tr F^] = d)

and ``kappa = gamma n / (2 pi log n)`` for ``n`` data samples and ``gamma`` in ``(0, 1]``,

    ED_{gamma,n} = 2 log( (1/M) sum_m sqrt(det(I + kappa F^(theta_m))) ) / log(kappa),

and the normalised effective dimension is ``ED / d``. Computed stably: ``log det`` from the
eigenvalues of ``F(theta_m)`` (``sum_i log1p(kappa lambda_i)``) and the average of square roots by
log-sum-exp, as qiskit-machine-learning's ``EffectiveDimension`` does with ``slogdet``; ``gamma = 1``
gives exactly its formula. ``kappa`` must exceed 1 (else ``log kappa <= 0``), i.e. ``n`` of about 20 or
more for ``gamma = 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import logsumexp
from torch import nn

from ..critic import QuantumCritic
from .fisher import check_kind, check_weight_samples, fisher_dimension, fisher_factors
from .jacobians import value_jacobians, weight_columns


@dataclass
class FisherSamples:
    """Fisher information at ``M`` parameter samples over one input set.

    ``eigenvalues [M, r]``: eigenvalues of ``F(theta_m)`` (descending; ``r = min(N K, d)``, the rest are
    0); ``rows [M N K, d]``: the stacked Fisher factors scaled so that ``rows^T rows`` is the mean Fisher
    ``(1/M) sum_m F(theta_m)``; ``trace``: ``E_theta[tr F(theta)]``.
    """

    kind: str
    d: int
    num_inputs: int
    eigenvalues: np.ndarray
    rows: np.ndarray

    @property
    def mean_fisher(self) -> np.ndarray:
        return self.rows.T @ self.rows

    @property
    def num_weight_samples(self) -> int:
        return self.eigenvalues.shape[0]

    @property
    def trace(self) -> float:
        return float(self.eigenvalues.sum(1).mean())

    def normalised_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``F^(theta_m)`` for each sample, ``[M, r]``."""
        return self.eigenvalues * self.d / self.trace

    def spectrum(self) -> np.ndarray:
        """Eigenvalues of the average normalised Fisher ``E_theta[F^(theta)]``, descending, ``[d]``."""
        r = self.rows
        gram = r @ r.T if r.shape[0] < self.d else r.T @ r  # same non-zero eigenvalues, smaller matrix
        eig = np.zeros(self.d)
        top = np.linalg.eigvalsh(gram)[::-1][: self.d]
        eig[: len(top)] = top
        return np.clip(eig * self.d / self.trace, 0.0, None)

    def effective_dimension(self, n, gamma: float = 1.0):
        """``ED_{gamma,n}`` (float, or an array for an array of ``n``)."""
        return effective_dimension_from_eigenvalues(self.normalised_eigenvalues(), n, gamma)


def _kappa(n, gamma):
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0 < gamma <= 1:
        raise ValueError(f"gamma must be a number in (0, 1], got {gamma!r}")
    n = np.asarray(n, dtype=np.float64)
    if np.any(~np.isfinite(n)) or np.any(n <= 1):
        raise ValueError(f"n (the number of data samples) must be > 1, got {n.tolist()!r}")
    kappa = gamma * n / (2 * math.pi * np.log(n))
    if np.any(kappa <= 1):
        raise ValueError(
            f"gamma n / (2 pi log n) must exceed 1 for the effective dimension to be defined; "
            f"n={n.tolist()!r}, gamma={gamma} give {kappa.tolist()!r}"
        )
    return n, kappa


def effective_dimension_from_eigenvalues(normalised_eigenvalues, n, gamma: float = 1.0):
    """``ED_{gamma,n}`` from the eigenvalues ``[M, r]`` of the normalised Fisher at each parameter sample."""
    lam = np.clip(np.asarray(normalised_eigenvalues, dtype=np.float64), 0.0, None)
    if lam.ndim != 2 or lam.shape[0] < 1:
        raise ValueError(f"normalised_eigenvalues must have shape [M, r], got {lam.shape}")
    n, kappa = _kappa(n, gamma)
    k = kappa.reshape(-1, 1, 1)
    half_logdet = 0.5 * np.log1p(k * lam[None]).sum(-1)  # [len(n), M]
    ed = 2 * (logsumexp(half_logdet, axis=1) - math.log(lam.shape[0])) / np.log(kappa.reshape(-1))
    return float(ed[0]) if n.ndim == 0 else ed.reshape(n.shape)


# One parameter-shift engine call holds the circuits of this many rows at most (forward and shifted):
# weight samples are grouped up to it, which keeps a call within a few hundred MB on every engine.
CIRCUITS_PER_CALL = 50_000


def samples_per_call(critic: nn.Module, num_inputs: int, kind: str = "regression") -> int:
    """How many weight samples :func:`fisher_samples` puts into one engine call by default: as many as
    keep the parameter-shift circuits under ``CIRCUITS_PER_CALL`` (at least 1); 1 for kind ``outcomes``."""
    if kind != "regression" or not isinstance(critic, QuantumCritic):
        return 1
    per_input = 1 + 2 * len(weight_columns(critic.circuit)[0])
    return max(1, CIRCUITS_PER_CALL // (num_inputs * per_input))


def fisher_samples(
    critic: nn.Module,
    inputs: torch.Tensor,
    weight_samples,
    kind: str = "regression",
    chunks: int = 1,
    method: str = "auto",
    group: int | None = None,
) -> FisherSamples:
    """Fisher information of ``critic`` over ``inputs [N, input_dim]`` at every row of
    ``weight_samples [M, d]``. Regression Fisher of a quantum critic: ``group`` weight samples at a time
    (default :func:`samples_per_call`) share one batched engine call (``chunks`` calls with chunking), so
    ``M`` samples cost ``ceil(M / group)`` calls; kind ``outcomes`` one call per sample."""
    check_kind(kind)
    ws = check_weight_samples(critic, weight_samples, kind)
    d = fisher_dimension(critic, kind)
    n_inputs = inputs.shape[0]
    if group is None:
        group = samples_per_call(critic, n_inputs, kind)
    if isinstance(group, bool) or not isinstance(group, int) or group < 1:
        raise ValueError(f"group must be a positive int (weight samples per engine call), got {group!r}")
    factors = []
    for part in torch.split(ws, group):
        if kind == "regression":
            factors += list(value_jacobians(critic, inputs, part, chunks, method)[1])
        else:
            factors += [fisher_factors(critic, inputs, theta, kind, chunks, method) for theta in part]
    eigs, rows = [], []
    for f in factors:
        r = f.reshape(-1, d).numpy() / math.sqrt(n_inputs)
        gram = r @ r.T if r.shape[0] < d else r.T @ r
        eigs.append(np.clip(np.linalg.eigvalsh(gram)[::-1], 0.0, None))
        rows.append(r / math.sqrt(len(ws)))
    return FisherSamples(kind, d, n_inputs, np.stack(eigs), np.concatenate(rows))


@dataclass
class EffectiveDimension:
    """Result of :func:`effective_dimension`: ``value`` (ED), ``normalised`` (ED / d), ``d``, ``n``,
    ``gamma``, the eigenvalue ``spectrum`` of the average normalised Fisher, and the ``fisher`` samples."""

    value: float
    normalised: float
    d: int
    n: float
    gamma: float
    spectrum: np.ndarray
    fisher: FisherSamples


def effective_dimension(
    critic: nn.Module,
    inputs: torch.Tensor,
    weight_samples,
    n,
    gamma: float = 1.0,
    kind: str = "regression",
    chunks: int = 1,
    method: str = "auto",
    group: int | None = None,
) -> EffectiveDimension:
    """Abbas et al.'s effective dimension of ``critic`` over ``inputs`` for ``n`` data samples.

    ``weight_samples [M, d]``: parameter vectors (:func:`qnav.analysis.sample_weights`); ``kind``:
    ``"regression"`` (all critic parameters, the paper's ``d``) or ``"outcomes"`` (the circuit's
    outcome distribution, Abbas et al.'s and qiskit-machine-learning's); see :mod:`qnav.analysis.fisher`.
    """
    fs = fisher_samples(critic, inputs, weight_samples, kind, chunks, method, group)
    ed = fs.effective_dimension(n, gamma)
    return EffectiveDimension(ed, ed / fs.d, fs.d, n, gamma, fs.spectrum(), fs)
