"""qnav's ``device`` noise against IBM's own simulation of each fake device.

For every device snapshot named (by default the four small ones, FakeManilaV2, FakeLimaV2,
FakeBelemV2, FakeQuitoV2, and the 133-qubit FakeTorino) and two critics (the reduced one: 2 qubits,
1 layer, 6 inputs; a 4-qubit one: 4 qubits, 1 layer, 12 inputs), on qnav's layout:

1. **Statistical check.** ``inputs`` random angle rows (every gate angle uniform in [0, 2 pi)), run
   by qiskit-ibm-runtime's local testing mode, ``SamplerV2(mode=FakeXxx())`` (qnav's ``runtime``
   engine: the same ISA circuit), at ``shots`` shots, against qnav's exact ``<Z_j>`` on the PennyLane
   and the Aer engine. ``z = (runtime - exact) / sqrt((1 - exact^2) / shots)``, one per value; the
   check asks every ``|z| <= 4.5`` and the mean z within +-0.5. The "before" columns use the model
   qnav had until issue 33: the same gate and thermal parts (they agree with the runtime's to 1e-15)
   and the target's symmetric readout, ``<Z> -> (1 - 2 e) <Z>`` with ``e`` the target's ``measure``
   error (the mean of the two flips), computed here from qnav's readout-free values.
2. **Exact check.** The same rows on Aer's density-matrix simulator with the fake backend's own noise
   model (``FakeBackendV2._get_noise_model_from_backend_v2()``, what the local testing mode runs),
   its readout matrices applied to the exact probabilities, against qnav's exact values on both
   engines: the largest absolute difference, with the model as built ("aer residual") and with each
   of its gate errors given to Aer as one Kraus map ("kraus residual"). The two differ because Aer
   drops the terms of an error's mixture whose probability is below about 1e-10 (measured: on
   FakeManilaV2's ``cx(0, 1)`` error, 144 terms, the smallest 8.9e-11, Aer's density matrix after one
   gate is 3.3e-10 off the exact superoperator, 6e-16 with the Kraus form); qnav's PennyLane engine
   applies the exact channel, its Aer engine Aer's; each is checked against the reference that
   represents the channels as it does.

Output (``--out``, default ``studies/results/device_check``): ``zscores.csv`` (one row per value),
``exact.csv`` (one row per device, critic and engine) and ``summary.md``.

    python studies/device_check.py [--devices FakeManilaV2,...] [--inputs 20] [--shots 20000] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

DEVICES = ("FakeManilaV2", "FakeLimaV2", "FakeBelemV2", "FakeQuitoV2", "FakeTorino")
CRITICS = {"reduced (2q 1L 6)": (2, 1, 6), "4-qubit (4q 1L 12)": (4, 1, 12)}
ENGINES = ("pennylane", "aer")
Z_LIMIT, MEAN_LIMIT = 4.5, 0.5


def random_angles(circuit, inputs: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(inputs, circuit.num_angles, generator=gen, dtype=torch.float64) * 2 * math.pi


def exact_values(backend, circuit, angles) -> np.ndarray:
    return backend.engine.run(circuit, angles, shots=None, rng=None, diff_method=None).numpy()


def runtime_noise_model(device: str):
    """The noise model qiskit-ibm-runtime's local testing mode runs ``device`` with."""
    from qnav.backends.snapshot import load_snapshot

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module="qiskit_aer.noise.device.models")
        return load_snapshot(device)._get_noise_model_from_backend_v2()


def as_kraus(model):
    """``model`` with each gate error as one Kraus map (Aer then applies it without dropping small terms)."""
    from qiskit.quantum_info import Kraus
    from qiskit_aer.noise import NoiseModel, QuantumError, ReadoutError

    out = NoiseModel(basis_gates=model.basis_gates)
    for name, errors in model._local_quantum_errors.items():  # no public iterator over a model's errors
        for qubits, error in errors.items():
            out.add_quantum_error(QuantumError(Kraus(error)), name, list(qubits))
    for err in model.to_dict()["errors"]:
        if err["type"] == "roerror":
            for q in err["gate_qubits"]:
                out.add_readout_error(ReadoutError(err["probabilities"]), list(q))
    return out


