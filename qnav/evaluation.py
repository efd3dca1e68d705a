"""Driving-policy metrics on a scene grid: time to goal, crash rate, near-miss rate, safety index."""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import torch

from .config import SEED_LIMIT
from .envs import paper_test_scenes, yield_required_scenes
from .rundir import RunDir, atomic_write_bytes

SAFETY_THRESHOLD = 0.20  # a scenario is "safe" if crash and near-miss rates are both below 20 %
SCENE_GRIDS = ("test", "train")


def driving_metrics(outcomes: list[dict], dt: float, scenario: str = "scenario-1") -> dict:
    """Aggregate per-episode outcomes (keys ``goal``, ``collision``, ``near_miss``, ``steps``, ``return``,
    optionally ``scenario``) into the paper's driving-policy metrics.

    Time to goal is the mean episode duration over episodes that reached the goal (NaN if none).
    The safety index counts scenarios whose crash and near-miss rates are both below 20 %.
    """
    if not outcomes:
        raise ValueError("no episodes to evaluate")
    n = len(outcomes)
    goal_times = [o["steps"] * dt for o in outcomes if o["goal"]]
    by_scenario: dict[str, list[dict]] = {}
    for o in outcomes:
        by_scenario.setdefault(o.get("scenario", scenario), []).append(o)
    safe = sum(
        1
        for eps in by_scenario.values()
        if sum(e["collision"] for e in eps) / len(eps) < SAFETY_THRESHOLD
        and sum(e["near_miss"] for e in eps) / len(eps) < SAFETY_THRESHOLD
    )
    return {
        "episodes": n,
        "time_to_goal_s": sum(goal_times) / len(goal_times) if goal_times else math.nan,
        "goal_rate_pct": 100 * len(goal_times) / n,
        "crash_rate_pct": 100 * sum(o["collision"] for o in outcomes) / n,
        "near_miss_rate_pct": 100 * sum(o["near_miss"] for o in outcomes) / n,
        "safety_index": safe,
        "scenarios": len(by_scenario),
        "mean_return": sum(o["return"] for o in outcomes) / n,
    }


def _rate(episodes: list[dict], key: str) -> float:
    return 100 * sum(bool(o[key]) for o in episodes) / len(episodes) if episodes else math.nan


def split_metrics(outcomes: list[dict], required, dt: float) -> dict:
    """Goal, collision and near-miss rates [%] and time to goal [s] (goal episodes only), separately for the
    episodes in the ``required`` scenes (``(ped_speed, ped_distance)``, e.g. the yield-required ones of
    :func:`qnav.envs.yield_required_scenes`) and for the rest; a part without episodes has ``episodes`` 0
    and NaN rates."""
    required = {(float(s), float(d)) for s, d in required}
    parts = {"yield_required": [], "rest": []}
    for o in outcomes:
        parts["yield_required" if (float(o["ped_speed"]), float(o["ped_distance"])) in required else "rest"].append(o)
    split = {}
    for name, eps in parts.items():
        goals = [o["steps"] * dt for o in eps if o["goal"]]
        split[name] = {
            "episodes": len(eps),
            **{f"{key}_rate_pct": _rate(eps, key) for key in ("goal", "collision", "near_miss")},
            "time_to_goal_s": sum(goals) / len(goals) if goals else math.nan,
        }
    return split


def format_split(split: dict) -> str:
    """The output of :func:`split_metrics` as aligned text, one line per part."""
    lines = []
    for name, label in (("yield_required", "yield-required scenes"), ("rest", "other scenes")):
        m = split[name]
        lines.append(
            f"{label:<21}  {m['episodes']:>4} episodes  goal {m['goal_rate_pct']:6.2f} %  collision "
            f"{m['collision_rate_pct']:6.2f} %  near miss {m['near_miss_rate_pct']:6.2f} %  "
            f"time to goal {m['time_to_goal_s']:.2f} s"
        )
    return "\n".join(lines)


