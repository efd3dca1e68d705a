"""Readout mitigation and zero-noise extrapolation against noiseless values, PennyLane's folding and
extrapolation, mthree, and a textbook density-matrix simulation of the folded circuit."""

import math
import re
import warnings
from types import SimpleNamespace

import numpy as np
import pennylane as qml
import pytest
import reference_sim
import torch

import qnav
from qnav.backends.pennylane import PennyLaneEngine
from qnav.backends.sampling import z_signs
from qnav.mitigation import ZNE, FoldedCircuit, ReadoutMitigation, extrapolation_weights, mitigate
from qnav.mitigation.mitigated import parse_mitigation


def _problem(n=2, layers=1, p=6, batch=6, seed=0):
    gen = torch.Generator().manual_seed(seed)
    c = qnav.QIDEP(n, layers, p)
    x = torch.randn(batch, p, generator=gen, dtype=torch.float64) * 1.5
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 2 * math.pi
    return c, x, w


def _error(backend, c, x, w):
    """Mean |<Z_j> - noiseless <Z_j>| over the inputs and qubits."""
    exact = qnav.make_backend("exact").expvals(c, x, w)
    return (backend.expvals(c, x, w) - exact).abs().mean().item()


# -- folding and extrapolation against PennyLane ------------------------------------------


def _ops(c, angles_row):
    return [
        getattr(qml, g.name)(float(angles_row[g.angle]), wires=g.wires) if g.is_rotation else qml.CZ(wires=g.wires)
        for g in c.gates
    ]


def _as_list(ops):
    """``(name, wires, angle)``, with PennyLane's ``Adjoint(R(t))`` as ``R(-t)`` and ``Adjoint(CZ)`` as ``CZ``."""
    out = []
    for op in ops:
        sign = 1.0
        if isinstance(op, qml.ops.op_math.Adjoint):
            op, sign = op.base, -1.0
        out.append((op.name, tuple(op.wires), sign * float(op.data[0]) if op.data else None))
    return out


@pytest.mark.parametrize("scale", [3, 5])
def test_folding_equals_pennylane_fold_global(scale):
    c, x, w = _problem(3, 2, 7, batch=1)
    angles = c.angles(x, w).detach()
    folded = FoldedCircuit(c, scale)
    ours = _ops(folded, folded.expand(angles)[0].numpy())
    tape = qml.tape.QuantumScript(_ops(c, angles[0].numpy()), [qml.expval(qml.Z(0))])
    (theirs,), _ = qml.noise.fold_global(tape, scale)
    assert _as_list(ours) == _as_list(theirs.operations)
    assert len(ours) == scale * len(c.gates)


def _folded_reference(c, angles_row, scale, p1, p2, gamma=0.0):
    """<Z_j> of PennyLane's fold_global sequence under textbook depolarizing after every gate, then (if
    ``gamma``) amplitude damping on each of its qubits (Nielsen & Chuang's Kraus operators)."""
    tape = qml.tape.QuantumScript(_ops(c, angles_row), [qml.expval(qml.Z(0))])
    (folded,), _ = qml.noise.fold_global(tape, scale)
    n = c.n_qubits
    rho = np.zeros((2**n, 2**n), dtype=complex)
    rho[0, 0] = 1
    for op in folded.operations:
        wires = tuple(op.wires)
        rho = reference_sim._apply(rho, qml.matrix(op), wires, n)
        rho = reference_sim._depolarize(rho, p1 if len(wires) == 1 else p2, wires, n)
        for w in wires if gamma else ():
            rho = reference_sim.kraus_channel(rho, reference_sim.amplitude_damping(gamma), (w,), n)
    return np.real(np.diag(rho)) @ z_signs(n)


@pytest.mark.parametrize("engine", ["pennylane", "aer"])
def test_folded_circuit_runs_on_every_engine(engine):
    if engine == "aer":
        pytest.importorskip("qiskit_aer")
    c, x, w = _problem(2, 1, 6, batch=2)
    angles = c.angles(x, w).detach()
    folded = FoldedCircuit(c, 3)
    # noiseless: U U^dagger U = U
    exact = qnav.make_backend("exact", engine=engine)
    torch.testing.assert_close(
        exact.execute(folded, folded.expand(angles)), exact.execute(c, angles), atol=1e-12, rtol=0
    )
    # noisy: every folded gate carries its error (against the independent reference)
    noisy = qnav.make_backend("depolarizing", engine=engine, p1=0.02, p2=0.05)
    got = noisy.execute(folded, folded.expand(angles)).numpy()
    for row in range(2):
        np.testing.assert_allclose(got[row], _folded_reference(c, angles[row].numpy(), 3, 0.02, 0.05), atol=1e-10)


