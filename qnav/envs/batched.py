"""Scenario 1 in arrays: N pedestrian-crossing scenes stepped together in numpy (float64).

:class:`BatchedCrossing` computes what :class:`~qnav.envs.pedestrian_crossing.PedestrianCrossingEnv` computes on
highway-env 1.12.1, for many scenes at once and without highway-env's per-vehicle Python: the same
observations, rewards and reward terms, termination and truncation steps, and info fields. The scalar env stays
the reference (and renders); ``tests/test_batched.py`` checks the two against each other on the training grid,
the test grid and random scenes, with random and scripted actions, for the env options that change the dynamics.

What is reproduced, operation by operation, from highway-env 1.12.1 (``highway_env/vehicle/controller.py``,
``kinematics.py``, ``objects.py``, ``road/road.py``, ``utils.py``) and the env (``pedestrian_crossing.py``):

- the decision (``DiscreteMetaAction.act`` -> ``MDPVehicle.act``): accelerate / decelerate set the target speed
  to the speed grid's entry one above / below ``speed_to_index(speed)`` (rounded half to even, clipped to the
  grid), maintain keeps it; every frame ``ControlledVehicle.act`` then computes the steering
  (``steering_control``: lateral and heading proportional controllers on the lane) and the acceleration
  (``speed_control``: ``(target - v) / speed_tau``), and ``Vehicle.clip_actions`` clips them (a crashed car
  brakes to a stop, speeds beyond +-40 m/s are not accelerated further);
- the frame (``simulation_frequency``): the pedestrian moves first (it starts once the car's longitudinal
  distance falls below ``ped_distance``, walks, stops on the far side), then ``Road.step``: ``Vehicle.step``'s
  bicycle model (``beta = arctan(tan(delta) / 2)``, position, pending impact, heading, speed) and
  ``RoadObject.handle_collisions`` against the pedestrian: the centre-distance pre-check, then
  ``utils.are_polygons_intersecting`` (separating axes, with the predicted contact within the frame), whose
  translation becomes the car's ``impact``, applied (and the car marked crashed) on its next ``step``;
- the decision ends early at a collision or at the goal, as ``PedestrianCrossingEnv._simulate`` does; then the
  reward terms, the "car intention" grid and the scalars, ``terminated`` / ``truncated`` and the info.

Two things are not recomputed because they cannot change anything here: ``get_closest_lane_index`` (the lane
the car is on is stored by highway-env but read only by rendering and other traffic; the target lane is fixed)
and ``ControlledVehicle.follow_road`` (which switches lanes only past the lane's end, which the car never
reaches before the goal ends the episode: refused below where it could). On the lane centre with heading 0 -- as
the car always is before a collision, since its lane is straight and along x -- highway-env's steering is
exactly 0 and the bicycle model moves the car by exactly ``v dt`` along x; those scenes take that path, and the
full controller and bicycle model run for the others (a car put off the centre by hand, or after an impact).

Floating point: every quantity is computed with the same operations in the same order as highway-env and the
env, so the results are the same numbers, not merely close. Two of highway-env's operations go through BLAS
(``np.dot`` / ``np.linalg.norm`` of 2-vectors, and the 2x2 rotation of the polygons), whose fused multiply-adds
can round differently from a product and a sum: they are computed here the plain way where that is provably
the same (an exactly axis-aligned axis or a rotation by exactly 0), and by the very numpy call highway-env makes
otherwise (the collision pre-check's distance near its threshold, a tilted polygon).

Refused, with one line naming the option (``ValueError``): ``road_margin + goal_tolerance`` of at most half a
car length (the car could pass the lane's end before the goal, where highway-env switches it to the oncoming
lane), and ``render_mode``. Rendering settings are accepted and change nothing (nothing is rendered here; the
scalar env renders and records GIFs).
"""

from __future__ import annotations

import math
from numbers import Integral

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, StraightLane
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from qnav.envs.env_config import check_full_config
from qnav.envs.pedestrian_crossing import (
    ACCELERATE,
    DECELERATE,
    EVENT_TERMS,
    GRID_CHANNELS,
    KMH,
    MAINTAIN,
    REWARD_TERMS,
    PedestrianCrossingEnv,
)
from qnav.envs.scenes import scene_grid, validate_scene

# highway-env's constants, read from its classes (Vehicle, ControlledVehicle, AbstractLane, utils.not_zero)
CAR_LENGTH, CAR_WIDTH = float(Vehicle.LENGTH), float(Vehicle.WIDTH)
MAX_SPEED, MIN_SPEED = Vehicle.MAX_SPEED, Vehicle.MIN_SPEED
KP_LATERAL, KP_HEADING = ControlledVehicle.KP_LATERAL, ControlledVehicle.KP_HEADING
TAU_PURSUIT = ControlledVehicle.TAU_PURSUIT
MAX_STEERING = ControlledVehicle.MAX_STEERING_ANGLE
NOT_ZERO_EPS = 1e-2  # utils.not_zero's default
ACTION_VALUE = np.array([1.0, 0.0, -1.0])  # the "previous speed action" scalar of ACCELERATE, MAINTAIN, DECELERATE
SEPARATION_MARGIN = 1e-6  # [m] see BatchedCrossing.half_x
BLOCKS_UP_TO = 24  # the pedestrian's cells as a block per scene up to this many scenes, one array operation beyond
# grids of cars on the lane centre copied from a kept road-only grid up to this many scenes; beyond, zeros and the
# road channel were faster (measured: 12 against 48 us at 16 scenes, 4.7 against 2.9 ms at 256)
COPY_UP_TO = 64
# a decision's frame loop in Python floats, one scene after the other, up to this many scenes (usually one to three
# are near the pedestrian or the goal); beyond, the loop in arrays. A frame in arrays is some forty numpy calls
# whatever the number of scenes, in Python floats some thirty float operations per scene; 8 is set by that count,
# not tuned (docs/batched-env.md#third-speed-round)
SCALAR_UP_TO = 8


def polygon(position: np.ndarray, heading: float, length: float, width: float) -> np.ndarray:
    """``RoadObject.polygon`` of highway-env, the same numpy calls: the closed corner list ``(5, 2)``."""
    points = np.array(
        [[-length / 2, -width / 2], [-length / 2, +width / 2], [+length / 2, +width / 2], [+length / 2, -width / 2]]
    ).T
    c, s = np.cos(heading), np.sin(heading)
    rotation = np.array([[c, -s], [s, c]])
    points = (rotation @ points).T + np.tile(position, (4, 1))
    return np.vstack([points, points[0:1]])


def _interval_distance(min_a, max_a, min_b, max_b):
    """``utils.interval_distance``, elementwise."""
    return np.where(min_a < min_b, min_b - max_a, min_a - max_b)


