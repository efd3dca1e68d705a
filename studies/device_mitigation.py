"""How much error mitigation removes of each small fake device's noise, on the reduced critic.

For FakeManilaV2, FakeLimaV2, FakeBelemV2 and FakeQuitoV2 (``device`` backend, PennyLane engine,
exact values: no shot noise), the mean and the largest ``|<Z_j> - <Z_j>_noiseless|`` over 50 random
inputs of the reduced critic (2 qubits, 1 layer, 6 inputs; inputs ``1.5 N(0, 1)``, weights uniform in
[0, 2 pi), seed 0), unmitigated and with each mitigation (``qnav.mitigation``: ``readout`` inverts the
snapshot's readout flips, source ``"device"``; ``zne`` folds globally at scales 1, 3, 5 with Richardson
extrapolation; both).

    python studies/device_mitigation.py [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import torch

DEVICES = ("FakeManilaV2", "FakeLimaV2", "FakeBelemV2", "FakeQuitoV2")
MITIGATIONS = ("none", "readout", "zne", "readout+zne")


def errors(device: str, inputs: int = 50, seed: int = 0) -> list[dict]:
    import qnav
    from qnav.mitigation import mitigate

    gen = torch.Generator().manual_seed(seed)
    c = qnav.QIDEP(2, 1, 6)
    x = torch.randn(inputs, 6, generator=gen, dtype=torch.float64) * 1.5
    w = torch.rand(c.weight_shape, generator=gen, dtype=torch.float64) * 2 * math.pi
    clean = qnav.make_backend("exact").expvals(c, x, w)
    rows = []
    for mitigation in MITIGATIONS:
        backend = qnav.make_backend("device", device=device)
        if mitigation != "none":
            backend = mitigate(backend, mitigation)
        diff = (backend.expvals(c, x, w).detach() - clean).abs()
        rows.append(
            {
                "device": device,
                "mitigation": mitigation,
                "mean_abs_error": round(diff.mean().item(), 5),
                "max_abs_error": round(diff.max().item(), 5),
            }
        )
    none = rows[0]["mean_abs_error"]
    for r in rows:
        r["reduction"] = round(none / r["mean_abs_error"], 1) if r["mean_abs_error"] > 0 else math.inf
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="studies/device_mitigation.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "device_mitigation")
    args = parser.parse_args(argv)
    rows = [r for d in DEVICES for r in errors(d)]
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "errors.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "# Error mitigation on the small fake devices (reduced critic, exact values)",
        "",
        "`python studies/device_mitigation.py` (written by the script; its docstring states the method). "
        "`reduction`: the unmitigated mean error over this row's.",
        "",
        "| device | mitigation | mean abs error | max abs error | reduction |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['device']} | {r['mitigation']} | {r['mean_abs_error']} | {r['max_abs_error']} | {r['reduction']}x |"
        for r in rows
    ]
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
