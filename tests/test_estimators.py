"""SPSA and finite-difference gradients against the exact gradient, PennyLane's spsa_grad, and their own statistics."""

import itertools
import math

import numpy as np
import pennylane as qml
import pytest
import torch

import qnav
from qnav.gradients import SPSA, FiniteDiff, ParameterShift, gradient_columns


def _problem(n=2, layers=1, p=6, batch=3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    c = qnav.QIDEP(n, layers, p)
    x = torch.randn(batch, p, generator=gen, dtype=torch.float64) * 1.5
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 2 * math.pi
    return c, x, w


def _grads(backend, c, x, w, method, readout):
    x = x.clone().requires_grad_()
    w = w.clone().requires_grad_()
    e = backend.expvals(c, x, w, method)
    return torch.autograd.grad((e * readout).sum(), [x, w])


def _angle_jacobian(backend, c, angles, columns, rule, directions=None):
    """The rule's ``[B, S, n]`` per-angle Jacobian for ``angles`` (one execution)."""
    kwargs = {} if directions is None else {"directions": directions}
    rows, fn = rule.tape(angles, columns, backend.rng, **kwargs)
    return fn(backend.execute(c, rows))[1]


@pytest.mark.parametrize("size", [(1, 2, 5), (2, 1, 6), (3, 2, 10)])
def test_finite_diff_is_sin_h_over_h_times_the_exact_gradient(size):
    # <Z_j> is A cos t + B sin t + C in each rotation angle, so the central difference of step h is
    # exactly sin(h)/h times the derivative, for every angle; chained to x and w the factor stays.
    c, x, w = _problem(*size)
    readout = torch.randn(c.n_qubits, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    b = qnav.make_backend("exact")
    exact = _grads(b, c, x, w, "backprop", readout)
    for h in (0.1, 0.5):
        b.stats.reset()
        got = _grads(b, c, x, w, FiniteDiff(step=h), readout)
        s = len(gradient_columns(c, True, True))
        assert b.stats.as_dict() == {"calls": 1, "circuits": x.shape[0] * (1 + 2 * s), "shots": 0}
        for g, e in zip(got, exact, strict=True):
            torch.testing.assert_close(g, e * math.sin(h) / h, atol=1e-10, rtol=0)
    assert abs(math.sin(0.1) / 0.1 - 1) > 1e-3  # the factor is visible at this tolerance


def _spsa_expectation(backend, c, angles, columns, eps):
    """The SPSA estimator's exact mean over directions: the average over all 2^S sign vectors."""
    s = len(columns)
    signs = torch.tensor(list(itertools.product((-1.0, 1.0), repeat=s)), dtype=torch.float64)
    return _angle_jacobian(backend, c, angles, columns, SPSA(directions=2**s, epsilon=eps), signs[None])[0]


def test_spsa_mean_is_the_gradient_up_to_its_bounded_bias():
    c, x, w = _problem(batch=1)
    b = qnav.make_backend("exact", seed=11)
    angles = c.angles(x, w).detach()
    columns = gradient_columns(c, True, True)  # S = 10 angles: 6 inputs, 4 weights
    s = len(columns)
    exact = _angle_jacobian(b, c, angles, columns, ParameterShift())[0]  # [S, n]
    eps = 0.1
    mean = _spsa_expectation(b, c, angles, columns, eps)
    # Bias of the central difference along a direction: at most eps^2/6 max|phi'''| <= eps^2 S^3 / 6.
    bias = (mean - exact).abs().max().item()
    assert bias <= eps**2 * s**3 / 6
    # ... and it is O(eps^2): halving eps quarters it (the next term is O(eps^4)).
    half = (_spsa_expectation(b, c, angles, columns, eps / 2) - exact).abs().max().item()
    assert bias > 1e-6 and abs(bias / half - 4) < 0.1, (bias, half)

    # qnav's own random draws (K = 1, from the backend's generator) average to that mean.
    draws = 4000
    jac = _angle_jacobian(b, c, angles.repeat(draws, 1), columns, SPSA(epsilon=eps))  # [R, S, n]
    se = jac.std(0, unbiased=True) / math.sqrt(draws)
    z = ((jac.mean(0) - mean) / se).abs()
    assert z.max() < 4.5, z  # 20 components: P(max |z| > 4.5) < 1e-4
    # The spread is real (a single draw is far from the gradient): the test could fail.
    assert (jac[0] - exact).abs().max() > 10 * se.max()


def test_spsa_mean_through_autograd_to_the_inputs():
    c, x, w = _problem(batch=1, seed=3)
    b = qnav.make_backend("exact", seed=2)
    draws = 3000
    xr = x.repeat(draws, 1).requires_grad_()
    (gx,) = torch.autograd.grad(b.expvals(c, xr, w, "spsa")[:, 1].sum(), [xr])  # row r: row r's draws only
    exact = _grads(qnav.make_backend("exact"), c, x, w, "backprop", torch.tensor([0.0, 1.0], dtype=torch.float64))[0]
    # Exact mean over the 2^6 directions of the input angles, chained through atan.
    angles = c.angles(x, w).detach()
    columns = gradient_columns(c, True, False)
    mean = _spsa_expectation(b, c, angles, columns, 0.1)[:, 1] / (1 + x[0] ** 2)
    se = gx.std(0, unbiased=True) / math.sqrt(draws)
    assert ((gx.mean(0) - mean) / se).abs().max() < 4.5
    assert (mean - exact[0]).abs().max() <= 0.1**2 * 6**3 / 6  # the bounded bias, chained (|d atan| <= 1)


@pytest.mark.parametrize("k", [1, 4])
@pytest.mark.parametrize("shots", [None, 100])
def test_spsa_circuit_count_is_b_times_1_plus_2k(k, shots):
    c, x, w = _problem(2, 2, 7, batch=5)
    b = qnav.make_backend("exact" if shots is None else "shots", shots=shots, seed=0)
    _grads(b, c, x, w, SPSA(directions=k), torch.ones(2, dtype=torch.float64))
    circuits = 5 * (1 + 2 * k)  # independent of the 7 + 8 angles that need a gradient
    assert b.stats.as_dict() == {"calls": 1, "circuits": circuits, "shots": circuits * (shots or 0)}


def test_spsa_draws_are_seeded():
    c, x, w = _problem(batch=4)
    r = torch.ones(2, dtype=torch.float64)
    run = lambda seed: _grads(qnav.make_backend("exact", seed=seed), c, x, w, "spsa", r)  # noqa: E731
    a, b, other = run(3), run(3), run(4)
    assert all(torch.equal(u, v) for u, v in zip(a, b, strict=True))
    assert not torch.equal(a[1], other[1])


def _pennylane_tape(c, angles_row, columns):
    ops = []
    for g in c.gates:
        if g.is_rotation:
            ops.append(getattr(qml, g.name)(float(angles_row[g.angle]), wires=g.wires))
        else:
            ops.append(qml.CZ(wires=g.wires))
    tape = qml.tape.QuantumScript(ops, [qml.expval(qml.Z(j)) for j in range(c.n_qubits)])
    tape.trainable_params = [int(i) for i in columns]  # angle column i is the tape's i-th parameter
    return tape


def test_spsa_equals_pennylane_spsa_grad_on_the_same_directions():
    c, x, w = _problem(3, 1, 9, batch=1, seed=4)
    b = qnav.make_backend("exact", seed=0)
    angles = c.angles(x, w).detach()
    columns = gradient_columns(c, True, True)
    k, eps = 3, 0.2
    rule = SPSA(directions=k, epsilon=eps)
    d = rule.sample_directions(np.random.default_rng(9), 1, len(columns))
    ours = _angle_jacobian(b, c, angles, columns, rule, d)[0]  # [S, n]

    def sampler(indices, num_params, idx_rep, rng):
        direction = np.zeros(num_params)
        direction[indices] = d[0, idx_rep].numpy()
        return direction

    tapes, fn = qml.gradients.spsa_grad(
        _pennylane_tape(c, angles[0].numpy(), columns), h=eps, num_directions=k, sampler=sampler
    )
    theirs = np.array(fn(qml.execute(tapes, qml.device("default.qubit"))))  # [n, S]
    assert len(tapes) == 2 * k  # qnav's 1 + 2K also runs the forward circuit, whose value the critic needs
    np.testing.assert_allclose(ours.numpy(), theirs.T, atol=1e-10)


def test_spsa_is_engine_independent_and_runs_under_noise():
    pytest.importorskip("qiskit_aer")
    c, x, w = _problem(batch=3)
    r = torch.ones(2, dtype=torch.float64)
    pl = _grads(qnav.make_backend("exact", seed=5), c, x, w, SPSA(2), r)
    aer = _grads(qnav.make_backend("exact", engine="aer", seed=5), c, x, w, SPSA(2), r)
    for u, v in zip(pl, aer, strict=True):
        torch.testing.assert_close(u, v, atol=1e-10, rtol=0)
    for engine in ("pennylane", "aer"):
        b = qnav.make_backend("depolarizing", engine=engine, shots=100, gate_error=0.01, seed=0)
        g = _grads(b, c, x, w, "spsa", r)
        assert all(torch.isfinite(t).all() for t in g) and b.stats.circuits == 3 * 3


@pytest.mark.parametrize(
    "kwargs",
    [
        {"directions": 0},
        {"directions": -2},
        {"directions": 1.5},
        {"directions": True},
        {"epsilon": 0},
        {"epsilon": -0.1},
        {"epsilon": float("nan")},
        {"epsilon": float("inf")},
        {"epsilon": "0.1"},
    ],
)
def test_invalid_spsa_options(kwargs):
    (key,) = kwargs  # the error names the setting as the CLI spells it
    with pytest.raises(ValueError, match=rf"^spsa_{key} must be"):
        SPSA(**kwargs)


def test_invalid_options_on_the_critic_and_finite_diff():
    c = qnav.QIDEP(2, 1, 6)
    b = qnav.make_backend("exact")
    with pytest.raises(ValueError, match="spsa_directions must be"):
        qnav.QuantumCritic(c, b, "spsa", spsa_directions=0)
    with pytest.raises(ValueError, match="apply to diff_method 'spsa' only"):
        qnav.QuantumCritic(c, b, "parameter-shift", spsa_epsilon=0.1)
    with pytest.raises(ValueError, match="finite-diff step"):
        FiniteDiff(step=0.0)
    critic = qnav.QuantumCritic(c, b, "spsa", spsa_directions=4, spsa_epsilon=0.05)
    assert critic.diff_method == SPSA(directions=4, epsilon=0.05)


def test_new_methods_are_listed_everywhere():
    # Circuit-only rules are valid exactly where parameter-shift is (every backend an engine runs).
    cells = {(r["backend"], r["engine"], r["diff_method"]): r["valid"] for r in qnav.capabilities()}
    for method in ("spsa", "finite-diff"):
        pairs = {(b, e) for b, e, m in cells if m == method}
        assert pairs == {(b, e) for b, e, m in cells if m == "parameter-shift"}
        assert all(cells[(b, e, method)] == cells[(b, e, "parameter-shift")] for b, e in pairs)
    assert {"spsa", "finite-diff"} <= set(qnav.make_backend("shots", shots=10).diff_methods)
