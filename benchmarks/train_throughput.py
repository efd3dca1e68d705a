"""Training throughput: wall time per episode for NavA2C and Nav-Q, in the same run.

Each model trains ``--episodes`` episodes from the same seed with the training defaults
(decisions every 0.2 s, 125 per episode). So that every variant times the same work, the goal is
moved out of reach (2 km) and the pedestrian never starts: every episode runs all 125 decisions
(a random-init Nav-Q that stands still and a NavA2C that reaches the goal in 60 would otherwise be
compared on episodes of different lengths). The grid and the critic cost the same per decision as
on the real scenes. The table reports seconds per episode and per decision, and Nav-Q's
per-episode ratio to NavA2C (target: at most 1.5x). Nav-Q runs with parameter-shift on ``exact``
and on the paper's noisy setting (depolarizing + gate error + 1000 shots), and with backprop.

    python benchmarks/train_throughput.py [--episodes 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from qnav.config import TrainConfig
from qnav.rundir import RunDir
from qnav.trainer import train

# every episode lasts max_steps decisions: no goal within reach, one scene whose pedestrian never
# starts (grid entries: start, stop, step)
FULL_LENGTH_ENV = {
    "goal_distance": 2000.0,
    "train_grid": {"ped_speed": [1.0, 1.0, 0.1], "ped_distance": [0.0, 0.0, 1.0]},
}

VARIANTS = [
    ("NavA2C", dict(model="nava2c")),
    ("Nav-Q parameter-shift, exact", dict(model="navq", diff_method="parameter-shift")),
    ("Nav-Q backprop, exact", dict(model="navq", diff_method="backprop")),
    (
        "Nav-Q parameter-shift, depolarizing + gate error + 1000 shots",
        dict(model="navq", diff_method="parameter-shift", backend="depolarizing", gate_error=0.01, shots=1000),
    ),
    # the same two parameter-shift runs without the per-update critic diagnostics: their overhead
    (
        "Nav-Q parameter-shift, exact, diagnostics off",
        dict(model="navq", diff_method="parameter-shift", critic_diagnostics="off"),
    ),
    (
        "Nav-Q parameter-shift, noisy as above, diagnostics off",
        dict(
            model="navq",
            diff_method="parameter-shift",
            backend="depolarizing",
            gate_error=0.01,
            shots=1000,
            critic_diagnostics="off",
        ),
    ),
]


def measure(kwargs: dict, episodes: int, seed: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        # one warm-up episode (imports, QNode construction) is excluded from the timing
        train(
            TrainConfig(episodes=episodes + 1, seed=seed, env=dict(FULL_LENGTH_ENV), **kwargs),
            Path(tmp) / "run",
            progress=False,
        )
        rows = RunDir(Path(tmp) / "run").read_metrics()
    wall = float(rows[-1]["wall_seconds"]) - float(rows[0]["wall_seconds"])
    steps = sum(int(r["steps"]) for r in rows[1:])
    return {
        "episodes": episodes,
        "steps": steps,
        "seconds": wall,
        "s_per_episode": wall / episodes,
        "ms_per_step": 1000 * wall / steps,
        "episodes_per_s": episodes / wall,
        "circuits": sum(int(r["circuits"]) for r in rows[1:]),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = []
    for label, kwargs in VARIANTS:
        rows.append({"variant": label, **measure(kwargs, args.episodes, args.seed)})
    base = rows[0]["s_per_episode"]
    for r in rows:
        r["ratio_to_nava2c"] = r["s_per_episode"] / base
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"training throughput, {args.episodes} episodes each from seed {args.seed} (random init), "
        f"{TrainConfig().env['max_steps']} decisions per episode"
    )
    head = f"{'variant':<62} {'ep/s':>6} {'s/ep':>6} {'ms/dec':>8} {'vs NavA2C':>10}"
    print(head)
    print("-" * len(head))
    by_name = {r["variant"]: r for r in rows}
    for on, off in (
        ("exact", "exact, diagnostics off"),
        ("depolarizing + gate error + 1000 shots", "noisy as above, diagnostics off"),
    ):
        r_on, r_off = by_name[f"Nav-Q parameter-shift, {on}"], by_name[f"Nav-Q parameter-shift, {off}"]
        r_on["diagnostics_overhead"] = r_on["s_per_episode"] / r_off["s_per_episode"] - 1
    for r in rows:
        flag = "" if r["variant"] == "NavA2C" else ("  ok" if r["ratio_to_nava2c"] <= 1.5 else "  MISSED (target 1.5x)")
        print(
            f"{r['variant']:<62} {r['episodes_per_s']:>6.2f} {r['s_per_episode']:>6.2f} {r['ms_per_step']:>8.2f} "
            f"{r['ratio_to_nava2c']:>9.2f}x{flag}"
        )
    for r in rows:
        if "diagnostics_overhead" in r:
            ok = "ok" if r["diagnostics_overhead"] <= 0.10 else "MISSED (target 10 %)"
            overhead = 100 * r["diagnostics_overhead"]
            print(f"critic diagnostics overhead, {r['variant']}: {overhead:+.1f} % per episode  {ok}")


if __name__ == "__main__":
    main()
