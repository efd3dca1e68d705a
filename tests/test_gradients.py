"""Gradient methods against each other, against finite differences, and under shots."""

import math

import numpy as np
import pytest
import reference_sim
import torch

import qnav
from qnav.gradients import SHIFT

# (n_qubits, n_layers, input_dim): n = 1, 2, > 2; L > 1; inputs that need padding.
SIZES = [(1, 1, 3), (1, 2, 5), (2, 1, 6), (2, 2, 7), (3, 1, 9), (3, 2, 10), (4, 1, 8)]
METHODS = ["backprop", "adjoint", "parameter-shift"]


def _problem(n, layers, p, batch=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    c = qnav.QIDEP(n, layers, p)
    x = torch.randn(batch, p, generator=gen, dtype=torch.float64) * 1.5
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 2 * math.pi
    # A fixed random readout so every output qubit matters in the loss.
    readout = torch.randn(n, generator=gen, dtype=torch.float64)
    return c, x, w, readout


def _grads(c, x, w, readout, method, backend=None):
    backend = backend or qnav.make_backend("exact")
    x = x.clone().requires_grad_()
    w = w.clone().requires_grad_()
    e = backend.expvals(c, x, w, method)
    gx, gw = torch.autograd.grad((e * readout).sum(), [x, w])
    return e.detach(), gx, gw


@pytest.mark.parametrize("size", SIZES, ids=[f"n{n}-L{layers}-p{p}" for n, layers, p in SIZES])
def test_methods_agree_on_exact(size):
    c, x, w, readout = _problem(*size)
    ref = _grads(c, x, w, readout, "backprop")
    # backprop values against the independent numpy simulator
    for row in range(x.shape[0]):
        truth = reference_sim.expvals(c, reference_sim.angles(c, x[row].numpy(), w.numpy()))
        np.testing.assert_allclose(ref[0][row].numpy(), truth, atol=1e-10)
    for method in ("adjoint", "parameter-shift"):
        got = _grads(c, x, w, readout, method)
        for name, a, b in zip(("values", "d/dx", "d/dw"), got, ref, strict=True):
            assert torch.allclose(a, b, atol=1e-6, rtol=0), f"{method} {name}: max diff {(a - b).abs().max():.2e}"
        assert got[1].abs().max() > 1e-3 and got[2].abs().max() > 1e-3  # a zero gradient would agree trivially


@pytest.mark.parametrize("size", [(1, 2, 5), (2, 2, 7), (3, 1, 9)])
def test_parameter_shift_matches_finite_differences(size):
    c, x, w, readout = _problem(*size, batch=2)
    backend = qnav.make_backend("exact")
    _, gx, gw = _grads(c, x, w, readout, "parameter-shift", backend)

    def loss(xv, wv):
        with torch.no_grad():
            return (backend.expvals(c, xv, wv, "parameter-shift") * readout).sum().item()

    h = 1e-5
    for tensor, grad, is_x in ((x, gx, True), (w, gw, False)):
        fd = torch.zeros_like(tensor)
        flat = fd.view(-1)
        for i in range(flat.numel()):
            plus, minus = tensor.clone(), tensor.clone()
            plus.view(-1)[i] += h
            minus.view(-1)[i] -= h
            args_p = (plus, w) if is_x else (x, plus)
            args_m = (minus, w) if is_x else (x, minus)
            flat[i] = (loss(*args_p) - loss(*args_m)) / (2 * h)
        assert torch.allclose(grad, fd, atol=1e-7), f"max diff {(grad - fd).abs().max():.2e}"


def test_parameter_shift_runs_one_batch():
    c, x, w, readout = _problem(2, 1, 6, batch=500)
    backend = qnav.make_backend("exact")
    _grads(c, x, w, readout, "parameter-shift", backend)
    # 500 forward circuits + 500 * 2 * 10 shifted ones, all in one engine call (docs/conventions.md#3-gradients)
    assert backend.stats.as_dict() == {"calls": 1, "circuits": 10_500, "shots": 0}


def test_parameter_shift_shifts_only_what_needs_a_gradient():
    c = qnav.QIDEP(2, 1, 5)  # one padding angle
    backend = qnav.make_backend("exact")
    w = torch.zeros(c.weight_shape, requires_grad=True)
    backend.expvals(c, torch.randn(3, 5), w, "parameter-shift").sum().backward()
    assert backend.stats.circuits == 3 * (1 + 2 * 4)  # weights only: x needs no gradient
    backend.stats.reset()
    with torch.no_grad():
        backend.expvals(c, torch.randn(3, 5), w, "parameter-shift")
    assert backend.stats.circuits == 3


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_results_keep_input_dtype(method, dtype):
    c = qnav.QIDEP(2, 1, 6)
    x = torch.randn(5, 6, dtype=dtype, requires_grad=True)
    w = torch.rand(c.weight_shape, dtype=dtype, requires_grad=True)
    e = qnav.make_backend("exact").expvals(c, x, w, method)
    e.sum().backward()
    assert e.dtype == dtype and x.grad.dtype == dtype and w.grad.dtype == dtype
    assert e.shape == (5, 2)


# -- shots -----------------------------------------------------------------------------


def _shot_gradient_samples(shots, repeats, seed):
    """``repeats`` independent parameter-shift estimates of d<Z_0>/dx for one input, in one call."""
    c = qnav.QIDEP(2, 1, 6)
    gen = torch.Generator().manual_seed(1)
    x0 = torch.randn(1, 6, generator=gen, dtype=torch.float64)
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 2 * math.pi
    x = x0.repeat(repeats, 1).requires_grad_()
    backend = qnav.make_backend("shots", shots=shots, seed=seed)
    e = backend.expvals(c, x, w, "parameter-shift")
    (gx,) = torch.autograd.grad(e[:, 0].sum(), [x])  # row r only depends on row r's circuits
    return c, x0, w, gx.numpy()


def _exact_shift_moments(c, x0, w, shots):
    """Exact gradient of <Z_0> w.r.t. each input and the std of its parameter-shift estimator.

    d<Z>/dx_i = (1/(1+x_i^2)) (E+ - E-)/2 with E+- estimated from independent shot
    samples, each with variance (1 - E^2)/shots.
    """
    base = reference_sim.angles(c, x0[0].numpy(), w.numpy())
    mean, std = [], []
    for i in range(c.input_dim):
        col = next(g.angle for g in c.rotations if g.source == ("input", i))
        plus, minus = base.copy(), base.copy()
        plus[col] += SHIFT
        minus[col] -= SHIFT
        ep, em = reference_sim.expvals(c, plus)[0], reference_sim.expvals(c, minus)[0]
        chain = 1 / (1 + x0[0, i].item() ** 2)
        mean.append(chain * (ep - em) / 2)
        std.append(chain * math.sqrt((1 - ep**2) + (1 - em**2)) / (2 * math.sqrt(shots)))
    return np.array(mean), np.array(std)


@pytest.mark.parametrize("shots", [100, 10_000])
def test_shot_gradient_is_unbiased_with_predicted_spread(shots):
    repeats = 4000
    c, x0, w, samples = _shot_gradient_samples(shots, repeats, seed=7)
    mean, std = _exact_shift_moments(c, x0, w, shots)
    # Unbiased: sample mean within 4 standard errors of the exact gradient.
    se = std / math.sqrt(repeats)
    assert np.all(np.abs(samples.mean(0) - mean) < 4 * se), (samples.mean(0) - mean) / se
    # Spread: the sample std matches the binomial prediction, which scales as 1/sqrt(shots);
    # the relative standard error of a sample std is 1/sqrt(2(R-1)).
    rel = samples.std(0, ddof=1) / std
    assert np.all(np.abs(rel - 1) < 4 / math.sqrt(2 * (repeats - 1))), rel


def test_shot_spread_shrinks_as_one_over_sqrt_shots():
    repeats = 4000
    spreads = {s: _shot_gradient_samples(s, repeats, seed=3)[3].std(0, ddof=1) for s in (100, 10_000)}
    ratio = spreads[100] / spreads[10_000]
    tol = 4 * math.sqrt(2) / math.sqrt(2 * (repeats - 1))  # two independent sample stds
    assert np.all(np.abs(ratio / 10 - 1) < tol), ratio


def test_shots_are_seeded():
    c = qnav.QIDEP(2, 1, 6)
    x = torch.randn(50, 6)
    w = torch.rand(c.weight_shape)
    run = lambda seed: qnav.make_backend("shots", shots=100, seed=seed).expvals(c, x, w)  # noqa: E731
    assert torch.equal(run(5), run(5))
    assert not torch.equal(run(5), run(6))
    b = qnav.make_backend("shots", shots=100, seed=5)
    b.expvals(c, x, w)
    assert b.stats.as_dict() == {"calls": 1, "circuits": 50, "shots": 5000}


def test_shot_values_within_standard_error():
    c = qnav.QIDEP(3, 1, 9)
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(1, 9, generator=gen, dtype=torch.float64).repeat(2000, 1)
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 6
    exact = qnav.make_backend("exact").expvals(c, x[:1], w)[0].numpy()
    est = qnav.make_backend("shots", shots=50, seed=0).expvals(c, x, w).numpy()
    se = np.sqrt((1 - exact**2) / (50 * 2000))
    assert np.all(np.abs(est.mean(0) - exact) < 4 * se)


def test_rules_show_and_compare_by_their_settings():
    """By hand: a rule's repr names its settings; rules with the same settings are equal and hash alike
    (one key of a dict); other settings make other rules."""
    from qnav.gradients import SPSA, FiniteDiff, ParameterShift

    assert repr(ParameterShift()) == "ParameterShift()"
    assert repr(FiniteDiff(0.01)) == "FiniteDiff(step=0.01)"
    assert repr(SPSA(3, 0.05)) == "SPSA(directions=3, epsilon=0.05)"
    assert SPSA(3, 0.05) == SPSA(3, 0.05) and hash(SPSA(3, 0.05)) == hash(SPSA(3, 0.05))
    assert len({SPSA(3, 0.05): 0, SPSA(3, 0.05): 1, SPSA(2, 0.05): 2, SPSA(3, 0.1): 3}) == 3
    assert SPSA(3, 0.05) != SPSA(3, 0.1) and FiniteDiff(0.01) != FiniteDiff(0.02) and FiniteDiff() != ParameterShift()
    rules = {ParameterShift(): 0, ParameterShift(): 1, FiniteDiff(0.01): 2, FiniteDiff(0.01): 3, FiniteDiff(0.02): 4}
    assert len(rules) == 3 and rules[ParameterShift()] == 1 and rules[FiniteDiff(0.01)] == 3
