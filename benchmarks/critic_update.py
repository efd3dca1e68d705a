"""One episode's critic update, qnav's batched paths against the per-step baseline.

The update: forward plus backward for 500 inputs of size 6 through the
reduced circuit (2 qubits, 1 layer), gradients to inputs and weights.
The baseline, on the same settings, is what the authors could do: one
PennyLane QNode call per input with ``diff_method="parameter-shift"``
(it refuses broadcast inputs that need gradients). It is measured on a few
inputs and scaled to the batch size.

Hardware-noise rows (thermal relaxation, readout error, ``device``) run on both
engines and print the PennyLane row's ratio to the Aer row. Noisy PennyLane rows run
on the engine's torch density-matrix path (``qnav.backends.density``, the default)
and are also timed on ``default.mixed`` in the same run (for the depolarizing +
gate-error + shots row both with each wire's rotations merged into one
``QubitUnitary`` and with one operation per rotation).
The runtime engine in local testing mode (``benchmarks/runtime_local.py``) runs beside
the Aer device engine on ``--runtime-inputs`` inputs (25: the local path costs tens of ms per
circuit), ratio printed.

    python benchmarks/critic_update.py [--inputs 500] [--baseline-inputs 10] [--repeats 3] [--runtime-inputs 25]
        [--no-aer] [--no-frugal] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pennylane as qml
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import critic_batch, median_time, timed_update  # noqa: E402

import qnav  # noqa: E402
from qnav.backends import Backend  # noqa: E402
from qnav.backends.pennylane import PennyLaneEngine  # noqa: E402
from qnav.noise import Depolarizing  # noqa: E402

# raised inside qiskit-ibm-runtime's own transpiler plugin, not by qnav; every other warning shows
warnings.filterwarnings("ignore", "Since backends now support running jobs", DeprecationWarning)

# (label, make_backend kwargs, target seconds, target speed-up over the per-step baseline)
SETTINGS = [
    ("exact", dict(name="exact"), 0.1, 100),
    ("shots=1000", dict(name="shots", shots=1000), 0.5, 50),
    ("depolarizing", dict(name="depolarizing"), 0.5, None),
    ("gate-error", dict(name="gate-error"), 0.5, None),
    ("depolarizing+gate-error+shots=1000", dict(name="depolarizing", gate_error=0.01, shots=1000), 0.05, 50),
]
# (label, make_backend kwargs): on both engines; targets: parameter-shift <= 0.3 s, device backprop <= 0.1 s.
# T1 = T2 = 100 us is of the order of FakeManilaV2's qubits (T1 125-180 us, T2 25-100 us).
NOISE_SETTINGS = [
    ("thermal t1=t2=100us", dict(name="exact", t1=1e-4, t2=1e-4)),
    ("readout 0.01", dict(name="exact", readout_error=0.01)),
    ("device FakeManilaV2", dict(name="device")),
    ("device FakeManilaV2 gate,readout", dict(name="device", device_noise=("gate", "readout"))),
]
NOISE_TARGETS = {"parameter-shift": 0.3, "backprop": None}
DEVICE_BACKPROP_TARGET = 0.1


def qnav_update(backend_kwargs, method, circuit, n_inputs, repeats, backend=None):
    return timed_update(backend or qnav.make_backend(**backend_kwargs, seed=0), method, circuit, n_inputs, repeats)


def per_step_baseline(backend_kwargs, circuit, n_inputs, n_measured, repeats):
    """One QNode call per input, PennyLane's own parameter-shift; scaled to ``n_inputs``."""
    name = backend_kwargs["name"]
    dep = Depolarizing() if name == "depolarizing" else None
    shots = backend_kwargs.get("shots")
    eps = backend_kwargs.get("gate_error", 0.01 if name == "gate-error" else None)
    rng = np.random.default_rng(0)
    kraus = Depolarizing.kraus(dep.p2, 2) if dep else None
    ansatz = circuit.angle_mask("ansatz").numpy()

    def body(angles):
        for g in circuit.gates:
            if g.is_rotation:
                getattr(qml, g.name)(angles[g.angle], wires=g.wires)
            else:
                qml.CZ(wires=g.wires)
            if dep is not None:
                if len(g.wires) == 1:
                    qml.DepolarizingChannel(3 * dep.p1 / 4, wires=g.wires[0])
                else:
                    qml.QubitChannel(kraus, wires=g.wires)
        return [qml.expval(qml.Z(j)) for j in range(circuit.n_qubits)]

    dev = qml.device("default.mixed" if dep else "default.qubit", wires=circuit.n_qubits)
    qnode = qml.QNode(
        body, dev, interface="torch", diff_method="parameter-shift", **({"shots": shots} if shots else {})
    )
    x, w = critic_batch(circuit, n_measured)

    def run():
        for i in range(n_measured):
            angles = circuit.angles(x[i : i + 1], w)[0]
            if eps:
                # as the authors did: the over-rotation is drawn per step for the trainable gates
                delta = torch.from_numpy(rng.random(angles.shape[0]) * ansatz).to(angles.dtype)
                angles = angles * (1 + eps * delta)
            torch.stack(qnode(angles)).sum().backward()

    return median_time(run, repeats) * n_inputs / n_measured


