"""Noise models against their definitions: analytic formulas and an independent density matrix."""

import math

import numpy as np
import pytest
import reference_sim
import torch

import qnav


def _one_qubit_rx(t):
    """1-qubit QIDEP with only RX(t) non-zero (no input scaling): <Z> = cos t without noise."""
    c = qnav.QIDEP(1, 1, 3, input_scaling=None)
    x = torch.tensor([[t, 0.0, 0.0]], dtype=torch.float64)
    return c, x, torch.zeros(c.weight_shape, dtype=torch.float64)


@pytest.mark.parametrize("t", [0.0, 0.7, 2.5])
@pytest.mark.parametrize("p1", [0.001, 0.05, 0.3])
def test_depolarizing_one_qubit_formula(t, p1):
    # Every gate is followed by the channel, which shrinks the Bloch vector by (1 - lam); the
    # Z-axis rotations and RY(0) commute with it, so after the 5 gates <Z> = (1 - p1)^5 cos t.
    # (This is the RX(t)-then-channel formula <Z> = (1 - lam) cos t, applied per gate.)
    c, x, w = _one_qubit_rx(t)
    for method in ("backprop", "parameter-shift"):
        z = qnav.make_backend("depolarizing", p1=p1).expvals(c, x, w, method)[0, 0].item()
        assert z == pytest.approx((1 - p1) ** 5 * math.cos(t), abs=1e-10)


@pytest.mark.parametrize("size", [(2, 1, 6), (2, 2, 7), (3, 1, 9)])
def test_depolarizing_matches_density_matrix(size):
    c = qnav.QIDEP(*size)
    gen = torch.Generator().manual_seed(4)
    x = torch.randn(3, c.input_dim, generator=gen, dtype=torch.float64)
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 6
    p1, p2 = 0.02, 0.08
    got = qnav.make_backend("depolarizing", p1=p1, p2=p2).expvals(c, x, w).numpy()
    clean = qnav.make_backend("exact").expvals(c, x, w).numpy()
    for row in range(3):
        a = reference_sim.angles(c, x[row].numpy(), w.numpy())
        np.testing.assert_allclose(got[row], reference_sim.expvals(c, a, p1, p2), atol=1e-10)
        np.testing.assert_allclose(clean[row], reference_sim.expvals(c, a), atol=1e-10)
    assert np.abs(got - clean).max() > 0.01  # noise is not a silent no-op


def test_two_qubit_depolarizing_hits_cz():
    # p1 = 0 isolates the CZ channel: the only noise is after the CZ.
    c = qnav.QIDEP(2, 1, 6, input_scaling=None)
    x = torch.tensor([[0.3, 0.0, 0.0, 1.1, 0.0, 0.0]], dtype=torch.float64)
    w = torch.zeros(c.weight_shape, dtype=torch.float64)
    p2 = 0.2
    z = qnav.make_backend("depolarizing", p1=0.0, p2=p2).expvals(c, x, w)[0].numpy()
    # CZ commutes with Z_j; the 2-qubit channel scales every non-identity Pauli term by (1 - p2).
    np.testing.assert_allclose(z, (1 - p2) * np.cos([0.3, 1.1]), atol=1e-12)


def test_default_depolarizing_strengths():
    b = qnav.make_backend("depolarizing")
    assert (b.engine.depolarizing.p1, b.engine.depolarizing.p2) == (0.001, 0.01)


def test_depolarizing_gradients_backprop_vs_shift():
    c = qnav.QIDEP(2, 2, 7)
    gen = torch.Generator().manual_seed(5)
    x0 = torch.randn(3, 7, generator=gen, dtype=torch.float64)
    w0 = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 6
    grads = []
    for method in ("backprop", "parameter-shift"):
        x, w = x0.clone().requires_grad_(), w0.clone().requires_grad_()
        e = qnav.make_backend("depolarizing", p1=0.05, p2=0.1).expvals(c, x, w, method)
        grads.append(torch.autograd.grad(e.sum(), [x, w]))
    for a, b in zip(*grads, strict=True):
        assert torch.allclose(a, b, atol=1e-8)


