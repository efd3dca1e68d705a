"""Fisher information of a critic over an input distribution, two definitions.

``kind="regression"`` (all critic parameters, ``d = num_parameters(critic)``): the critic as a
regression model ``y = V_theta(x) + e`` with Gaussian output noise ``e ~ N(0, 1)``. Its Fisher
information per input is ``J(x)^T J(x)`` with ``J = dV/dtheta`` (``1 x d``), and over the input
distribution ``F(theta) = E_x[J(x)^T J(x)]``. This is the Fisher of the model the paper trains (the
value head's output, circuit weights and linear head alike), and its ``d`` is the paper's: 29, 53, 77
(4 qubits), 31, 55, 79 (6 qubits) and 2305 (NavA2C), so it is the definition the paper's table
matches best (the classical one below has no head parameters, and NavA2C has no outcome distribution).

``kind="outcomes"`` (circuit weights only, ``d = circuit.num_weights``): Abbas et al. (2021), "The
power of quantum neural networks", the classical Fisher of the circuit's computational-basis outcome
distribution ``p_k(x; w)``: ``F(w) = E_x[sum_k (dp_k/dw)(dp_k/dw)^T / p_k]``. This is what
qiskit-machine-learning's ``EffectiveDimension`` computes for a ``SamplerQNN`` (outcomes with
``p_k = 0`` contribute nothing, as there). The outcome probabilities come from
:mod:`qnav.analysis.simulator` with the noise of the critic's backend (exact, depolarizing,
gate error, shots as multinomial frequencies); the device model is not supported for this kind.

Both are written as ``F(theta) = (1/N) sum_x R_x^T R_x`` with a factor ``R_x [K, d]`` per input
(``K = 1``: ``J(x)``; ``K = 2^n``: rows ``(dp_k/dw) / sqrt(p_k)``). Eigenvalues then come from the
smaller of the two Gram matrices of the stacked factor, so NavA2C's 2305 x 2305 Fisher over 100 inputs
costs a 100 x 100 eigenproblem. Derivatives of the circuit: qnav's batched parameter-shift rule, one
engine call per parameter sample here, or per group of samples in :func:`qnav.analysis.fisher_samples`
(:mod:`qnav.analysis.jacobians`).
"""

from __future__ import annotations

import torch
from torch import nn

from ..critic import QuantumCritic
from .jacobians import (
    angle_to_weight_jacobian,
    flat_parameters,
    num_parameters,
    sample_parameters,
    shift_jacobian,
    value_jacobian,
    weight_columns,
)
from .simulator import outcome_probabilities

KINDS = ("regression", "outcomes")
OUTCOME_BACKENDS = ("exact", "shots", "depolarizing", "gate-error")


def check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return kind


def fisher_dimension(critic: nn.Module, kind: str = "regression") -> int:
    """``d``: the number of parameters the Fisher of this kind is taken over."""
    if check_kind(kind) == "outcomes":
        _check_outcome_critic(critic)
        return critic.circuit.num_weights
    return num_parameters(critic)


def _check_outcome_critic(critic):
    if not isinstance(critic, QuantumCritic):
        raise TypeError(
            f"kind 'outcomes' needs a qnav.QuantumCritic (a circuit with outcomes), got {type(critic).__name__}"
        )
    if critic.backend.name not in OUTCOME_BACKENDS:
        raise ValueError(
            f"kind 'outcomes' supports backends {', '.join(OUTCOME_BACKENDS)}, not {critic.backend.name!r}"
        )


def _outcome_run(backend, circuit):
    """``batch [R, G] -> [R, 2^n]``: outcome probabilities as the backend's noise model defines them."""
    dep = backend.engine.noise.depolarizing

    def run(batch):
        batch = backend.perturb_angles(circuit, batch)  # the angle errors (gate error), as execute() applies them
        p = outcome_probabilities(circuit, batch, dep)
        if backend.shots is not None:
            p = p.clamp_min(0.0)
            counts = backend.rng.multinomial(backend.shots, (p / p.sum(1, keepdim=True)).numpy())
            p = torch.from_numpy(counts / backend.shots)
        backend.stats.calls += 1
        backend.stats.circuits += batch.shape[0]
        backend.stats.shots += batch.shape[0] * (backend.shots or 0)
        return p

    return run