def check_seed(seed) -> int:
    """An evaluation seed: an integer in ``[0, 2**64)`` (torch's seed range), as an ``int``."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be an integer in [0, {SEED_LIMIT - 1}], got {seed!r}")
    if not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"seed must be in [0, {SEED_LIMIT - 1}], got {seed!r}")
    return int(seed)


# How a sampled evaluation draws its actions, saved with it: "per-scene" = scene i (in the order played)
# draws from its own generator seeded (seed + i) mod 2**64, and resets its env with it, so its episode is the
# same whether it plays alone or beside others. (Evaluations saved before had one generator for all
# scenes, played one after the other: other draws, the same distribution; studies evaluate again.)
DRAWS = "per-scene"
EVAL_BATCH = 16  # scenes played in lockstep on highway-env envs, one batched actor forward per step
BATCHED_EVAL_BATCH = 256  # the same on the batched simulation, where a scene costs far less than the actor


def _check_impl(env_impl: str) -> None:
    from .envs.env_config import ENV_IMPLS

    if env_impl not in ENV_IMPLS:
        raise ValueError(f"env_impl must be one of {', '.join(ENV_IMPLS)}, got {env_impl!r}")


def _lockstep_envs(env, count: int, env_impl: str):
    """``count`` lockstep envs with ``env``'s config: one batched simulation, or ``env`` and copies of it."""
    from .envs import BatchedCrossing, PedestrianCrossingEnv

    if env_impl == "batched":
        return BatchedCrossing(count, dict(env.config))
    return [env] + [PedestrianCrossingEnv(config=dict(env.config)) for _ in range(count - 1)]


@torch.no_grad()
def run_episodes(
    agent,
    env,
    scenes,
    *,
    deterministic: bool,
    seed: int = 0,
    progress: bool = False,
    batch: int | None = None,
    env_impl: str = "batched",
) -> list[dict]:
    """Play each scene once with the actor; per-episode outcomes, in the order of ``scenes``.

    ``batch`` scenes play in lockstep (default :data:`BATCHED_EVAL_BATCH` on the batched simulation,
    :data:`EVAL_BATCH` on highway-env envs: ``env`` and copies of it, ``env_impl="highway"``), each with its
    own action generator and env seed (:data:`DRAWS`), so the outcomes do not depend on ``batch`` or on
    ``env_impl``."""
    from tqdm import tqdm

    from .rollout import collect_episodes

    _check_impl(env_impl)
    if batch is None:
        batch = BATCHED_EVAL_BATCH if env_impl == "batched" else EVAL_BATCH
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch must be a positive integer, got {batch!r}")
    seed = check_seed(seed)
    scenes = list(scenes)
    envs = _lockstep_envs(env, min(batch, len(scenes)), env_impl)
    outcomes = []
    with tqdm(total=len(scenes), disable=not progress, unit="scene", desc="eval", dynamic_ncols=True) as bar:
        for first in range(0, len(scenes), batch):
            chunk = scenes[first : first + batch]
            # modulo torch's seed range: every seed in [0, 2**64) is valid, the scenes after it wrap to 0
            seeds = [(seed + first + k) % SEED_LIMIT for k in range(len(chunk))]
            generators = [torch.Generator().manual_seed(s) for s in seeds]
            episodes = collect_episodes(
                envs, agent, chunk, seeds, generators=generators, deterministic=deterministic, keep_observations=False
            )
            for scene, ep in zip(chunk, episodes, strict=True):
                outcomes.append(_outcome(scene, len(ep.actions), float(ep.rewards.sum()), ep.info, ep.near_miss))
            bar.update(len(chunk))
    if env_impl == "highway":
        for extra in envs[1:]:
            extra.close()
    return outcomes


def _outcome(scene, steps: int, ret: float, last_info: dict, near_miss: bool) -> dict:
    return {
        "ped_speed": scene[0],
        "ped_distance": scene[1],
        "steps": steps,
        "return": ret,
        "goal": bool(last_info["goal_reached"]),
        "collision": bool(last_info["collision"]),
        "near_miss": bool(near_miss),
    }


def cruise_policy(target_kmh: float, max_speed_kmh: float, tolerance_kmh: float = 2.5):
    """A scripted reference driver that ignores the pedestrian: ``policy(obs) -> action`` holding
    ``target_kmh``, read from the observation's speed scalar (speed / ``max_speed_kmh``)."""
    from .envs import ACCELERATE, DECELERATE, MAINTAIN

    if not 0 <= target_kmh <= max_speed_kmh:
        raise ValueError(f"target_kmh={target_kmh!r} must be in [0, max_speed_kmh={max_speed_kmh!r}]")

    def policy(obs) -> int:
        speed = float(obs["scalars"][1]) * max_speed_kmh
        if speed < target_kmh - tolerance_kmh:
            return ACCELERATE
        return DECELERATE if speed > target_kmh + tolerance_kmh else MAINTAIN

    return policy


