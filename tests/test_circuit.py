import math

import numpy as np
import pytest
import reference_sim
import torch

import qnav

PAPER_TABLE = [(4, 1, 29), (4, 2, 53), (4, 3, 77), (6, 1, 31), (6, 2, 55), (6, 3, 79)]


def test_reduced_circuit_layout():
    c = qnav.QIDEP(2, 1, 6)
    assert (c.num_sublayers, c.weight_shape, c.num_weights, c.num_angles) == (1, (1, 1, 2, 2), 4, 10)
    listing = [(g.name, g.wires, g.source) for g in c.gates]
    assert listing == [
        ("RX", (0,), ("input", 0)),
        ("RY", (0,), ("input", 1)),
        ("RZ", (0,), ("input", 2)),
        ("RX", (1,), ("input", 3)),
        ("RY", (1,), ("input", 4)),
        ("RZ", (1,), ("input", 5)),
        ("RY", (0,), ("weight", 0)),
        ("RY", (1,), ("weight", 2)),
        ("RZ", (0,), ("weight", 1)),
        ("RZ", (1,), ("weight", 3)),
        ("CZ", (0, 1), None),  # one CZ for n = 2, not the authors' cancelling pair
    ]


@pytest.mark.parametrize(
    "n, expected", [(1, []), (2, [(0, 1)]), (3, [(0, 1), (1, 2), (2, 0)]), (4, [(0, 1), (1, 2), (2, 3), (3, 0)])]
)
def test_entangler(n, expected):
    c = qnav.QIDEP(n, 1, 3 * n)
    assert [g.wires for g in c.gates if g.name == "CZ"] == expected


def test_two_qubit_circuit_entangles():
    # Qubit 1 gets RY(pi/2): |+>. The CZ turns it into |-> iff qubit 0 is |1> (RX(pi)).
    # Layer 2 re-uploads RY(pi/2), mapping |+> -> |1> and |-> -> |0>: <Z_1> = -1 vs +1.
    # Without the CZ (or with the authors' cancelling pair) both would read -1.
    c = qnav.QIDEP(2, 2, 6, input_scaling=None)
    b = qnav.make_backend("exact")
    w = torch.zeros(c.weight_shape, dtype=torch.float64)
    x0 = torch.tensor([[0, 0, 0, 0, math.pi / 2, 0]], dtype=torch.float64)
    x1 = torch.tensor([[math.pi, 0, 0, 0, math.pi / 2, 0]], dtype=torch.float64)
    z = [b.expvals(c, x, w, "backprop")[0, 1].item() for x in (x0, x1)]
    assert z == pytest.approx([-1.0, 1.0], abs=1e-12)


def test_padding_and_reuploading():
    c = qnav.QIDEP(2, 2, 7)  # k = 2, padded to 12, two layers re-upload the same inputs
    assert c.num_sublayers == 2 and c.padded_dim == 12 and c.weight_shape == (2, 2, 2, 2)
    x = torch.randn(3, 7, dtype=torch.float64)
    w = torch.randn(c.weight_shape, dtype=torch.float64)
    a = c.angles(x, w).numpy()
    for row in range(3):
        np.testing.assert_allclose(a[row], reference_sim.angles(c, x[row].numpy(), w.numpy()), atol=0)
    pads = [g.angle for g in c.rotations if g.source[0] == "pad"]
    assert len(pads) == 2 * 5 and np.all(a[:, pads] == 0)


def test_input_scaling_switch():
    x = torch.tensor([[0.5, 2.0, -3.0]], dtype=torch.float64)
    w = torch.zeros(1, 1, 1, 2, dtype=torch.float64)
    atan = qnav.QIDEP(1, 1, 3).angles(x, w)[0, :3]
    raw = qnav.QIDEP(1, 1, 3, input_scaling=None).angles(x, w)[0, :3]
    assert torch.allclose(atan, torch.atan(x[0])) and torch.equal(raw, x[0])


@pytest.mark.parametrize("n, layers, expected", PAPER_TABLE)
def test_paper_parameter_counts(n, layers, expected):
    critic = qnav.QuantumCritic(qnav.QIDEP(n, layers, 32), qnav.make_backend("exact"), "backprop")
    assert qnav.num_parameters(critic) == expected


def test_classical_critic_count():
    assert qnav.num_parameters(qnav.ClassicalCritic(32)) == 2305


def test_reduced_critic_count():
    assert qnav.num_parameters(qnav.QuantumCritic(qnav.QIDEP(2, 1, 6), qnav.make_backend("exact"))) == 4 + 3


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_qubits=0, n_layers=1, input_dim=6), "^n_qubits must be >= 1, got 0$"),
        (dict(n_qubits=2, n_layers=0, input_dim=6), "^n_layers must be >= 1, got 0$"),
        (dict(n_qubits=2, n_layers=1, input_dim=0), "^input_dim must be >= 1, got 0$"),
        (dict(n_qubits=2, n_layers=1, input_dim=6, input_scaling="tanh"), "^input_scaling must be one of .*'tanh'$"),
    ],
)
def test_invalid_sizes(kwargs, message):
    """The error names the setting exactly as the caller spelled it, and what is accepted."""
    with pytest.raises(ValueError, match=message):
        qnav.QIDEP(**kwargs)


def test_non_integer_size_is_type_error():
    with pytest.raises(TypeError, match="^n_qubits must be an int >= 1, got 2.0$"):
        qnav.QIDEP(2.0, 1, 6)


def test_bad_input_shapes():
    c = qnav.QIDEP(2, 1, 6)
    b = qnav.make_backend("exact")
    w = torch.zeros(c.weight_shape)
    with pytest.raises(ValueError, match=r"\[B, 6\]"):
        b.expvals(c, torch.zeros(4, 5), w)
    with pytest.raises(ValueError, match="w must have shape"):
        b.expvals(c, torch.zeros(4, 6), torch.zeros(2, 2))
    with pytest.raises(TypeError, match="torch tensors"):
        b.expvals(c, np.zeros((4, 6)), w)