def outcome_jacobian(critic: QuantumCritic, x: torch.Tensor, w, chunks: int = 1):
    """Outcome probabilities ``[B, 2^n]`` and their Jacobian ``[B, 2^n, num_weights]`` at weights ``w``."""
    _check_outcome_critic(critic)
    circuit = critic.circuit
    w = torch.as_tensor(w, dtype=torch.float64)
    if w.shape != (circuit.num_weights,):
        raise ValueError(f"circuit weights must have shape ({circuit.num_weights},), got {tuple(w.shape)}")
    angles = circuit.angles(x.double(), w.reshape(circuit.weight_shape))
    columns, _ = weight_columns(circuit)
    probs, jac = shift_jacobian(_outcome_run(critic.backend, circuit), angles, columns, chunks)
    return probs, angle_to_weight_jacobian(jac, circuit)


def fisher_factors(
    critic: nn.Module, x: torch.Tensor, theta=None, kind: str = "regression", chunks: int = 1, method: str = "auto"
):
    """``R [N, K, d]`` with ``F(theta) = (1/N) sum_x R_x^T R_x`` (module docstring), float64. ``method``:
    how the quantum critic's value is differentiated (:func:`qnav.analysis.jacobians.check_method`); the
    outcome probabilities always by parameter-shift."""
    if check_kind(kind) == "regression":
        _, jac = value_jacobian(critic, x, theta, chunks, method)
        return jac[:, None, :]
    _check_outcome_critic(critic)
    if theta is None:
        theta = critic.weights.detach().reshape(-1)
    probs, jac = outcome_jacobian(critic, x, theta, chunks)
    probs = probs[:, :, None]
    # (dp/dw) / sqrt(p), zero where p = 0 (as qiskit-machine-learning's EffectiveDimension masks them)
    safe = torch.where(probs > 0, probs, torch.ones_like(probs))
    return torch.where(probs > 0, jac / safe.sqrt(), torch.zeros_like(jac))


def fisher_information(
    critic: nn.Module, x: torch.Tensor, theta=None, kind: str = "regression", chunks: int = 1, method: str = "auto"
):
    """The Fisher information matrix ``F(theta) [d, d]`` averaged over the inputs ``x [N, input_dim]``."""
    r = fisher_factors(critic, x, theta, kind, chunks, method)
    r = r.reshape(-1, r.shape[-1])
    return r.T @ r / x.shape[0]


def check_weight_samples(critic, weight_samples, kind) -> torch.Tensor:
    d = fisher_dimension(critic, kind)
    ws = torch.as_tensor(weight_samples, dtype=torch.float64)
    if ws.ndim != 2 or ws.shape[1] != d or ws.shape[0] < 1:
        raise ValueError(f"weight_samples must have shape [M, {d}] for kind {kind!r} (M >= 1), got {tuple(ws.shape)}")
    return ws


def sample_weights(critic: nn.Module, num_samples: int, seed: int = 0, kind: str = "regression") -> torch.Tensor:
    """``[M, d]`` parameter samples for :func:`effective_dimension` (see ``sample_parameters``); for kind
    ``outcomes`` the circuit weights alone."""
    theta = sample_parameters(critic, num_samples, seed)
    if check_kind(kind) == "outcomes":
        _check_outcome_critic(critic)
        return theta[:, : critic.circuit.num_weights]
    return theta


__all__ = [
    "KINDS",
    "fisher_dimension",
    "fisher_factors",
    "fisher_information",
    "flat_parameters",
    "outcome_jacobian",
    "sample_weights",
]
