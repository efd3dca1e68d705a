"""Fisher information, effective dimension and the analysis simulator, against independent truths:
the PennyLane engine, finite differences, a one-qubit closed form, and qiskit-machine-learning's
``EffectiveDimension`` on the same circuit as a ``SamplerQNN``."""

import math
import sys

import numpy as np
import pytest
import torch

import qnav
from qnav.analysis import (
    effective_dimension,
    effective_dimension_from_eigenvalues,
    fisher_information,
    fisher_samples,
    outcome_probabilities,
    sample_weights,
    value_jacobian,
)
from qnav.backends.sampling import z_signs


@pytest.mark.parametrize("name, kwargs", [("exact", {}), ("depolarizing", {"p1": 0.02, "p2": 0.1})])
@pytest.mark.parametrize("qubits, layers, inputs", [(1, 2, 3), (2, 1, 6), (3, 2, 7)])
def test_simulator_matches_pennylane_engine(name, kwargs, qubits, layers, inputs):
    circuit = qnav.QIDEP(qubits, layers, inputs)
    backend = qnav.make_backend(name, **kwargs)
    angles = torch.rand(4, circuit.num_angles, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 6
    probs = outcome_probabilities(circuit, angles, backend.engine.noise.depolarizing)
    assert torch.allclose(probs.sum(1), torch.ones(4, dtype=torch.float64), atol=1e-12)
    z = probs @ torch.from_numpy(z_signs(qubits))
    assert torch.allclose(z, backend.execute(circuit, angles), atol=1e-10)


def _critic(name="exact", qubits=2, layers=2, inputs=5, seed=0, **kwargs):
    torch.manual_seed(seed)
    backend = qnav.make_backend(name, **kwargs)
    return qnav.QuantumCritic(qnav.QIDEP(qubits, layers, inputs), backend, backend.diff_methods[0])


def _finite_difference_jacobian(critic, x, theta, eps=1e-6):
    """Central differences of the critic's own forward pass (the backend's values) per parameter."""
    d = theta.numel()
    jac = torch.zeros(x.shape[0], d, dtype=torch.float64)
    params = list(critic.parameters())
    sizes = [p.numel() for p in params]

    def value(t):
        with torch.no_grad():
            for p, chunk in zip(params, torch.split(t, sizes), strict=True):
                p.copy_(chunk.reshape(p.shape))
            return critic(x).reshape(-1)

    for i in range(d):
        e = torch.zeros(d, dtype=torch.float64)
        e[i] = eps
        jac[:, i] = (value(theta + e) - value(theta - e)) / (2 * eps)
    return jac


@pytest.mark.parametrize("name, kwargs", [("exact", {}), ("depolarizing", {"p2": 0.05})])
def test_value_jacobian_matches_finite_differences(name, kwargs):
    critic = _critic(name, **kwargs).double()
    x = torch.randn(5, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    theta = sample_weights(critic, 1, seed=3)[0]
    fd = _finite_difference_jacobian(critic, x, theta)
    for method in ("parameter-shift", "simulator"):
        values, jac = value_jacobian(critic, x, theta, method=method)
        assert jac.shape == (5, qnav.num_parameters(critic))
        assert torch.allclose(jac, fd, atol=1e-7), method
        assert torch.allclose(values, critic(x).reshape(-1), atol=1e-10)


def test_parameter_shift_jacobian_is_one_engine_call_per_chunk():
    critic = _critic()
    x = torch.randn(6, 5)
    critic.backend.stats.reset()
    value_jacobian(critic, x, method="parameter-shift")
    s = critic.circuit.num_weights
    assert critic.backend.stats.calls == 1 and critic.backend.stats.circuits == 6 * (1 + 2 * s)
    critic.backend.stats.reset()
    value_jacobian(critic, x, method="parameter-shift", chunks=3)
    assert critic.backend.stats.calls == 3


@pytest.mark.parametrize("name, kwargs", [("exact", {}), ("depolarizing", {"p2": 0.05})])
def test_grouped_weight_samples_share_engine_calls_and_match_one_sample_per_call(name, kwargs):
    """Grouping the weight samples into one engine call changes nothing but the number of calls: the same
    Fisher as one sample per call (the default path of a single parameter vector, value_jacobian)."""
    critic = _critic(name, **kwargs)
    x = torch.randn(4, 5, generator=torch.Generator().manual_seed(3))
    ws = sample_weights(critic, 5, seed=2)
    one = np.stack([fisher_information(critic, x, t, method="parameter-shift").numpy() for t in ws])
    for method in ("parameter-shift", "simulator"):
        critic.backend.stats.reset()
        fs = fisher_samples(critic, x, ws, method=method, group=2)
        if method == "parameter-shift":
            assert critic.backend.stats.calls == 3  # ceil(5 / 2)
        expected = np.sort(np.linalg.eigvalsh(one), axis=1)[:, ::-1][:, : fs.eigenvalues.shape[1]]
        np.testing.assert_allclose(fs.eigenvalues, expected, atol=1e-10)
        np.testing.assert_allclose(fs.mean_fisher, one.mean(0), atol=1e-10)
    classical = qnav.ClassicalCritic(5, width=4)
    cws = sample_weights(classical, 3, seed=1)
    fs = fisher_samples(classical, x, cws, group=2)
    np.testing.assert_allclose(
        fs.mean_fisher, np.mean([fisher_information(classical, x, t).numpy() for t in cws], 0), atol=1e-10
    )


def test_classical_critic_jacobian_matches_finite_differences():
    torch.manual_seed(0)
    critic = qnav.ClassicalCritic(4, width=5).double()
    x = torch.randn(3, 4, dtype=torch.float64)
    theta = sample_weights(critic, 1, seed=2)[0]
    _, jac = value_jacobian(critic, x, theta)
    assert torch.allclose(jac, _finite_difference_jacobian(critic, x, theta), atol=1e-7)


def test_one_qubit_fisher_closed_form():
    """QIDEP(1, 1, 1): RX(atan x) then RY(w0) RZ(w1), so <Z> = cos(a) cos(w0) with a = atan(x), and
    V = c <Z> + b. Regression Fisher: J = (-c cos a sin w0, 0, cos a cos w0, 1). Outcome Fisher of
    p0 = (1 + z)/2: F_00 = (dz/dw0)^2 / (1 - z^2), every other entry 0."""
    critic = _critic(qubits=1, layers=1, inputs=1)
    x = torch.tensor([[-1.3], [0.2], [0.9]], dtype=torch.float64)
    w0, w1, c, b = 0.7, 1.9, -0.4, 0.3
    theta = torch.tensor([w0, w1, c, b], dtype=torch.float64)
    a = torch.atan(x[:, 0])
    jac = torch.stack(
        [-c * torch.cos(a) * math.sin(w0), torch.zeros(3), torch.cos(a) * math.cos(w0), torch.ones(3)], 1
    ).double()
    expected = jac.T @ jac / 3
    for method in ("parameter-shift", "simulator"):
        assert torch.allclose(fisher_information(critic, x, theta, method=method), expected, atol=1e-12)
    z = torch.cos(a) * math.cos(w0)
    f00 = ((torch.cos(a) * math.sin(w0)) ** 2 / (1 - z**2)).mean()
    outcome = fisher_information(critic, x, theta[:2], kind="outcomes")
    assert torch.allclose(outcome, torch.tensor([[f00, 0.0], [0.0, 0.0]], dtype=torch.float64), atol=1e-12)


def _qiskit_sampler_qnn(circuit):
    """The same QIDEP circuit as a qiskit-machine-learning SamplerQNN: inputs are the atan-scaled
    features (zero padding gates left out: angle 0), weights the flat circuit weights."""
    from qiskit.circuit import ParameterVector, QuantumCircuit
    from qiskit_machine_learning.neural_networks import SamplerQNN

    xs = ParameterVector("x", circuit.input_dim)
    ws = ParameterVector("w", circuit.num_weights)
    qc = QuantumCircuit(circuit.n_qubits)
    for g in circuit.gates:
        if not g.is_rotation:
            qc.cz(*g.wires)
        elif g.source[0] != "pad":
            param = xs[g.source[1]] if g.source[0] == "input" else ws[g.source[1]]
            getattr(qc, g.name.lower())(param, g.wires[0])
    qc.measure_all()
    return SamplerQNN(circuit=qc, input_params=list(xs), weight_params=list(ws))


def test_effective_dimension_matches_qiskit_machine_learning():
    from qiskit_machine_learning.neural_networks import EffectiveDimension

    critic = _critic(qubits=2, layers=2, inputs=5)
    circuit = critic.circuit
    gen = torch.Generator().manual_seed(4)
    x = torch.randn(6, 5, dtype=torch.float64, generator=gen)
    weights = sample_weights(critic, 3, seed=5, kind="outcomes")
    ns = [1000, 100000]
    ours = effective_dimension(critic, x, weights, n=np.array(ns), kind="outcomes")
    reference = EffectiveDimension(
        _qiskit_sampler_qnn(circuit), weight_samples=weights.numpy(), input_samples=torch.atan(x).numpy()
    ).get_effective_dimension(ns)
    assert ours.d == circuit.num_weights
    np.testing.assert_allclose(ours.value, reference, rtol=0, atol=1e-6)
    assert 0 < ours.value[0] < ours.d


def test_effective_dimension_formula_and_spectrum():
    """Against the formula written out with slogdet on the full matrices, for n and gamma."""
    critic = _critic()
    x = torch.randn(4, 5, generator=torch.Generator().manual_seed(2))
    ws = sample_weights(critic, 3, seed=1)
    fs = fisher_samples(critic, x, ws)
    mats = [fisher_information(critic, x, t).numpy() for t in ws]
    d = fs.d
    trace = np.mean([np.trace(m) for m in mats])
    for n, gamma in ((500, 1.0), (10**6, 0.3)):
        kappa = gamma * n / (2 * math.pi * math.log(n))
        dets = [np.linalg.slogdet(np.eye(d) + kappa * d * m / trace)[1] for m in mats]
        expected = 2 * math.log(np.mean(np.exp(np.array(dets) / 2))) / math.log(kappa)
        assert fs.effective_dimension(n, gamma) == pytest.approx(expected, abs=1e-9)
    spectrum = fs.spectrum()
    assert spectrum.shape == (d,) and spectrum.sum() == pytest.approx(d, rel=1e-9)
    assert np.all(np.diff(spectrum) <= 1e-12)
    # rank of a regression Fisher over N inputs is at most N
    assert np.sum(fs.eigenvalues[0] > 1e-9 * fs.eigenvalues[0, 0]) <= x.shape[0]


def test_effective_dimension_rejects_bad_input():
    critic = _critic()
    x = torch.randn(3, 5)
    ws = sample_weights(critic, 2)
    with pytest.raises(ValueError, match=r"weight_samples must have shape \[M, 11\]"):
        effective_dimension(critic, x, ws[:, :5], n=1000)
    with pytest.raises(ValueError, match="kind must be one of"):
        effective_dimension(critic, x, ws, n=1000, kind="quantum")
    with pytest.raises(ValueError, match="must exceed 1"):
        effective_dimension(critic, x, ws, n=10)
    with pytest.raises(ValueError, match=r"gamma must be a number in \(0, 1\]"):
        effective_dimension_from_eigenvalues(np.ones((2, 3)), 1000, gamma=2.0)
    with pytest.raises(ValueError, match="method must be one of"):
        value_jacobian(critic, x, method="finite-diff")
    shots = _critic("shots", shots=100)
    with pytest.raises(ValueError, match="'simulator' cannot stand in.*not 'shots'"):
        value_jacobian(shots, x, method="simulator")
    with pytest.raises(TypeError, match="needs a qnav.QuantumCritic"):
        sample_weights(qnav.ClassicalCritic(5), 2, kind="outcomes")
    with pytest.raises(TypeError, match="qnav.Depolarizing"):
        outcome_probabilities(critic.circuit, torch.zeros(1, critic.circuit.num_angles), depolarizing=0.1)


def test_sample_weights_is_seeded_and_leaves_the_critic_alone():
    critic = _critic()
    before = [p.detach().clone() for p in critic.parameters()]
    a, b = sample_weights(critic, 4, seed=7), sample_weights(critic, 4, seed=7)
    assert torch.equal(a, b) and not torch.equal(a[0], a[1])
    nw = critic.circuit.num_weights
    assert a[:, :nw].min() >= 0 and a[:, :nw].max() < 2 * math.pi
    assert all(torch.equal(p, q) for p, q in zip(before, critic.parameters(), strict=True))


def test_weight_gradients_match_the_engines_parameter_shift():
    from qnav.analysis.gradient_variance import weight_gradients
    from qnav.noise import Depolarizing

    for dep, backend in (
        (None, qnav.make_backend("exact")),
        (Depolarizing(0.01, 0.05), qnav.make_backend("depolarizing", p1=0.01, p2=0.05)),
    ):
        grads = weight_gradients(2, 2, 3, dep, seed=4, chunks=2)
        # rebuild sample 1 the way weight_gradients draws it, and differentiate it on the PennyLane engine
        circuit = qnav.QIDEP(2, 2, 6)
        gen = torch.Generator().manual_seed(4)
        w = torch.rand((3, circuit.num_weights), generator=gen, dtype=torch.float64) * 2 * math.pi
        head = (torch.rand((3, 2), generator=gen, dtype=torch.float64) * 2 - 1) / math.sqrt(2)
        x = torch.randn((3, 6), generator=gen, dtype=torch.float64)
        wi = w[1].reshape(circuit.weight_shape).clone().requires_grad_()
        (backend.expvals(circuit, x[1:2], wi, "parameter-shift")[0] @ head[1]).backward()
        assert np.allclose(grads[1], wi.grad.reshape(-1).numpy(), atol=1e-10)


def test_fit_decay_recovers_a_known_rate():
    from qnav.analysis.gradient_variance import fit_decay

    rng = np.random.default_rng(0)
    layers = np.arange(1, 9)
    rates, ses = [], []
    for _ in range(200):
        truth = np.exp(-2.0 - 0.4 * layers)
        se = 0.05 * truth  # relative standard error 0.05, the spread of log Var drawn below
        var = truth * np.exp(rng.normal(0, 0.05, len(layers)))
        fit = fit_decay(layers, var, se)
        rates.append(fit["rate"])
        ses.append(fit["rate_se"])
    # the fitted rate is unbiased and its stated standard error matches its spread (to 20 %)
    assert abs(np.mean(rates) - 0.4) < 3 * np.std(rates) / np.sqrt(len(rates))
    assert np.mean(ses) == pytest.approx(np.std(rates), rel=0.2)
    with pytest.raises(ValueError, match="at least 3 points"):
        fit_decay([1, 2], [1.0, 0.5], [0.1, 0.1])


@pytest.mark.slow
def test_learnability_study_smoke(tmp_path, monkeypatch):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "studies" / "learnability.py"
    spec = importlib.util.spec_from_file_location("learnability", path)
    study = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "learnability", study)  # dataclasses look their module up there
    spec.loader.exec_module(study)
    out = tmp_path / "smoke"
    argv = ["--preset", "smoke", "--out", str(out), "--no-progress"]
    main = lambda argv: study.study_main(  # noqa: E731
        "learnability", study.PRESETS, study.learnability, tmp_path, argv, add_arguments=study.add_arguments
    )
    assert main(argv) == 0
    for f in ("ed_table.csv", "fisher_spectra.csv", "fisher_spectra.png", "gradient_variance.png", "summary.md"):
        assert (out / f).stat().st_size > 0, f
    table = (out / "ed_table.csv").read_text().splitlines()
    assert table[0].startswith("critic,qubits,layers,d,noise")
    assert any(line.startswith("NavA2C,,,2305,exact") for line in table)
    summary = (out / "summary.md").read_text()
    assert "every Nav-Q above NavA2C" in summary and "Trained critics" in summary
    trained = (out / "trained_critics.csv").read_text().splitlines()
    assert len(trained) == 3 and trained[0].startswith("agent,model,qubits,layers,latent_dim")
    assert (out / "agents" / "nav-q-2q-1l-latent-6" / "final.pt").is_file()
    argv = ["--preset", "smoke", "--out", str(out), "--agents", str(tmp_path / "missing")]
    assert main(argv) == 2


def test_agent_inputs_are_the_trained_agents_hidden_states(tmp_path, short_config):
    """A tiny trained run: the collected inputs are the LSTM states of the played episodes (replayed here
    step by step with agent.step, not unroll), the critic carries the checkpoint's weights, and the
    trained-input Fisher is J^T J / N of finite differences of the critic over those inputs."""
    import copy

    from qnav.analysis.trained import agent_inputs, trained_parameters
    from qnav.factory import load_agent
    from qnav.rundir import RunDir
    from qnav.trainer import train

    run = train(short_config(6, episodes=2, checkpoint_every=1), tmp_path / "run", progress=False)
    collected = agent_inputs(run, 2, seed=1)
    lengths = [len(e.actions) for e in collected.episodes]
    assert collected.inputs.shape == (sum(lengths), 6) and collected.inputs.dtype == torch.float64
    assert collected.episode.tolist() == [i for i, t in enumerate(lengths) for _ in range(t)]
    agent, _, _ = load_agent(run)
    replayed = []
    with torch.no_grad():
        for e in collected.episodes:
            state = agent.initial_state()
            for t in range(len(e.actions)):
                _, h, state = agent.step(e.grids[t : t + 1], e.scalars[t : t + 1], state)
                replayed.append(h)
    assert torch.allclose(collected.inputs, torch.cat(replayed).double(), atol=1e-6)
    saved = RunDir(run).load_checkpoint(final_first=True)["agent"]
    expected = torch.cat(
        [saved[k].reshape(-1).double() for k in ("critic.weights", "critic.linear.weight", "critic.linear.bias")]
    )
    theta = trained_parameters(collected.critic)
    assert torch.equal(theta[0], expected)
    x = collected.sample(5, seed=0)
    assert x.shape == (5, 6) and len({tuple(r.tolist()) for r in x}) == 5
    fs = fisher_samples(collected.critic, x, theta)
    jac = _finite_difference_jacobian(copy.deepcopy(collected.critic).double(), x, theta[0])
    np.testing.assert_allclose(fs.mean_fisher, (jac.T @ jac / len(x)).numpy(), atol=1e-7)
