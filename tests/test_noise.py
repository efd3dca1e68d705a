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
@pytest.mark.parametrize("p1", [0.001, 0.05, 0.3, 4 / 3])  # 4/3: the top of Qiskit's range (Bloch vector -1/3)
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


@pytest.mark.parametrize("p2", [0.2, 16 / 15])  # 16/15: the top of Qiskit's two-qubit range
def test_two_qubit_depolarizing_hits_cz(p2):
    # p1 = 0 isolates the CZ channel: the only noise is after the CZ.
    c = qnav.QIDEP(2, 1, 6, input_scaling=None)
    x = torch.tensor([[0.3, 0.0, 0.0, 1.1, 0.0, 0.0]], dtype=torch.float64)
    w = torch.zeros(c.weight_shape, dtype=torch.float64)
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


# -- relaxation and readout ------------------------------------------------------------
ENGINES = ["pennylane", "aer"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("inputs", [3, 6])
def test_amplitude_damping_decays_one_as_predicted(engine, inputs):
    # RX(pi) prepares |1>; every later rotation is by 0. Each of the k = 5 per sublayer (one sublayer
    # per 3 inputs) gates is followed by amplitude damping, and P(1) shrinks by (1 - gamma) each
    # time: <Z> = 1 - 2 (1 - gamma)^k.
    gamma = 0.07
    c = qnav.QIDEP(1, 1, inputs, input_scaling=None)
    x = torch.zeros(1, inputs, dtype=torch.float64)
    x[0, 0] = math.pi
    w = torch.zeros(c.weight_shape, dtype=torch.float64)
    b = qnav.make_backend("exact", engine=engine, amplitude_damping=gamma)
    for method in b.diff_methods:
        z = b.expvals(c, x, w, method)[0, 0].item()
        assert z == pytest.approx(1 - 2 * (1 - gamma) ** (5 * c.num_sublayers), abs=1e-10)


def _random_problem(size, batch=2, seed=4):
    c = qnav.QIDEP(*size)
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, c.input_dim, generator=gen, dtype=torch.float64)
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 6
    return c, x, w


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("flips", [(0.1, 0.1), (0.02, 0.2)])
def test_readout_error_maps_z_affinely(engine, flips):
    c, x, w = _random_problem((3, 1, 9), batch=4)
    p01, p10 = flips
    clean = qnav.make_backend("depolarizing", engine=engine).expvals(c, x, w)
    b = qnav.make_backend("depolarizing", engine=engine, readout_error=flips if p01 != p10 else p01)
    for method in b.diff_methods:
        torch.testing.assert_close(
            b.expvals(c, x, w, method), (1 - p01 - p10) * clean + (p10 - p01), atol=1e-10, rtol=0
        )


def test_readout_error_with_shots_within_standard_error():
    c, x, w = _random_problem((2, 1, 6), batch=1)
    exact = qnav.make_backend("exact", readout_error=(0.05, 0.15)).expvals(c, x, w)[0]
    rows, shots = 2000, 50
    est = qnav.make_backend("exact", readout_error=(0.05, 0.15), shots=shots, seed=2).expvals(c, x.repeat(rows, 1), w)
    se = torch.sqrt((1 - exact**2) / (rows * shots))
    assert ((est.mean(0) - exact).abs() < 4 * se).all()


THERMAL = dict(t1=40e-6, t2=55e-6, gate_times=(1e-6, 4e-6))  # strong enough to show in every <Z_j>
CHANNELS = {
    "thermal": (THERMAL, dict(thermal=(40e-6, 55e-6, (1e-6, 4e-6)))),
    "amplitude": (dict(amplitude_damping=0.04), dict(amplitude=0.04)),
    "phase": (dict(phase_damping=0.06), dict(dephasing=0.06)),
    "readout": (dict(readout_error=(0.03, 0.08)), dict(readout=(0.03, 0.08))),
    "all": (
        dict(
            name="depolarizing",
            p1=0.01,
            p2=0.03,
            amplitude_damping=0.02,
            phase_damping=0.03,
            readout_error=0.02,
            **THERMAL,
        ),
        dict(
            p1=0.01, p2=0.03, amplitude=0.02, dephasing=0.03, readout=(0.02, 0.02), thermal=(40e-6, 55e-6, (1e-6, 4e-6))
        ),
    ),
}


