"""Backend construction, valid and invalid combinations, the capability matrix, the critics."""

import pytest
import torch

import qnav
from qnav.backends import capabilities


@pytest.mark.parametrize(
    "kwargs, method, match",
    [
        (dict(name="shots", shots=100), "backprop", "valid: parameter-shift"),
        (dict(name="shots", shots=100), "adjoint", "valid: parameter-shift"),
        (dict(name="depolarizing"), "adjoint", "valid: backprop, parameter-shift"),
        (dict(name="gate-error"), "adjoint", "valid: backprop, parameter-shift"),
        (dict(name="exact"), "finite-diff", "unknown diff_method 'finite-diff'"),
    ],
)
def test_invalid_method_combinations(kwargs, method, match):
    b = qnav.make_backend(**kwargs)
    with pytest.raises(ValueError, match=match):
        b.check_diff_method(method)
    c = qnav.QIDEP(2, 1, 6)
    with pytest.raises(ValueError, match=match):
        b.expvals(c, torch.zeros(1, 6), torch.zeros(c.weight_shape), method)
    with pytest.raises(ValueError, match=match):
        qnav.QuantumCritic(c, b, method)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(name="noisy"), "unknown backend 'noisy'; valid: exact, shots, depolarizing, gate-error, device"),
        (dict(name="exact", engine="cirq"), "unknown engine 'cirq'; valid: pennylane"),
        (dict(name="shots"), "needs shots=N"),
        (dict(name="exact", shots=100), "means no shots.*--backend shots"),
        (dict(name="shots", shots=0), "positive integer"),
        (dict(name="shots", shots=10.5), "positive integer"),
        (dict(name="device"), "not available on engine 'pennylane'"),
        (dict(name="exact", seed=-3), "seed"),
    ],
)
def test_invalid_backends(kwargs, match):
    with pytest.raises(ValueError, match=match):
        qnav.make_backend(**kwargs)


def test_capability_matrix():
    rows = {(r["backend"], r["engine"], r["diff_method"]): r for r in capabilities()}
    valid = {k for k, r in rows.items() if r["valid"] and k[1] == "pennylane"}
    assert valid == {
        ("exact", "pennylane", "backprop"),
        ("exact", "pennylane", "adjoint"),
        ("exact", "pennylane", "parameter-shift"),
        ("shots", "pennylane", "parameter-shift"),
        ("depolarizing", "pennylane", "backprop"),
        ("depolarizing", "pennylane", "parameter-shift"),
        ("gate-error", "pennylane", "backprop"),
        ("gate-error", "pennylane", "parameter-shift"),
    }
    assert all(r["reason"] for r in rows.values() if not r["valid"])
    # every valid row really runs a gradient
    c = qnav.QIDEP(2, 1, 6)
    for backend, engine, method in sorted(valid):
        b = qnav.make_backend(backend, engine=engine, shots=100 if backend == "shots" else None, seed=0)
        w = torch.rand(c.weight_shape, requires_grad=True)
        b.expvals(c, torch.randn(2, 6), w, method).sum().backward()
        assert torch.isfinite(w.grad).all()


def test_quantum_critic_gradients_reach_inputs():
    torch.manual_seed(0)
    c = qnav.QIDEP(2, 1, 6)
    critics = {m: qnav.QuantumCritic(c, qnav.make_backend("exact"), m) for m in ("backprop", "parameter-shift")}
    critics["parameter-shift"].load_state_dict(critics["backprop"].state_dict())
    x0 = torch.randn(7, 6, dtype=torch.float64)
    grads = {}
    for m, critic in critics.items():
        critic.double()
        x = x0.clone().requires_grad_()
        v = critic(x)
        assert v.shape == (7, 1) and critic.expvals(x).shape == (7, 2)
        v.pow(2).sum().backward()
        grads[m] = [x.grad] + [p.grad for p in critic.parameters()]
    for a, b in zip(grads["backprop"], grads["parameter-shift"], strict=True):
        assert torch.allclose(a, b, atol=1e-8)


def test_classical_critic_shape_and_validation():
    assert qnav.ClassicalCritic(6)(torch.randn(4, 6)).shape == (4, 1)
    with pytest.raises(ValueError, match="hidden_dim"):
        qnav.ClassicalCritic(0)


def test_critic_type_errors():
    c = qnav.QIDEP(2, 1, 6)
    with pytest.raises(TypeError, match="qnav Backend"):
        qnav.QuantumCritic(c, "exact")
    with pytest.raises(TypeError, match="QIDEP"):
        qnav.QuantumCritic((2, 1, 6), qnav.make_backend("exact"))