def run_policy_episodes(
    policy, env, scenes, *, seed: int = 0, env_impl: str = "batched", batch: int = BATCHED_EVAL_BATCH
) -> list[dict]:
    """Play each scene once with ``policy(obs) -> action`` (a function, or a scripted driver that resets itself on
    a reset observation); outcomes as :func:`run_episodes`. On the batched simulation ``batch`` scenes play
    together, each with its own copy of ``policy``; on highway-env (``env_impl="highway"``) one after the
    other in ``env``. The outcomes are the same."""
    _check_impl(env_impl)
    if env_impl == "batched":
        return _run_policy_batched(policy, env, list(scenes), batch)
    outcomes = []
    for i, scene in enumerate(scenes):
        obs, _ = env.reset(seed=seed + i, options={"ped_speed": scene[0], "ped_distance": scene[1]})
        steps, ret, near, done = 0, 0.0, False, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            steps, ret, near, done = steps + 1, ret + reward, near or bool(info["near_miss"]), terminated or truncated
        outcomes.append(_outcome(scene, steps, ret, info, near))
    return outcomes


def _run_policy_batched(policy, env, scenes: list, batch: int) -> list[dict]:
    import copy

    import numpy as np

    outcomes = []
    sim = _lockstep_envs(env, max(1, min(batch, len(scenes))), "batched")
    for first in range(0, len(scenes), batch):
        chunk = scenes[first : first + batch]
        policies = [copy.deepcopy(policy) for _ in chunk]  # a driver keeps per-episode state
        obs, _ = sim.reset(chunk)
        playing = np.arange(len(chunk))
        steps, returns, near = np.zeros(len(chunk), dtype=int), [0.0] * len(chunk), np.zeros(len(chunk), dtype=bool)
        last: list[dict | None] = [None] * len(chunk)
        while len(playing):
            actions = [
                policies[i]({"grid": obs["grid"][j], "scalars": obs["scalars"][j]}) for j, i in enumerate(playing)
            ]
            obs, reward, terminated, truncated, info = sim.step(np.array(actions, dtype=np.intp), playing)
            steps[playing] += 1
            near[playing] |= info["near_miss"]
            for j, i in enumerate(playing):
                returns[i] += float(reward[j])  # the order of the highway-env loop's running sum
            done = terminated | truncated
            for j in np.flatnonzero(done):
                last[playing[j]] = {
                    "goal_reached": bool(info["goal_reached"][j]),
                    "collision": bool(info["collision"][j]),
                }
            keep = np.flatnonzero(~done)
            playing, obs = playing[keep], {k: v[keep] for k, v in obs.items()}
        for k, scene in enumerate(chunk):
            outcomes.append(_outcome(scene, int(steps[k]), returns[k], last[k], bool(near[k])))
    return outcomes


def spread(scenes: list, limit: int | None) -> list:
    """``limit`` scenes spread evenly over the grid (all of them for ``None``)."""
    if limit is None or limit >= len(scenes):
        return list(scenes)
    step = len(scenes) / limit
    return [scenes[int(i * step)] for i in range(limit)]