@pytest.mark.parametrize("gamma", [0.0, 0.03], ids=["depolarizing", "depolarizing+damping"])
@pytest.mark.parametrize("size", [(2, 1, 6), (3, 2, 7)], ids=["2-qubit", "3-qubit ring"])
def test_folded_circuits_on_the_torch_density_path(size, gamma):
    """Scale 3 and 5 on the PennyLane engine's torch density path (the ZNE default) against the textbook
    reference, to 1e-12. Depolarizing alone is deferred, so every joined wire's run of up to 10 rotations
    goes through the composed-quaternion path; with amplitude damping after every gate, fixed channels and
    single rotations alternate. Backprop gradients against default.mixed (an independent engine)."""
    c, x, w = _problem(*size, batch=2, seed=4)
    angles = c.angles(x, w).detach()
    for scale in (3, 5):
        folded = FoldedCircuit(c, scale)
        backends = {
            mixed: qnav.make_backend("depolarizing", p1=0.02, p2=0.05, amplitude_damping=gamma or None, mixed=mixed)
            for mixed in ("torch", "default.mixed")
        }
        assert backends["torch"].engine.mixed == "torch"
        got = backends["torch"].execute(folded, folded.expand(angles)).numpy()
        for row in range(2):
            truth = _folded_reference(c, angles[row].numpy(), scale, 0.02, 0.05, gamma)
            np.testing.assert_allclose(got[row], truth, atol=1e-12, rtol=0)
        grads = []
        for backend in backends.values():
            a = angles.clone().requires_grad_()
            e = backend.execute(folded, folded.expand(a), "backprop")
            grads.append(torch.autograd.grad((e * torch.linspace(1.0, -0.5, c.n_qubits)).sum(), a)[0])
        torch.testing.assert_close(grads[0], grads[1], atol=1e-10, rtol=0)
        assert grads[0].abs().max() > 1e-3  # the gradient is not trivially zero


@pytest.mark.parametrize("scales", [(1, 3, 5), (1, 3), (1, 3, 5, 7)])
def test_extrapolation_equals_pennylane(scales):
    y = np.random.default_rng(0).normal(size=len(scales))
    lam = np.array(scales, dtype=float)
    richardson = extrapolation_weights(scales) @ y
    assert richardson == pytest.approx(float(qml.noise.richardson_extrapolate(lam, y)), abs=1e-10)
    linear = extrapolation_weights(scales, order=1) @ y
    assert linear == pytest.approx(float(qml.noise.poly_extrapolate(lam, y, 1)), abs=1e-10)
    assert extrapolation_weights(scales).sum() == pytest.approx(1.0, abs=1e-12)


# -- ZNE on noise ---------------------------------------------------------------------------


def test_zne_reduces_depolarizing_error():
    c, x, w = _problem(batch=8)
    noisy = lambda: qnav.make_backend("depolarizing", p1=0.01, p2=0.05)  # noqa: E731
    raw = _error(noisy(), c, x, w)
    zne = mitigate(noisy(), "zne")
    mitigated = _error(zne, c, x, w)
    assert raw > 0.03  # the noise is strong enough to matter
    assert mitigated < raw / 10, (raw, mitigated)
    # every scale factor's copy of the whole batch in one engine call; folded circuits counted
    assert zne.stats.as_dict() == {"calls": 1, "circuits": 24, "shots": 0}
    assert zne.mitigation_stats["folded_circuits"] == 16
    linear = _error(mitigate(noisy(), "zne", zne_scales=(1, 3), zne_order=1), c, x, w)
    assert mitigated < linear < raw


