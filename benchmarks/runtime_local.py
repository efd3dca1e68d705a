"""The runtime engine in local testing mode beside the Aer device engine, in the same run.

One critic update (forward plus parameter-shift backward, gradients to inputs and weights) of
``--inputs`` inputs through the reduced circuit (2 qubits, 1 layer, 6 inputs), backend ``device``
FakeManilaV2 with 1000 shots, on engine ``aer`` (one ``AerSimulator.run`` of exact
density-matrix probabilities, then a multinomial draw) and engine ``runtime`` (``SamplerV2`` in
local testing mode: one PUB, bound row by row and simulated shot by shot by the snapshot's
``AerSimulator``). Fewer inputs than ``critic_update.py`` by default: the local path costs about
10 ms per circuit here.

    python benchmarks/runtime_local.py [--inputs 25] [--shots 1000] [--repeats 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import critic_batch, median_time  # noqa: E402

import qnav  # noqa: E402

# raised inside qiskit-ibm-runtime's own transpiler plugin, not by qnav; every other warning shows
warnings.filterwarnings("ignore", "Since backends now support running jobs", DeprecationWarning)


def update_seconds(engine: str, circuit, n_inputs: int, shots: int, repeats: int) -> tuple[float, int]:
    backend = qnav.make_backend("device", engine=engine, device="FakeManilaV2", shots=shots, seed=0)
    x, w = critic_batch(circuit, n_inputs)

    def step():
        x.grad = w.grad = None
        backend.expvals(circuit, x, w, "parameter-shift").sum().backward()

    seconds = median_time(step, repeats)
    backend.stats.reset()
    step()
    return seconds, backend.stats.circuits


def runtime_rows(n_inputs: int = 25, shots: int = 1000, repeats: int = 1) -> list[dict]:
    """The Aer device row and the runtime local-testing-mode row of the same update, in the same run,
    the runtime row with its ratio to the Aer row (``over_aer``)."""
    circuit = qnav.QIDEP(2, 1, 6)
    rows = []
    for engine in ("aer", "runtime"):
        seconds, circuits = update_seconds(engine, circuit, n_inputs, shots, repeats)
        rows.append({"engine": engine, "backend": f"device FakeManilaV2 + shots={shots}", "seconds": seconds})
        rows[-1].update(circuits=circuits, ms_per_circuit=1e3 * seconds / circuits)
    rows[1]["over_aer"] = rows[1]["seconds"] / rows[0]["seconds"]
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", type=int, default=25)
    parser.add_argument("--shots", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = runtime_rows(args.inputs, args.shots, args.repeats)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"critic update: {args.inputs} inputs, parameter-shift; median of {args.repeats}")
    for r in rows:
        ratio = f"  {r['over_aer']:.1f}x the Aer engine" if "over_aer" in r else ""
        print(
            f"{r['engine']:<8} {r['backend']:<32} {r['circuits']:>6} circuits {r['seconds']:>8.2f} s "
            f"{r['ms_per_circuit']:>7.2f} ms/circuit{ratio}"
        )


if __name__ == "__main__":
    main()
