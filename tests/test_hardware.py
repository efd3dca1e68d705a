"""The hardware cost model and ``qnav budget``: against hand arithmetic, the snapshot's own
calibration tables, the Aer device engine's layout, and the trainer's real update."""

import csv
import json
import math

import pytest

import qnav
from qnav import hardware
from qnav.backends.qpu_time import (
    JOB_OVERHEAD_SECONDS,
    MAX_EXECUTIONS_PER_JOB,
    MAX_JOB_SECONDS,
    circuit_report,
    circuits_per_job,
    pack_jobs,
    qpu_seconds,
    split_jobs,
)
from qnav.cli import main
from qnav.hardware import budget, episode_calls

# FakeManilaV2's default_rep_delay (its configuration JSON: 250 us).
MANILA_REP_DELAY = 250e-6


@pytest.fixture(scope="module")
def manila():
    from qiskit_ibm_runtime.fake_provider import FakeManilaV2

    return FakeManilaV2()


def test_one_qubit_report_matches_hand_arithmetic(manila):
    c = qnav.QIDEP(1, 1, 3)  # RX RY RZ (inputs), RY RZ (weights): 5 angles, no entangler
    r = circuit_report(c, manila)
    (q,) = [cal.physical for cal in r.qubits]
    target = manila.target
    # One qubit: the duration is the sum of its gates' durations (rz is virtual: 0 s).
    by_hand = sum(n * target[name][(q,)].duration for name, n in r.ops.items())
    assert r.gate_seconds == pytest.approx(by_hand, rel=1e-12) and r.gate_seconds > 0
    assert r.measure_seconds == target["measure"][(q,)].duration
    assert r.rep_delay_seconds == MANILA_REP_DELAY
    assert r.seconds_per_execution == pytest.approx(MANILA_REP_DELAY + by_hand + r.measure_seconds)
    assert set(r.ops) <= set(target.operation_names) and r.two_qubit_gates == []


def test_calibration_comes_from_the_snapshot_tables(manila):
    r = circuit_report(qnav.QIDEP(2, 1, 6), manila)
    props = manila.properties()  # BackendProperties: a second path into the same snapshot
    for cal in r.qubits:
        assert cal.t1_s == pytest.approx(props.t1(cal.physical))
        assert cal.t2_s == pytest.approx(props.t2(cal.physical))
        assert cal.readout_error == pytest.approx(props.readout_error(cal.physical))
        assert cal.gate_errors["sx"] == pytest.approx(props.gate_error("sx", cal.physical))
    (cx,) = r.two_qubit_gates
    assert cx["gate"] == "cx" and r.ops["cx"] == 1
    assert cx["error"] == pytest.approx(props.gate_error("cx", cx["qubits"]))
    assert cx["seconds"] == pytest.approx(props.gate_length("cx", cx["qubits"]))


@pytest.mark.parametrize("device, qubits", [("FakeManilaV2", 2), ("FakeLimaV2", 3)])
def test_measure_time_is_the_longest_readout_of_the_measured_qubits(device, qubits):
    """All wires are read out together: t_measure is the longest of their readout lengths in the
    snapshot's BackendProperties (5.35 us on these devices, whatever the number of qubits)."""
    from qiskit.transpiler import InstructionProperties

    from qnav.backends.qpu_time import load_device

    backend = load_device(device)
    r = circuit_report(qnav.QIDEP(qubits, 1, 3 * qubits), backend)
    physical = [cal.physical for cal in r.qubits]
    readout = [backend.properties().readout_length(q) for q in physical]
    assert len(physical) == qubits and r.measure_seconds == pytest.approx(max(readout), rel=1e-12)
    assert r.seconds_per_execution == pytest.approx(r.rep_delay_seconds + r.gate_seconds + max(readout), rel=1e-12)
    # a device whose last measured qubit reads out for 3x as long: that readout is the circuit's
    slow = load_device(device)  # a fresh copy: the target edited below is this instance's own
    meas = slow.target["measure"][(physical[-1],)]
    slow.target.update_instruction_properties(
        "measure", (physical[-1],), InstructionProperties(duration=3 * meas.duration, error=meas.error)
    )
    assert circuit_report(qnav.QIDEP(qubits, 1, 3 * qubits), slow).measure_seconds == pytest.approx(3 * max(readout))


def test_physical_qubits_are_the_aer_device_engines():
    # Three qubits on FakeLimaV2's T: the CZ ring needs routing, and the layout is not the
    # trivial one. (On FakeManilaV2's line the transpiler breaks a tie between two mirror-image
    # layouts differently from call to call, even with seed_transpiler=0.)
    c = qnav.QIDEP(3, 1, 9)
    engine = qnav.make_backend("device", engine="aer", device="FakeLimaV2").engine
    physical = [cal.physical for cal in circuit_report(c, "FakeLimaV2").qubits]
    assert physical == engine.layout(c) and physical != [0, 1, 2]


