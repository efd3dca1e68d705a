"""Per-input Jacobians of a critic with respect to all its parameters, for one parameter vector.

A critic's parameters are handled as one flat vector ``theta`` in ``module.parameters()`` order
(for :class:`qnav.QuantumCritic`: the circuit weights ``w`` flattened, then the head's weight ``a``
and bias ``b``), so Fisher matrices and weight samples are plain ``[d]`` / ``[M, d]`` arrays.

The quantum critic's Jacobian uses qnav's batched parameter-shift rule (:mod:`qnav.gradients`):
the forward circuits and every ``+-pi/2``-shifted circuit of every input go to the backend in
ONE engine call (or ``chunks`` calls, to bound memory), so it works unchanged on every backend
(exact, shots, depolarizing, gate error, device). For exact and depolarizing backends the same
Jacobian comes faster from backprop through the analysis' own simulator (:mod:`.simulator`):
one forward and one backward pass instead of ``1 + 2S`` circuits per input. With ``V(x) = a . z(x, w) + b`` and
``z_j = <Z_j>``: ``dV/dw = a . dz/dw``, ``dV/da = z``, ``dV/db = 1``. Any other ``nn.Module``
(NavA2C's :class:`qnav.ClassicalCritic`) is differentiated by backprop, per input
(``torch.func.vmap`` over ``torch.func.jacrev``).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from ..backends.sampling import z_signs
from ..critic import QuantumCritic
from ..gradients import shifted_batch
from .simulator import outcome_probabilities, simulator_reason


def num_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def flat_parameters(module: nn.Module) -> torch.Tensor:
    """The module's parameters as one float64 vector ``[d]`` (``module.parameters()`` order)."""
    return torch.cat([p.detach().reshape(-1).double() for p in module.parameters()])


def check_theta(module: nn.Module, theta) -> torch.Tensor:
    d = num_parameters(module)
    theta = torch.as_tensor(theta, dtype=torch.float64)
    if theta.shape != (d,):
        raise ValueError(f"a parameter vector of this critic must have shape ({d},), got {tuple(theta.shape)}")
    return theta


def sample_parameters(module: nn.Module, num_samples: int, seed: int = 0) -> torch.Tensor:
    """``[num_samples, d]`` parameter vectors drawn as the critic is initialised.

    Circuit weights uniform in ``[0, 2 pi)`` (qnav's, and PennyLane ``TorchLayer``'s, initialisation;
    the weights are angles, so this is the uniform measure over the whole periodic parameter space,
    as Abbas et al. integrate over Theta); every ``nn.Linear`` / ``nn.LayerNorm`` by its own
    ``reset_parameters`` (PyTorch's default initialisation). Seeded; the global RNG is left untouched.
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")
    saved = [p.detach().clone() for p in module.parameters()]
    samples = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for _ in range(num_samples):
            with torch.no_grad():
                for sub in module.modules():
                    if isinstance(sub, QuantumCritic):
                        sub.weights.copy_(torch.rand(sub.weights.shape, dtype=sub.weights.dtype) * 2 * math.pi)
                    elif sub is not module and hasattr(sub, "reset_parameters"):
                        sub.reset_parameters()
            samples.append(flat_parameters(module))
    with torch.no_grad():
        for p, s in zip(module.parameters(), saved, strict=True):
            p.copy_(s)
    return torch.stack(samples)


def shift_jacobian(run, angles: torch.Tensor, columns: torch.Tensor, chunks: int = 1):
    """Outputs ``[B, K]`` and their parameter-shift Jacobian ``[B, S, K]`` with respect to the angle
    columns ``columns`` (``S`` of them), from ``run(batch [R, G]) -> [R, K]``: one ``run`` call per chunk
    of inputs holding the ``B_c`` forward rows and their ``2 B_c S`` shifted rows."""
    outs, jacs = [], []
    s = len(columns)
    for a in torch.tensor_split(angles.detach(), chunks):
        if a.shape[0] == 0:
            continue
        b, g = a.shape
        out = run(torch.cat([a, shifted_batch(a, columns).reshape(b * 2 * s, g)]))
        pm = out[b:].reshape(b, 2 * s, -1)
        outs.append(out[:b])
        jacs.append((pm[:, :s] - pm[:, s:]) / 2)
    return torch.cat(outs), torch.cat(jacs)


def weight_columns(circuit) -> tuple[torch.Tensor, torch.Tensor]:
    """The ansatz angle columns and, for each, the flat index of the weight that feeds it."""
    columns, index = [], []
    for g in circuit.rotations:
        if g.source[0] == "weight":
            columns.append(g.angle)
            index.append(g.source[1])
    return torch.tensor(columns, dtype=torch.long), torch.tensor(index, dtype=torch.long)


def angle_to_weight_jacobian(jac: torch.Tensor, circuit) -> torch.Tensor:
    """``[B, S, K]`` per ansatz angle to ``[B, K, num_weights]`` per weight (a weight feeding several
    angles collects all of them)."""
    _, index = weight_columns(circuit)
    out = jac.new_zeros(jac.shape[0], circuit.num_weights, jac.shape[2])
    out.index_add_(1, index, jac)
    return out.transpose(1, 2)


def _split_quantum(critic: QuantumCritic, thetas: torch.Tensor):
    """``[G, d]`` parameter vectors to circuit weights ``[G, *weight_shape]``, head ``[G, n]`` and bias ``[G]``."""
    c = critic.circuit
    nw, n = c.num_weights, c.n_qubits
    return thetas[:, :nw].reshape(-1, *c.weight_shape), thetas[:, nw : nw + n], thetas[:, nw + n]


# Rows of one analysis-simulator pass, as state elements: backprop keeps every intermediate state, about
# 45 MB per six-qubit density-matrix row; 32 such rows (~1.4 GB) were also the fastest per row measured here.
SIMULATOR_PASS_ELEMENTS = 32 * 4**6


METHODS = ("auto", "parameter-shift", "simulator")


def check_method(critic: QuantumCritic, method: str) -> str:
    """Resolve ``method``: ``"parameter-shift"`` (qnav's batched rule on the critic's own backend, any
    backend), ``"simulator"`` (backprop through :mod:`qnav.analysis.simulator`, exact and depolarizing
    backends without shots or gate error) or ``"auto"`` (the simulator where it applies, else
    parameter-shift)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    reason = simulator_reason(critic.backend)
    if method == "auto":
        return "parameter-shift" if reason else "simulator"
    if method == "simulator" and reason:
        raise ValueError(f"method 'simulator' cannot stand in for {critic.backend.describe()}: {reason}")
    return method


