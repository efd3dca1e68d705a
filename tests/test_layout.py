"""``layout="best"``: the connected qubits with the lowest expected error of the critic's ISA circuit,
on snapshots whose calibrations are edited so that the best placement is known."""

import math

import pytest

pytest.importorskip("qiskit_aer")
pytest.importorskip("qiskit_ibm_runtime")

import qnav  # noqa: E402
from qnav.backends.layout import best_layout, check_layout, expected_error, qubit_paths  # noqa: E402
from qnav.backends.snapshot import load_snapshot  # noqa: E402
from qnav.backends.transpiled import transpile_to  # noqa: E402

BAD_2Q, GOOD_2Q, BAD_1Q, GOOD_1Q, BAD_RO, GOOD_RO = 0.08, 0.002, 0.01, 1e-4, 0.1, 0.005


def edited_manila(good: set):
    """FakeManilaV2 with uniform bad calibrations except on the qubits ``good`` (and the couplers
    between them): target errors and the properties' readout flips both edited."""
    from qiskit.transpiler import InstructionProperties

    snap = load_snapshot("FakeManilaV2")
    target = snap.target
    for name in ("sx", "x", "id", "cx", "measure"):
        for qargs, props in list(target[name].items()):
            inside = set(qargs) <= good
            if name == "cx":
                error = GOOD_2Q if inside else BAD_2Q
            elif name == "measure":
                error = GOOD_RO if inside else BAD_RO
            else:
                error = GOOD_1Q if inside else BAD_1Q
            target.update_instruction_properties(name, qargs, InstructionProperties(props.duration, error))
    properties = snap.properties()
    for q, nduvs in enumerate(properties.qubits):
        for item in nduvs:
            if item.name in ("prob_meas0_prep1", "prob_meas1_prep0", "readout_error"):
                item.value = GOOD_RO if q in good else BAD_RO
    snap.properties = lambda refresh=False: properties  # the edited record, as device_readout reads it
    return snap


@pytest.mark.parametrize("good", [{3, 4}, {1, 2}])
def test_best_picks_the_pair_whose_calibrations_are_best(good):
    snap = edited_manila(good)
    c = qnav.QIDEP(2, 1, 6)
    pick = best_layout(c, snap)
    assert set(pick["initial"]) == good and set(pick["qubits"]) == good
    assert pick["candidates"] == 8  # FakeManilaV2 is a line of 5: 4 couplers, each way round
    # the expected error by hand: every gate of the ISA circuit at its edited error, and two readouts
    isa, _, qubits = transpile_to(c, snap, initial_layout=pick["initial"])
    ops = isa.count_ops()
    assert set(ops) <= {"rz", "sx", "x", "cx"}
    success = (1 - GOOD_2Q) ** ops.get("cx", 0) * (1 - GOOD_1Q) ** (ops.get("sx", 0) + ops.get("x", 0))
    success *= (1 - GOOD_RO) ** 2
    assert pick["expected_error"] == pytest.approx(1 - success, rel=1e-12)
    assert pick["default"]["expected_error"] > pick["expected_error"] + 0.05


def test_best_four_qubit_ring_avoids_the_bad_qubit():
    # qubit 0 is bad, the others good: the 4-qubit ring must sit on 1-4 (the only path avoiding 0)
    snap = edited_manila({1, 2, 3, 4})
    pick = best_layout(qnav.QIDEP(4, 1, 12), snap)
    assert sorted(pick["initial"]) == [1, 2, 3, 4] and sorted(pick["qubits"]) == [1, 2, 3, 4]
    assert pick["expected_error"] < pick["default"]["expected_error"]


def test_expected_error_of_the_unedited_snapshot_and_the_search_space():
    snap = load_snapshot("FakeManilaV2")
    c = qnav.QIDEP(2, 1, 6)
    pick = best_layout(c, snap)
    # never worse than default (default is among the exactly scored candidates)
    assert pick["expected_error"] <= pick["default"]["expected_error"]
    isa, _, qubits = transpile_to(c, snap)
    assert expected_error(isa, qubits, snap) == pytest.approx(pick["default"]["expected_error"], rel=1e-12)
    # the readout alone bounds it from below
    props = snap.properties()
    ro = [
        (props.qubit_property(q, "prob_meas0_prep1")[0] + props.qubit_property(q, "prob_meas1_prep0")[0]) / 2
        for q in qubits
    ]
    assert expected_error(isa, qubits, snap) > 1 - math.prod(1 - r for r in ro)
    assert sorted(qubit_paths(snap, 3)) == [(0, 1, 2), (1, 2, 3), (2, 1, 0), (2, 3, 4), (3, 2, 1), (4, 3, 2)]
    with pytest.raises(ValueError, match="layout must be one of default, best, got 'worst'"):
        check_layout("worst")