def runtime_reference(device: str, circuit, angles, model) -> np.ndarray:
    """``<Z_j>`` of the ISA circuit on Aer's density matrix with noise model ``model``, its readout
    matrices applied to the exact probabilities."""
    from qiskit_aer import AerSimulator

    from qnav.backends.snapshot import load_snapshot
    from qnav.backends.transpiled import transpile_to

    isa, params, qubits = transpile_to(circuit, load_snapshot(device))
    qc = isa.copy()
    qc.save_probabilities(qubits)
    sim = AerSimulator(method="density_matrix", noise_model=model)
    binds = [{p: angles[:, i].numpy() for i, p in enumerate(params)}]
    result = sim.run(qc, parameter_binds=binds, shots=1, max_parallel_threads=1).result()
    n = circuit.n_qubits
    probs = np.array([r.data.probabilities for r in result.results])  # little-endian: bit j = wire j
    readout = {}
    for err in model.to_dict()["errors"]:
        if err["type"] == "roerror":
            for q in err["gate_qubits"]:
                readout[q[0]] = np.asarray(err["probabilities"], dtype=np.float64)
    probs = probs.reshape((-1,) + (2,) * n)  # axes: row, bit n-1, ..., bit 0
    for j, q in enumerate(qubits):
        m = readout.get(q, np.eye(2))
        probs = np.moveaxis(np.tensordot(probs, m, axes=([n - j], [0])), -1, n - j)
    signs = 1.0 - 2.0 * ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1)
    return probs.reshape(-1, 2**n) @ signs


def before_values(device: str, circuit, angles) -> np.ndarray:
    """qnav's values until issue 33: readout-free device values, then the target's symmetric flips."""
    import qnav

    b = qnav.make_backend("device", engine="aer", device=device, device_noise=("gate", "thermal"))
    z = exact_values(b, circuit, angles)
    target = b.engine.snapshot.target
    e = np.array([target["measure"][(q,)].error for q in b.engine.layout(circuit)])
    return z * (1 - 2 * e)


def z_scores(estimate, truth, shots: int) -> np.ndarray:
    return (estimate - truth) / np.sqrt(np.clip(1 - truth**2, 1e-12, None) / shots)