@pytest.mark.parametrize("size", [(2, 1, 6), (4, 1, 12)], ids=["reduced", "4-qubit"])
@pytest.mark.parametrize("noise", list(CHANNELS))
def test_channels_match_density_matrix_on_both_engines(noise, size):
    kwargs, ref_kwargs = CHANNELS[noise]
    kwargs = {"name": "exact", **kwargs}
    c, x, w = _random_problem(size)
    got = {e: qnav.make_backend(engine=e, **kwargs).expvals(c, x, w).numpy() for e in ENGINES}
    np.testing.assert_allclose(got["pennylane"], got["aer"], atol=1e-6, rtol=0)
    clean = qnav.make_backend("exact").expvals(c, x, w).numpy()
    for row in range(x.shape[0]):
        truth = reference_sim.expvals(c, reference_sim.angles(c, x[row].numpy(), w.numpy()), **ref_kwargs)
        np.testing.assert_allclose(got["pennylane"][row], truth, atol=1e-10)
    assert np.abs(got["pennylane"] - clean).max() > 5e-3  # the noise really applies


def test_thermal_relaxation_is_amplitude_then_phase_damping():
    # PennyLane's ThermalRelaxationError against its own AmplitudeDamping + PhaseDamping, with the
    # strengths the T1/T2 definition gives (equal gate times, so every gate gets the same channel).
    t = 2e-6
    thermal = qnav.noise.ThermalRelaxation(30e-6, 45e-6, (t, t))
    gamma, lam = thermal.damping(1)
    assert gamma == pytest.approx(1 - math.exp(-t / 30e-6)) and lam == pytest.approx(
        1 - math.exp(t / 30e-6 - 2 * t / 45e-6)
    )
    c, x, w = _random_problem((2, 1, 6))
    a = qnav.make_backend("exact", t1=30e-6, t2=45e-6, gate_times=(t, t)).expvals(c, x, w)
    b = qnav.make_backend("exact", amplitude_damping=gamma, phase_damping=lam).expvals(c, x, w)
    torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


def test_t2_of_twice_t1_is_relaxation_without_pure_dephasing():
    """T2 = 2 T1 is the physical limit, allowed: lambda = 1 - exp(t / T1 - 2 t / T2) = 0, amplitude damping only."""
    t1, t = 50e-6, (1e-6, 4e-6)
    thermal = qnav.noise.ThermalRelaxation(t1, 2 * t1, t)
    assert thermal.damping(1) == (pytest.approx(1 - math.exp(-1e-6 / t1)), 0.0)
    assert thermal.damping(2) == (pytest.approx(1 - math.exp(-4e-6 / t1)), 0.0)
    with pytest.raises(ValueError, match="t2 must be <= 2 t1"):
        qnav.noise.ThermalRelaxation(t1, 2 * t1 * (1 + 1e-9), t)


def test_default_gate_times_are_fake_manilas_calibration():
    """``GATE_TIMES`` against the snapshot it cites (FakeManilaV2's target: ``sx`` and ``cx`` on qubits
    (0, 1)), and the per-gate damping they give at T1 = T2 = 100 us, by hand."""
    from qiskit_ibm_runtime.fake_provider import FakeManilaV2

    target = FakeManilaV2().target
    one, two = qnav.noise.GATE_TIMES
    assert one == pytest.approx(target["sx"][(0,)].duration, rel=2e-4)  # 35.56 ns as written, 35.556 ns there
    assert two == pytest.approx(target["cx"][(0, 1)].duration, rel=2e-4)  # 277.3 ns, 277.33 ns
    thermal = qnav.noise.ThermalRelaxation(100e-6, 100e-6)  # the default gate times
    # gamma = 1 - exp(-t / T1); lambda = 1 - exp(t / T1 - 2 t / T2) = 1 - exp(-t / T1) when T1 = T2
    assert thermal.damping(1) == pytest.approx((3.5554e-4, 3.5554e-4), rel=1e-3)
    assert thermal.damping(2) == pytest.approx((2.7692e-3, 2.7692e-3), rel=1e-3)


