"""The runtime engine in IBM's local testing mode (SamplerV2 on a FakeManilaV2 snapshot): against
the Aer device engine's exact values, job counts, parameter order, modes, retries, accounts."""

import logging

import numpy as np
import pytest
import torch

import qnav
from qnav.gradients import shifted_batch

SHOTS = 4000


@pytest.fixture(scope="module")
def circuit():
    return qnav.QIDEP(2, 1, 6)


@pytest.fixture(scope="module")
def exact(circuit):
    """The Aer device engine's exact <Z_j>: the model the local testing mode simulates (the snapshot's
    properties, readout asymmetric; tests/test_device_noise.py)."""
    backend = qnav.make_backend("device", engine="aer", device="FakeManilaV2")

    def values(angles):
        return backend.engine.run(circuit, angles, shots=None, rng=None, diff_method=None).numpy()

    return values


def runtime(**options):
    return qnav.make_backend("device", engine="runtime", device="FakeManilaV2", shots=SHOTS, seed=0, **options)


def z_scores(estimate, truth, shots=SHOTS):
    return (np.asarray(estimate) - truth) / np.sqrt(np.clip(1 - truth**2, 1e-6, None) / shots)


def test_forward_values_within_5_standard_errors(circuit, exact):
    backend = runtime()
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(4, 6, generator=gen, dtype=torch.float64)
    w = torch.rand(circuit.weight_shape, generator=gen, dtype=torch.float64) * 2 * np.pi
    values = backend.expvals(circuit, x, w).detach().numpy()
    z = z_scores(values, exact(circuit.angles(x, w)))
    assert np.abs(z).max() < 5, z
    assert backend.engine.jobs == 1 and backend.stats.calls == 1


def test_parameter_shift_jacobian_within_5_standard_errors(circuit, exact):
    """The per-angle parameter-shift derivatives ``(E+ - E-) / 2`` of every shifted column, from
    one runtime job, against the exact ones; the standard error of each comes from the exact E+-."""
    backend = runtime()
    gen = torch.Generator().manual_seed(1)
    angles = circuit.angles(torch.randn(2, 6, generator=gen, dtype=torch.float64), torch.zeros(circuit.weight_shape))
    angles = angles + torch.rand(angles.shape, generator=gen, dtype=torch.float64)  # no zero-padding symmetry
    columns = torch.arange(circuit.num_angles)
    batch = torch.cat([angles, shifted_batch(angles, columns).reshape(-1, circuit.num_angles)])
    out = backend.execute(circuit, batch).numpy()
    truth = exact(batch)
    s = len(columns)
    pm, pm_true = out[2:].reshape(2, 2 * s, 2), truth[2:].reshape(2, 2 * s, 2)
    jac, jac_true = (pm[:, :s] - pm[:, s:]) / 2, (pm_true[:, :s] - pm_true[:, s:]) / 2
    se = np.sqrt((1 - pm_true[:, :s] ** 2) + (1 - pm_true[:, s:] ** 2)) / (2 * np.sqrt(SHOTS))
    assert np.abs((jac - jac_true) / se).max() < 5
    assert np.abs(jac_true).max() > 0.2  # the derivatives tested are not all zero
    assert backend.engine.jobs == 1