def quantum_value_jacobian(
    critic: QuantumCritic, x: torch.Tensor, theta: torch.Tensor, chunks: int = 1, method: str = "auto"
):
    """Values ``[B]`` and Jacobian ``[B, d]`` of a :class:`qnav.QuantumCritic` at ``theta [d]``; for a stack
    ``theta [G, d]``, values ``[G, B]`` and Jacobians ``[G, B, d]``, the ``G B`` inputs' circuits in the
    same ``chunks`` engine calls (parameter-shift) or simulator passes (the simulator splits further to
    stay under ``SIMULATOR_PASS_ELEMENTS``)."""
    circuit, backend = critic.circuit, critic.backend
    method = check_method(critic, method)
    thetas = theta[None] if theta.ndim == 1 else theta
    w, a, b = _split_quantum(critic, thetas)
    angles = torch.cat([circuit.angles(x.double(), wg) for wg in w]).detach()  # [G B, A], sample-major
    heads = a.repeat_interleave(x.shape[0], 0)  # [G B, n]: each row's head
    columns, _ = weight_columns(circuit)
    signs = torch.from_numpy(z_signs(circuit.n_qubits))
    if method == "parameter-shift":
        z, jac = shift_jacobian(lambda batch: backend.execute(circuit, batch), angles, columns, chunks)
        z = z.double()
        dv_dw = torch.einsum("bnw,bn->bw", angle_to_weight_jacobian(jac.double(), circuit), heads)
    else:
        dep = backend.engine.noise.depolarizing
        per_row = 4**circuit.n_qubits if dep else 2**circuit.n_qubits
        passes = max(chunks, math.ceil(len(angles) * per_row / SIMULATOR_PASS_ELEMENTS))
        # rows are independent, so the gradient of sum_b V_b gives every dV_b/d angles_b in one backward pass
        zs, dv_dw = [], []
        for chunk, head in zip(torch.tensor_split(angles, passes), torch.tensor_split(heads, passes), strict=True):
            if len(chunk) == 0:
                continue
            leaf = chunk.clone().requires_grad_()
            with torch.enable_grad():
                zc = outcome_probabilities(circuit, leaf, dep) @ signs
                (grad,) = torch.autograd.grad((zc * head).sum(), leaf)
            zs.append(zc.detach())
            dv_dw.append(angle_to_weight_jacobian(grad[:, columns, None], circuit)[:, 0])
        z, dv_dw = torch.cat(zs), torch.cat(dv_dw)
    value = (z * heads).sum(1) + b.repeat_interleave(x.shape[0])
    jac = torch.cat([dv_dw, z, torch.ones(len(z), 1, dtype=torch.float64)], dim=1)
    if theta.ndim == 1:
        return value, jac
    return value.reshape(len(thetas), -1), jac.reshape(len(thetas), x.shape[0], -1)