def test_relaxation_gradients_backprop_vs_shift():
    c, x0, w0 = _random_problem((2, 2, 7), batch=3)
    grads = []
    for method in ("backprop", "parameter-shift"):
        x, w = x0.clone().requires_grad_(), w0.clone().requires_grad_()
        b = qnav.make_backend("depolarizing", amplitude_damping=0.05, readout_error=(0.02, 0.1), **THERMAL)
        e = b.expvals(c, x, w, method)
        grads.append(torch.autograd.grad((e * torch.tensor([1.0, -0.5])).sum(), [x, w]))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, atol=1e-8, rtol=0)


def test_readout_keeps_adjoint():
    # Readout flips act on the measured bits: the state stays pure, so adjoint still applies.
    c, x0, w0 = _random_problem((2, 1, 6))
    b = qnav.make_backend("exact", readout_error=0.05)
    assert {"backprop", "adjoint", "parameter-shift"} <= set(b.diff_methods)
    damped = qnav.make_backend("exact", amplitude_damping=0.01).diff_methods
    assert "backprop" in damped and "adjoint" not in damped
    out = []
    for method in ("backprop", "adjoint"):
        w = w0.clone().requires_grad_()
        e = b.expvals(c, x0, w, method)
        out.append((e.detach(), torch.autograd.grad(e.sum(), w)[0]))
    for a, r in zip(*out, strict=True):
        torch.testing.assert_close(a, r, atol=1e-6, rtol=0)


@pytest.mark.parametrize("kwargs", [dict(name="depolarizing"), dict(name="depolarizing", gate_error=0.05)])
def test_merged_rotations_unchanged(kwargs):
    """On default.mixed, one QubitUnitary per wire and run of rotations gives the same values and
    gradients as the five separate rotations, to 1e-12."""
    from qnav.backends import Backend
    from qnav.backends.pennylane import PennyLaneEngine

    c, x0, w0 = _random_problem((3, 2, 10), batch=3)
    merged = qnav.make_backend(**kwargs, seed=1, mixed="default.mixed")
    assert merged.engine.merge_rotations
    plain = Backend(
        merged.name,
        PennyLaneEngine(merged.engine.noise, merge_rotations=False, mixed="default.mixed"),
        seed=1,
    )
    for method in ("backprop", "parameter-shift"):
        res = []
        for b in (merged, plain):
            b.rng = np.random.default_rng(1)
            x, w = x0.clone().requires_grad_(), w0.clone().requires_grad_()
            e = b.expvals(c, x, w, method)
            res.append((e.detach(), *torch.autograd.grad((e * torch.tensor([1.0, -2.0, 0.5])).sum(), [x, w])))
        for a, r in zip(*res, strict=True):
            torch.testing.assert_close(a, r, atol=1e-12, rtol=0)