def test_a_best_layout_report_costs_the_qubits_the_search_places_the_circuit_on():
    """FakeManilaV2 edited so that only qubits 3 and 4 (and their coupler) are well calibrated: under
    ``layout="best"`` the report is of the circuit on 3 and 4, at their edited readout error; the default
    layout leaves it on 0 and 1, at the bad one, with a larger expected error."""
    from test_layout import BAD_RO, GOOD_RO, edited_manila

    snap, c = edited_manila({3, 4}), qnav.QIDEP(2, 1, 6)
    best, default = circuit_report(c, snap, layout="best"), circuit_report(c, snap)
    assert {cal.physical for cal in best.qubits} == {3, 4}
    assert [cal.readout_error for cal in best.qubits] == pytest.approx([GOOD_RO, GOOD_RO], rel=1e-12)
    assert {cal.physical for cal in default.qubits} == {0, 1}
    assert [cal.readout_error for cal in default.qubits] == pytest.approx([BAD_RO, BAD_RO], rel=1e-12)
    assert best.expected_error < default.expected_error


def test_jobs_split_at_the_execution_and_time_limits():
    assert MAX_EXECUTIONS_PER_JOB == 10_000_000 and MAX_JOB_SECONDS == 10_800
    t = 256e-6
    assert split_jobs(10_500, 1000, t) == [10_000, 500]  # 10.5 million executions: two jobs
    assert split_jobs(10_000, 1000, t) == [10_000]
    # 10 ms per execution, 1000 shots: 10 s per circuit, so the 3 h cap binds first.
    assert circuits_per_job(1000, 0.01) == math.floor((10_800 - JOB_OVERHEAD_SECONDS) / 10)
    jobs, seconds = qpu_seconds([10_500, 20], 1000, t)
    assert jobs == 3 and seconds == pytest.approx(3 * JOB_OVERHEAD_SECONDS + 10_520 * 1000 * t)
    with pytest.raises(ValueError, match="fewer shots"):
        circuits_per_job(20_000_000, 1e-4)


def test_one_call_is_packed_into_jobs_in_order_at_both_limits():
    """By hand. 1000 shots at 256 us: 10,000 circuits reach the 10 million executions, so 15,000 rows of
    one circuit and 20 of another make a full job and a second holding the rest of the first, then the
    second circuit. At 10 ms (10 s a circuit) 1000 rows fill 10,000 s of the 10,798 s a job has after
    its overhead; the next circuit, at 1 ms (1 s a circuit), fills the 798 s left, and the rest goes on."""
    assert JOB_OVERHEAD_SECONDS == 2.0
    assert pack_jobs([15_000, 20], [256e-6, 256e-6], 1000) == [[(0, 0, 10_000)], [(0, 10_000, 15_000), (1, 0, 20)]]
    assert pack_jobs([1000, 1000], [0.01, 0.001], 1000) == [[(0, 0, 1000), (1, 0, 798)], [(1, 798, 1000)]]
    with pytest.raises(ValueError, match="^shots must be a positive integer, got 0$"):
        pack_jobs([1], [256e-6], 0)


def test_budget_of_a_tiny_case_by_hand(manila):
    steps, shots, episodes = 4, 100, 3
    result = budget("FakeManilaV2", shots=shots, episodes=episodes, steps=steps, qubits=1, layers=1, latent_dim=3)
    rows = {r["diff_method"]: r for r in result["rows"]}
    assert set(rows) == {"parameter-shift", "spsa", "finite-diff"}
    # SPSA (K = 1): 1 + 2 circuits per decision whatever the angles; finite-diff as parameter-shift
    assert rows["spsa"]["circuits"] == steps * 3 and rows["finite-diff"]["circuits"] == steps * 11
    row = rows["parameter-shift"]
    # every input and weight angle needs a gradient: 1 + 2 * 5 circuits per decision, one call
    assert row["calls"] == 1 and row["circuits"] == steps * 11
    assert row["executions"] == row["shots"] == steps * 11 * shots
    r = circuit_report(qnav.QIDEP(1, 1, 3), manila)
    t_exec = MANILA_REP_DELAY + r.gate_seconds + r.measure_seconds
    assert row["jobs"] == 1
    assert row["qpu_seconds"] == pytest.approx(JOB_OVERHEAD_SECONDS + steps * 11 * shots * t_exec)
    assert row["run_jobs"] == episodes and row["run_circuits"] == episodes * steps * 11
    assert row["run_qpu_hours"] == pytest.approx(episodes * row["qpu_seconds"] / 3600)


def test_circuits_per_episode_equal_a_real_training_update(tmp_path):
    """The budget's count equals what ``qnav train`` records for an episode of the same length."""
    out = tmp_path / "run"
    flags = ["--backend", "shots", "--shots", "10", "--diff-method", "parameter-shift", "--env", "max_steps=6"]
    assert main(["train", "--episodes", "2", "--seed", "0", "--out", str(out), "--no-progress", *flags]) == 0
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        calls, stats = episode_calls(
            "parameter-shift", steps=int(row["steps"]), shots=10, qubits=2, layers=1, latent_dim=6
        )
        assert stats.circuits == int(row["circuits"]) and stats.shots == int(row["shots"])
        assert calls == [stats.circuits]  # forward and shifted circuits in one engine call