def noise_rows(circuit, n_inputs, repeats, aer=True) -> list[dict]:
    """Thermal relaxation, readout error and device rows on PennyLane (every valid method) and Aer."""
    rows = []
    for label, kwargs in NOISE_SETTINGS:
        aer_seconds = None
        if aer:
            aer_seconds, _ = qnav_update({**kwargs, "engine": "aer"}, "parameter-shift", circuit, n_inputs, repeats)
            rows.append({"engine": "aer", "backend": label, "diff_method": "parameter-shift", "seconds": aer_seconds})
        for method in qnav.make_backend(**kwargs).diff_methods:
            if method in ("spsa", "finite-diff"):
                continue  # beside parameter-shift in frugal_rows
            seconds, circuits = qnav_update(kwargs, method, circuit, n_inputs, repeats)
            target = NOISE_TARGETS.get(method)
            if method == "backprop" and kwargs["name"] == "device":
                target = DEVICE_BACKPROP_TARGET
            row = {
                "engine": "pennylane",
                "backend": label,
                "diff_method": method,
                "seconds": seconds,
                "circuits": circuits,
                "target_seconds": target,
                "vs_aer": seconds / aer_seconds if aer_seconds else None,
            }
            if qnav.make_backend(**kwargs).noisy:
                # the same update on default.mixed (the engine's option mixed="default.mixed")
                mixed, _ = qnav_update({**kwargs, "mixed": "default.mixed"}, method, circuit, n_inputs, repeats)
                row["note"] = f"default.mixed {mixed:.3f} s, {mixed / seconds:.1f}x the torch path"
            rows.append(row)
    return rows