def polygons_intersecting(a: np.ndarray, b: np.ndarray, disp_a: np.ndarray, disp_b: np.ndarray):
    """``utils.are_polygons_intersecting`` for ``m`` polygon pairs ``a, b (m, 5, 2)`` moving by ``disp (m, 2)``:
    ``(intersecting (m,), will_intersect (m,), translation (m, 2))`` (translation: zeros where not
    ``will_intersect``). Pairs whose edges are not all exactly axis-aligned go to highway-env's own function (the
    plain products and sums below equal its BLAS dot products only on such axes)."""
    m = len(a)
    p1 = np.concatenate([a[:, :-1], b[:, :-1]], axis=1)  # (m, 8, 2): both polygons' edges, in highway-env's order
    p2 = np.concatenate([a[:, 1:], b[:, 1:]], axis=1)
    nx = -p2[..., 1] + p1[..., 1]
    ny = p2[..., 0] - p1[..., 0]
    aligned = ((nx == 0) | (ny == 0)).all(axis=1)
    norm = np.sqrt(nx * nx + ny * ny)
    nx, ny = nx / norm, ny / norm
    # projections of every corner (the closing point repeats the first) on every axis: (m, 5, 8)
    proj_a = a[..., 0, None] * nx[:, None, :] + a[..., 1, None] * ny[:, None, :]
    proj_b = b[..., 0, None] * nx[:, None, :] + b[..., 1, None] * ny[:, None, :]
    min_a, max_a = proj_a.min(axis=1), proj_a.max(axis=1)
    min_b, max_b = proj_b.min(axis=1), proj_b.max(axis=1)
    separated = _interval_distance(min_a, max_a, min_b, max_b) > 0
    rel = disp_a - disp_b
    vp = nx * rel[:, 0, None] + ny * rel[:, 1, None]
    swept_min = np.where(vp < 0, min_a + vp, min_a)
    swept_max = np.where(vp < 0, max_a, max_a + vp)
    distance = _interval_distance(swept_min, swept_max, min_b, max_b)
    intersecting = ~separated.any(axis=1)
    will = ~(distance > 0).any(axis=1)
    # the translation along the axis of least overlap (the first such axis), pointing from b to a
    k = np.argmin(np.abs(distance), axis=1)
    rows = np.arange(m)
    min_distance = np.abs(distance[rows, k])
    ca, cb = a[:, :4], b[:, :4]
    d = (((ca[:, 0] + ca[:, 1]) + ca[:, 2]) + ca[:, 3]) / 4 - (((cb[:, 0] + cb[:, 1]) + cb[:, 2]) + cb[:, 3]) / 4
    ax, ay = nx[rows, k], ny[rows, k]
    flip = ~(d[:, 0] * ax + d[:, 1] * ay > 0)
    ax, ay = np.where(flip, -ax, ax), np.where(flip, -ay, ay)
    translation = np.where(will[:, None], np.stack([min_distance * ax, min_distance * ay], axis=1), 0.0)
    for i in (~aligned).nonzero()[0]:
        hit, will_hit, move = utils.are_polygons_intersecting(a[i], b[i], disp_a[i], disp_b[i])
        intersecting[i], will[i] = hit, will_hit
        translation[i] = move if will_hit else 0.0
    return intersecting, will, translation


def polygons_intersecting_one(a, b, disp_a, disp_b):
    """:func:`polygons_intersecting` for one pair, on Python floats: ``a, b`` the closed corner lists (5 points
    ``(x, y)``), ``disp_a, disp_b`` the displacements ``(x, y)``; returns ``(intersecting, will_intersect,
    (tx, ty))``, or None where an edge is not exactly axis-aligned (the caller then asks highway-env's function).
    The same operations in the same order (a product is the same rounded number in Python as in numpy)."""
    axes = []
    for poly in (a, b):
        for (p1x, p1y), (p2x, p2y) in zip(poly[:-1], poly[1:], strict=True):
            nx, ny = -p2y + p1y, p2x - p1x
            if not (nx == 0 or ny == 0):
                return None
            norm = math.sqrt(nx * nx + ny * ny)
            axes.append((nx / norm, ny / norm))
    rel_x, rel_y = disp_a[0] - disp_b[0], disp_a[1] - disp_b[1]
    intersecting = will = True
    distances = []
    for nx, ny in axes:
        proj_a = [px * nx + py * ny for px, py in a]
        proj_b = [px * nx + py * ny for px, py in b]
        min_a, max_a, min_b, max_b = min(proj_a), max(proj_a), min(proj_b), max(proj_b)
        if (min_b - max_a if min_a < min_b else min_a - max_b) > 0:
            intersecting = False
        vp = nx * rel_x + ny * rel_y
        swept_min, swept_max = (min_a + vp, max_a) if vp < 0 else (min_a, max_a + vp)
        distance = min_b - swept_max if swept_min < min_b else swept_min - max_b
        if distance > 0:
            will = False
        distances.append(abs(distance))
    if not will:
        return intersecting, False, (0.0, 0.0)
    k = distances.index(min(distances))  # np.argmin: the first of the least
    ax, ay = axes[k]
    dx = (((a[0][0] + a[1][0]) + a[2][0]) + a[3][0]) / 4 - (((b[0][0] + b[1][0]) + b[2][0]) + b[3][0]) / 4
    dy = (((a[0][1] + a[1][1]) + a[2][1]) + a[3][1]) / 4 - (((b[0][1] + b[1][1]) + b[2][1]) + b[3][1]) / 4
    if not dx * ax + dy * ay > 0:
        ax, ay = -ax, -ay
    return intersecting, True, (distances[k] * ax, distances[k] * ay)


def resolve_config(config: dict | None) -> dict:
    """The env's full config (``default_config()`` with ``config`` merged in), checked as the scalar env checks
    it, plus the batched simulation's own refusals (see the module docstring)."""
    if config is not None and not isinstance(config, dict):
        raise TypeError(f"env config must be a dict of overrides, got {config!r}")
    defaults = PedestrianCrossingEnv.default_config()
    cfg = check_full_config({**defaults, **(config or {})}, defaults)
    half_car = AbstractLane.VEHICLE_LENGTH / 2
    if cfg["road_margin"] + cfg["goal_tolerance"] <= half_car:
        raise ValueError(
            f"env config road_margin={cfg['road_margin']!r} with goal_tolerance={cfg['goal_tolerance']!r} is not "
            f"supported by the batched env: their sum must exceed {half_car:g} m (else the car can pass the lane's "
            "end before the goal, where highway-env switches lanes); use the highway-env env"
        )
    return cfg