def test_config_records_every_modifier():
    b = qnav.make_backend(
        "depolarizing",
        shots=10,
        gate_error=0.01,
        gate_error_targets="all",
        readout_error=(0.01, 0.02),
        amplitude_damping=3e-4,
        phase_damping=1e-3,
        t1=1e-4,
        t2=1.5e-4,
        seed=3,
    )
    cfg = b.config()
    # every option a noise part declares (each a `qnav train` flag) is recorded under its own name
    assert {o.name for part in qnav.noise.Noise.PARTS for o in part.OPTIONS} <= set(cfg)
    assert cfg["gate_error_targets"] == "all"
    assert cfg["t1"] == 1e-4 and cfg["t2"] == 1.5e-4 and cfg["gate_times"] == list(qnav.noise.GATE_TIMES)
    assert cfg["amplitude_damping"] == 3e-4 and cfg["phase_damping"] == 1e-3 and cfg["readout_error"] == [0.01, 0.02]
    assert cfg["shots"] == 10 and cfg["gate_error"] == 0.01 and cfg["p2"] == 0.01
    assert "readout_error=(0.01, 0.02)" in b.describe()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(t1=1e-4, t2=3e-4), r"t2 must be <= 2 t1"),
        (dict(t1=1e-4), "t1 and t2 set thermal relaxation together"),
        (dict(t1=-1e-4, t2=1e-4), r"t1 must be a finite number in \[0, 1\]"),
        (dict(t1=2.0, t2=1e-4), r"t1 must be a finite number in \[0, 1\]"),
        (dict(t1=0.0, t2=0.0), "t1 and t2 must be > 0"),
        (dict(t1=math.nan, t2=1e-4), "t1 must be a finite number"),
        (dict(gate_times=(1e-8, 2e-7)), "gate_times set the durations of thermal relaxation"),
        (dict(t1=1e-4, t2=1e-4, gate_times=(1e-8,)), "gate_times must be"),
        (dict(amplitude_damping=-0.1), r"amplitude_damping must be a finite number in \[0, 1\]"),
        (dict(phase_damping=1.5), r"phase_damping must be a finite number in \[0, 1\]"),
        (dict(readout_error=1.2), r"readout_error p01 must be a finite number in \[0, 1\]"),
        (dict(readout_error=(0.1, -0.1)), "readout_error p10"),
        (dict(readout_error=(0.1, 0.1, 0.1)), "readout_error must be p or \\(p01, p10\\): 1 or 2 numbers, got 3"),
        (dict(readout_error=()), "1 or 2 numbers, got 0"),
        (dict(device_noise=("gate",)), "device_noise applies only to backend 'device'"),
        (
            dict(name="device", device_noise=("gate", "cosmic")),
            "device_noise part 'cosmic' is not one of gate, readout, thermal",
        ),
        (dict(name="device", amplitude_damping=0.01), "amplitude_damping does not apply to backend 'device'"),
        (dict(name="device", t1=1e-4, t2=1e-4), "t1/t2 does not apply to backend 'device'"),
    ],
)
def test_invalid_relaxation_and_readout(kwargs, match):
    kwargs = {"name": "exact", **kwargs}
    with pytest.raises(ValueError, match=match):
        qnav.make_backend(**kwargs)


# -- the torch density-matrix path (qnav.backends.density), the PennyLane engine's default for noise ----------


def test_transfer_matrices_are_the_textbook_ones():
    """Pauli transfer matrices of the channels against their closed forms (Greenbaum, arXiv:1509.02921):
    depolarizing ``diag(1, 1 - lam, 1 - lam, 1 - lam)``; amplitude damping scales x, y by sqrt(1 - g) and
    maps z -> (1 - g) z + g; a rotation turns the Bloch vector."""
    from qnav.backends import density

    lam, g = 0.3, 0.2
    np.testing.assert_allclose(
        density.transfer_matrix(qnav.noise.Depolarizing.kraus(lam, 1)),
        np.diag([1, 1 - lam, 1 - lam, 1 - lam]),
        atol=1e-15,
    )
    r = np.diag([1, math.sqrt(1 - g), math.sqrt(1 - g), 1 - g])
    r[3, 0] = g
    np.testing.assert_allclose(density.transfer_matrix(density.amplitude_damping_kraus(g)), r, atol=1e-15)
    # two-qubit depolarizing: identity on I (x) I, 1 - lam on the 15 other Pauli strings
    np.testing.assert_allclose(
        density.transfer_matrix(qnav.noise.Depolarizing.kraus(lam, 2)), np.diag([1] + [1 - lam] * 15), atol=1e-15
    )
    # SX = RX(pi/2) up to a phase: y -> -z ... z -> y
    sx = density.transfer_matrix([density.SX])
    np.testing.assert_allclose(sx, [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, -1], [0, 0, 1, 0]], atol=1e-15)


TORCH_CASES = {
    "depolarizing+gate error": dict(name="depolarizing", p1=0.02, p2=0.05, gate_error=0.05),
    "thermal T2<T1": dict(name="exact", t1=40e-6, t2=30e-6, gate_times=(1e-6, 4e-6)),
    "all channels": CHANNELS["all"][0],
    "device": dict(name="device"),
    "device thermal": dict(name="device", device_noise=("thermal",)),
}