def module_value_jacobian(module: nn.Module, x: torch.Tensor, theta: torch.Tensor):
    """Values ``[B]`` and per-input Jacobian ``[B, d]`` of any scalar-output module, by backprop: one
    batched forward pass, then one backward pass per input (inputs do not interact in a critic)."""
    module = copy.deepcopy(module).double()  # float64 like the quantum path; the caller's module is untouched
    params = list(module.parameters())
    with torch.no_grad():
        for p, chunk in zip(params, torch.split(theta, [p.numel() for p in params]), strict=True):
            p.copy_(chunk.reshape(p.shape))
    with torch.enable_grad():
        values = module(x.double()).reshape(-1)
        if values.shape[0] != x.shape[0]:
            raise ValueError(f"the critic must return one value per input, got shape {tuple(values.shape)}")
        rows = []
        for i in range(len(values)):
            grads = torch.autograd.grad(values[i], params, retain_graph=i + 1 < len(values), allow_unused=True)
            rows.append(
                torch.cat(
                    [(torch.zeros_like(p) if g is None else g).reshape(-1) for p, g in zip(params, grads, strict=True)]
                )
            )
    return values.detach(), torch.stack(rows)


def _check_call(critic, x, chunks):
    if not isinstance(critic, nn.Module):
        raise TypeError(f"critic must be a torch nn.Module (qnav.QuantumCritic, qnav.ClassicalCritic), got {critic!r}")
    if not isinstance(x, torch.Tensor) or x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"inputs must be a non-empty [N, input_dim] torch tensor, got {getattr(x, 'shape', x)!r}")
    if isinstance(chunks, bool) or not isinstance(chunks, int) or chunks < 1:
        raise ValueError(f"chunks must be a positive int, got {chunks!r}")


def value_jacobian(critic: nn.Module, x: torch.Tensor, theta=None, chunks: int = 1, method: str = "auto"):
    """Values ``[B]`` and Jacobian ``J [B, d]`` of the critic's value with respect to all its parameters
    at ``theta`` (default: the critic's current parameters), float64. Quantum critics: ``method`` (see
    :func:`check_method`), in ``chunks`` engine calls (1: one call for the whole batch); other modules:
    backprop."""
    _check_call(critic, x, chunks)
    theta = flat_parameters(critic) if theta is None else check_theta(critic, theta)
    with torch.no_grad():
        if isinstance(critic, QuantumCritic):
            return quantum_value_jacobian(critic, x, theta, chunks, method)
    return module_value_jacobian(critic, x, theta)


def value_jacobians(critic: nn.Module, x: torch.Tensor, thetas, chunks: int = 1, method: str = "auto"):
    """:func:`value_jacobian` at several parameter vectors ``thetas [G, d]``: values ``[G, B]``, Jacobians
    ``[G, B, d]``. A quantum critic's ``G B`` inputs share ``chunks`` engine calls (parameter-shift: one
    call of ``G B (1 + 2S)`` circuits for ``chunks=1``); other modules: backprop per vector."""
    _check_call(critic, x, chunks)
    thetas = torch.as_tensor(thetas, dtype=torch.float64)
    if thetas.ndim != 2 or len(thetas) == 0:
        raise ValueError(f"thetas must have shape [G, d] with G >= 1, got {tuple(thetas.shape)}")
    thetas = torch.stack([check_theta(critic, t) for t in thetas])
    with torch.no_grad():
        if isinstance(critic, QuantumCritic):
            return quantum_value_jacobian(critic, x, thetas, chunks, method)
    values, jacs = zip(*(module_value_jacobian(critic, x, t) for t in thetas), strict=True)
    return torch.stack(values), torch.stack(jacs)