class BatchedCrossing:
    """``capacity`` scenes of scenario 1, each a slot that :meth:`reset` starts and :meth:`step` advances.

    Observations are batches of the scalar env's: ``{"grid": float32 (n, C, H, W), "scalars": float32 (n, 3)}``
    for the ``n`` slots addressed; info is a dict of arrays (``reward_terms`` a dict of arrays). ``config``,
    ``observation_space`` and ``action_space`` are the scalar env's (one scene), so code that reads them from an
    env reads them from here too. A scene's episode depends on its scene and actions only (the scalar env's seed
    draws nothing once the scene is given). A slot whose episode has ended must be reset before it steps again.
    """

    # the state a decision's frames change, gathered per decision and written back after it
    FRAME_STATE = (
        "x",
        "y",
        "heading",
        "speed",
        "target",
        "steering",
        "walking",
        "arrived",
        "ped_y",
        "ped_speed",
        "crashed",
        "has_impact",
        "impact",
        "trail_length",
    )

    def __init__(self, capacity: int, config: dict | None = None) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, Integral) or capacity < 1:
            raise ValueError(f"capacity={capacity!r} must be a positive integer (the number of scenes)")
        cfg = resolve_config(config)
        self.config = cfg
        self.capacity = n = int(capacity)
        reference = PedestrianCrossingEnv(config=cfg)  # the spaces, exactly as the scalar env defines them
        self.observation_space, self.action_space = reference.observation_space, reference.action_space
        self.reward_bound = reference.reward_bound
        self.step_term_multiplier = reference.step_term_multiplier
        reference.close()

        self.frames = int(cfg["simulation_frequency"] // cfg["policy_frequency"])
        self.dt = 1.0 / cfg["simulation_frequency"]
        speeds_kmh = np.arange(0.0, cfg["max_speed_kmh"] + cfg["speed_step_kmh"] / 2, cfg["speed_step_kmh"])
        self.target_speeds = speeds_kmh * KMH  # SpeedAction's target_speeds
        self.kp_a = 1.0 / cfg["speed_tau"]  # EgoVehicle.KP_A
        self.initial_speed = cfg["initial_speed_kmh"] * KMH
        # MDPVehicle.__init__ then the env: the target is the speed grid's entry nearest the initial speed
        self.initial_target = float(self.target_speeds[self._speed_index(np.array([self.initial_speed]))[0]])
        # Vehicle.clip_actions limits the acceleration only beyond +-MAX_SPEED. The speed moves towards targets
        # in [0, top] by a fraction kp_a * dt of the gap per frame; with that fraction at most 1 it never leaves
        # [0, top] by more than rounding, so below MAX_SPEED (with a margin) the clip cannot act.
        self.clip_free = bool(self.target_speeds[-1] < MAX_SPEED - 1 and self.kp_a * self.dt <= 1)
        # The travelled path of a car that only ever drove straight ahead: with a gain below 1 its speed never
        # turns negative, so the past x positions never decrease, and while one frame moves it less than a grid
        # row their rows are a contiguous run, from the latest past position's row to the start's.
        self.simple_trails = bool(
            self.clip_free
            and self.kp_a * self.dt < 1 - 1e-9
            and self.target_speeds[-1] * self.dt < float(cfg["grid_resolution"][0]) * (1 - 1e-6)
        )
        # the road as PedestrianCrossingEnv._reset builds it (the lane's own arithmetic gives its points)
        width, margin = cfg["lane_width"], cfg["road_margin"]
        lane = StraightLane([-margin, width / 2], [cfg["goal_distance"] + margin, width / 2], width=width)
        if not (lane.direction[0] == 1.0 and lane.direction[1] == 0.0):  # always so; the shortcuts rely on it
            raise AssertionError(f"lane direction {lane.direction} is not exactly along x")
        self.lane_y = float(lane.start[1])
        self.lane_heading = float(lane.heading)
        self.start = lane.position(margin, 0.0)
        self.goal = lane.position(margin + cfg["goal_distance"], 0.0)
        # the frame loop in Python floats (see _frames_one): the clip inactive, the lane's heading exactly 0
        self.scalar_frames = bool(self.clip_free and self.lane_heading == 0.0)
        # below this x the goal cannot be reached: the distance to it exceeds the tolerance by 1 m
        self.goal_near_x = self.goal[0] - cfg["goal_tolerance"] - 1.0
        # the pedestrian (Pedestrian.__init__): a square of ped_size heading across the road from a fixed x
        size = float(cfg["ped_size"])
        self.ped_size = size
        self.ped_x = float(cfg["ped_position"])
        self.ped_stop = float(cfg["ped_end_lateral"])
        self.ped_sign = 1.0 if cfg["ped_end_lateral"] >= cfg["ped_start_lateral"] else -1.0
        self.ped_heading = self.ped_sign * np.pi / 2
        # Pedestrian.update's arrival, (new_y - stop) * sign >= 0, is new_y >= stop (walking towards +y) or
        # new_y <= stop (towards -y): a difference has the sign of the comparison, and * +-1 is exact; the
        # position it keeps, stop if arrived else new_y, is then min(new_y, stop) or max(new_y, stop)
        self._reached = np.greater_equal if self.ped_sign > 0 else np.less_equal
        self._bounded = np.minimum if self.ped_sign > 0 else np.maximum
        self.ped_offsets = polygon(np.zeros(2), self.ped_heading, size, size)[:4]  # (rotation @ points).T
        self.ped_direction = np.array([np.cos(self.ped_heading), np.sin(self.ped_heading)])
        self.car_offsets = polygon(np.zeros(2), 0.0, CAR_LENGTH, CAR_WIDTH)[:4]
        # the same as Python floats, for _collide_one
        self._car_offsets, self._ped_offsets = self.car_offsets.tolist(), self.ped_offsets.tolist()
        self._ped_direction = self.ped_direction.tolist()
        self.diagonals = (np.sqrt(CAR_LENGTH**2 + CAR_WIDTH**2) + np.sqrt(size**2 + size**2)) / 2
        # A car with heading 0 and the pedestrian are boxes along x and y: the separating-axis test of
        # utils.are_polygons_intersecting finds them apart (no contact now, none within the frame) whenever their
        # centres are farther apart along x or y than the half sizes plus both frame displacements; with a
        # margin far above the rounding of its projections (1e-6 m), such pairs skip the polygon check, which
        # would return no contact for them.
        self.half_x = CAR_LENGTH / 2 + size / 2 + SEPARATION_MARGIN
        self.half_y = CAR_WIDTH / 2 + size / 2 + SEPARATION_MARGIN

        # observation geometry (CarIntentionObservation)
        self.res_long, self.res_lat = (float(r) for r in cfg["grid_resolution"])
        self.ahead, self.side = float(cfg["grid_ahead"]), float(cfg["grid_side"])
        self.speed_channel = bool(cfg["ped_speed_channel"])
        self.grid_shape = self.observation_space["grid"].shape
        rows, cols = np.arange(self.grid_shape[1]), np.arange(self.grid_shape[2])
        self._a = self.ahead - (rows + 0.5) * self.res_long
        self._a_top = self.ahead - rows * self.res_long
        self._l = -self.side + (cols + 0.5) * self.res_lat
        self._road_on_lane = self._road_profile(np.array([self.lane_y]))[0]
        # the grid of cars on the lane centre before the other channels are drawn, and their lane column
        self._on_lane_grids = np.zeros((min(n, COPY_UP_TO), *self.grid_shape), dtype=np.float32)
        self._on_lane_grids[:, 0] = self._road_on_lane
        lane_column = int(np.floor((self.lane_y - self.lane_y + self.side) / self.res_lat))
        self._lane_column = lane_column if 0 <= lane_column < self.grid_shape[2] else None

        # state, one entry per slot
        self.x, self.y = np.zeros(n), np.zeros(n)
        self.heading, self.speed, self.target, self.steering = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self.impact = np.zeros((n, 2))
        self.has_impact, self.crashed = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.ped_y, self.ped_speed = np.zeros(n), np.zeros(n)
        self.walk_speed, self.walk_step, self.trigger = np.zeros(n), np.zeros(n), np.zeros(n)
        self.walking, self.arrived = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.max_trail = cfg["max_steps"] * self.frames + 1
        self.trail_x, self.trail_y = np.zeros((n, self.max_trail)), np.zeros((n, self.max_trail))
        self.trail_length = np.zeros(n, dtype=np.intp)
        self.trail_straight = np.zeros(n, dtype=bool)  # every past position on the lane centre, x never decreasing
        self.last_reward = np.zeros(n)
        self.last_action = np.full(n, MAINTAIN, dtype=np.intp)
        self.crash_speed = np.full(n, np.nan)  # NaN: no collision yet
        self.policy_steps = np.zeros(n, dtype=np.intp)
        self.scenes = np.zeros((n, 2))
        self.started = np.zeros(n, dtype=bool)
        self.done = np.zeros(n, dtype=bool)  # the episode ended (terminated or truncated)

    def __len__(self) -> int:
        """The number of slots (as a list of that many scalar envs has)."""
        return self.capacity

    # ------------------------------------------------------------------ scenes
    def train_scenes(self) -> list[tuple[float, float]]:
        """The scenes of ``config["train_grid"]`` (as ``PedestrianCrossingEnv.train_scenes``)."""
        grid = self.config["train_grid"]
        return scene_grid(tuple(grid["ped_speed"]), tuple(grid["ped_distance"]))

    def _slots(self, index, count: int | None = None) -> np.ndarray:
        if index is None:
            return np.arange(self.capacity if count is None else count)
        index = np.asarray(index)
        if index.ndim != 1 or not (np.issubdtype(index.dtype, np.integer) or len(index) == 0):
            raise ValueError(f"index must be a 1-d array of slot numbers, got {index!r}")
        if len(index):
            # increasing (as callers pass them): no repeats, and the ends bound the range
            increasing = len(index) == 1 or bool((index[1:] > index[:-1]).all())
            low, high = (index[0], index[-1]) if increasing else (index.min(), index.max())
            if low < 0 or high >= self.capacity:
                raise ValueError(f"slot index out of range [0, {self.capacity}): {index!r}")
            if not increasing and len(np.unique(index)) != len(index):
                raise ValueError(f"slot index has repeated slots: {index!r}")
        return index.astype(np.intp, copy=False)

    # ------------------------------------------------------------------ reset
    def reset(self, scenes, index=None):
        """Start ``scenes[k] = (ped_speed, ped_distance)`` in slot ``index[k]`` (default: slots ``0 .. n-1``);
        returns ``(obs, info)`` of those slots, as the scalar env's ``reset`` returns them per scene."""
        cfg = self.config
        scenes = [validate_scene(s, d, cfg["max_ped_speed"], cfg["ped_position"]) for s, d in scenes]
        idx = self._slots(index, len(scenes))
        if len(idx) != len(scenes):
            raise ValueError(f"need one slot per scene: {len(scenes)} scenes, {len(idx)} slots")
        if len(scenes) > self.capacity:
            raise ValueError(f"{len(scenes)} scenes do not fit {self.capacity} slots")
        scene = np.array(scenes, dtype=float).reshape(len(idx), 2)
        self.scenes[idx] = scene
        self.x[idx], self.y[idx] = self.start
        self.heading[idx] = self.lane_heading
        self.speed[idx] = self.initial_speed
        self.target[idx] = self.initial_target
        self.steering[idx] = 0.0
        self.impact[idx] = 0.0
        self.has_impact[idx] = self.crashed[idx] = False
        self.ped_y[idx], self.ped_speed[idx] = cfg["ped_start_lateral"], 0.0
        self.walk_speed[idx], self.trigger[idx] = scene[:, 0], scene[:, 1]
        self.walk_step[idx] = self.ped_sign * scene[:, 0] * self.dt  # Pedestrian.update's step, per frame
        self.walking[idx] = self.arrived[idx] = False
        self.trail_x[idx, 0], self.trail_y[idx, 0] = self.start
        self.trail_length[idx] = 1
        self.trail_straight[idx] = True
        self.last_reward[idx] = 0.0
        self.last_action[idx] = MAINTAIN
        self.crash_speed[idx] = np.nan
        self.policy_steps[idx] = 0
        self.started[idx] = True
        status = self._status(idx)
        self.done[idx] = False
        zeros = np.zeros(len(idx))
        return self._observe(idx), self._info(idx, status, dict.fromkeys(REWARD_TERMS, zeros))

    # ------------------------------------------------------------------ step
    def step(self, actions, index=None):
        """One decision in slots ``index`` (default: all): ``(obs, reward, terminated, truncated, info)`` of those
        slots, as the scalar env's ``step`` returns them per scene. ``actions``: ints in {0, 1, 2}, one per slot."""
        idx = self._slots(index)
        actions = self._parse(actions, len(idx))
        if np.count_nonzero(self.started[idx]) != len(idx):
            raise RuntimeError(f"call reset() for slots {idx[~self.started[idx]].tolist()} before step()")
        if np.count_nonzero(self.done[idx]):
            raise RuntimeError(f"the episodes of slots {idx[self.done[idx]].tolist()} have ended; reset them first")
        speed_before = self.speed[idx]  # the braking term looks at the speed the action was taken at
        self._simulate(idx, actions)
        self.policy_steps[idx] += 1
        status = self._status(idx)
        terms = self._rewards(idx, actions, speed_before, status)
        total = np.zeros(len(idx))
        for name in REWARD_TERMS:  # Python's sum(terms.values()): 0 + goal + hit + ... in this order
            total = total + terms[name]
        reward = self.config["reward_scale"] * total
        self.last_reward[idx], self.last_action[idx] = reward, actions
        terminated = status["crashed"] | status["goal"]
        truncated = (self.policy_steps[idx] >= self.config["max_steps"]) & ~terminated
        self.done[idx] = terminated | truncated
        return self._observe(idx), reward, terminated, truncated, self._info(idx, status, terms)

    @staticmethod
    def _parse(actions, n: int) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (n,):
            raise ValueError(f"actions must have shape ({n},), one per slot, got {a.shape}")
        if a.dtype.kind not in "iu" or (n and (a.min() < 0 or a.max() > 2)):
            raise ValueError(
                f"actions={actions!r} are not accepted; use 0 (accelerate), 1 (maintain) or 2 (decelerate)"
            )
        return a.astype(np.intp)

    def _speed_index(self, speed: np.ndarray) -> np.ndarray:
        """``MDPVehicle.speed_to_index``: the nearest entry of the uniform speed grid, rounded half to even."""
        ts = self.target_speeds
        x = (speed - ts[0]) / (ts[-1] - ts[0])
        # np.minimum / np.maximum: np.clip's values, without its Python wrapper's cost on a few entries
        return np.minimum(np.maximum(np.round(x * (ts.size - 1)), 0), ts.size - 1).astype(np.int64)

    def _simulate(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """``PedestrianCrossingEnv._simulate``: the decision's frames, each slot stopping at a collision or the goal.

        Frame 0's act sets the targets; then the slots that can neither meet the pedestrian nor reach the goal
        within the decision take all frames at once (:meth:`_free_frames`), the others the frame loop
        (:meth:`_frame_loop`)."""
        # frame 0's act: MDPVehicle.act("FASTER" / "SLOWER") moves the target one grid step from the current speed
        change = actions != MAINTAIN
        if np.count_nonzero(change):
            g = idx[change]
            top = self.target_speeds.size - 1
            moved = self._speed_index(self.speed[g]) + np.where(actions[change] == ACCELERATE, 1, -1)
            self.target[g] = self.target_speeds[np.minimum(np.maximum(moved, 0), top)]
        busy = self._free_frames(idx) if self.clip_free else idx
        if len(busy):
            self._frame_loop(busy)

    def _free_frames(self, idx: np.ndarray) -> np.ndarray:
        """All frames of the decision at once for the slots whose car is on the lane centre with heading 0 and no
        pending impact, and that stay clear of the pedestrian's collision pre-check and of the goal throughout:
        for them each frame is ``v += kp_a (target - v) dt`` after ``x += v dt`` (steering exactly 0, the clip
        inactive), the pedestrian walks as it would, and nothing ends the decision early. The same operations as
        the frame loop, in the same order. Returns the other slots."""
        dt, frames, kp_a = self.dt, self.frames, self.kp_a
        x, speed, target = self.x[idx], self.speed[idx], self.target[idx]
        xs, vs = np.empty((frames + 1, len(idx))), np.empty((frames + 1, len(idx)))
        xs[0], vs[0] = x, speed
        for f in range(frames):  # written straight into the frame's rows (out=): the same operations, no copies
            acceleration = kp_a * (target - vs[f])
            np.add(xs[f], vs[f] * dt, out=xs[f + 1])
            np.add(vs[f], acceleration * dt, out=vs[f + 1])
        x, speed = xs[frames], vs[frames]
        after, threshold = xs[1:], self.diagonals + vs[1:] * dt
        free = (self.y[idx] == self.lane_y) & (self.heading[idx] == self.lane_heading) & ~self.has_impact[idx]
        free &= ~(after >= self.goal_near_x).any(axis=0)
        near_x = np.abs(self.ped_x - after) <= threshold
        if not np.count_nonzero(free):
            return idx
        # Pedestrian.update, each frame before the car moves (the car's position before frame f is xs[f])
        walking, arrived, ped_y = self.walking[idx], self.arrived[idx], self.ped_y[idx]
        starts = (np.abs(self.ped_x - xs[:-1]) < self.trigger[idx]) & ~arrived
        moves = np.count_nonzero(walking) or np.count_nonzero(starts)
        if moves:
            # all frames at once. Once started, the pedestrian walks every frame until it arrives; then it stays at
            # the stop and walks no more. Its position after k walking frames is ped_y + step + ... + step, added
            # in turn (np.cumsum is a running sum, the frame loop's order); bounded, that is the stop from its
            # arrival on. Slots that had arrived never start (``starts`` excludes them).
            started = np.logical_or.accumulate(starts, axis=0) | walking  # walking at frame f, ignoring arrival
            sums = np.empty((frames + 1, len(idx)))
            sums[0], sums[1:] = ped_y, self.walk_step[idx]
            new_y = np.cumsum(sums, axis=0)[np.cumsum(started, axis=0), np.arange(len(idx))]
            stop = self.ped_stop
            ped_ys = np.where(started, self._bounded(new_y, stop), ped_y)
            arrived = arrived | (started & self._reached(new_y, stop)).any(axis=0)
            walking, ped_y = started[-1] & ~arrived, ped_ys[-1]
        else:
            ped_ys = ped_y[None]
        # the pre-check's centre distance is at least max(|dx|, |dy|): beyond the threshold in either, no contact;
        # nor where the boxes are apart along x or y by more than both frame displacements (see __init__)
        gap_y = np.abs(ped_ys - self.lane_y)
        apart = self._apart(np.abs(self.ped_x - after), gap_y, vs[1:], self.walk_speed[idx])  # walk_speed >= its speed
        free &= ~(near_x & (gap_y <= threshold) & ~apart).any(axis=0)
        if not np.count_nonzero(free):
            return idx
        k = free.nonzero()[0]
        g = idx[k]
        self.x[g], self.speed[g], self.steering[g] = x[k], speed[k], 0.0
        tlen = self.trail_length[g]
        columns = tlen[:, None] + np.arange(frames)[None]
        self.trail_x[g[:, None], columns] = after[:, k].T
        self.trail_y[g[:, None], columns] = self.lane_y
        self.trail_length[g] = tlen + frames
        if moves:
            self.walking[g], self.arrived[g], self.ped_y[g] = walking[k], arrived[k], ped_y[k]
            self.ped_speed[g] = np.where(walking[k], self.walk_speed[g], 0.0)
        else:
            self.ped_speed[g] = 0.0
        return idx[~free]

    def _frame_loop(self, idx: np.ndarray) -> None:
        """The decision's frames one by one: the slots' state gathered into local arrays; a slot that finishes
        is written back and dropped from them."""
        dt, frames, kp_a = self.dt, self.frames, self.kp_a
        ped_x, stop = self.ped_x, self.ped_stop
        (x, y, heading, speed, target, steering, walking, arrived, ped_y, ped_speed, crashed, has_impact, impact,
         tlen) = (getattr(self, k)[idx] for k in self.FRAME_STATE)  # fmt: skip
        walk_speed, walk_step, trigger = self.walk_speed[idx], self.walk_step[idx], self.trigger[idx]
        # on the lane centre with heading 0 steering_control gives exactly 0 and the car moves exactly along x
        straight = np.count_nonzero((y == self.lane_y) & (heading == self.lane_heading)) == len(idx)
        if straight and self.scalar_frames and len(idx) <= SCALAR_UP_TO:
            for i in idx.tolist():
                self._frames_one(i)
            return
        if straight:
            steering = np.zeros(len(idx))
        pending = np.count_nonzero(has_impact) > 0
        g = idx
        for _ in range(frames):
            # ControlledVehicle.act: steering_control and speed_control
            if not straight:
                steering = np.zeros(len(g))
                off = ((y != self.lane_y) | (heading != self.lane_heading)).nonzero()[0]
                self.trail_straight[g[off]] = False
                steering[off] = self._steering_control(y[off] - self.lane_y, heading[off], speed[off])
            acceleration = kp_a * (target - speed)
            # Pedestrian.update, before the car moves
            walking = walking | (~arrived & (np.abs(ped_x - x) < trigger))
            if np.count_nonzero(walking):
                new_y = ped_y + walk_step
                there = walking & self._reached(new_y, stop)
                ped_y = np.where(walking, self._bounded(new_y, stop), ped_y)
                arrived, walking = arrived | there, walking & ~there
                ped_speed = np.where(walking, walk_speed, 0.0)
            else:
                ped_speed = np.zeros(len(g))
            # Vehicle.step: clip_actions (a crashed car never steps here: its episode has ended), bicycle model
            if not self.clip_free:
                acceleration = np.where(
                    speed > MAX_SPEED,
                    np.minimum(acceleration, 1.0 * (MAX_SPEED - speed)),
                    np.where(speed < MIN_SPEED, np.maximum(acceleration, 1.0 * (MIN_SPEED - speed)), acceleration),
                )
            new_x = x + speed * dt  # speed * cos(0 + 0) * dt
            if not straight:
                t = ((steering != 0) | (heading != 0)).nonzero()[0]
                beta = np.arctan(1 / 2 * np.tan(steering[t]))
                new_x[t] = x[t] + speed[t] * np.cos(heading[t] + beta) * dt
                y = y.copy()
                y[t] = y[t] + speed[t] * np.sin(heading[t] + beta) * dt
                heading = heading.copy()
                heading[t] = heading[t] + speed[t] * np.sin(beta) / (CAR_LENGTH / 2) * dt
            x = new_x
            if pending:  # the impact predicted in the previous frame: applied, the car crashed
                x = np.where(has_impact, x + impact[:, 0], x)
                y = np.where(has_impact, y + impact[:, 1], y)
                crashed = crashed | has_impact
                has_impact = np.zeros(len(g), dtype=bool)
                pending = False
            speed = speed + acceleration * dt
            # Road.step: the car's handle_collisions with the pedestrian (the goal is not collidable)
            threshold = self.diagonals + speed * dt
            # the centre distance is at least |dx| and |dy|
            gap_x, gap_y = np.abs(ped_x - x), np.abs(ped_y - y)
            near = (gap_x <= threshold) & (gap_y <= threshold)
            if np.count_nonzero(
                near
            ):  # boxes apart along x or y by more than both displacements: no contact (see __init__)
                apart = self._apart(gap_x, gap_y, speed, ped_speed)
                near &= ~apart if straight else ~(apart & (heading == 0))
            if np.count_nonzero(near):
                crashed, has_impact, impact = self._collide(
                    near.nonzero()[0], x, y, heading, speed, ped_y, ped_speed, threshold, crashed, has_impact, impact
                )
                pending = np.count_nonzero(has_impact) > 0
            self.trail_x[g, tlen], self.trail_y[g, tlen] = x, y
            tlen = tlen + 1
            # PedestrianCrossingEnv._simulate's checks: a collision or the goal ends the decision
            finished = crashed.copy()
            close = (x >= self.goal_near_x).nonzero()[0]
            if len(close):
                finished[close] |= self._goal_at(x[close], y[close])
            if np.count_nonzero(finished):
                state = (x, y, heading, speed, target, steering, walking, arrived, ped_y, ped_speed, crashed,
                         has_impact, impact, tlen)  # fmt: skip
                done = g[finished]
                for name, value in zip(self.FRAME_STATE, state, strict=True):
                    getattr(self, name)[done] = value[finished]
                self.crash_speed[g[crashed]] = speed[crashed]
                keep = ~finished
                g = g[keep]
                if not len(g):
                    return
                (x, y, heading, speed, target, steering, walking, arrived, ped_y, ped_speed, crashed, has_impact,
                 impact, tlen) = (value[keep] for value in state)  # fmt: skip
                walk_speed, walk_step, trigger = walk_speed[keep], walk_step[keep], trigger[keep]
                pending = np.count_nonzero(has_impact) > 0
        state = (x, y, heading, speed, target, steering, walking, arrived, ped_y, ped_speed, crashed, has_impact,
                 impact, tlen)  # fmt: skip
        for name, value in zip(self.FRAME_STATE, state, strict=True):
            getattr(self, name)[g] = value

    def _frames_one(self, i: int) -> None:
        """:meth:`_frame_loop` for one slot whose car is on the lane centre with heading 0 (``straight`` there),
        with the clip inactive (``clip_free``): the same operations in the same order on Python floats, which
        round as numpy's float64 elementwise operations do (IEEE 754 double, round to nearest; no fused
        multiply-add in either); the collision check by :meth:`_collide_one`."""
        dt, kp_a, ped_x, stop, toward = self.dt, self.kp_a, self.ped_x, self.ped_stop, self.ped_sign > 0
        x, y, heading = float(self.x[i]), float(self.y[i]), float(self.heading[i])
        speed, target = float(self.speed[i]), float(self.target[i])
        walking, arrived, ped_y = bool(self.walking[i]), bool(self.arrived[i]), float(self.ped_y[i])
        ped_speed, crashed, has_impact = float(self.ped_speed[i]), bool(self.crashed[i]), bool(self.has_impact[i])
        impact_x, impact_y = (float(v) for v in self.impact[i])
        walk_speed, walk_step, trigger = float(self.walk_speed[i]), float(self.walk_step[i]), float(self.trigger[i])
        tlen = int(self.trail_length[i])
        trail_x, trail_y = self.trail_x[i], self.trail_y[i]
        diagonals, goal_near_x = self.diagonals, self.goal_near_x
        (goal_x, goal_y), tolerance = self.goal.tolist(), self.config["goal_tolerance"]
        for _ in range(self.frames):
            acceleration = kp_a * (target - speed)
            # Pedestrian.update, before the car moves
            walking = walking or (not arrived and abs(ped_x - x) < trigger)
            if walking:
                new_y = ped_y + walk_step
                there = new_y >= stop if toward else new_y <= stop
                # np.minimum / np.maximum: the second argument where the two are equal (signed zeros)
                ped_y = (new_y if new_y < stop else stop) if toward else (new_y if new_y > stop else stop)
                if there:
                    arrived, walking = True, False
                ped_speed = walk_speed if walking else 0.0
            else:
                ped_speed = 0.0
            x = x + speed * dt
            if has_impact:  # the impact predicted in the previous frame: applied, the car crashed
                x, y = x + impact_x, y + impact_y
                crashed, has_impact = True, False
            speed = speed + acceleration * dt
            threshold = diagonals + speed * dt
            gap_x, gap_y = abs(ped_x - x), abs(ped_y - y)
            if gap_x <= threshold and gap_y <= threshold:
                reach = (abs(speed) + abs(ped_speed)) * dt
                if not (gap_x > self.half_x + reach or gap_y > self.half_y + reach):
                    hit, will, move = self._collide_one(x, y, heading, speed, ped_y, ped_speed, threshold)
                    if will:
                        (impact_x, impact_y), has_impact = move, True
                    crashed = crashed or hit
            trail_x[tlen], trail_y[tlen] = x, y
            tlen += 1
            # PedestrianCrossingEnv._simulate's checks: a collision or the goal ends the decision
            finished = crashed
            if x >= goal_near_x and not finished:  # _goal_at, _distance
                gx, gy = goal_x - x, goal_y - y
                finished = (abs(gx) if gy == 0 else math.hypot(gx, gy)) <= tolerance or x >= goal_x
            if finished:
                break
        self.x[i], self.y[i], self.heading[i], self.speed[i], self.target[i] = x, y, heading, speed, target
        self.steering[i], self.walking[i], self.arrived[i], self.ped_y[i] = 0.0, walking, arrived, ped_y
        self.ped_speed[i], self.crashed[i], self.has_impact[i] = ped_speed, crashed, has_impact
        self.impact[i], self.trail_length[i] = (impact_x, impact_y), tlen
        if crashed:
            self.crash_speed[i] = speed

    def _collide_one(self, x, y, heading, speed, ped_y, ped_speed, threshold) -> tuple[bool, bool, tuple]:
        """:meth:`_collide` for one car with heading 0: ``(intersecting, will_intersect, translation)``; the
        polygon check by :func:`polygons_intersecting` on the same corners and displacements."""
        dx, dy = self.ped_x - x, ped_y - y
        distance = math.sqrt(dx * dx + dy * dy)
        if abs(distance - threshold) <= 1e-9 * max(1.0, threshold):
            # near the threshold: the distance exactly as highway-env computes it (np.linalg.norm)
            distance = float(np.linalg.norm(np.array([dx, dy])))
        if distance > threshold:
            return False, False, (0.0, 0.0)
        car = [(ox + x, oy + y) for ox, oy in self._car_offsets]
        ped = [(ox + self.ped_x, oy + ped_y) for ox, oy in self._ped_offsets]
        car.append(car[0]), ped.append(ped[0])
        dt, (direction_x, direction_y) = self.dt, self._ped_direction
        # the car's velocity speed * (cos 0, sin 0) = speed * (1.0, 0.0), times dt
        disp_car, disp_ped = (
            (speed * 1.0 * dt, speed * 0.0 * dt),
            (ped_speed * direction_x * dt, ped_speed * direction_y * dt),
        )
        out = polygons_intersecting_one(car, ped, disp_car, disp_ped)
        if out is None:  # an edge not exactly axis-aligned: highway-env's own function, as polygons_intersecting
            a, b = np.array(car), np.array(ped)
            hit, will, move = utils.are_polygons_intersecting(a, b, np.array(disp_car), np.array(disp_ped))
            out = bool(hit), bool(will), (float(move[0]), float(move[1])) if will else (0.0, 0.0)
        return out

    def _apart(self, gap_x, gap_y, speed, ped_speed) -> np.ndarray:
        """Whether a car with heading 0 and the pedestrian, their centres ``gap_x`` and ``gap_y`` apart, moving at
        (at most) ``speed`` and ``ped_speed`` in the frame, are surely not in contact now nor within the frame:
        ``utils.are_polygons_intersecting`` would find a separating axis (see :meth:`__init__`)."""
        reach = (np.abs(speed) + np.abs(ped_speed)) * self.dt
        return (gap_x > self.half_x + reach) | (gap_y > self.half_y + reach)

    def _steering_control(self, lateral, heading, speed) -> np.ndarray:
        """``ControlledVehicle.steering_control`` on the straight lane (its heading ``lane_heading`` everywhere,
        ``lateral`` the car's lateral lane coordinate), clipped as ``act`` clips it."""
        nz = np.where(np.abs(speed) > NOT_ZERO_EPS, speed, np.where(speed >= 0, NOT_ZERO_EPS, -NOT_ZERO_EPS))
        lateral_speed_command = -KP_LATERAL * lateral
        heading_command = np.arcsin(np.clip(lateral_speed_command / nz, -1, 1))
        heading_ref = self.lane_heading + np.clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate_command = KP_HEADING * (((heading_ref - heading) + np.pi) % (2 * np.pi) - np.pi)
        slip_angle = np.arcsin(np.clip(CAR_LENGTH / 2 / nz * heading_rate_command, -1, 1))
        steering = np.arctan(2 * np.tan(slip_angle))
        return np.clip(steering, -MAX_STEERING, MAX_STEERING)  # act() clips again: the same values

    def _collide(self, c, x, y, heading, speed, ped_y, ped_speed, threshold, crashed, has_impact, impact):
        """``RoadObject.handle_collisions(car, pedestrian, dt)`` for the local slots ``c``: returns the crashed
        flags, the pending-impact flags and the impacts."""
        dt = self.dt
        dx, dy = self.ped_x - x[c], ped_y[c] - y[c]
        distance = np.sqrt(dx * dx + dy * dy)
        near = ~(distance > threshold[c])
        for i in (np.abs(distance - threshold[c]) <= 1e-9 * np.maximum(1.0, threshold[c])).nonzero()[0]:
            # near the threshold: the distance exactly as highway-env computes it (np.linalg.norm)
            near[i] = not np.linalg.norm(np.array([dx[i], dy[i]])) > threshold[c][i]
        m = c[near]
        if not len(m):
            return crashed, has_impact, impact
        car = np.empty((len(m), 5, 2))
        car[:, :4] = self.car_offsets[None] + np.stack([x[m], y[m]], axis=1)[:, None]
        for k in (heading[m] != 0).nonzero()[0]:  # a tilted car: the rotation through numpy, as highway-env
            car[k, :4] = polygon(np.array([x[m[k]], y[m[k]]]), heading[m[k]], CAR_LENGTH, CAR_WIDTH)[:4]
        car[:, 4] = car[:, 0]
        ped = np.empty((len(m), 5, 2))
        ped[:, :4] = self.ped_offsets[None] + np.stack([np.full(len(m), self.ped_x), ped_y[m]], axis=1)[:, None]
        ped[:, 4] = ped[:, 0]
        velocity_car = np.stack([speed[m] * np.cos(heading[m]), speed[m] * np.sin(heading[m])], axis=1)
        velocity_ped = ped_speed[m, None] * self.ped_direction[None]
        hit, will, move = polygons_intersecting(car, ped, velocity_car * dt, velocity_ped * dt)
        crashed, has_impact, impact = crashed.copy(), has_impact.copy(), impact.copy()
        impact[m[will]] = move[will]
        has_impact[m[will]] = True
        crashed[m[hit]] = True
        return crashed, has_impact, impact

    def _goal_at(self, x, y) -> np.ndarray:
        """``_goal_reached`` for cars at ``(x, y)``: within the tolerance of the goal, or past it."""
        return (self._distance(x, y) <= self.config["goal_tolerance"]) | (x >= self.goal[0])

    def _distance(self, x, y) -> np.ndarray:
        """``math.hypot`` of the car-to-goal vector (exactly ``|dx|`` where the car is level with the goal)."""
        dx, dy = self.goal[0] - x, self.goal[1] - y
        distance = np.abs(dx)
        off = dy != 0
        if np.count_nonzero(off):
            for i in off.nonzero()[0]:
                distance[i] = math.hypot(dx[i], dy[i])
        return distance

    # ------------------------------------------------------------------ reward and status
    def _status(self, idx) -> dict:
        """What the reward, the termination and the info share: the distance to the goal, the goal and collision
        flags, the pedestrian in the car's frame and the near miss."""
        cfg = self.config
        x, y = self.x[idx], self.y[idx]
        distance = self._distance(x, y)
        crashed = self.crashed[idx]
        # _relative_pedestrian: math.cos / math.sin of the heading, (1, 0) at heading 0
        rx, ry = self.ped_x - x, self.ped_y[idx] - y
        heading = self.heading[idx]
        tilt = heading != 0
        if np.count_nonzero(tilt):
            tilted = tilt.nonzero()[0]
            c, s = np.ones(len(idx)), np.zeros(len(idx))
            for i in tilted:
                c[i], s[i] = math.cos(heading[i]), math.sin(heading[i])
            ahead, right = rx * c + ry * s, -rx * s + ry * c
        else:  # rx * 1.0 + ry * 0.0 and -rx * 0.0 + ry * 1.0: rx and ry up to the sign of a zero
            ahead, right = rx, ry
        status = {
            "distance": distance,
            "goal": (distance <= cfg["goal_tolerance"]) | (x >= self.goal[0]),
            "crashed": crashed,
            "ahead": ahead,
            "right": right,
        }
        near_miss = self._in_box(status, cfg["near_miss_front"], cfg["near_miss_side"], cfg["near_miss_back"])
        status["near_miss"] = ~crashed & near_miss
        return status

    @staticmethod
    def _in_box(status, front, side: float, back: float) -> np.ndarray:
        """``_in_box``: is the pedestrian's centre within the car's footprint extended by these margins?"""
        ahead, right = status["ahead"], status["right"]
        return (
            (-(CAR_LENGTH / 2 + back) <= ahead)
            & (ahead <= CAR_LENGTH / 2 + front)
            & (np.abs(right) <= CAR_WIDTH / 2 + side)
        )

    def _speed_factor(self, speed_kmh: np.ndarray) -> np.ndarray:
        norm = self.config["hit_speed_norm_kmh"]
        return np.minimum(speed_kmh, norm) / norm + self.config["hit_speed_offset"]

    def _rewards(self, idx, actions, speed_before, status) -> dict[str, np.ndarray]:
        """``PedestrianCrossingEnv._rewards``: the terms in the paper's units (before ``reward_scale``)."""
        cfg = self.config
        speed = self.speed[idx]
        speed_kmh = speed / KMH
        crashed = status["crashed"]
        terms = {"goal": np.where(status["goal"], float(cfg["goal_reward"]), 0.0)}
        if np.count_nonzero(crashed):
            impact_kmh = np.where(np.isnan(self.crash_speed[idx]), speed, self.crash_speed[idx]) / KMH
            terms["hit"] = np.where(crashed, -cfg["hit_penalty"] * self._speed_factor(impact_kmh), 0.0)
        else:
            terms["hit"] = np.zeros(len(idx))
        slow, fast = cfg["hit_area_front"]
        front = np.where(speed_kmh <= cfg["hit_area_fast_kmh"], slow, fast)
        in_area = self._in_box(status, front, cfg["hit_area_side"], cfg["hit_area_back"])
        obstacle = ~crashed & (speed_kmh > cfg["standstill_kmh"]) & in_area
        terms["obstacle"] = np.where(obstacle, -cfg["obstacle_cost"] * self._speed_factor(speed_kmh), 0.0)
        terms["near_miss"] = np.where(status["near_miss"], -float(cfg["near_miss_penalty"]), 0.0)
        terms["over_speeding"] = np.where(speed_kmh > cfg["speed_limit_kmh"], -float(cfg["over_speeding_penalty"]), 0.0)
        terms["not_goal"] = -cfg["distance_penalty_per_m"] * status["distance"]
        braking = (actions == DECELERATE) & (speed_before / KMH < cfg["standstill_kmh"])
        terms["braking"] = np.where(braking, -float(cfg["braking_penalty"]), 0.0)
        steer = np.abs(self.steering[idx]) > cfg["steer_threshold"]
        terms["steer"] = np.where(steer, -float(cfg["steer_penalty"]), 0.0)
        rate = self.step_term_multiplier
        if rate != 1.0:
            terms = {k: v if k in EVENT_TERMS else v * rate for k, v in terms.items()}
        return terms

    def _info(self, idx, status: dict, terms: dict[str, np.ndarray]) -> dict:
        """The scalar env's info of these slots, as arrays (``reward_terms``: a dict of arrays)."""
        return {
            "goal_reached": status["goal"],
            "collision": status["crashed"],
            "near_miss": status["near_miss"],
            "speed_kmh": self.speed[idx] / KMH,
            "time": self.policy_steps[idx] / self.config["policy_frequency"],
            "distance_to_goal": status["distance"],
            "ped_speed": self.scenes[idx, 0],
            "ped_distance": self.scenes[idx, 1],
            "reward_terms": terms,
            # the scene's state, as the scalar env reports it (a potential on it: qnav.shaping)
            "car_x": self.x[idx],  # indexing by an array copies
            "car_y": self.y[idx],
            "ped_x": np.full(len(idx), self.ped_x),
            "ped_y": self.ped_y[idx],
            "ped_walking": self.walking[idx],
        }

    # ------------------------------------------------------------------ observation
    def _observe(self, idx) -> dict[str, np.ndarray]:
        return {"grid": self._grid(idx), "scalars": self._scalars(idx)}

    def _scalars(self, idx) -> np.ndarray:
        cfg = self.config
        speed = np.minimum(np.maximum(self.speed[idx] / (cfg["max_speed_kmh"] * KMH), 0.0), 1.0)
        out = np.empty((len(idx), 3), dtype=np.float32)
        out[:, 0], out[:, 1], out[:, 2] = self.last_reward[idx], speed, ACTION_VALUE[self.last_action[idx]]
        return out

    def _road_profile(self, y0: np.ndarray) -> np.ndarray:
        """Channel 0 per column for cars at lateral positions ``y0``: 1 road, 0.5 sidewalk, 0 elsewhere."""
        dist = np.abs(y0[:, None] + self._l[None])  # from the road centre (y = 0)
        half, walk = self.config["lane_width"], self.config["sidewalk_width"]
        return np.where(dist <= half, 1.0, np.where(dist <= half + walk, 0.5, 0.0)).astype(np.float32)

    def _grid(self, idx) -> np.ndarray:
        """``CarIntentionObservation.grid`` for every slot of ``idx``: ``float32 (n, C, H, W)``."""
        cfg = self.config
        n = len(idx)
        _, h, w = self.grid_shape
        x0, y0 = self.x[idx], self.y[idx]
        level = np.count_nonzero(y0 == self.lane_y) == n
        if level and n <= COPY_UP_TO:  # every car on the lane centre: the road channel as on the lane, the rest zeros
            grid = self._on_lane_grids[:n].copy()
        else:
            grid = np.zeros((n, *self.grid_shape), dtype=np.float32)
            grid[:, 0] = self._road_on_lane if level else self._road_profile(y0)[:, None, :]
        # pedestrian: cells whose rectangle overlaps its square footprint. The cell centres move monotonically
        # with the row (column) index, so each mask is one run of cells: written as a block per scene
        half_ped = self.ped_size / 2
        rows = np.abs(x0[:, None] + self._a[None] - self.ped_x) <= half_ped + self.res_long / 2
        cols = np.abs(y0[:, None] + self._l[None] - self.ped_y[idx, None]) <= half_ped + self.res_lat / 2
        seen = (rows.any(axis=1) & cols.any(axis=1)).nonzero()[0]
        if len(seen) > BLOCKS_UP_TO:  # many scenes (evaluation's batches): one array operation for all
            grid[seen, 1] = rows[seen, :, None] & cols[seen, None, :]
            if self.speed_channel:
                grid[seen, 4] = grid[seen, 1] * (self.ped_speed[idx[seen]] / cfg["max_ped_speed"])[:, None, None]
        elif len(seen):
            r0, nr = rows.argmax(axis=1).tolist(), rows.sum(axis=1).tolist()
            c0, nc = cols.argmax(axis=1).tolist(), cols.sum(axis=1).tolist()
            # the speed channel: 1 * f on the pedestrian's cells (float64, then float32), 0 elsewhere
            speed = (self.ped_speed[idx] / cfg["max_ped_speed"]).tolist() if self.speed_channel else None
            for k in seen.tolist():
                block = grid[k, :, r0[k] : r0[k] + nr[k], c0[k] : c0[k] + nc[k]]
                block[1] = 1.0
                if speed is not None:
                    block[4] = speed[k]
        # planned path: the lane centre from the car to the goal (in one column for cars on the lane centre)
        j = np.floor((self.lane_y - y0 + self.side) / self.res_lat).astype(np.intp)
        to_goal = self.goal[0] - x0
        path = (self._a_top[None] >= 0.0) & (self._a_top[None] - self.res_long < to_goal[:, None])
        inside = (j >= 0) & (j < w)
        if level and self._lane_column is not None:
            grid[:, 2, :, self._lane_column] = path
        else:
            k = inside.nonzero()[0]
            grid[k, 2, :, j[k]] = path[k]
        # travelled path: the car's past positions, one per frame, all but the current one
        lengths = self.trail_length[idx] - 1
        general = np.ones(n, dtype=bool)
        if self.simple_trails:
            # a straight trail: every past position in column j, and its rows the run from the latest past
            # position's row to the start's (see __init__); each row index as the general case computes it
            simple = self.trail_straight[idx] & (lengths > 0)
            if np.count_nonzero(simple):
                # all of them (the rollout's usual case): in the lane column, by plain slices
                every = level and self._lane_column is not None and np.count_nonzero(simple) == n
                s = slice(None) if every else (simple & inside).nonzero()[0]
                first = np.floor((self.ahead - (self.trail_x[idx[s], 0] - x0[s])) / self.res_long).astype(np.intp)
                last_x = self.trail_x[idx[s], lengths[s] - 1]
                last = np.floor((self.ahead - (last_x - x0[s])) / self.res_long).astype(np.intp)
                rows = np.arange(h)[None]
                run = (rows >= last[:, None]) & (rows <= first[:, None])
                if every:
                    grid[:, 3, :, self._lane_column] = run
                else:
                    grid[s, 3, :, j[s]] = run
                general = ~simple
        longest = int(lengths[general].max()) if np.count_nonzero(general) else 0
        if longest:
            idx, x0, y0, lengths = idx[general], x0[general], y0[general], lengths[general]
            rows_of = general.nonzero()[0]
            px, py = self.trail_x[idx, :longest], self.trail_y[idx, :longest]
            i = np.floor((self.ahead - (px - x0[:, None])) / self.res_long).astype(np.intp)
            jj = np.floor((py - y0[:, None] + self.side) / self.res_lat).astype(np.intp)
            keep = (i >= 0) & (i < h) & (jj >= 0) & (jj < w) & (np.arange(longest)[None] < lengths[:, None])
            scene, point = np.nonzero(keep)
            grid[rows_of[scene], 3, i[scene, point], jj[scene, point]] = 1.0
        return grid


__all__ = ["BatchedCrossing", "GRID_CHANNELS", "polygon", "polygons_intersecting", "resolve_config"]
