"""One episode's critic update on the Qiskit Aer engine, against the authors' path and Aer's own floor.

The update: 500 inputs of size 6 through the reduced circuit (2 qubits,
1 layer), forward plus qnav's parameter-shift over all 10 gate angles:
500 * (1 + 2 * 10) = 10,500 circuits in one Aer call.

- baseline: the authors' path, one pennylane-qiskit ``qiskit.aer`` QNode call
  per input (noise model as in their code, 1000 shots, PennyLane's own
  parameter-shift), forward plus backward, measured on a few inputs and scaled.
- floor: the bare ``AerSimulator.run`` that the update makes, with its bindings
  built beforehand: what the update would cost without any qnav overhead.

    python benchmarks/aer_rows.py [--inputs 500] [--repeats 3] [--baseline-inputs 4] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from common import critic_batch, median_time  # noqa: E402

import qnav  # noqa: E402
from qnav.gradients import shifted_batch  # noqa: E402

# raised inside qiskit-ibm-runtime's own transpiler plugin, not by qnav; every other warning shows
warnings.filterwarnings("ignore", "Since backends now support running jobs", DeprecationWarning)

BASELINE = "authors' per-step qiskit.aer"
# (label, make_backend kwargs); the last row is Aer sampling every shot itself.
SETTINGS = [
    ("exact", dict(name="exact")),
    ("shots=1000", dict(name="shots", shots=1000)),
    ("depolarizing", dict(name="depolarizing")),
    ("depolarizing+shots=1000", dict(name="depolarizing", shots=1000)),
    ("depolarizing+gate-error+shots=1000", dict(name="depolarizing", gate_error=0.01, shots=1000)),
    ("device FakeManilaV2+shots=1000", dict(name="device", device="FakeManilaV2", shots=1000)),
    ("depolarizing+shots=1000, sampling=aer", dict(name="depolarizing", shots=1000, sampling="aer")),
]


def qnav_update(kwargs, circuit, n_inputs, repeats) -> tuple[float, qnav.Backend]:
    backend = qnav.make_backend(engine="aer", seed=0, **kwargs)
    x, w = critic_batch(circuit, n_inputs)

    def step():
        x.grad = w.grad = None
        backend.expvals(circuit, x, w, "parameter-shift").sum().backward()

    return median_time(step, repeats), backend


def aer_floor(backend, circuit, n_inputs, repeats) -> float:
    """The update's one Aer call alone: same circuit, options and 10,500 bindings, built beforehand."""
    engine = backend.engine
    x, w = critic_batch(circuit, n_inputs)
    angles = circuit.angles(x, w).detach().double()
    rows = torch.cat([angles, shifted_batch(angles, torch.arange(circuit.num_angles)).flatten(0, 1)])
    qc, kwargs = engine.aer_call(circuit, rows.numpy(), backend.shots, seed=0)
    return median_time(lambda: engine.simulator.run(qc, **kwargs).result(), repeats)


def authors_step_seconds(circuit, n_measured=4, shots=1000) -> float:
    """Seconds per input of the authors' path: a pennylane-qiskit ``qiskit.aer`` device with
    their noise model and one parameter-shift QNode call (forward + backward) per input."""
    import pennylane as qml
    from qiskit_aer.noise import NoiseModel, depolarizing_error

    noise = NoiseModel()
    # As in their code: one-qubit error on u1/u2/u3 (never applied to rx/ry/rz,
    # docs/conventions.md#2-noise-and-hardware-realism).
    noise.add_all_qubit_quantum_error(depolarizing_error(0.001, 1), ["u1", "u2", "u3"])
    noise.add_all_qubit_quantum_error(depolarizing_error(0.01, 2), ["cx"])
    dev = qml.device("qiskit.aer", wires=circuit.n_qubits, noise_model=noise, shots=shots)

    @qml.qnode(dev, interface="torch", diff_method="parameter-shift")
    def qnode(x, w):
        a = circuit.angles(x[None], w)[0]
        for g in circuit.gates:
            if g.is_rotation:
                getattr(qml, g.name)(a[g.angle], wires=g.wires)
            else:
                qml.CZ(wires=g.wires)
        return [qml.expval(qml.Z(j)) for j in range(circuit.n_qubits)]

    x, w = critic_batch(circuit, n_measured)

    def run():
        for i in range(n_measured):
            torch.stack(list(qnode(x[i], w))).sum().backward()

    return median_time(run, 1) / n_measured


def aer_rows(n_inputs: int = 500, repeats: int = 3, baseline_inputs: int = 4) -> list[dict]:
    circuit = qnav.QIDEP(2, 1, 6)
    try:
        baseline = authors_step_seconds(circuit, baseline_inputs) * n_inputs
    except ImportError:  # pennylane-qiskit not installed
        baseline = None
    rows = []
    for label, kwargs in SETTINGS:
        seconds, backend = qnav_update(kwargs, circuit, n_inputs, repeats)
        floor = aer_floor(backend, circuit, n_inputs, repeats)
        rows.append(
            {
                "engine": "aer",
                "backend": label,
                "diff_method": "parameter-shift",
                "seconds": seconds,
                "baseline": BASELINE,
                "baseline_seconds": baseline,
                "speedup": baseline / seconds if baseline else None,
                "floor_seconds": floor,
                "over_floor": seconds / floor,
            }
        )
    return rows


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline-inputs", type=int, default=4, help="inputs measured for the authors' path")
    parser.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # like a training worker; Aer keeps its own threads
    rows = aer_rows(args.inputs, args.repeats, args.baseline_inputs)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"Aer critic update: {args.inputs} inputs, 2 qubits, 1 layer, parameter-shift over 10 angles; "
        f"median of {args.repeats}"
    )
    print(f"{'backend':<40} {'qnav s':>7} {'floor s':>8} {'x floor':>8} {'baseline s':>10} {'speed-up':>9}")
    for r in rows:
        print(
            f"{r['backend']:<40} {r['seconds']:>7.2f} {_fmt(r['floor_seconds'], '>8.2f')} "
            f"{_fmt(r['over_floor'], '>8.2f')} {_fmt(r['baseline_seconds'], '>10.1f')} {_fmt(r['speedup'], '>9.0f')}"
        )
    print(f"baseline: {BASELINE} (1000 shots, noise model on u1/u2/u3 + cx as in the authors' code)")


if __name__ == "__main__":
    main()