def density_rows(rows, circuit, n_inputs, repeats) -> list[dict]:
    """The torch density-matrix path (the default on noise) beside default.mixed, same settings, same run:
    default.mixed with each wire's rotations merged into one QubitUnitary (its previous default) and with
    one operation per rotation."""
    label, kwargs, _, _ = SETTINGS[-1]
    fast = next(r for r in rows if r["backend"] == label and r["diff_method"] == "parameter-shift")
    out = []
    for name, merge in (("default.mixed, merged QubitUnitary", True), ("default.mixed, one op per rotation", False)):
        ref = qnav.make_backend(**kwargs, seed=0, mixed="default.mixed")
        backend = Backend(
            ref.name,
            PennyLaneEngine(ref.engine.noise, merge_rotations=merge, mixed="default.mixed"),
            shots=ref.shots,
            seed=0,
        )
        seconds, circuits = qnav_update(kwargs, "parameter-shift", circuit, n_inputs, repeats, backend)
        out.append(
            {
                "engine": "pennylane",
                "backend": f"{label} ({name})",
                "diff_method": "parameter-shift",
                "seconds": seconds,
                "circuits": circuits,
                "note": f"torch density path {seconds / fast['seconds']:.1f}x faster",
            }
        )
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", type=int, default=500)
    parser.add_argument("--baseline-inputs", type=int, default=10, help="inputs measured for the per-step baseline")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    parser.add_argument("--no-aer", action="store_true", help="skip the Qiskit Aer rows")
    parser.add_argument("--no-frugal", action="store_true", help="skip the SPSA, finite-diff and mitigation rows")
    parser.add_argument(
        "--runtime-inputs",
        type=int,
        default=25,
        help="inputs of the runtime local-testing-mode row and its Aer device row (0: skip; about 20 ms per circuit)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # like a training worker; keeps numbers comparable across machines

    circuit = qnav.QIDEP(2, 1, 6)
    rows = []
    for label, kwargs, target_s, target_x in SETTINGS:
        backend = qnav.make_backend(**kwargs)
        baseline = per_step_baseline(kwargs, circuit, args.inputs, args.baseline_inputs, 1)
        for method in backend.diff_methods:
            if method in ("spsa", "finite-diff"):
                continue  # beside parameter-shift in frugal_rows below
            seconds, circuits = qnav_update(kwargs, method, circuit, args.inputs, args.repeats)
            target = target_s if method == "parameter-shift" else None
            rows.append(
                {
                    "engine": "pennylane",
                    "backend": label,
                    "diff_method": method,
                    "seconds": seconds,
                    "circuits": circuits,
                    "baseline": "per-step QNode, parameter-shift",
                    "baseline_seconds": baseline,
                    "speedup": baseline / seconds,
                    "target_seconds": target,
                    "target_speedup": target_x if method == "parameter-shift" else None,
                }
            )
    rows += density_rows(rows, circuit, args.inputs, args.repeats)
    rows += noise_rows(circuit, args.inputs, args.repeats, aer=not args.no_aer)
    if not args.no_aer:
        try:
            from aer_rows import aer_rows
        except ImportError as err:
            print(f"(Aer rows skipped: {err})", file=sys.stderr)
        else:
            rows += aer_rows(args.inputs, args.repeats)

    if not args.no_aer and args.runtime_inputs > 0:
        # the runtime engine (SamplerV2, local testing mode) beside the Aer device engine, same update
        # (benchmarks/runtime_local.py; fewer inputs: the local path costs tens of ms per circuit)
        from runtime_local import runtime_rows

        aer, local = runtime_rows(args.runtime_inputs)
        for r in (aer, local):
            r["backend"] += f", {args.runtime_inputs} inputs"
            r["diff_method"] = "parameter-shift"
        local["engine"] = "runtime"
        local["note"] = f"{local['over_aer']:.1f}x the Aer device row (local testing mode)"
        rows += [aer, local]

    frugal = []
    if not args.no_frugal:
        from frugal_rows import frugal_rows, print_rows

        frugal = frugal_rows(args.inputs, args.repeats, aer=not args.no_aer)
    if args.json:
        print(json.dumps(rows + frugal, indent=2))
        return
    print(f"critic update: {args.inputs} inputs, 2 qubits, 1 layer, 6 inputs; median of {args.repeats}")
    head = f"{'engine':<9} {'backend':<36} {'method':<16} {'qnav s':>8} {'baseline s':>10} {'speed-up':>9}  target"
    print(head)
    print("-" * len(head))
    for r in rows:
        base = r.get("baseline_seconds")
        goals = []
        if r.get("target_seconds"):
            goals.append(f"<{r['target_seconds']} s {'ok' if r['seconds'] < r['target_seconds'] else 'MISSED'}")
        if r.get("target_speedup"):
            goals.append(f">={r['target_speedup']}x {'ok' if r['speedup'] >= r['target_speedup'] else 'MISSED'}")
        if r.get("over_floor") is not None:
            goals.append(f"{r['over_floor']:.2f}x Aer floor")
        if r.get("vs_aer") is not None:
            goals.append(f"{r['vs_aer']:.2f}x the Aer row")
        if r.get("note"):
            goals.append(r["note"])
        print(
            f"{r['engine']:<9} {r['backend']:<36} {r['diff_method']:<16} {r['seconds']:>8.3f} "
            f"{'-' if base is None else format(base, '10.2f'):>10} "
            f"{'' if base is None else format(r['speedup'], '8.0f') + 'x':>9}  {', '.join(goals)}"
        )

    if frugal:
        print("\ngradient estimators and error mitigation, each beside its baseline (benchmarks/frugal_rows.py):")
        print_rows(frugal)


if __name__ == "__main__":
    main()