def check(devices, inputs: int, shots: int, seed: int, out: Path) -> bool:
    import qnav

    zrows, erows, ok = [], [], True
    for d, device in enumerate(devices):
        model = runtime_noise_model(device)
        kraus = as_kraus(model)
        for k, (label, size) in enumerate(CRITICS.items()):
            circuit = qnav.QIDEP(*size)
            angles = random_angles(circuit, inputs, seed + 100 * d + k)
            t0 = time.perf_counter()
            runtime = qnav.make_backend("device", engine="runtime", device=device, shots=shots, seed=seed)
            rng = np.random.default_rng(seed + 100 * d + k)
            measured = runtime.engine.run(circuit, angles, shots=shots, rng=rng, diff_method=None).numpy()
            layout = runtime.engine.layout(circuit)
            reference = runtime_reference(device, circuit, angles, model)
            reference_kraus = runtime_reference(device, circuit, angles, kraus)
            before = before_values(device, circuit, angles)
            for engine in ENGINES:
                values = exact_values(qnav.make_backend("device", engine=engine, device=device), circuit, angles)
                z_new, z_old = z_scores(measured, values, shots), z_scores(measured, before, shots)
                residual = float(np.abs(values - reference).max())
                residual_kraus = float(np.abs(values - reference_kraus).max())
                passed = np.abs(z_new).max() <= Z_LIMIT and abs(z_new.mean()) <= MEAN_LIMIT
                # each engine against the reference that represents the channels as it does
                passed = bool(passed and (residual if engine == "aer" else residual_kraus) <= 1e-9)
                ok &= passed
                erows.append(
                    {
                        "device": device,
                        "critic": label,
                        "engine": engine,
                        "layout": " ".join(map(str, layout)),
                        "values": z_new.size,
                        "max_abs_z": round(float(np.abs(z_new).max()), 3),
                        "mean_z": round(float(z_new.mean()), 3),
                        "max_abs_z_before": round(float(np.abs(z_old).max()), 3),
                        "mean_z_before": round(float(z_old.mean()), 3),
                        "aer_residual": f"{residual:.2e}",
                        "kraus_residual": f"{residual_kraus:.2e}",
                        "passed": passed,
                    }
                )
                for (row, wire), z in np.ndenumerate(z_new):
                    zrows.append(
                        {
                            "device": device,
                            "critic": label,
                            "engine": engine,
                            "row": row,
                            "wire": wire,
                            "exact": f"{values[row, wire]:.12f}",
                            "runtime": f"{measured[row, wire]:.6f}",
                            "z": round(float(z), 4),
                            "z_before": round(float(z_old[row, wire]), 4),
                        }
                    )
            print(f"{device} {label}: {time.perf_counter() - t0:.1f} s", erows[-2:], file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    for name, rows in (("zscores.csv", zrows), ("exact.csv", erows)):
        with open(out / name, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    write_summary(erows, inputs, shots, seed, out / "summary.md", ok)
    return ok


def write_summary(rows, inputs: int, shots: int, seed: int, path: Path, ok: bool) -> None:
    head = (
        "| device | critic | engine | layout | values | max abs z | mean z | max abs z before | mean z before "
        "| aer residual | kraus residual | passed |"
    )
    lines = [
        "# qnav's device noise against IBM's local testing mode",
        "",
        f"`python studies/device_check.py --inputs {inputs} --shots {shots} --seed {seed}` "
        "(written by the script; see its docstring for the method).",
        "",
        f"Each row: {inputs} random angle rows x the critic's wires, `SamplerV2(mode=fake)` at {shots} shots "
        "against qnav's exact values on one engine; `z = (runtime - exact) / sqrt((1 - exact^2) / shots)`. "
        f"Pass: every |z| <= {Z_LIMIT}, |mean z| <= {MEAN_LIMIT}, and the exact residual <= 1e-9: qnav's exact "
        "values against Aer's density matrix with the fake backend's own noise model, as built (*aer "
        "residual*, where Aer drops the error terms below ~1e-10, as the local testing mode does; the Aer "
        "engine's reference) or with each gate error as one Kraus map (*kraus residual*, the exact channels; "
        "the PennyLane engine's reference). *Before*: the model until issue 33 (the target's symmetric "
        "readout).",
        "",
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]
    for r in rows:
        lines.append("| " + " | ".join(str(r[k]) for k in r) + " |")
    lines += ["", f"All rows passed: **{ok}**.", ""]
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    class Parser(argparse.ArgumentParser):
        def error(self, message):
            print(f"{self.prog}: error: {message}", file=sys.stderr)
            raise SystemExit(2)

    parser = Parser(prog="studies/device_check.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--devices", default=",".join(DEVICES), help="comma-separated snapshot names")
    parser.add_argument("--inputs", type=int, default=20, help="random angle rows per device and critic")
    parser.add_argument("--shots", type=int, default=20000, help="shots of the local testing mode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "device_check")
    args = parser.parse_args(argv)
    from qnav.backends.snapshot import check_snapshot

    try:
        devices = [check_snapshot(d.strip()) for d in args.devices.split(",") if d.strip()]
    except ValueError as err:
        parser.error(str(err))
    if args.inputs < 1 or args.shots < 1:
        parser.error(f"--inputs and --shots must be >= 1, got {args.inputs} and {args.shots}")
    ok = check(devices, args.inputs, args.shots, args.seed, args.out)
    print(f"all rows passed: {ok}; written to {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
