"""Steps per second of qnav/PedestrianCrossing-v0 against highway-env's highway-fast-v0.

Both environments run in the same process, unwrapped (no Gymnasium checker or order wrappers),
with uniformly random actions from a seeded generator; only ``step`` calls are timed, resets are
not. highway-fast-v0 uses 5 other vehicles and its default kinematics observation.

    python benchmarks/env_step.py [--steps 2000] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-fast-v0)
import numpy as np

import qnav.envs  # noqa: F401  (registers qnav/PedestrianCrossing-v0)

CASES = {
    "qnav/PedestrianCrossing-v0": {},
    "highway-fast-v0": {"config": {"vehicles_count": 5, "observation": {"type": "Kinematics"}}},
}


def time_steps(env_id: str, kwargs: dict, steps: int, seed: int) -> dict:
    """Run ``steps`` steps (resetting at episode ends); return timing of the step calls."""
    env = gym.make(env_id, **kwargs).unwrapped
    rng = np.random.default_rng(seed)
    n_actions = env.action_space.n
    env.reset(seed=seed)
    elapsed, episodes = 0.0, 0
    for _ in range(steps):
        action = int(rng.integers(n_actions))
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - start
        if terminated or truncated:
            episodes += 1
            env.reset()
    sim_dt = 1.0 / env.config["policy_frequency"]
    env.close()
    return {
        "steps": steps,
        "episodes_finished": episodes,
        "seconds": elapsed,
        "steps_per_s": steps / elapsed,
        "us_per_step": 1e6 * elapsed / steps,
        "simulated_s_per_step": sim_dt,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per repeat and env")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; the median is reported")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error(f"--steps={args.steps} and --repeats={args.repeats} must be >= 1")

    results = {}
    for env_id, kwargs in CASES.items():
        runs = [time_steps(env_id, kwargs, args.steps, args.seed + r) for r in range(args.repeats)]
        median = statistics.median(r["steps_per_s"] for r in runs)
        best = min(runs, key=lambda r: abs(r["steps_per_s"] - median))
        results[env_id] = {**best, "steps_per_s_all": [r["steps_per_s"] for r in runs]}

    ours, ref = results["qnav/PedestrianCrossing-v0"], results["highway-fast-v0"]
    report = {
        "results": results,
        "ratio_steps_per_s": ours["steps_per_s"] / ref["steps_per_s"],
        "python": platform.python_version(),
        "machine": platform.machine(),
        "steps": args.steps,
        "repeats": args.repeats,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{'env':<30} {'steps/s':>10} {'us/step':>10} {'sim s/step':>11}")
        for env_id, r in results.items():
            print(
                f"{env_id:<30} {r['steps_per_s']:>10.0f} {r['us_per_step']:>10.1f} {r['simulated_s_per_step']:>11.2f}"
            )
        print(f"ratio (PedestrianCrossing / highway-fast, steps/s): {report['ratio_steps_per_s']:.1f}x")
    return report


if __name__ == "__main__":
    main()