def test_every_gradient_circuit_is_mitigated():
    # Parameter-shift of the mitigated circuit equals backprop through the mitigated values: every
    # shifted circuit was folded and extrapolated like the forward one.
    c, x, w = _problem(batch=3)
    grads = {}
    for method in ("backprop", "parameter-shift"):
        b = mitigate(qnav.make_backend("depolarizing", p1=0.01, p2=0.05), "zne")
        xg, wg = x.clone().requires_grad_(), w.clone().requires_grad_()
        grads[method] = torch.autograd.grad(b.expvals(c, xg, wg, method).sum(), [xg, wg])
        if method == "parameter-shift":
            assert b.stats.as_dict() == {"calls": 1, "circuits": 3 * 3 * (1 + 2 * 10), "shots": 0}
    for a, e in zip(grads["parameter-shift"], grads["backprop"], strict=True):
        torch.testing.assert_close(a, e, atol=1e-10, rtol=0)


def _separate_scales(backend_factory, c, angles, scales=(1, 3, 5)):
    """ZNE by hand: each folded circuit in its own engine call, Richardson weights applied here."""
    backend = backend_factory()
    values = [backend.execute(FoldedCircuit(c, s) if s > 1 else c, FoldedCircuit(c, s).expand(angles)) for s in scales]
    return sum(float(g) * v for g, v in zip(extrapolation_weights(scales), values, strict=True))


@pytest.mark.parametrize("engine", ["pennylane", "aer"])
def test_zne_runs_every_scale_in_one_engine_call(engine, monkeypatch):
    if engine == "aer":
        pytest.importorskip("qiskit_aer")
    c, x, w = _problem(batch=3)
    factory = lambda: qnav.make_backend("depolarizing", engine=engine, p1=0.01, p2=0.05)  # noqa: E731
    zne = mitigate(factory(), "zne")
    engine_calls, sim_runs = [], []
    real_many = zne.engine.run_many
    monkeypatch.setattr(
        zne.engine, "run_many", lambda items, **kw: engine_calls.append(len(items)) or real_many(items, **kw)
    )
    if engine == "aer":
        real_run = zne.engine.simulator.run
        monkeypatch.setattr(
            zne.engine.simulator, "run", lambda qcs, **kw: sim_runs.append(len(qcs)) or real_run(qcs, **kw)
        )
    angles = c.angles(x, w).detach()
    out = zne.execute(c, angles)
    assert engine_calls == [3] and zne.stats.calls == 1  # the three folded batches, one call
    if engine == "aer":
        assert sim_runs == [3]  # one AerSimulator.run holding the three circuits
    # the same values as three separate calls extrapolated by hand
    torch.testing.assert_close(out, _separate_scales(factory, c, angles), atol=1e-10, rtol=0)


def test_mitigated_gradient_is_closer_to_noiseless():
    c, x, w = _problem(batch=4, seed=2)

    def grad(backend):
        wg = w.clone().requires_grad_()
        return torch.autograd.grad(backend.expvals(c, x, wg, "parameter-shift").sum(), [wg])[0]

    clean = grad(qnav.make_backend("exact"))
    raw = (grad(qnav.make_backend("depolarizing", p1=0.01, p2=0.05)) - clean).abs().mean()
    zne = (grad(mitigate(qnav.make_backend("depolarizing", p1=0.01, p2=0.05), "zne")) - clean).abs().mean()
    assert zne < raw / 5, (raw, zne)


def test_device_noise_mitigation():
    pytest.importorskip("qiskit_aer")
    c, x, w = _problem(batch=6, seed=1)
    device = qnav.make_backend("device", engine="aer")  # one engine: each folded circuit is transpiled once
    raw = _error(device, c, x, w)
    ro = _error(mitigate(device, "readout"), c, x, w)  # the snapshot's readout table, no calibration circuits
    zne = _error(mitigate(device, "zne"), c, x, w)
    both = _error(mitigate(device, "readout+zne"), c, x, w)
    assert raw > 0.02
    assert ro < raw / 3 and zne < raw and both < raw / 30, (raw, ro, zne, both)


# -- readout ----------------------------------------------------------------------------------


P01, P10 = np.array([0.03, 0.11]), np.array([0.08, 0.02])


