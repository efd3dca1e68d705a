"""The pedestrian-crossing env's config check: every key, its type and range, and the cross-key rules.

:func:`check_full_config` checks a complete config against the env's ``default_config()`` and raises
``ValueError`` / ``TypeError`` naming the key, the bad value and what is accepted. It imports nothing
of the env: :func:`qnav.envs.pedestrian_crossing.validate_env_config` merges overrides into the
defaults and calls it, needing no env instance, so ``TrainConfig.validate`` runs it before a run
directory exists; the env runs the same check whenever it (re)defines its spaces, so a config that
reaches the env through any path is checked once more.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

# key -> (kind, low, high); bounds inclusive, None for unbounded. Kinds: "int", "number" (finite
# real), "bool", "bool?" (bool or None), "pair" (two finite reals, each within the bounds),
# "grid" (the training grid). highway-env's own keys first (their meaning: AbstractEnv.default_config).
# The valid keys are those of default_config(); a key added there without a rule here gets the kind
# of its default value (see _rule).
RULES: dict[str, tuple[str, float | None, float | None]] = {
    "simulation_frequency": ("int", 1, None),
    "policy_frequency": ("number", None, None),  # > 0, checked with simulation_frequency below
    "screen_width": ("int", 1, None),
    "screen_height": ("int", 1, None),
    "centering_position": ("pair", None, None),
    "scaling": ("number", None, None),  # > 0
    "show_trajectories": ("bool", None, None),
    "render_agent": ("bool", None, None),
    "offscreen_rendering": ("bool?", None, None),
    "manual_control": ("bool", None, None),
    "real_time_rendering": ("bool", None, None),
    "neighbour_vehicles_connected_lanes": ("bool", None, None),
    # timing, road and car
    "max_steps": ("int", 1, None),
    "lane_width": ("number", None, None),  # > 0
    "sidewalk_width": ("number", 0, None),
    "road_margin": ("number", 0, None),
    "goal_distance": ("number", None, None),  # > 0
    "goal_tolerance": ("number", 0, None),
    "initial_speed_kmh": ("number", 0, None),  # <= max_speed_kmh
    "max_speed_kmh": ("number", None, None),  # a positive multiple of speed_step_kmh
    "speed_step_kmh": ("number", None, None),  # > 0
    "speed_tau": ("number", None, None),  # > 0
    # pedestrian
    "ped_position": ("number", None, None),  # in (0, goal_distance)
    "ped_start_lateral": ("number", None, None),
    "ped_end_lateral": ("number", None, None),
    "ped_size": ("number", None, None),  # > 0
    "max_ped_speed": ("number", None, None),  # > 0
    "train_grid": ("grid", None, None),
    # reward: magnitudes in the paper's units; each term carries its own sign
    "reward_scale": ("number", None, None),
    "goal_reward": ("number", 0, None),
    "hit_penalty": ("number", 0, None),
    "hit_speed_norm_kmh": ("number", None, None),  # > 0
    "hit_speed_offset": ("number", 0, None),
    "obstacle_cost": ("number", 0, None),
    "hit_area_front": ("pair", 0, None),
    "hit_area_fast_kmh": ("number", 0, None),
    "hit_area_side": ("number", 0, None),
    "hit_area_back": ("number", 0, None),
    "near_miss_penalty": ("number", 0, None),
    "near_miss_front": ("number", 0, None),
    "near_miss_side": ("number", 0, None),
    "near_miss_back": ("number", 0, None),
    "over_speeding_penalty": ("number", 0, None),
    "speed_limit_kmh": ("number", 0, None),
    "distance_penalty_per_m": ("number", 0, None),
    "braking_penalty": ("number", 0, None),
    "standstill_kmh": ("number", 0, None),
    "steer_penalty": ("number", 0, None),
    "steer_threshold": ("number", 0, None),
    "paper_reward_rates": ("bool", None, None),
    # observation grid
    "grid_resolution": ("pair", None, None),  # both > 0, checked with the extents below
    "grid_ahead": ("number", 0, None),
    "grid_behind": ("number", 0, None),
    "grid_side": ("number", None, None),  # > 0
    "ped_speed_channel": ("bool", None, None),
}
# the scene's implementations (TrainConfig.env_impl, qnav eval --env-impl): qnav.envs.batched's numpy arrays, or
# the highway-env env (qnav.envs.pedestrian_crossing), the reference
ENV_IMPLS = ("batched", "highway")
POSITIVE = (
    "policy_frequency",
    "scaling",
    "lane_width",
    "goal_distance",
    "speed_step_kmh",
    "max_speed_kmh",
    "speed_tau",
    "ped_size",
    "max_ped_speed",
    "hit_speed_norm_kmh",
    "grid_side",
)
GRID_AXES = ("ped_speed", "ped_distance")


def _number(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"env config {key}={value!r} is not a number")
    if not math.isfinite(value):
        raise ValueError(f"env config {key}={value!r} must be a finite number")
    return float(value)


def _rule(key: str, default) -> tuple[str, float | None, float | None]:
    if key in RULES:
        return RULES[key]
    if isinstance(default, bool):
        return ("bool", None, None)
    if isinstance(default, Integral):
        return ("int", None, None)
    if isinstance(default, Real):
        return ("number", None, None)
    return ("any", None, None)


def _check_key(key: str, value, default) -> None:
    kind, low, high = _rule(key, default)
    if kind == "any":
        return
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, Integral):
            raise TypeError(f"env config {key}={value!r} must be an integer" + ("" if low is None else f" >= {low}"))
        values = [value]
    elif kind in ("bool", "bool?"):
        if not (isinstance(value, bool) or (kind == "bool?" and value is None)):
            accepted = "true, false or null" if kind == "bool?" else "true or false"
            raise TypeError(f"env config {key}={value!r} must be a bool ({accepted})")
        return
    elif kind == "pair":
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
            raise TypeError(f"env config {key}={value!r} must be a list of 2 numbers")
        values = [_number(key, v) for v in value]
    elif kind == "grid":
        _check_grid(value)
        return
    else:
        values = [_number(key, value)]
    for v in values:
        if (low is not None and v < low) or (high is not None and v > high):
            bounds = f">= {low:g}" if high is None else f"in [{low:g}, {high:g}]"
            raise ValueError(f"env config {key}={value!r} must be {bounds}")
    if key in POSITIVE and not all(v > 0 for v in values):
        raise ValueError(f"env config {key}={value!r} must be > 0")


def _check_grid(value) -> None:
    shape = "{'ped_speed': (start, stop, step), 'ped_distance': (start, stop, step)}"
    if not isinstance(value, dict) or set(value) != set(GRID_AXES):
        raise ValueError(f"env config train_grid={value!r} must be {shape}")
    for axis in GRID_AXES:
        triple = value[axis]
        if isinstance(triple, (str, bytes)) or not hasattr(triple, "__len__") or len(triple) != 3:
            raise ValueError(f"env config train_grid {axis}={triple!r} must be (start, stop, step)")
        start, stop, step = (_number(f"train_grid {axis}", v) for v in triple)
        if not step > 0:
            raise ValueError(f"env config train_grid {axis}={triple!r}: step must be > 0")
        if stop < start or start < 0:
            raise ValueError(f"env config train_grid {axis}={triple!r}: needs 0 <= start <= stop")


def check_full_config(cfg: dict, defaults: dict) -> dict:
    """Check a complete env config (``defaults``, the env's ``default_config()``, plus overrides);
    returns it."""
    unknown = sorted(set(cfg) - set(defaults))
    if unknown:
        raise ValueError(f"unknown env config key(s) {unknown}; valid keys: {', '.join(sorted(defaults))}")
    for key, default in defaults.items():
        if key not in cfg:
            raise ValueError(f"env config lacks key {key!r}")
        _check_key(key, cfg[key], default)

    sim, pol = cfg["simulation_frequency"], cfg["policy_frequency"]
    if not (sim >= pol and sim % pol == 0):
        raise ValueError(
            f"env config simulation_frequency={sim!r} must be a positive multiple of policy_frequency={pol!r}"
        )
    step, top = cfg["speed_step_kmh"], cfg["max_speed_kmh"]
    if not (top >= step and abs(top / step - round(top / step)) < 1e-9):
        raise ValueError(f"env config max_speed_kmh={top!r} must be a positive multiple of speed_step_kmh={step!r}")
    if cfg["initial_speed_kmh"] > top:
        raise ValueError(f"env config initial_speed_kmh={cfg['initial_speed_kmh']!r} exceeds max_speed_kmh={top!r}")
    if not 0 < cfg["ped_position"] < cfg["goal_distance"]:
        raise ValueError(
            f"env config ped_position={cfg['ped_position']!r} must lie in (0, goal_distance={cfg['goal_distance']!r})"
        )
    grid = cfg["train_grid"]
    for axis, high, name in (
        ("ped_speed", cfg["max_ped_speed"], "max_ped_speed"),
        ("ped_distance", cfg["ped_position"], "ped_position"),
    ):
        if grid[axis][1] > high:
            raise ValueError(f"env config train_grid {axis}={grid[axis]!r} reaches beyond {name}={high!r}")
    grid_shape(cfg)
    return cfg


def grid_shape(cfg: dict) -> tuple[int, int]:
    """``(rows, columns)`` of the observation grid, or ``ValueError`` if the extents do not divide."""
    res = cfg["grid_resolution"]
    res_long, res_lat = (float(r) for r in res)
    if min(res_long, res_lat) <= 0:
        raise ValueError(f"env config grid_resolution={res!r}: both entries must be > 0")
    rows = (cfg["grid_ahead"] + cfg["grid_behind"]) / res_long
    cols = 2 * cfg["grid_side"] / res_lat
    if min(rows, cols) < 1 or abs(rows - round(rows)) > 1e-9 or abs(cols - round(cols)) > 1e-9:
        raise ValueError(
            f"env config grid_ahead={cfg['grid_ahead']:g} + grid_behind={cfg['grid_behind']:g} and 2 * grid_side="
            f"{2 * cfg['grid_side']:g} must be positive whole multiples of grid_resolution={res!r}"
        )
    return int(round(rows)), int(round(cols))