def test_depolarizing_with_shots_within_standard_error():
    c, x, w = _one_qubit_rx(0.9)
    exact = (1 - 0.1) ** 5 * math.cos(0.9)
    rows = 4000
    est = qnav.make_backend("depolarizing", p1=0.1, shots=100, seed=1).expvals(c, x.repeat(rows, 1), w)
    se = math.sqrt((1 - exact**2) / (100 * rows))
    assert abs(est[:, 0].mean().item() - exact) < 4 * se


# -- gate error ------------------------------------------------------------------------


def _mean_cos_overrotation(t, eps):
    """E[cos(t (1 + eps delta))], delta ~ U(0, 1)."""
    return (math.sin(t * (1 + eps)) - math.sin(t)) / (eps * t)


def _var_cos_overrotation(t, eps):
    # E[cos^2] = 1/2 + E[cos(2 t (1 + eps delta))]/2
    return 0.5 + 0.5 * _mean_cos_overrotation(2 * t, eps) - _mean_cos_overrotation(t, eps) ** 2


@pytest.mark.parametrize("eps", [0.01, 0.1])
def test_gate_error_matches_analytic_mean(eps):
    t, rows = 2.0, 20_000
    c = qnav.QIDEP(1, 1, 3, input_scaling=None)
    w = torch.tensor([t, 0.0], dtype=torch.float64).reshape(c.weight_shape)  # ansatz RY(t)
    x = torch.zeros(rows, 3, dtype=torch.float64)
    z = qnav.make_backend("gate-error", gate_error=eps, seed=0).expvals(c, x, w)[:, 0].numpy()
    se = math.sqrt(_var_cos_overrotation(t, eps) / rows)
    assert abs(z.mean() - _mean_cos_overrotation(t, eps)) < 4 * se
    assert abs(z.mean() - math.cos(t)) > 10 * se  # the error really applies
    # each row is its own execution: the spread matches the definition too
    assert z.std(ddof=1) == pytest.approx(math.sqrt(_var_cos_overrotation(t, eps)), rel=4 / math.sqrt(2 * (rows - 1)))


def test_gate_error_targets():
    t, rows = 2.0, 5000
    c, x, w = _one_qubit_rx(t)
    x = x.repeat(rows, 1)
    ansatz = qnav.make_backend("gate-error", gate_error=0.1, seed=0).expvals(c, x, w)[:, 0]
    assert torch.allclose(ansatz, torch.full_like(ansatz, math.cos(t)), atol=1e-12)  # encoding untouched
    every = qnav.make_backend("gate-error", gate_error=0.1, gate_error_targets="all", seed=0).expvals(c, x, w)[:, 0]
    se = math.sqrt(_var_cos_overrotation(t, 0.1) / rows)
    assert abs(every.mean().item() - _mean_cos_overrotation(t, 0.1)) < 4 * se


def test_gate_error_composes_with_depolarizing_and_shots():
    b = qnav.make_backend("depolarizing", shots=1000, gate_error=0.01, seed=0)
    assert b.shots == 1000 and b.gate_error.eps == 0.01 and b.engine.depolarizing.p2 == 0.01
    assert b.diff_methods == ("parameter-shift", "spsa", "finite-diff")
    c = qnav.QIDEP(2, 1, 6)
    w = torch.rand(c.weight_shape, requires_grad=True)
    b.expvals(c, torch.randn(10, 6), w, "parameter-shift").sum().backward()
    assert w.grad is not None and b.stats.shots == 1000 * 10 * (1 + 2 * 4)


def test_gate_error_is_seeded():
    c = qnav.QIDEP(2, 1, 6)
    x, w = torch.randn(20, 6), torch.rand(c.weight_shape)
    run = lambda s: qnav.make_backend("gate-error", seed=s).expvals(c, x, w)  # noqa: E731
    assert torch.equal(run(1), run(1)) and not torch.equal(run(1), run(2))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(name="depolarizing", p1=-0.1), "p1"),
        (dict(name="depolarizing", p2=2.0), "p2"),
        (dict(name="gate-error", gate_error=-1.0), "gate_error"),
        (dict(name="gate-error", gate_error_targets="encoding"), "gate_error_targets"),
        (dict(name="exact", p1=0.01), "p1/p2"),
    ],
)
def test_invalid_noise_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        qnav.make_backend(**kwargs)
