"""The "yield-required" scenes of a grid: those in which :func:`qnav.envs.scripted.cruise` at 50 km/h collides.

A driver that ignores the pedestrian at the speed limit reaches the goal in every other scene, so these
are the scenes that only a driver who yields (or otherwise adapts its speed to the pedestrian) passes.
They are found by playing each scene with the cruise driver, never from a list, so they follow the env
config (decision period, top speed, grid ...).

Cache: results are kept in memory for the process and on disk, one JSON file per key, under
``$QNAV_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/qnav`` (default ``~/.cache/qnav``). The key is a
SHA-256 of the resolved env config (``default_config()`` updated with the overrides), the scenes, the
cruise speed, the highway-env version and the source of the env and driver modules, so a changed
config or changed dynamics never reuse a stale result. A cache file that cannot be read is recomputed.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import highway_env

from qnav.envs import batched, pedestrian_crossing, scripted
from qnav.envs.env_config import ENV_IMPLS
from qnav.envs.pedestrian_crossing import PedestrianCrossingEnv

Scene = tuple[float, float]
CRUISE_KMH = 50.0  # the speed limit (paper: 50 km/h), the speed the learned agents settle on
_memory: dict[str, list[Scene]] = {}


def cache_dir() -> Path:
    """Where yield-required scene sets are cached on disk (see the module docstring)."""
    if os.environ.get("QNAV_CACHE_DIR"):
        return Path(os.environ["QNAV_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "qnav"


def resolved_config(config: dict | None) -> dict:
    """``PedestrianCrossingEnv.default_config()`` updated with ``config``."""
    return {**PedestrianCrossingEnv.default_config(), **(config or {})}


def _code_fingerprint() -> str:
    digest = hashlib.sha256(highway_env.__version__.encode() if hasattr(highway_env, "__version__") else b"")
    for module in (pedestrian_crossing, batched, scripted):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()


def cache_key(scenes: list[Scene], config: dict | None = None, speed_kmh: float = CRUISE_KMH) -> str:
    payload = {
        "config": resolved_config(config),
        "scenes": [[float(s), float(d)] for s, d in scenes],
        "speed_kmh": float(speed_kmh),
        "code": _code_fingerprint(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=repr).encode()).hexdigest()


def cruise_collisions(
    scenes: list[Scene], config: dict | None = None, speed_kmh: float = CRUISE_KMH, env_impl: str = "batched"
) -> list[Scene]:
    """Play every scene with ``cruise(speed_kmh)`` and return those that end in a collision (no cache): all
    scenes at once on the batched simulation, or one after the other on highway-env (``env_impl="highway"``)."""
    if env_impl not in ENV_IMPLS:
        raise ValueError(f"env_impl must be one of {', '.join(ENV_IMPLS)}, got {env_impl!r}")
    cfg = resolved_config(config)
    driver = scripted.cruise(speed_kmh, cfg)
    if env_impl == "batched":
        return _cruise_collisions_batched(scenes, cfg, driver)
    env = PedestrianCrossingEnv(config=cfg)
    collided = []
    try:
        for i, (ped_speed, ped_distance) in enumerate(scenes):
            obs, info = env.reset(seed=i, options={"ped_speed": ped_speed, "ped_distance": ped_distance})
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(driver(obs))
                done = terminated or truncated
            if info["collision"]:
                collided.append((float(ped_speed), float(ped_distance)))
    finally:
        env.close()
    return collided


def _cruise_collisions_batched(scenes: list[Scene], cfg: dict, driver, batch: int = 1024) -> list[Scene]:
    import copy

    import numpy as np

    collided = np.zeros(len(scenes), dtype=bool)
    sim = batched.BatchedCrossing(max(1, min(batch, len(scenes))), cfg)
    for first in range(0, len(scenes), batch):
        chunk = scenes[first : first + batch]
        drivers = [copy.deepcopy(driver) for _ in chunk]  # the driver keeps per-episode state
        obs, _ = sim.reset(chunk)
        playing = np.arange(len(chunk))
        while len(playing):
            actions = [
                drivers[i]({"grid": obs["grid"][j], "scalars": obs["scalars"][j]}) for j, i in enumerate(playing)
            ]
            obs, _, terminated, truncated, info = sim.step(np.array(actions, dtype=np.intp), playing)
            done = terminated | truncated
            collided[first + playing[done & info["collision"]]] = True
            keep = np.flatnonzero(~done)
            playing, obs = playing[keep], {k: v[keep] for k, v in obs.items()}
    return [(float(s), float(d)) for (s, d), hit in zip(scenes, collided, strict=True) if hit]


def yield_required_scenes(
    scenes: list[Scene],
    config: dict | None = None,
    *,
    speed_kmh: float = CRUISE_KMH,
    cache: bool = True,
    env_impl: str = "batched",
) -> list[Scene]:
    """The scenes of ``scenes`` in which ``cruise(speed_kmh)`` collides, in grid order, for the env built
    from ``config`` (overrides of the default config); cached in memory and on disk unless ``cache=False``.
    ``env_impl``: where a missing result is computed (the batched simulation, or ``"highway"``: the same scenes);
    the cache does not depend on it."""
    scenes = [(float(s), float(d)) for s, d in scenes]
    if not cache:
        return cruise_collisions(scenes, config, speed_kmh, env_impl)
    key = cache_key(scenes, config, speed_kmh)
    if key in _memory:
        return list(_memory[key])
    path = cache_dir() / f"yield_required-{key}.json"
    result = None
    try:
        result = [tuple(map(float, s)) for s in json.loads(path.read_text())["scenes"]]
    except (OSError, ValueError, KeyError, TypeError):
        result = None
    if result is None:
        result = cruise_collisions(scenes, config, speed_kmh, env_impl)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as tmp:
                json.dump({"key": key, "speed_kmh": speed_kmh, "scenes": result}, tmp)
            os.replace(tmp.name, path)
        except OSError:
            pass  # an unwritable cache only costs the recomputation next time
    _memory[key] = list(result)
    return list(result)


__all__ = ["CRUISE_KMH", "cache_dir", "cache_key", "cruise_collisions", "yield_required_scenes"]