def test_one_job_per_batch_and_splitting_at_the_limit(circuit, exact, monkeypatch):
    backend = runtime()
    submitted = []
    sampler = backend.engine.sampler
    real_run = sampler.run

    def counting_run(pubs, **kwargs):
        submitted.append(len(pubs[0][1]))
        return real_run(pubs, **kwargs)

    monkeypatch.setattr(sampler, "run", counting_run)
    angles = torch.rand(7, circuit.num_angles, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 6
    backend.execute(circuit, angles)
    assert submitted == [7]  # one PUB with every row, one job
    # a job limit of 3 circuits of SHOTS shots: the batch splits into 3 + 3 + 1, in order
    monkeypatch.setattr("qnav.backends.qpu_time.MAX_EXECUTIONS_PER_JOB", 3 * SHOTS)
    split = backend.execute(circuit, angles).numpy()
    assert submitted == [7, 3, 3, 1] and backend.engine.jobs == 4
    assert np.abs(z_scores(split, exact(angles))).max() < 5


def test_zne_folded_circuits_go_in_one_job(circuit, exact, monkeypatch):
    """ZNE's three folded batches are three PUBs of ONE job; beyond the job limit the PUBs are cut
    and packed in order, and the scale-1 values still match the exact ones."""
    from qnav.mitigation import mitigate

    backend = mitigate(runtime(), "zne")
    submitted = []
    sampler = backend.engine.sampler
    real_run = sampler.run

    def counting_run(pubs, **kwargs):
        submitted.append([len(values) for _, values in pubs])
        return real_run(pubs, **kwargs)

    monkeypatch.setattr(sampler, "run", counting_run)
    angles = _flip_rows(circuit)[:3]
    backend.execute(circuit, angles)
    assert submitted == [[3, 3, 3]] and backend.engine.jobs == 1 and backend.stats.calls == 1
    monkeypatch.setattr("qnav.backends.qpu_time.MAX_EXECUTIONS_PER_JOB", 4 * SHOTS)
    seen = {}
    real_counts = qnav.backends.runtime.counts_expvals
    monkeypatch.setattr(
        qnav.backends.runtime, "counts_expvals", lambda bits, n: seen.setdefault(len(seen), real_counts(bits, n))
    )
    backend.execute(circuit, angles)
    assert submitted[1:] == [[3, 1], [2, 2], [1]]
    scale1 = seen[0]  # the first PUB: the unfolded circuit's 3 rows
    assert np.abs(z_scores(scale1, exact(angles))).max() < 5


def _flip_rows(circuit):
    """One row per angle column with only that angle at pi: RX/RY flip their wire, RZ does nothing."""
    angles = torch.zeros(circuit.num_angles, circuit.num_angles, dtype=torch.float64)
    angles.fill_diagonal_(np.pi)
    return angles


def test_pub_parameter_order_matches_the_angle_columns(circuit, exact):
    backend = runtime()
    angles = _flip_rows(circuit)
    truth = exact(angles)
    assert np.abs(z_scores(backend.execute(circuit, angles).numpy(), truth)).max() < 5
    # the same check rejects a permuted parameter order: the wrong wires flip
    prog = backend.engine.program(circuit)
    prog.columns = prog.columns[::-1].copy()
    assert np.abs(z_scores(backend.execute(circuit, angles).numpy(), truth)).max() > 20


@pytest.mark.parametrize("mode", ["batch", "session"])
def test_batch_and_session_modes(circuit, exact, mode):
    backend = runtime(runtime_mode=mode)
    angles = _flip_rows(circuit)[:4]
    assert np.abs(z_scores(backend.execute(circuit, angles).numpy(), exact(angles))).max() < 5
    assert backend.engine.jobs == 1 and backend.config()["runtime_mode"] == mode
    backend.engine.close()


def test_a_failed_job_is_retried_then_given_up(circuit, monkeypatch, caplog):
    from qnav.backends import runtime as rt

    backend = runtime()
    sampler = backend.engine.sampler
    real_run = sampler.run
    failures = {"left": 1}

    class Failed:
        def job_id(self):
            return "failed-job"

        def result(self):
            raise RuntimeError("simulated QPU failure")

    def flaky_run(pubs, **kwargs):
        if failures["left"]:
            failures["left"] -= 1
            return Failed()
        return real_run(pubs, **kwargs)

    monkeypatch.setattr(sampler, "run", flaky_run)
    angles = _flip_rows(circuit)[:2]
    with caplog.at_level(logging.WARNING, logger=rt.__name__):
        backend.execute(circuit, angles)
    assert backend.engine.jobs == 2 and "retry 1 of 2" in caplog.text
    failures["left"] = rt.MAX_RETRIES + 1
    with pytest.raises(RuntimeError, match="simulated QPU failure"):
        backend.execute(circuit, angles)
    assert "giving up" in caplog.text


def test_real_backend_without_account_is_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))  # no saved account in ~/.qiskit
    for var in ("QISKIT_IBM_TOKEN", "QISKIT_IBM_CHANNEL", "QISKIT_IBM_INSTANCE", "QISKIT_IBM_URL"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(ValueError, match="save_account") as err:
        qnav.make_backend("device", engine="runtime", device="ibm_torino", shots=100)
    assert "\n" not in str(err.value) and "token" in str(err.value)


def test_runtime_needs_shots_and_parameter_shift():
    with pytest.raises(ValueError, match="needs shots"):
        qnav.QuantumCritic(
            qnav.QIDEP(2, 1, 6), qnav.make_backend("device", engine="runtime", device="FakeManilaV2"), "parameter-shift"
        )
    with pytest.raises(ValueError, match="valid: parameter-shift"):
        qnav.QuantumCritic(qnav.QIDEP(2, 1, 6), runtime(), "backprop")


def test_a_run_stopped_by_failing_jobs_resumes(tmp_path, monkeypatch):
    """Jobs that keep failing stop training with the last checkpoint intact; --resume finishes the run."""
    from qnav.backends.runtime import RuntimeEngine
    from qnav.config import TrainConfig
    from qnav.rundir import RunDir
    from qnav.trainer import train

    config = TrainConfig(
        backend="device",
        engine="runtime",
        device="FakeManilaV2",
        shots=100,
        diff_method="parameter-shift",
        episodes=3,
        checkpoint_every=1,
        env={"max_steps": 3},
    )
    real_sample = RuntimeEngine._sample
    calls = {"n": 0}

    def failing_after_two(self, *args):
        calls["n"] += 1
        if calls["n"] > 2:
            raise RuntimeError("simulated QPU outage")
        return real_sample(self, *args)

    monkeypatch.setattr(RuntimeEngine, "_sample", failing_after_two)
    with pytest.raises(RuntimeError, match="outage"):
        train(config, tmp_path / "run", progress=False)
    assert RunDir(tmp_path / "run").load_checkpoint()["episode"] == 2
    monkeypatch.setattr(RuntimeEngine, "_sample", real_sample)
    train(config, tmp_path / "run", resume=True, progress=False)
    episodes = [line.split(",")[0] for line in (tmp_path / "run" / "metrics.csv").read_text().splitlines()[1:]]
    assert episodes == ["0", "1", "2"]