def check_request(scenes, limit, seed) -> int:
    """An evaluation's grid, scene limit and seed checked (``ValueError`` naming the bad value); the seed."""
    if scenes not in SCENE_GRIDS:
        raise ValueError(f"scenes must be one of {', '.join(SCENE_GRIDS)}, got {scenes!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, numbers.Integral) or limit < 1):
        raise ValueError(f"limit must be a positive integer, got {limit!r}")
    return check_seed(seed)


def evaluate_agent(
    agent,
    env,
    *,
    scenes: str = "test",
    deterministic: bool = False,
    limit: int | None = None,
    seed: int = 0,
    progress: bool = False,
    env_impl: str = "batched",
) -> tuple[dict, list[dict]]:
    """The driving metrics (with the yield-required split) and the episode outcomes of ``agent`` in
    ``env``'s scenario on a grid (see :func:`evaluate_run`, which calls it for a run's saved agent and
    saves the result; this one saves nothing, for an agent that is not a run's, such as a start)."""
    seed = check_request(scenes, limit, seed)
    grid = env.train_scenes() if scenes == "train" else paper_test_scenes()
    chosen = spread(grid, limit)  # an even spread over the grid, not just its first rows
    outcomes = run_episodes(
        agent, env, chosen, deterministic=deterministic, seed=seed, progress=progress, env_impl=env_impl
    )
    dt = 1.0 / env.config["policy_frequency"]
    metrics = driving_metrics(outcomes, dt)
    # Yield-required: the scenes where cruise(50 km/h) collides in this run's env (cached per env config).
    metrics["split"] = split_metrics(outcomes, yield_required_scenes(chosen, env.config, env_impl=env_impl), dt)
    return metrics, outcomes


def evaluate_run(
    run_dir,
    *,
    scenes: str = "test",
    deterministic: bool = False,
    limit: int | None = None,
    seed: int = 0,
    progress: bool = False,
    env_impl: str = "batched",
) -> dict:
    """Evaluate a run's trained agent and save the result in the run directory
    (``RunDir.eval_path``: ``eval_<scenes>[_deterministic][_limitN].json``).

    ``scenes="test"``: the authors' test grid; ``"train"``: the run's own training grid (its
    env config's ``train_grid``). ``env_impl``: the batched simulation (default) or highway-env
    (``"highway"``); the same outcomes.
    """
    from .factory import load_agent

    seed = check_request(scenes, limit, seed)  # before the run is read: a bad request fails first
    agent_sha256 = RunDir(run_dir).agent_sha256()  # the saved result names the agent it evaluated
    agent, config, env = load_agent(run_dir, critic=False)  # driving needs the actor only
    metrics, outcomes = evaluate_agent(
        agent,
        env,
        scenes=scenes,
        deterministic=deterministic,
        limit=limit,
        seed=seed,
        progress=progress,
        env_impl=env_impl,
    )
    result = {
        "run": str(Path(run_dir).name),
        "scenes": scenes,
        "deterministic": deterministic,
        "limit": limit,
        "seed": seed,
        "draws": DRAWS,
        "agent_sha256": agent_sha256,
        "metrics": metrics,
        "episodes": outcomes,
    }
    path = RunDir(run_dir).eval_path(scenes, deterministic=deterministic, limit=limit)
    atomic_write_bytes(path, (json.dumps(result, indent=2) + "\n").encode())
    return result


def agent_policy(agent, *, deterministic: bool = True, seed: int = 0):
    """``policy(obs) -> action`` for one episode (it carries the LSTM state; make a new one per episode)."""
    from .factory import obs_tensors

    state = agent.initial_state()
    generator = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def policy(obs):
        nonlocal state
        logits, _, state = agent.step(*obs_tensors(obs), state)
        if deterministic:
            return int(logits.argmax())
        return int(torch.multinomial(torch.softmax(logits[0], -1), 1, generator=generator))

    return policy


def record_run_episode(run_dir, path, *, ped_speed: float, ped_distance: float, deterministic: bool = True) -> dict:
    """Write one episode of a run's trained agent to a GIF (or MP4).

    Raises ``ValueError`` before playing anything if ``path`` cannot be written."""
    from .envs import record_episode
    from .factory import load_agent, make_env

    check_writable(path)
    agent, config, _ = load_agent(run_dir, critic=False)
    env = make_env(config, render_mode="rgb_array")
    return record_episode(
        env,
        agent_policy(agent, deterministic=deterministic),
        path,
        options={"ped_speed": ped_speed, "ped_distance": ped_distance},
    )


def check_writable(path) -> None:
    """``ValueError`` naming ``path`` and the reason if a file cannot be written there (checked by
    opening it for appending, which changes nothing in an existing file)."""
    if not str(path).strip():
        raise ValueError("cannot write to an empty path: name a file (.gif or .mp4)")
    path = Path(path)
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as err:
        raise ValueError(f"cannot write {path}: {err.strerror or err}") from None
    if not existed:
        path.unlink(missing_ok=True)


def format_metrics(metrics: dict) -> str:
    rows = [
        ("episodes", f"{metrics['episodes']}"),
        ("time to goal", f"{metrics['time_to_goal_s']:.2f} s"),
        ("goal rate", f"{metrics['goal_rate_pct']:.2f} %"),
        ("crash rate", f"{metrics['crash_rate_pct']:.2f} %"),
        ("near-miss rate", f"{metrics['near_miss_rate_pct']:.2f} %"),
        ("safety index", f"{metrics['safety_index']} of {metrics['scenarios']} scenario(s)"),
        ("mean return", f"{metrics['mean_return']:+.4f}"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