class ReadoutEngine(PennyLaneEngine):
    """Exact PennyLane probabilities, then each measured bit flipped independently (the test's own readout map)."""

    def run(self, circuit, angles, *, shots, rng, diff_method):
        n = circuit.n_qubits
        probs = self._qnode(circuit, None, "probs")(angles.detach()).reshape((-1,) + (2,) * n)
        for j in range(n):
            confusion = torch.tensor([[1 - P01[j], P01[j]], [P10[j], 1 - P10[j]]], dtype=probs.dtype)  # [prep, read]
            probs = torch.movedim(torch.tensordot(probs, confusion, dims=([1 + j], [0])), -1, 1 + j)
        probs = probs.reshape(-1, 2**n)
        if shots is not None:
            from qnav.backends.sampling import sample_expvals

            return torch.from_numpy(sample_expvals(probs, n, shots, rng))
        return probs @ torch.from_numpy(z_signs(n)).to(probs.dtype)


def _readout_backend(shots=None):
    backend = qnav.Backend("exact", ReadoutEngine(), shots=shots, seed=0)
    backend.readout_error = SimpleNamespace(p01=P01, p10=P10)  # what a readout-error noise model exposes
    return backend


@pytest.mark.parametrize("source", [(P01, P10), "calibrate"])
def test_readout_mitigation_recovers_noiseless_values(source):
    c, x, w = _problem(batch=5)
    assert _error(_readout_backend(), c, x, w) > 0.05
    b = mitigate(_readout_backend(), "readout", readout=source)
    assert _error(b, c, x, w) < 1e-9
    calibration = 2 if source == "calibrate" else 0
    assert b.mitigation_stats["calibration_circuits"] == calibration
    assert b.stats.circuits == 5 + calibration
    b.expvals(c, x, w)  # calibrated once per qubit layout
    assert b.stats.circuits == 10 + calibration


def test_readout_correction_keeps_the_dtype_of_its_input():
    """``Backend.execute`` returns the dtype of its angles, so the correction of a float32 batch is float32:
    ``(z - (p10 - p01)) / (1 - p01 - p10)`` per wire, by hand."""
    z = torch.tensor([[0.5, -0.25], [1.0, 0.0], [-1.0, 0.75]], dtype=torch.float64)
    by_hand = (z.numpy() - (P10 - P01)) / (1 - P01 - P10)
    for dtype, tol in ((torch.float32, 1e-6), (torch.float64, 1e-15)):
        got = ReadoutMitigation((P01, P10)).correct(_readout_backend(), qnav.QIDEP(2, 1, 6), z.to(dtype))
        assert got.dtype == dtype
        np.testing.assert_allclose(got.double().numpy(), by_hand, rtol=tol, atol=tol)


def test_readout_calibration_shots_are_counted():
    c, x, w = _problem(batch=4)
    b = mitigate(_readout_backend(shots=20_000), "readout", readout="calibrate")
    got = b.expvals(c, x, w)
    assert b.stats.shots == (4 + 2) * 20_000 and b.mitigation_stats["calibration_shots"] == 2 * 20_000
    exact = qnav.make_backend("exact").expvals(c, x, w)
    # unbiased up to shot noise: sd of one value <= 1 / (sqrt(shots) (1 - p01 - p10)) plus the calibration's
    assert (got - exact).abs().max() < 5 * 2 / (math.sqrt(20_000) * (1 - P01 - P10).min())


