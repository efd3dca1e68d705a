"""Scene grids of the scenario-1 pedestrian crossing (CARLA-CTS 1.0, scenario 1).

A scene is a pair ``(ped_speed, ped_distance)``:

- ``ped_speed`` [m/s]: walking speed of the pedestrian once it starts crossing;
- ``ped_distance`` [m]: the pedestrian starts when the car's longitudinal distance to it falls
  below this value; ``0`` means it never starts.

Grids (from the authors' benchmark code):

- training: ``ped_speed`` 0.6 .. 2.0 step 0.1 (15 values) x ``ped_distance`` 0 .. 40 step 1 (41) = 615;
- test: ``ped_speed`` 0.25 .. 2.85 step 0.1 (27) x ``ped_distance`` 4.75 .. 49.75 step 1 (46) = 1242.

Values are rounded so that they compare equal to their decimal literals (``0.9``, not
``0.9000000000000001``).
"""

from __future__ import annotations

import math
from numbers import Real

# (start, stop, step), both ends included.
TRAIN_PED_SPEEDS = (0.6, 2.0, 0.1)
TRAIN_PED_DISTANCES = (0.0, 40.0, 1.0)
TEST_PED_SPEEDS = (0.25, 2.85, 0.1)
TEST_PED_DISTANCES = (4.75, 49.75, 1.0)

Scene = tuple[float, float]


def grid_values(start: float, stop: float, step: float, decimals: int = 6) -> list[float]:
    """Values ``start, start + step, ..., stop`` (both ends included), rounded to ``decimals``."""
    if not step > 0:
        raise ValueError(f"step={step!r} must be > 0")
    if stop < start:
        raise ValueError(f"stop={stop!r} must be >= start={start!r}")
    count = int(round((stop - start) / step)) + 1
    # Multiplying (not accumulating) keeps the error from growing with the index.
    return [round(start + k * step, decimals) for k in range(count)]


def scene_grid(speeds: tuple[float, float, float], distances: tuple[float, float, float]) -> list[Scene]:
    """Cartesian product of two ``(start, stop, step)`` ranges, speed-major."""
    return [(s, d) for s in grid_values(*speeds) for d in grid_values(*distances)]


def paper_train_scenes() -> list[Scene]:
    """The authors' 615 training scenes ``(ped_speed, ped_distance)``: the env's default
    ``train_grid``. A configured env's own grid is ``PedestrianCrossingEnv.train_scenes()``."""
    return scene_grid(TRAIN_PED_SPEEDS, TRAIN_PED_DISTANCES)


def paper_test_scenes() -> list[Scene]:
    """The authors' 1242 test scenes ``(ped_speed, ped_distance)`` of scenario 1."""
    return scene_grid(TEST_PED_SPEEDS, TEST_PED_DISTANCES)


def _as_float(name: str, value, low: float, high: float, unit: str) -> float:
    accepted = f"accepted range is [{low:g}, {high:g}] {unit}"
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}={value!r} is not a number; {accepted}")
    value = float(value)
    if not math.isfinite(value) or not low <= value <= high:
        raise ValueError(f"{name}={value!r} is outside the physical range; {accepted}")
    return value


def validate_scene(ped_speed, ped_distance, max_ped_speed: float, max_ped_distance: float) -> Scene:
    """Return the scene as floats, or raise ``ValueError`` naming the value and the accepted range.

    :param max_ped_speed: largest accepted walking speed [m/s]
    :param max_ped_distance: largest accepted trigger distance [m] (the pedestrian's distance
        from the car's start: beyond it the trigger could never be "reached")
    """
    return (
        _as_float("ped_speed", ped_speed, 0.0, max_ped_speed, "m/s"),
        _as_float("ped_distance", ped_distance, 0.0, max_ped_distance, "m"),
    )
