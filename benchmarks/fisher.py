"""Fisher information of one 4-qubit critic over 1000 inputs x 100 weight samples.

qnav's path (``qnav.analysis.fisher_samples``, regression Fisher over all 29 parameters of the
4-qubit, 1-layer, p = 32 critic): per weight sample, the forward circuits and all ``2 x 24`` shifted
circuits of the 1000 inputs go to the backend in ONE engine call (49,000 circuits), plus the
backprop-through-the-analysis-simulator path. The baseline: one PennyLane QNode call per input with
``diff_method="parameter-shift"`` and ``torch.autograd.functional.jacobian`` for ``d<Z_j>/dw``, the
per-sample path. Both are measured on a few weight samples (and the baseline on a few inputs) and
scaled to 1000 x 100; every row is timed in the same run.

    python benchmarks/fisher.py [--inputs 1000] [--weight-samples 100] [--measured-samples 2]
                                [--baseline-inputs 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import pennylane as qml
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import qnav  # noqa: E402
from qnav.analysis import fisher_samples, sample_weights  # noqa: E402

# raised inside qiskit-ibm-runtime's own transpiler plugin, not by qnav; every other warning shows
warnings.filterwarnings("ignore", "Since backends now support running jobs", DeprecationWarning)


def qnav_seconds(critic, x, weights, method):
    critic.backend.stats.reset()
    fisher_samples(critic, x, weights[:1], method=method)  # warm-up (QNode construction)
    critic.backend.stats.reset()
    t = time.perf_counter()
    fisher_samples(critic, x, weights, method=method)
    seconds = (time.perf_counter() - t) / len(weights)
    return seconds, critic.backend.stats.calls / len(weights), critic.backend.stats.circuits / len(weights)


def per_sample_baseline(circuit, x, w, n_measured):
    """Seconds per input: one parameter-shift QNode call and its weight Jacobian per input."""

    def body(angles):
        for g in circuit.gates:
            if g.is_rotation:
                getattr(qml, g.name)(angles[g.angle], wires=g.wires)
            else:
                qml.CZ(wires=g.wires)
        return [qml.expval(qml.Z(j)) for j in range(circuit.n_qubits)]

    qnode = qml.QNode(
        body, qml.device("default.qubit", wires=circuit.n_qubits), interface="torch", diff_method="parameter-shift"
    )

    def one(i):
        def z(weights):
            return torch.stack(qnode(circuit.angles(x[i : i + 1], weights)[0]))

        return torch.autograd.functional.jacobian(z, w)

    one(0)
    t = time.perf_counter()
    for i in range(n_measured):
        one(i)
    return (time.perf_counter() - t) / n_measured


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", type=int, default=1000)
    parser.add_argument("--weight-samples", type=int, default=100)
    parser.add_argument("--measured-samples", type=int, default=2, help="weight samples timed, then scaled")
    parser.add_argument("--baseline-inputs", type=int, default=5, help="inputs timed for the baseline")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    for name in ("inputs", "weight_samples", "measured_samples", "baseline_inputs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(1)

    torch.manual_seed(0)
    circuit = qnav.QIDEP(4, 1, 32)
    critic = qnav.QuantumCritic(circuit, qnav.make_backend("exact"), "parameter-shift")
    x = torch.randn(args.inputs, 32, dtype=torch.float64)
    weights = sample_weights(critic, args.measured_samples, seed=0)
    total = args.weight_samples
    rows = []
    for method in ("parameter-shift", "simulator"):
        per, calls, circuits = qnav_seconds(critic, x, weights, method)
        rows.append(
            {
                "path": f"qnav {method}",
                "seconds": per * total,
                "engine_calls_per_sample": calls,
                "circuits_per_sample": circuits,
            }
        )
    w = weights[0, : circuit.num_weights].reshape(circuit.weight_shape).clone().requires_grad_()
    per_input = per_sample_baseline(circuit, x, w, args.baseline_inputs)
    baseline = per_input * args.inputs * total
    rows.append(
        {
            "path": "per-sample QNode, parameter-shift (scaled)",
            "seconds": baseline,
            "engine_calls_per_sample": args.inputs,
            "circuits_per_sample": None,
        }
    )
    for r in rows:
        r["speedup_vs_baseline"] = baseline / r["seconds"]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"Fisher of a 4-qubit 1-layer critic (d = 29): {args.inputs} inputs x {total} weight samples "
        f"(qnav timed on {args.measured_samples} samples, baseline on {args.baseline_inputs} inputs, scaled)"
    )
    for r in rows:
        print(
            f"{r['path']:<46} {r['seconds']:>10.1f} s  {r['speedup_vs_baseline']:>8.1f}x  "
            f"engine calls per weight sample: {r['engine_calls_per_sample']:g}"
        )


if __name__ == "__main__":
    main()