@pytest.mark.parametrize("size", [(1, 2, 3), (3, 2, 10)], ids=["1-qubit", "3-qubit ring"])
@pytest.mark.parametrize("case", list(TORCH_CASES))
def test_torch_density_path_matches_default_mixed(case, size):
    """The torch path (default) against default.mixed, values and backprop gradients on the same seed.
    default.mixed itself is about 1e-12 off the numpy reference here (its complex einsums), hence 1e-10;
    the values against the reference are checked to 1e-12 below and in test_channels_match_...."""
    kwargs = TORCH_CASES[case]
    c, x0, w0 = _random_problem(size, batch=3)
    res = []
    for mixed in ("torch", "default.mixed"):
        b = qnav.make_backend(**kwargs, seed=3, mixed=mixed)
        assert b.engine.mixed == mixed
        x, w = x0.clone().requires_grad_(), w0.clone().requires_grad_()
        e = b.expvals(c, x, w, "backprop")
        weights = torch.linspace(1.0, -0.5, size[0], dtype=e.dtype)
        res.append((e.detach(), *torch.autograd.grad((e * weights).sum(), [x, w])))
    for a, r in zip(*res, strict=True):
        torch.testing.assert_close(a, r, atol=1e-10, rtol=0)


@pytest.mark.parametrize("noise", ["thermal", "all"])
def test_torch_density_path_matches_reference_to_1e12(noise):
    kwargs, ref_kwargs = CHANNELS[noise]
    c, x, w = _random_problem((3, 2, 10), batch=2)
    got = qnav.make_backend(**{"name": "exact", **kwargs}).expvals(c, x, w).numpy()
    for row in range(x.shape[0]):
        truth = reference_sim.expvals(c, reference_sim.angles(c, x[row].numpy(), w.numpy()), **ref_kwargs)
        np.testing.assert_allclose(got[row], truth, atol=1e-12, rtol=0)


def test_mixed_option_is_checked():
    with pytest.raises(ValueError, match="unknown mixed 'fast'; valid: torch, default.mixed"):
        qnav.make_backend("depolarizing", mixed="fast")
    assert qnav.make_backend("depolarizing", mixed="default.mixed").config()["mixed"] == "default.mixed"


def test_readout_map_keeps_float64_exact():
    """``(1 - p01 - p10) z + (p10 - p01)`` per wire, by hand in float64: the torch path and the numpy path
    agree to the last bits (flips stored in float32 would be off by ~1e-8)."""
    from qnav.backends.sampling import readout_expvals

    flips = [(0.013, 0.021), None, (0.1, 0.0)]
    matrices = [None if f is None else [[1 - f[0], f[0]], [f[1], 1 - f[1]]] for f in flips]
    z = np.array([[0.3, -0.7, 1.0], [-1.0, 0.25, 0.0]])
    scale = np.array([1 - 0.013 - 0.021, 1.0, 0.9])
    shift = np.array([0.021 - 0.013, 0.0, -0.1])
    np.testing.assert_allclose(readout_expvals(z, matrices), z * scale + shift, rtol=0, atol=1e-15)
    got = readout_expvals(torch.from_numpy(z), matrices)
    assert got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), z * scale + shift, rtol=0, atol=1e-15)


def test_noise_settings_given_as_numpy_numbers_are_recorded_as_floats():
    """A run's config is JSON: every noise setting is a Python float, whatever number type it came as."""
    import json

    b = qnav.make_backend(
        "exact", t1=np.float32(1e-4), t2=np.float32(1.5e-4), amplitude_damping=np.float32(0.01), phase_damping=1
    )
    cfg = b.config()
    for key in ("t1", "t2", "amplitude_damping", "phase_damping"):
        assert type(cfg[key]) is float, (key, type(cfg[key]))
    assert cfg["t2"] == pytest.approx(1.5e-4, rel=1e-6) and cfg["phase_damping"] == 1.0
    json.dumps(cfg)


def test_shots_from_float32_probabilities_are_drawn_as_from_float64():
    """A float32 circuit's outcome probabilities sum to 1 only in float32; numpy's multinomial checks the
    sum in float64 and refuses these. Sampled in float64 they give the same counts as numpy's own draw
    from the float64 probabilities."""
    from qnav.backends.sampling import sample_expvals, z_signs

    p = torch.tensor([[0.543625, 0.93507242, 0.81585354, 1e-8]], dtype=torch.float32)
    p = p / p.sum()
    exact = p.double().numpy() / p.double().numpy().sum()
    counts = np.random.default_rng(5).multinomial(1000, exact)
    got = sample_expvals(p, 2, 1000, np.random.default_rng(5))
    np.testing.assert_array_equal(got, counts @ z_signs(2) / 1000)
