"""Hardware-frugal rows of the critic-update benchmark: gradient estimators and error mitigation.

Every row is one episode's critic update (500 inputs, reduced circuit, forward plus
backward) measured beside its baseline in the same run: the estimators beside
parameter-shift, each mitigation beside the same update unmitigated, and ZNE's one engine
call for all scale factors beside one call per scale (the path before). Targets
(issue "hardware-frugal gradients"): SPSA with K = 1 at most 1/5 of parameter-shift's
circuits and 1/3 of its time on the PennyLane noisy path; ZNE (3 scales) at most
3.5x the unmitigated update.

    python benchmarks/frugal_rows.py [--inputs 500] [--repeats 3] [--no-aer] [--mitigation-only] [--cpu-time] [--json]

``--cpu-time`` times this process's CPU time (``time.process_time``) instead of wall time: on a
machine shared with other jobs the wall-time ratios swing by 2x from run to run.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import timed_update as _timed_update  # noqa: E402

import qnav  # noqa: E402
from qnav.gradients import SPSA, FiniteDiff  # noqa: E402
from qnav.mitigation import ZNE, MitigatedBackend, mitigate  # noqa: E402

NOISY = ("depolarizing + gate-error + shots=1000", dict(name="depolarizing", gate_error=0.01, shots=1000))
DEVICE = ("device FakeManilaV2 + shots=1000", dict(name="device", engine="aer", shots=1000))


class PerScaleCalls(MitigatedBackend):
    """ZNE as it ran before every scale went into one engine call: one call per scale factor (the
    baseline of the one-call path, same circuits, same extrapolation)."""

    def execute(self, circuit, angles, diff_method=None):
        batches, extrapolate = self.zne.tape(circuit, angles)
        return extrapolate([self.base_execute(c, a, diff_method) for c, a in batches])


def _row(engine, label, method, mitigation, result, base, base_name, target=None, circuit_target=None):
    seconds, circuits = result
    time_ratio, circuit_ratio = seconds / base[0], circuits / base[1]
    goals = []
    if target is not None:
        goals.append(f"time <= {target:g}x: {'met' if time_ratio <= target else 'MISSED'}")
    if circuit_target is not None:
        goals.append(f"circuits <= {circuit_target:g}x: {'met' if circuit_ratio <= circuit_target else 'MISSED'}")
    return {
        "engine": engine,
        "backend": label,
        "diff_method": method,
        "mitigation": mitigation,
        "seconds": seconds,
        "circuits": circuits,
        "baseline": base_name,
        "baseline_seconds": base[0],
        "time_ratio": time_ratio,
        "circuit_ratio": circuit_ratio,
        "target": ", ".join(goals),
    }


def frugal_rows(
    n_inputs: int = 500, repeats: int = 3, aer: bool = True, estimators: bool = True, clock=time.perf_counter
) -> list[dict]:
    warnings.filterwarnings("ignore", message=".*(no gate noise|no readout error).*", category=UserWarning)
    timed_update = functools.partial(_timed_update, clock=clock)
    circuit = qnav.QIDEP(2, 1, 6)
    label, kwargs = NOISY
    rows = []
    ps = timed_update(qnav.make_backend(**kwargs, seed=0), "parameter-shift", circuit, n_inputs, repeats)
    rules = [("spsa K=1", SPSA(1), 1 / 3, 1 / 5), ("spsa K=4", SPSA(4), None, None)]
    rules.append(("finite-diff", FiniteDiff(), None, None))
    for name, rule, target, circuit_target in rules if estimators else []:
        result = timed_update(qnav.make_backend(**kwargs, seed=0), rule, circuit, n_inputs, repeats)
        rows.append(_row("pennylane", label, name, "none", result, ps, "parameter-shift", target, circuit_target))
    for method, base in (("parameter-shift", ps), (SPSA(1), None)):
        name = method if isinstance(method, str) else "spsa K=1"
        if base is None:
            base = timed_update(qnav.make_backend(**kwargs, seed=0), method, circuit, n_inputs, repeats)
        zne = timed_update(mitigate(qnav.make_backend(**kwargs, seed=0), "zne"), method, circuit, n_inputs, repeats)
        rows.append(_row("pennylane", label, name, "zne 1,3,5", zne, base, "unmitigated", 3.5))
        if method == "parameter-shift":
            per_scale = PerScaleCalls(qnav.make_backend(**kwargs, seed=0), zne=ZNE())
            split = timed_update(per_scale, method, circuit, n_inputs, repeats)
            rows.append(_row("pennylane", label, name, "zne, 3 calls", split, zne, "zne, one call"))
    if aer:
        label, kwargs = DEVICE
        base = timed_update(qnav.make_backend(**kwargs, seed=0), "parameter-shift", circuit, n_inputs, repeats)
        for mitigation in ("readout", "zne", "readout+zne"):
            backend = mitigate(qnav.make_backend(**kwargs, seed=0), mitigation)
            result = timed_update(backend, "parameter-shift", circuit, n_inputs, repeats)
            target = 3.5 if mitigation == "zne" else None
            rows.append(_row("aer", label, "parameter-shift", mitigation, result, base, "unmitigated", target))
            if mitigation == "zne":
                per_scale = PerScaleCalls(qnav.make_backend(**kwargs, seed=0), zne=ZNE())
                split = timed_update(per_scale, "parameter-shift", circuit, n_inputs, repeats)
                rows.append(_row("aer", label, "parameter-shift", "zne, 3 calls", split, result, "zne, one call"))
    return rows


def print_rows(rows: list[dict]) -> None:
    head = (
        f"{'engine':<9} {'backend':<40} {'method':<16} {'mitigation':<12} {'s':>7} {'circuits':>8} "
        f"{'vs':<16} {'time':>6} {'circuits':>8}  target"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['engine']:<9} {r['backend']:<40} {r['diff_method']:<16} {r['mitigation']:<12} {r['seconds']:>7.3f} "
            f"{r['circuits']:>8} {r['baseline']:<16} {r['time_ratio']:>5.2f}x {r['circuit_ratio']:>7.2f}x  "
            f"{r['target']}"
        )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--no-aer", action="store_true", help="skip the Aer device rows")
    parser.add_argument("--mitigation-only", action="store_true", help="only the mitigation rows and their baselines")
    parser.add_argument("--cpu-time", action="store_true", help="time process CPU time instead of wall time")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    clock = time.process_time if args.cpu_time else time.perf_counter
    rows = frugal_rows(args.inputs, args.repeats, aer=not args.no_aer, estimators=not args.mitigation_only, clock=clock)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        what = "CPU time" if args.cpu_time else "wall time"
        print(f"critic update: {args.inputs} inputs, 2 qubits, 1 layer; median {what} of {args.repeats}")
        print_rows(rows)


if __name__ == "__main__":
    main()