def test_readout_inverse_equals_mthree():
    mthree = pytest.importorskip("mthree")
    n = 2
    rng = np.random.default_rng(3)
    counts_arr = rng.multinomial(100_000, rng.dirichlet(np.ones(2**n)))
    # mthree: keys are bitstrings with qubit 0 rightmost; calibration columns are the prepared state
    counts = {format(i, f"0{n}b")[::-1]: int(v) for i, v in enumerate(counts_arr)}  # index: wire 0 = leftmost bit
    mit = mthree.M3Mitigation(None)
    mit.cals_from_matrices([np.array([[1 - P01[j], P10[j]], [P01[j], 1 - P10[j]]]) for j in range(n)])
    quasi = mit.apply_correction(counts, list(range(n)), distance=n)
    theirs = [quasi.expval("ZI"[::-1] if j == 0 else "ZI") for j in range(n)]
    measured = torch.from_numpy(counts_arr / counts_arr.sum() @ z_signs(n))[None]
    ours = ReadoutMitigation((P01, P10)).correct(_readout_backend(), qnav.QIDEP(n, 1, 6), measured)[0]
    np.testing.assert_allclose(ours.numpy(), theirs, atol=1e-6)


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mitigation": "dynamical-decoupling"}, "unknown mitigation"),
        ({"mitigation": "zne", "zne_scales": (1, 2, 5)}, "odd integers"),
        ({"mitigation": "zne", "zne_scales": (0, 1)}, "odd integers"),
        ({"mitigation": "zne", "zne_scales": (1.0, 3.0)}, "odd integers"),
        ({"mitigation": "zne", "zne_scales": (1, 1)}, "1 more than once"),
        ({"mitigation": "zne", "zne_scales": (1, 1, 3)}, "1 more than once"),
        ({"mitigation": "zne", "zne_scales": (1, 3, 23)}, r"in \[1, 21\]"),
        ({"mitigation": "zne", "zne_scales": (3,)}, "at least 2 distinct"),
        ({"mitigation": "zne", "zne_scales": "135"}, "sequence of odd integers"),
        ({"mitigation": "zne", "zne_order": 3}, r"zne order must be an integer in \[1, 2\] for 3 scales"),
        ({"mitigation": "readout", "zne_scales": (1, 3)}, "apply to mitigation 'zne' only"),
        ({"mitigation": "readout+readout"}, "given twice"),
        ({"mitigation": "readout", "readout": "magic"}, "unknown readout source"),
        ({"mitigation": "readout", "readout": ([0.1, 0.2, 0.3], 0.1)}, "one per qubit"),
        ({"mitigation": "readout", "readout": (1.5, 0.1)}, "probabilities"),
    ],
)
def test_bad_mitigation_input(kwargs, match):
    c, x, w = _problem(batch=1)
    with pytest.raises(ValueError, match=match), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # readout on a backend without readout error warns first
        mitigate(qnav.make_backend("depolarizing"), **kwargs).expvals(c, x, w)


def test_mitigation_without_its_noise_warns_and_is_harmless():
    c, x, w = _problem(batch=3)
    with pytest.warns(UserWarning, match="no gate noise"):
        zne = mitigate(qnav.make_backend("exact"), "zne")
    with pytest.warns(UserWarning, match="no readout error"):
        ro = mitigate(qnav.make_backend("exact"), "readout")
    assert _error(zne, c, x, w) < 1e-12 and _error(ro, c, x, w) < 1e-12
    with pytest.raises(ValueError, match="already mitigated"):
        mitigate(zne, "readout")


def test_critic_takes_mitigation():
    c = qnav.QIDEP(2, 1, 6)
    critic = qnav.QuantumCritic(c, qnav.make_backend("depolarizing"), "parameter-shift", mitigation="zne")
    assert critic.backend.mitigation == ("zne",) and critic.backend.config()["zne_scales"] == [1, 3, 5]
    critic(torch.randn(2, 6)).sum().backward()
    assert critic.backend.stats.calls == 1


@pytest.mark.parametrize("engine", ["pennylane", "aer"])
def test_readout_mitigation_of_the_readout_error_model(engine):
    # the backend's own ReadoutError modifier, found through the engine's readout matrices ("auto")
    if engine == "aer":
        pytest.importorskip("qiskit_aer")
    c, x, w = _problem(batch=4)
    noisy = qnav.make_backend("exact", engine=engine, readout_error=(0.03, 0.1))
    assert _error(noisy, c, x, w) > 0.05
    b = mitigate(noisy, "readout")
    assert b.readout.resolve(b) == "device" and _error(b, c, x, w) < 1e-9
    assert ReadoutMitigation().resolve(b) == "device"  # the class's own default source is "auto" too
    assert b.mitigation_stats["calibration_circuits"] == 0


def test_auto_takes_the_readout_error_models_flips_where_the_engine_has_no_readout_matrices():
    # it used to look for a backend.readout_error attribute that no backend has, and calibrate instead
    import types

    model = qnav.make_backend("exact", readout_error=(0.03, 0.1)).engine.noise
    bare = types.SimpleNamespace(engine=types.SimpleNamespace(noise=model))  # no readout_matrices
    assert ReadoutMitigation().resolve(bare) == (0.03, 0.1) and ReadoutMitigation().has_readout_error(bare)
    clean = types.SimpleNamespace(engine=types.SimpleNamespace(noise=qnav.make_backend("exact").engine.noise))
    assert ReadoutMitigation().resolve(clean) == "calibrate" and not ReadoutMitigation().has_readout_error(clean)


