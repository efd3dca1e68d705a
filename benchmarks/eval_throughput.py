"""Evaluation throughput: scenes per second of ``qnav eval``'s rollout, one scene at a time against
``--batch`` scenes in lockstep (one batched actor forward per step), in the same run.

A random-init NavA2C actor (the actor alone, as ``qnav eval`` loads it; Nav-Q's actor is the same
network) plays an even spread of ``--scenes`` test scenes with sampled actions, training-default env
(decisions every 0.2 s, at most 125). A random actor rarely reaches the goal, so most episodes run all
125 decisions: both rows time the same scenes and the same episodes, since each scene draws from its
own generator (``qnav.evaluation.DRAWS``) and the outcomes do not depend on the batch (checked here).
One torch thread; process CPU time, so that other jobs on the machine inflate it less than wall time.

With ``--env-impls``: ``qnav eval``'s rollout on highway-env envs (16 in lockstep, as before the batched
simulation) against the batched simulation (all scenes in batches of 256), the same scenes and outcomes.

    python benchmarks/eval_throughput.py [--scenes 64] [--batch 16] [--repeats 3] [--env-impls] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from qnav.config import TrainConfig
from qnav.envs import paper_test_scenes
from qnav.evaluation import EVAL_BATCH, run_episodes, spread
from qnav.factory import make_agent, make_env

# the benchmarks' shared helpers, importable however this script is started
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_time  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=64, help="test scenes played per repeat")
    parser.add_argument("--batch", type=int, default=EVAL_BATCH, help="scenes in lockstep in the batched row")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; the median is reported")
    parser.add_argument(
        "--env-impls", action="store_true", help="highway-env envs (batch 16) against the batched simulation"
    )
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = TrainConfig(model="nava2c")
    env = make_env(config)
    agent = make_agent(config, env, critic=False).eval()
    scenes = spread(paper_test_scenes(), args.scenes)
    if args.env_impls:
        return _env_impls(agent, env, scenes, args)
    outcomes, rows = {}, {}
    for batch in (1, args.batch):

        def play(batch=batch):
            outcomes[batch] = run_episodes(agent, env, scenes, deterministic=False, seed=0, batch=batch)

        seconds = median_time(play, args.repeats, clock=time.process_time)
        rows[batch] = {"batch": batch, "cpu_s": seconds, "scenes_per_cpu_s": len(scenes) / seconds}
    result = {
        "scenes": len(scenes),
        "decisions": sum(o["steps"] for o in outcomes[1]),
        "rows": list(rows.values()),
        "speedup": rows[1]["cpu_s"] / rows[args.batch]["cpu_s"],
        "identical_outcomes": outcomes[1] == outcomes[args.batch],
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{result['scenes']} test scenes, {result['decisions']} decisions, sampled actions, one thread")
        for row in result["rows"]:
            print(f"  batch {row['batch']:>3}: {row['scenes_per_cpu_s']:7.2f} scenes per CPU s ({row['cpu_s']:.2f} s)")
        same = result["identical_outcomes"]
        print(f"  batch {args.batch} vs 1: {result['speedup']:.2f}x; identical outcomes: {same}")
    return result


def _env_impls(agent, env, scenes, args) -> dict:
    outcomes, rows = {}, {}
    for impl, batch in (("highway", EVAL_BATCH), ("batched", None)):

        def play(impl=impl, batch=batch):
            outcomes[impl] = run_episodes(agent, env, scenes, deterministic=False, seed=0, batch=batch, env_impl=impl)

        seconds = median_time(play, args.repeats, clock=time.process_time)
        rows[impl] = {"env_impl": impl, "cpu_s": seconds, "scenes_per_cpu_s": len(scenes) / seconds}
    result = {
        "scenes": len(scenes),
        "decisions": sum(o["steps"] for o in outcomes["highway"]),
        "rows": list(rows.values()),
        "speedup": rows["highway"]["cpu_s"] / rows["batched"]["cpu_s"],
        "identical_outcomes": outcomes["highway"] == outcomes["batched"],
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{result['scenes']} test scenes, {result['decisions']} decisions, sampled actions, one thread")
        for row in result["rows"]:
            print(f"  {row['env_impl']:>8}: {row['scenes_per_cpu_s']:7.2f} scenes per CPU s ({row['cpu_s']:.2f} s)")
        print(f"  batched vs highway-env: {result['speedup']:.2f}x; identical outcomes: {result['identical_outcomes']}")
    return result


if __name__ == "__main__":
    main()