def test_only_hardware_methods_are_costed():
    methods = hardware.hardware_diff_methods()
    assert "parameter-shift" in methods and "backprop" not in methods and "adjoint" not in methods
    with pytest.raises(ValueError, match="cannot run on hardware"):
        budget("FakeManilaV2", shots=10, episodes=1, steps=2, diff_methods=("backprop",))


def test_budget_cli_json_matches_the_api(capsys):
    args = ["budget", "--device", "FakeManilaV2", "--shots", "100", "--episodes", "7", "--steps", "3", "--json"]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = budget("FakeManilaV2", shots=100, episodes=7, steps=3)
    assert printed["rows"] == json.loads(json.dumps(expected["rows"]))
    assert main(args[:-1]) == 0
    table = capsys.readouterr().out
    assert "parameter-shift" in table and f"{expected['rows'][0]['circuits']:,}" in table


@pytest.mark.parametrize(
    "args, words",
    [
        (["--device", "FakeNowhere", "--shots", "10"], ["unknown device", "FakeTorino"]),
        (["--device", "FakeManilaV2", "--shots", "0"], ["--shots", "in [1, 10000000]"]),
        (["--device", "FakeManilaV2", "--shots", "10", "--episodes", "0"], ["--episodes", "in [1, 1000000]"]),
        (["--device", "FakeManilaV2", "--shots", "10", "--diff-method", "backprop"], ["backprop", "parameter-shift"]),
        (["--device", "FakeManilaV2", "--shots", "10", "--qubits", "6"], ["--qubits", "qubits=6"]),
        (["--device", "FakeManilaV2", "--shots", "10", "--ppo-epochs", "3"], ["--ppo-epochs", "algo 'ppo' only"]),
        (["--device", "FakeManilaV2", "--shots", "10", "--algo", "trpo"], ["--algo", "a2c", "ppo"]),
    ],
)
def test_budget_bad_input_is_one_line_exit_2(capsys, args, words):
    assert main(["budget", *args]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    for word in words:
        assert word in lines[0], lines[0]


def test_budget_with_parallel_envs_shares_jobs_and_counts_the_short_last_update():
    """N episodes per update: the same circuits per episode, fewer jobs, and the QPU time saved is
    exactly the job overhead of the jobs saved (executions are the same)."""
    one = budget("FakeManilaV2", shots=100, episodes=7, steps=3)["rows"][0]
    four = budget("FakeManilaV2", shots=100, episodes=7, steps=3, num_envs=4)["rows"][0]
    assert four["circuits"] == one["circuits"] and four["run_circuits"] == one["run_circuits"]
    assert four["run_executions"] == one["run_executions"]
    assert one["run_calls"] == 7 and four["run_calls"] == 2  # updates of 4 and 3 episodes
    assert four["run_jobs"] == 2 < one["run_jobs"] == 7
    saved = (one["run_jobs"] - four["run_jobs"]) * JOB_OVERHEAD_SECONDS
    assert one["run_qpu_seconds"] - four["run_qpu_seconds"] == pytest.approx(saved)
    assert four["jobs"] == pytest.approx(1 / 4)  # per episode: one job per update of four


def test_budget_cli_refuses_a_bad_num_envs(capsys):
    args = ["budget", "--device", "FakeManilaV2", "--shots", "10", "--steps", "2", "--num-envs", "0"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "num_envs" in err[0]


def test_budget_of_ppo_is_k_times_a2cs_update_plus_the_old_policy_pass(capsys):
    """PPO's update, by hand from A2C's (1 + 2 x 5 circuits per decision for 1 qubit, latent 3): K epochs of
    every step's forward and shifted circuits, plus the old policy's forward circuit per step; its calls are K
    x M minibatch calls and the old pass (one job each at these sizes)."""
    steps, episodes = 4, 8
    common = dict(shots=100, episodes=episodes, steps=steps, qubits=1, layers=1, latent_dim=3, num_envs=4)
    a2c = budget("FakeManilaV2", **common, diff_methods=("parameter-shift",))["rows"][0]
    result = budget(
        "FakeManilaV2", **common, diff_methods=("parameter-shift",), algo="ppo", ppo_epochs=3, ppo_minibatches=2
    )
    ppo = result["rows"][0]
    assert a2c["circuits"] == steps * 11
    assert ppo["circuits"] == 3 * steps * 11 + steps and ppo["a2c_circuits"] == a2c["circuits"]
    assert ppo["fold"] == pytest.approx((3 * 11 + 1) / 11)
    assert ppo["run_calls"] == 2 * (3 * 2 + 1) and ppo["run_jobs"] == ppo["run_calls"]  # 2 updates of 4 episodes
    # the table says so
    args = ["budget", "--device", "FakeManilaV2", "--shots", "100", "--steps", "4", "--qubits", "1", "--latent-dim"]
    assert main([*args, "3", "--num-envs", "4", "--algo", "ppo", "--ppo-epochs", "3", "--ppo-minibatches", "2"]) == 0
    assert "3 epochs x 2 minibatches" in capsys.readouterr().out