def test_a_mitigated_backend_records_the_mitigation_it_runs():
    """The run's recorded backend config names what was asked of ``mitigate``, and only that."""
    base = qnav.make_backend("depolarizing", readout_error=(0.02, 0.05))
    both = mitigate(base, "readout+zne", zne_scales=(1, 3))
    assert both.config() == {**base.config(), "mitigation": "readout+zne", "zne_scales": [1, 3]}
    assert both.describe() == f"{base.describe()} with readout+zne mitigation"
    only_readout = mitigate(base, "readout").config()
    assert only_readout["mitigation"] == "readout" and "zne_scales" not in only_readout
    assert repr(both.zne) == "ZNE(scales=(1, 3))" and repr(ZNE((1, 3, 5), order=1)) == "ZNE(scales=(1, 3, 5), order=1)"
    assert repr(both.readout) == "ReadoutMitigation(source='auto')"
    assert mitigate(base).config()["mitigation"] == "readout+zne"  # the default: both
    assert parse_mitigation(" zne + readout ") == parse_mitigation("readout,zne") == ("readout", "zne")


def test_a_certain_flip_is_refused_as_not_invertible_not_as_out_of_range():
    """A flip probability of exactly 1 is a probability; what fails is the inverse (gain 1 - p01 - p10 = 0)."""
    c, x, w = _problem(batch=1)
    backend = mitigate(qnav.make_backend("exact"), "readout", readout=(1.0, 0.0))
    with pytest.raises(ValueError, match=r"p01 \+ p10 >= 1 cannot be inverted"):
        backend.expvals(c, x, w)
    for flips, name in (((0.0, 1.5), "p10"), ((1.5, 0.0), "p01")):
        with pytest.raises(ValueError, match=rf"readout {name} must be probabilities in \[0, 1\], got 1.5"):
            mitigate(qnav.make_backend("exact"), "readout", readout=flips).expvals(c, x, w)
    with pytest.raises(ValueError, match=r"readout source must be one of \('auto', 'device', 'calibrate'\), \(p01"):
        ReadoutMitigation((0.1, 0.2, 0.3))


def test_calibration_circuits_on_other_qubits_than_the_circuit_are_refused_naming_both():
    """FakeLimaV2 (a T): the routed 3-qubit ring lands on qubits (1, 0, 2), the unentangled calibration
    circuits on (0, 1, 2), so a calibration there would describe other qubits' readout."""
    from qnav.mitigation.readout import PrepCircuit

    backend = qnav.make_backend("device", engine="aer", device="FakeLimaV2", shots=100, seed=0)
    c = qnav.QIDEP(3, 1, 9)
    circuit_qubits, prep_qubits = tuple(backend.engine.layout(c)), tuple(backend.engine.layout(PrepCircuit(3)))
    assert circuit_qubits != prep_qubits
    x, w = torch.zeros(1, 9, dtype=torch.float64), torch.zeros(c.weight_shape, dtype=torch.float64)
    message = f"calibration circuits land on qubits {prep_qubits}, not the circuit's {circuit_qubits}; "
    with pytest.raises(ValueError, match=re.escape(message + "use readout source 'device'")):
        mitigate(backend, "readout", readout="calibrate").expvals(c, x, w)


def test_zne_warns_only_without_gate_noise_and_readout_takes_a_noise_model():
    """ZNE's warning is for a backend with neither noise channels nor gate error: on either it is silent.
    A readout-error model given as the flips' source is read for its p01 and p10."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mitigate(qnav.make_backend("depolarizing"), "zne")
        mitigate(qnav.make_backend("exact", gate_error=0.01), "zne")
    model = qnav.noise.ReadoutError(0.02, 0.05)
    assert ReadoutMitigation(model).source == (0.02, 0.05)
    c, x, w = _problem(batch=2)
    noisy = qnav.make_backend("exact", readout_error=(0.02, 0.05))
    clean = qnav.make_backend("exact").expvals(c, x, w)
    torch.testing.assert_close(mitigate(noisy, "readout", readout=model).expvals(c, x, w), clean, atol=1e-12, rtol=0)
