"""Scenario 1 of CARLA-CTS 1.0 (a pedestrian crossing a straight road) on highway-env.

Registered as ``qnav/PedestrianCrossing-v0`` when :mod:`qnav.envs` is imported.
The scenario's sources (the authors' CARLA-CTS code, the Nav-Q paper) are listed in
docs/conventions.md#4-the-driving-scenario-carla-cts-scenario-1; this docstring is the implementation's full definition.

Scene (world frame: x along the road, y to the car's right, road centre at y = 0)
---------------------------------------------------------------------------------
Two lanes of ``lane_width`` (4 m) each; the car drives in the right lane (y = +2 m), starting at
x = 0 and at ``initial_speed_kmh``. The goal is ``goal_distance`` (120 m) ahead, reached once the
car's centre is within ``goal_tolerance`` (3 m, authors' code) of it. The pedestrian stands on the
left sidewalk at x = ``ped_position`` (70 m), y = ``ped_start_lateral`` (-4 m). As soon as the
longitudinal distance between the car's centre and the pedestrian drops below ``ped_distance`` it
walks across at ``ped_speed`` and stops at y = ``ped_end_lateral`` (+4.5 m). ``ped_distance = 0``
means it never starts. The car is highway-env's 5 m x 2 m vehicle, the pedestrian a 0.6 m square
(``ped_size``). They collide through highway-env's own check (``handle_collisions``), which also
counts a contact predicted within the next frame; a collision ends the episode.

Steps last 1 / ``policy_frequency`` = 0.05 s. ``terminated``: goal reached or collision;
``truncated``: ``max_steps`` (500) steps elapsed without either.

Actions: ``Discrete(3)`` in the paper's order
---------------------------------------------
``0`` accelerate, ``1`` maintain, ``2`` decelerate. Accelerate / decelerate set the target speed
5 km/h (``speed_step_kmh``) above / below the car's current speed, on the grid
0, 5, ..., ``max_speed_kmh`` (60, so that over-speeding above 50 km/h is reachable); maintain keeps
the target. highway-env's speed controller tracks the target with time constant ``speed_tau``;
steering comes from its lane-following controller. (highway-env's own
``DiscreteMetaAction(lateral=False)`` is ``{0: SLOWER, 1: IDLE, 2: FASTER}``; this env maps
explicitly.)

Observation: ``gymnasium.spaces.Dict``
--------------------------------------
``"grid"``: float32 ``(4, H, W)`` in [0, 1], the "car intention" as a bird's-eye grid centred on
the car, axes aligned with the road (under lane following the car's heading stays along it).
Row ``i`` holds longitudinal offsets (ahead of the car's centre) in
``(grid_ahead - (i + 1) * res_long, grid_ahead - i * res_long]``: row 0 is the farthest ahead, so
as an image the car drives upwards. Column ``j`` holds lateral offsets (to the right) in
``[-grid_side + j * res_lat, -grid_side + (j + 1) * res_lat)``: column 0 is the leftmost.
Defaults: ``grid_resolution = (1.0, 0.5)`` m, 40 m ahead, 8 m behind, 8 m to each side, so
``H, W = 48, 32`` and the car's centre falls in row 40, column 16. Channels:

0. road: 1 on the road, 0.5 on the sidewalks (``sidewalk_width``), 0 elsewhere;
1. pedestrian: 1 on cells overlapping its footprint;
2. planned path: 1 along the lane centre from the car to the goal (ends at the goal);
3. travelled path: 1 on cells holding one of the car's past positions (one per step);
4. only with ``ped_speed_channel=True`` (qnav's option; the paper's grid has channels 0-3): the
   pedestrian's walking speed / ``max_ped_speed`` on its cells, 0 while it stands. One frame then shows
   that it walks, as highway-env's ``OccupancyGridObservation`` velocity features would; without it the
   agent infers the motion from successive frames in its LSTM.

``"scalars"``: float32 ``(3,)``:

0. the previous step's reward (0 after reset), within +- ``PedestrianCrossingEnv.reward_bound``;
1. speed / ``max_speed_kmh``, in [0, 1];
2. previous speed action: +1 accelerate, 0 maintain (also after reset), -1 decelerate.

Reward: the paper's Definition "NavA2C Reward", term by term
------------------------------------------------------------
Each step, in the paper's units (``info["reward_terms"]``), then ``reward = reward_scale *
sum(terms)`` (``reward_scale = 1/1000``, authors' code):

- ``goal``: ``+goal_reward`` (200) when the goal is reached;
- ``hit``: ``-hit_penalty * (min(v, hit_speed_norm_kmh) / hit_speed_norm_kmh + hit_speed_offset)``
  (100, 50 km/h, 0.1) on collision, v = impact speed in km/h (cap as in authors' code);
- ``obstacle``: ``-obstacle_cost`` scaled by the same impact-speed factor, when the pedestrian
  is in the hit area and the car moves (v > ``standstill_kmh``) without colliding. Hit area, as in
  authors' code: ``hit_area_front`` (1 m, 2 m above ``hit_area_fast_kmh`` = 20 km/h) ahead of the
  bumper, ``hit_area_side`` and ``hit_area_back`` (0.5 m). The default cost, 10, is the authors'
  near-miss penalty that they apply in this very box;
- ``near_miss``: ``-near_miss_penalty`` (10) while the pedestrian's centre is in the near-miss
  box (``near_miss_front`` 1.5 m ahead of the bumper, ``near_miss_side`` / ``near_miss_back``
  0.5 m) without a collision;
- ``over_speeding``: ``-over_speeding_penalty`` (10) while v > ``speed_limit_kmh`` (50);
- ``not_goal``: ``-distance_penalty_per_m * goal_dist`` (1/1000 per m), every step;
- ``braking``: ``-braking_penalty`` (1) for a decelerate action taken while v < ``standstill_kmh``
  (1 km/h, authors' code);
- ``steer``: ``-steer_penalty`` (1) when the steering angle exceeds ``steer_threshold`` (rad).

The paper charges these per 0.05 s step. When a decision lasts longer (``policy_frequency`` below 20
Hz), each term above except ``goal`` and ``hit`` (events, charged once) is charged once per decision by
default, so its cost per second of driving falls with the decision interval. ``paper_reward_rates=True``
keeps the paper's rates instead: those terms are multiplied by the decision's length in 0.05 s steps
(``20 / policy_frequency``, 10 at 0.5 s decisions), evaluated at the end of the decision. At the
paper's 20 Hz both are the same.

The authors also clamp the returns at -1; that belongs to the trainer and is not done here.

``info`` each step: ``goal_reached``, ``collision``, ``near_miss``, ``speed_kmh``, ``time`` [s],
``distance_to_goal`` [m], ``ped_speed``, ``ped_distance``, ``reward_terms``, and the scene's state:
``car_x``, ``car_y``, ``ped_x``, ``ped_y`` (centres [m], world frame) and ``ped_walking`` (the pedestrian
walks at ``ped_speed`` now; it stands before it starts and after it arrives).

Scenes: ``reset(options={"ped_speed": s, "ped_distance": d})`` plays that scene (both keys
together); without them the scene is drawn uniformly from the training grid (``train_grid``,
615 scenes) with the env's seeded generator. Accepted: ``ped_speed`` in [0, ``max_ped_speed``]
(5 m/s), ``ped_distance`` in [0, ``ped_position``] (70 m); anything else raises ``ValueError``.
"""

from __future__ import annotations

import copy
import functools
import math
import os
from numbers import Integral

import gymnasium as gym
import numpy as np
import pygame
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import DiscreteMetaAction
from highway_env.envs.common.graphics import EnvViewer
from highway_env.envs.common.observation import ObservationType
from highway_env.road.graphics import LaneGraphics, RoadGraphics, RoadObjectGraphics
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.objects import Landmark, Obstacle

from qnav.envs.env_config import check_full_config, grid_shape
from qnav.envs.scenes import (
    TRAIN_PED_DISTANCES,
    TRAIN_PED_SPEEDS,
    scene_grid,
    validate_scene,
)

ACCELERATE, MAINTAIN, DECELERATE = 0, 1, 2
ACTION_NAMES = {ACCELERATE: "accelerate", MAINTAIN: "maintain", DECELERATE: "decelerate"}
# Signed meaning of each action, used as the "previous speed action" scalar.
_ACTION_VALUE = {ACCELERATE: 1.0, MAINTAIN: 0.0, DECELERATE: -1.0}

REWARD_TERMS = (
    "goal",
    "hit",
    "obstacle",
    "near_miss",
    "over_speeding",
    "not_goal",
    "braking",
    "steer",
)
# charged once when they happen; the others are charged per step (see paper_reward_rates)
EVENT_TERMS = ("goal", "hit")
PAPER_STEP_HZ = 20.0  # the paper's step, 0.05 s, as a decision frequency
GRID_CHANNELS = ("road", "pedestrian", "planned_path", "travelled_path")

KMH = 1 / 3.6  # [m/s] per km/h


class EgoVehicle(MDPVehicle):
    """highway-env's MDP vehicle with a configurable speed-controller time constant."""

    def __init__(self, *args, speed_tau: float = MDPVehicle.TAU_ACC, **kwargs):
        super().__init__(*args, **kwargs)
        # highway-env's default tau (0.6 s) gives about 2.3 m/s^2 for one 5 km/h step: a
        # plausible car. An instance attribute keeps the class default untouched.
        self.KP_A = 1.0 / speed_tau


class SpeedAction(DiscreteMetaAction):
    """Longitudinal meta-actions in the paper's order: accelerate, maintain, decelerate."""

    ACTIONS_LONGI = {ACCELERATE: "FASTER", MAINTAIN: "IDLE", DECELERATE: "SLOWER"}

    def __init__(self, env, target_speeds, speed_tau: float, **kwargs) -> None:
        super().__init__(env, longitudinal=True, lateral=False, target_speeds=target_speeds)
        self.speed_tau = speed_tau

    @property
    def vehicle_class(self):
        return functools.partial(EgoVehicle, target_speeds=self.target_speeds, speed_tau=self.speed_tau)

    @staticmethod
    def parse(action) -> int:
        """The action as an int in {0, 1, 2}, or ``ValueError``."""
        value = action
        if isinstance(value, np.ndarray) and value.size == 1:
            value = value.reshape(()).item()
        if isinstance(value, Integral) and not isinstance(value, bool) and 0 <= value <= 2:
            return int(value)
        raise ValueError(f"action={action!r} is not accepted; use 0 (accelerate), 1 (maintain) or 2 (decelerate)")


class Pedestrian(Obstacle):
    """A pedestrian that crosses the road once the car comes close enough, then stops."""

    def __init__(
        self,
        road: Road,
        position,
        walk_speed: float,
        trigger_distance: float,
        stop_lateral: float,
        size: float,
    ) -> None:
        # Instance sizes must exist before RoadObject.__init__ computes the diagonal.
        self.LENGTH = self.WIDTH = size
        self.direction_sign = 1.0 if stop_lateral >= position[1] else -1.0
        super().__init__(road, position, heading=self.direction_sign * np.pi / 2, speed=0.0)
        self.walk_speed = walk_speed
        self.trigger_distance = trigger_distance
        self.stop_lateral = stop_lateral
        self.walking = False
        self.arrived = False

    def update(self, car_x: float, dt: float) -> None:
        """Start when the car is near (latched, as a CARLA walker control persists), walk, stop."""
        if not (self.walking or self.arrived):
            self.walking = abs(self.position[0] - car_x) < self.trigger_distance
        if self.walking:
            y = self.position[1] + self.direction_sign * self.walk_speed * dt
            if (y - self.stop_lateral) * self.direction_sign >= 0:
                y, self.walking, self.arrived = self.stop_lateral, False, True
            self.position[1] = y
        # The speed feeds highway-env's predictive collision check.
        self.speed = self.walk_speed if self.walking else 0.0


class CarIntentionObservation(ObservationType):
    """Bird's-eye "car intention" grid plus three scalars, built with numpy (no rendering).

    The grid is centred on the car with its axes aligned with the (straight) road: under lane
    following the car's heading stays along the road, and the alignment makes every channel
    separable into a row and a column profile, which keeps a step cheap.
    """

    def __init__(self, env: PedestrianCrossingEnv) -> None:
        super().__init__(env)
        cfg = env.config
        self.res_long, self.res_lat = (float(r) for r in cfg["grid_resolution"])
        self.ahead, self.behind = float(cfg["grid_ahead"]), float(cfg["grid_behind"])
        self.side = float(cfg["grid_side"])
        self.speed_channel = bool(cfg["ped_speed_channel"])
        self.shape = (len(GRID_CHANNELS) + self.speed_channel, *grid_shape(cfg))
        rows_idx, cols_idx = np.arange(self.shape[1]), np.arange(self.shape[2])
        # Cell centres and edges relative to the car: ahead (rows), to the right (columns).
        self._a = self.ahead - (rows_idx + 0.5) * self.res_long
        self._a_top = self.ahead - rows_idx * self.res_long
        self._l = -self.side + (cols_idx + 0.5) * self.res_lat
        self._road_cache: tuple[float, np.ndarray] | None = None

    def space(self) -> spaces.Dict:
        bound = self.env.reward_bound
        return spaces.Dict(
            {
                "grid": spaces.Box(0.0, 1.0, shape=self.shape, dtype=np.float32),
                "scalars": spaces.Box(
                    low=np.array([-bound, 0.0, -1.0], dtype=np.float32),
                    high=np.array([bound, 1.0, 1.0], dtype=np.float32),
                    dtype=np.float32,
                ),
            }
        )

    def _road_profile(self, y0: float) -> np.ndarray:
        """Channel-0 values per column: 1 road, 0.5 sidewalk, 0 elsewhere."""
        if self._road_cache is None or self._road_cache[0] != y0:
            cfg = self.env.config
            dist = np.abs(y0 + self._l)  # from the road centre (y = 0)
            half = cfg["lane_width"]
            profile = np.where(dist <= half, 1.0, np.where(dist <= half + cfg["sidewalk_width"], 0.5, 0.0))
            self._road_cache = (y0, profile.astype(np.float32))
        return self._road_cache[1]

    def grid(self) -> np.ndarray:
        env = self.env
        x0, y0 = env.vehicle.position
        grid = np.zeros(self.shape, dtype=np.float32)
        grid[0] = self._road_profile(float(y0))

        # Pedestrian: cells whose rectangle overlaps its square footprint.
        ped = env.pedestrian
        half = ped.LENGTH / 2
        rows = np.abs(x0 + self._a - ped.position[0]) <= half + self.res_long / 2
        cols = np.abs(y0 + self._l - ped.position[1]) <= half + self.res_lat / 2
        grid[1] = rows[:, None] & cols[None, :]
        if self.speed_channel:
            # its walking speed on its cells, as highway-env's OccupancyGrid "vx"/"vy" features give
            # an object's velocity; the walk is always towards the far side, so the magnitude suffices
            grid[4] = grid[1] * (ped.speed / env.config["max_ped_speed"])

        # Planned path: the lane centre from the car to the goal (rows overlapping [0, goal]).
        j = int(np.floor((env.lane.start[1] - y0 + self.side) / self.res_lat))
        if 0 <= j < self.shape[2]:
            to_goal = env.goal.position[0] - x0
            grid[2, :, j] = (self._a_top >= 0.0) & (self._a_top - self.res_long < to_goal)

        # Travelled path: the car's past positions, one per frame (< 1 m apart below 72 km/h).
        past = env.trail[: env.trail_length - 1]
        if len(past):
            i = np.floor((self.ahead - (past[:, 0] - x0)) / self.res_long).astype(np.intp)
            j = np.floor((past[:, 1] - y0 + self.side) / self.res_lat).astype(np.intp)
            keep = (i >= 0) & (i < self.shape[1]) & (j >= 0) & (j < self.shape[2])
            grid[3, i[keep], j[keep]] = 1.0
        return grid

    def scalars(self) -> np.ndarray:
        env = self.env
        speed = min(max(env.vehicle.speed / (env.config["max_speed_kmh"] * KMH), 0.0), 1.0)
        return np.array([env.last_reward, speed, _ACTION_VALUE[env.last_action]], dtype=np.float32)

    def observe(self) -> dict[str, np.ndarray]:
        return {"grid": self.grid(), "scalars": self.scalars()}


class PedestrianCrossingViewer(EnvViewer):
    """highway-env's viewer plus sidewalks and a pedestrian marker visible at any zoom."""

    SIDEWALK = (150, 150, 150)

    def __init__(self, env: PedestrianCrossingEnv) -> None:
        super().__init__(env)
        # highway-env draws nothing under SDL's dummy video driver; headless rgb_array
        # rendering needs the off-screen surface drawn all the same.
        self.enabled = True

    def display(self) -> None:
        env, surface = self.env, self.sim_surface
        surface.move_display_window_to(self.window_position())
        surface.fill(surface.GREY)
        half, walk = env.config["lane_width"], env.config["sidewalk_width"]
        x0, x1 = env.lane.start[0], env.lane.end[0]
        for y in (-half - walk, half):  # sidewalks first, lane markings on top
            left, top = surface.pos2pix(x0, y)
            pygame.draw.rect(surface, self.SIDEWALK, (left, top, surface.pix(x1 - x0), surface.pix(walk)))
        for lane in env.road.network.lanes_list():
            LaneGraphics.display(lane, surface)
        RoadGraphics.display_road_objects(env.road, surface, offscreen=self.offscreen)
        RoadGraphics.display_traffic(
            env.road,
            surface,
            simulation_frequency=env.config["simulation_frequency"],
            offscreen=self.offscreen,
        )
        ped = env.pedestrian
        centre = surface.vec2pix(ped.position)
        radius = max(surface.pix(ped.LENGTH / 2), 4)
        colour = RoadObjectGraphics.RED if ped.crashed else RoadObjectGraphics.YELLOW
        pygame.draw.circle(surface, colour, centre, radius)
        pygame.draw.circle(surface, RoadObjectGraphics.BLACK, centre, radius, 1)
        if not self.offscreen:
            self.screen.blit(surface, (0, 0))
            if env.config["real_time_rendering"]:
                self.clock.tick(env.config["policy_frequency"])
            pygame.display.flip()


class PedestrianCrossingEnv(AbstractEnv):
    """CARLA-CTS scenario 1 on highway-env; see the module docstring for the full definition."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        if render_mode == "rgb_array":
            # pygame needs a video driver even for off-screen drawing; headless machines have none.
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        self._scene = (0.0, 0.0)
        self.pedestrian: Pedestrian | None = None
        self.goal: Landmark | None = None
        self.lane: StraightLane | None = None
        self.last_reward = 0.0
        self.last_action = MAINTAIN
        self.policy_steps = 0
        self.crash_speed: float | None = None
        self.speed_before = 0.0  # [m/s] the car's speed when the last action was taken
        self._checked_config: dict | None = None
        self.trail = np.zeros((1, 2))
        self.trail_length = 0
        super().__init__(config=config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        # Spaces are fixed by this env (define_spaces); the generic keys would only mislead.
        for key in ("observation", "action", "other_vehicles_type"):
            config.pop(key, None)
        config.update(
            {
                # Timing
                "simulation_frequency": 20,  # [Hz]
                "policy_frequency": 20,  # [Hz] one step = 0.05 s
                "max_steps": 500,  # truncation
                # Road and car
                "lane_width": 4.0,  # [m] two lanes, the car in the right one
                "sidewalk_width": 3.0,  # [m] grid and rendering only
                "road_margin": 50.0,  # [m] road before the start and beyond the goal
                "goal_distance": 120.0,  # [m] from the start
                "goal_tolerance": 3.0,  # [m] authors' code
                "initial_speed_kmh": 0.0,
                "max_speed_kmh": 60.0,  # top target speed
                "speed_step_kmh": 5.0,  # one accelerate / decelerate
                "speed_tau": 0.6,  # [s] speed controller time constant (highway-env default)
                # Pedestrian
                "ped_position": 70.0,  # [m] ahead of the start
                "ped_start_lateral": -4.0,  # [m] from the road centre, left sidewalk
                "ped_end_lateral": 4.5,  # [m] far side
                "ped_size": 0.6,  # [m] square footprint
                "max_ped_speed": 5.0,  # [m/s] largest accepted ped_speed
                "train_grid": {"ped_speed": TRAIN_PED_SPEEDS, "ped_distance": TRAIN_PED_DISTANCES},
                # Reward (paper's Definition "NavA2C Reward"; scaling from the authors' code)
                "reward_scale": 1e-3,
                "goal_reward": 200.0,
                "hit_penalty": 100.0,
                "hit_speed_norm_kmh": 50.0,
                "hit_speed_offset": 0.1,
                "obstacle_cost": 10.0,
                "hit_area_front": [1.0, 2.0],  # [m] at / above hit_area_fast_kmh
                "hit_area_fast_kmh": 20.0,
                "hit_area_side": 0.5,  # [m]
                "hit_area_back": 0.5,  # [m]
                "near_miss_penalty": 10.0,
                "near_miss_front": 1.5,  # [m]
                "near_miss_side": 0.5,  # [m]
                "near_miss_back": 0.5,  # [m]
                "over_speeding_penalty": 10.0,
                "speed_limit_kmh": 50.0,
                "distance_penalty_per_m": 1e-3,
                "braking_penalty": 1.0,
                "standstill_kmh": 1.0,
                "steer_penalty": 1.0,
                "steer_threshold": 1e-3,  # [rad]
                # charge the per-step terms at the paper's per-0.05 s rate at any decision interval
                "paper_reward_rates": False,
                # Observation grid
                "grid_resolution": [1.0, 0.5],  # [m] per cell (longitudinal, lateral)
                "grid_ahead": 40.0,  # [m]
                "grid_behind": 8.0,  # [m]
                "grid_side": 8.0,  # [m] each side
                # a fifth channel (qnav's option, off in the paper's grid): ped speed / max_ped_speed
                "ped_speed_channel": False,
                # Rendering
                "screen_width": 600,  # [px]
                "screen_height": 200,  # [px]
                "scaling": 7.0,  # [px/m]
                "centering_position": [0.3, 0.5],
            }
        )
        return config

    # ------------------------------------------------------------------ spaces and config
    @property
    def reward_bound(self) -> float:
        """A bound on |reward| of one step (used for the observation space)."""
        cfg = self.config
        factor = 1.0 + cfg["hit_speed_offset"]
        per_step = (
            cfg["obstacle_cost"] * factor
            + cfg["near_miss_penalty"]
            + cfg["over_speeding_penalty"]
            + cfg["distance_penalty_per_m"] * (cfg["goal_distance"] + 2 * cfg["road_margin"])
            + cfg["braking_penalty"]
            + cfg["steer_penalty"]
        )
        worst = cfg["goal_reward"] + cfg["hit_penalty"] * factor + self.step_term_multiplier * per_step
        return float(abs(cfg["reward_scale"]) * worst)

    @property
    def step_term_multiplier(self) -> float:
        """How many times one decision charges each per-step reward term: 1, or with
        ``paper_reward_rates`` the decision's length in the paper's 0.05 s steps."""
        if not self.config["paper_reward_rates"]:
            return 1.0
        return PAPER_STEP_HZ / float(self.config["policy_frequency"])

    def update_metadata(self, video_real_time_ratio: float = 1) -> None:
        # Per instance: highway-env writes into the class-level dict shared by all its envs.
        self.metadata = {
            **type(self).metadata,
            "render_fps": video_real_time_ratio * self.config["policy_frequency"],
        }

    def _check_config(self) -> None:
        # Every key, type and range (env_config.py); highway-env itself checks none of them.
        # Checked again only when the config changed (reset defines the spaces twice per episode).
        if self.config != self._checked_config:
            check_full_config(self.config, self.default_config())
            self._checked_config = copy.deepcopy(self.config)

    def define_spaces(self) -> None:
        self._check_config()
        cfg = self.config
        speeds_kmh = np.arange(0.0, cfg["max_speed_kmh"] + cfg["speed_step_kmh"] / 2, cfg["speed_step_kmh"])
        self.action_type = SpeedAction(self, target_speeds=speeds_kmh * KMH, speed_tau=cfg["speed_tau"])
        self.observation_type = CarIntentionObservation(self)
        self.action_space = self.action_type.space()
        self.observation_space = self.observation_type.space()

    # ------------------------------------------------------------------ scenes and reset
    def train_scenes(self) -> list[tuple[float, float]]:
        """The scenes drawn from when ``reset`` gets none (``config["train_grid"]``)."""
        grid = self.config["train_grid"]
        return scene_grid(tuple(grid["ped_speed"]), tuple(grid["ped_distance"]))

    @property
    def scene(self) -> tuple[float, float]:
        """The current ``(ped_speed, ped_distance)``."""
        return self._scene

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # Overrides AbstractEnv.reset, which takes no scene: this one validates the scene options
        # (and a new config) before changing any state, then draws or sets the scene that _reset
        # builds, and reports zero reward terms in the first info.
        options = dict(options or {})
        accepted = {"ped_speed", "ped_distance", "config"}
        unknown = set(options) - accepted
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; accepted: {sorted(accepted)}")
        given = {"ped_speed", "ped_distance"} & set(options)
        if len(given) == 1:
            raise ValueError(
                f"reset options give only {given.pop()!r}; pass both 'ped_speed' and 'ped_distance', "
                "or neither to draw a training scene"
            )
        new_config = options.get("config")
        scene = None
        # Validate against the config this episode will use, before changing any state.
        cfg = {**self.config, **(new_config or {})}
        if new_config:
            check_full_config(cfg, self.default_config())
        if given:
            scene = validate_scene(
                options["ped_speed"], options["ped_distance"], cfg["max_ped_speed"], cfg["ped_position"]
            )

        gym.Env.reset(self, seed=seed)
        if new_config:
            self.configure(new_config)
        self.update_metadata()
        self.define_spaces()
        if scene is None:
            scenes = self.train_scenes()
            scene = scenes[int(self.np_random.integers(len(scenes)))]
        self._scene = scene
        self.time = self.steps = self.policy_steps = 0
        self.done = False
        self._reset()
        self.define_spaces()  # the action type must know the new vehicle
        obs = self.observation_type.observe()
        info = self._info(obs, terms=dict.fromkeys(REWARD_TERMS, 0.0))
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _reset(self) -> None:
        cfg = self.config
        width, margin = cfg["lane_width"], cfg["road_margin"]
        x_start, x_end = -margin, cfg["goal_distance"] + margin
        net = RoadNetwork()
        # Oncoming lane (left of the centre line): drawn, never driven.
        net.add_lane(
            "b",
            "a",
            StraightLane(
                [x_end, -width / 2],
                [x_start, -width / 2],
                width=width,
                line_types=(LineType.NONE, LineType.CONTINUOUS_LINE),
            ),
        )
        self.lane = StraightLane(
            [x_start, width / 2],
            [x_end, width / 2],
            width=width,
            line_types=(LineType.STRIPED, LineType.CONTINUOUS_LINE),
        )
        net.add_lane("a", "b", self.lane)
        self.road = Road(network=net, np_random=self.np_random, record_history=cfg["show_trajectories"])

        start_s = margin  # the car starts at x = 0
        self.goal_longitudinal = start_s + cfg["goal_distance"]
        car = self.action_type.vehicle_class(
            self.road,
            self.lane.position(start_s, 0.0),
            heading=self.lane.heading,
            speed=cfg["initial_speed_kmh"] * KMH,
            target_lane_index=("a", "b", 0),
        )
        car.target_speed = car.index_to_speed(car.speed_to_index(car.speed))
        self.vehicle = car
        self.road.vehicles.append(car)

        ped_speed, ped_distance = self._scene
        self.pedestrian = Pedestrian(
            self.road,
            [cfg["ped_position"], cfg["ped_start_lateral"]],
            walk_speed=ped_speed,
            trigger_distance=ped_distance,
            stop_lateral=cfg["ped_end_lateral"],
            size=cfg["ped_size"],
        )
        self.goal = Landmark(self.road, self.lane.position(self.goal_longitudinal, 0.0), heading=0.0)
        self.goal.collidable = False  # drawn only; reaching it is checked by distance
        self.road.objects = [self.pedestrian, self.goal]

        self.trail = np.zeros((cfg["max_steps"] * self._frames + 1, 2))
        self.trail[0] = car.position
        self.trail_length = 1
        self.last_reward, self.last_action = 0.0, MAINTAIN
        self.crash_speed = None
        self.speed_before = car.speed

    # ------------------------------------------------------------------ dynamics
    @property
    def _frames(self) -> int:
        return int(self.config["simulation_frequency"] // self.config["policy_frequency"])

    def step(self, action):
        # Overrides AbstractEnv.step, which observes before it computes the reward: here the
        # observation's first scalar is this step's reward, so the reward comes first. The step
        # also validates the action, counts decisions (``policy_steps``, for truncation at
        # ``max_steps`` and an exact ``time``), and computes the reward terms once, for both the
        # reward (as highway-env's ``_reward`` hook would) and ``info["reward_terms"]``.
        if self.road is None or self.vehicle is None:
            raise RuntimeError("call reset() before step()")
        action = SpeedAction.parse(action)
        self._simulate(action)
        self.policy_steps += 1
        self.time = self.policy_steps / self.config["policy_frequency"]

        terms = self._rewards(action)
        reward = self.config["reward_scale"] * sum(terms.values())
        self.last_reward, self.last_action = float(reward), action
        terminated = self._is_terminated()
        truncated = self._is_truncated() and not terminated
        obs = self.observation_type.observe()
        info = self._info(obs, terms=terms)
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), bool(terminated), bool(truncated), info

    def _simulate(self, action: int | None = None) -> None:
        """Advance ``simulation_frequency / policy_frequency`` frames with a constant action."""
        dt = 1.0 / self.config["simulation_frequency"]
        car = self.vehicle
        self.speed_before = car.speed  # the braking term looks at the speed the action was taken at
        for frame in range(self._frames):
            if frame == 0 and action is not None:
                self.action_type.act(action)  # sets the target speed, then low-level control
            else:
                car.act()
            # The pedestrian moves first so that the road's collision check sees both new poses.
            self.pedestrian.update(car.position[0], dt)
            self.road.step(dt)
            self.steps += 1
            if self.trail_length == len(self.trail):  # stepping on past max_steps
                self.trail = np.concatenate([self.trail, np.zeros_like(self.trail)])
            self.trail[self.trail_length] = car.position
            self.trail_length += 1
            if car.crashed:
                # highway-env flags the car (it also acts on predicted contact within dt, via
                # `impact`); mark the pedestrian too, so that it is drawn as hit.
                self.pedestrian.crashed = True
                self.crash_speed = car.speed
                break
            if self._goal_reached():
                break

    # ------------------------------------------------------------------ reward and status
    def _relative_pedestrian(self) -> tuple[float, float]:
        """Pedestrian centre in the car frame: (ahead of the car centre, to its right)."""
        car = self.vehicle
        rel = self.pedestrian.position - car.position
        c, s = math.cos(car.heading), math.sin(car.heading)
        return rel[0] * c + rel[1] * s, -rel[0] * s + rel[1] * c

    def _in_box(self, front: float, side: float, back: float) -> bool:
        """Is the pedestrian's centre within the car's footprint extended by these margins?"""
        car = self.vehicle
        ahead, right = self._relative_pedestrian()
        return -(car.LENGTH / 2 + back) <= ahead <= car.LENGTH / 2 + front and abs(right) <= car.WIDTH / 2 + side

    def _speed_factor(self, speed_kmh: float) -> float:
        norm = self.config["hit_speed_norm_kmh"]
        return min(speed_kmh, norm) / norm + self.config["hit_speed_offset"]

    def _near_miss(self) -> bool:
        cfg = self.config
        return not self.vehicle.crashed and self._in_box(
            cfg["near_miss_front"], cfg["near_miss_side"], cfg["near_miss_back"]
        )

    def _in_hit_area(self, speed_kmh: float) -> bool:
        cfg = self.config
        slow, fast = cfg["hit_area_front"]
        front = slow if speed_kmh <= cfg["hit_area_fast_kmh"] else fast
        return self._in_box(front, cfg["hit_area_side"], cfg["hit_area_back"])

    def _rewards(self, action: int) -> dict[str, float]:
        """The reward terms of the last step, in the paper's units (before ``reward_scale``)."""
        cfg = self.config
        car = self.vehicle
        speed_kmh = car.speed / KMH
        terms = dict.fromkeys(REWARD_TERMS, 0.0)
        if self._goal_reached():
            terms["goal"] = float(cfg["goal_reward"])
        if car.crashed:
            impact_kmh = (self.crash_speed if self.crash_speed is not None else car.speed) / KMH
            terms["hit"] = -cfg["hit_penalty"] * self._speed_factor(impact_kmh)
        elif speed_kmh > cfg["standstill_kmh"] and self._in_hit_area(speed_kmh):
            terms["obstacle"] = -cfg["obstacle_cost"] * self._speed_factor(speed_kmh)
        if self._near_miss():
            terms["near_miss"] = -float(cfg["near_miss_penalty"])
        if speed_kmh > cfg["speed_limit_kmh"]:
            terms["over_speeding"] = -float(cfg["over_speeding_penalty"])
        terms["not_goal"] = -cfg["distance_penalty_per_m"] * self.distance_to_goal
        if action == DECELERATE and self.speed_before / KMH < cfg["standstill_kmh"]:
            terms["braking"] = -float(cfg["braking_penalty"])
        if abs(car.action["steering"]) > cfg["steer_threshold"]:
            terms["steer"] = -float(cfg["steer_penalty"])
        rate = self.step_term_multiplier
        if rate != 1.0:
            terms = {k: v if k in EVENT_TERMS else v * rate for k, v in terms.items()}
        return {k: float(v) for k, v in terms.items()}

    def _reward(self, action: int) -> float:
        """highway-env's hook: the reward of the step just simulated, exactly as ``step`` returned it."""
        return self.config["reward_scale"] * sum(self._rewards(action).values())

    @property
    def distance_to_goal(self) -> float:
        """Euclidean distance between the car's centre and the goal [m]."""
        gx, gy = self.goal.position
        x, y = self.vehicle.position
        return math.hypot(gx - x, gy - y)

    def _goal_reached(self) -> bool:
        # Within the tolerance, or past the goal (a guard should the car ever drift sideways).
        return bool(
            self.distance_to_goal <= self.config["goal_tolerance"] or self.vehicle.position[0] >= self.goal.position[0]
        )

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self._goal_reached())

    def _is_truncated(self) -> bool:
        return self.policy_steps >= self.config["max_steps"]

    def _info(self, obs, action=None, terms: dict[str, float] | None = None) -> dict:
        goal = self._goal_reached()
        if goal:
            self.goal.hit = True  # drawn green
        return {
            "goal_reached": goal,
            "collision": bool(self.vehicle.crashed),
            "near_miss": bool(self._near_miss()),
            "speed_kmh": float(self.vehicle.speed / KMH),
            "time": float(self.time),
            "distance_to_goal": self.distance_to_goal,
            "ped_speed": float(self._scene[0]),
            "ped_distance": float(self._scene[1]),
            "reward_terms": dict(terms) if terms is not None else dict.fromkeys(REWARD_TERMS, 0.0),
            # the scene's state, for a potential on it (qnav.shaping): both centres [m], and whether the
            # pedestrian walks now (it walks at ped_speed while walking, stands before and after)
            "car_x": float(self.vehicle.position[0]),
            "car_y": float(self.vehicle.position[1]),
            "ped_x": float(self.pedestrian.position[0]),
            "ped_y": float(self.pedestrian.position[1]),
            "ped_walking": bool(self.pedestrian.walking),
        }

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode is None:
            gym.logger.warn('render() called without a render mode; create the env with render_mode="rgb_array"')
            return None
        if self.viewer is None:
            self.viewer = PedestrianCrossingViewer(self)
        self.viewer.display()
        if not self.viewer.offscreen:
            self.viewer.handle_events()
        if self.render_mode == "rgb_array":
            return self.viewer.get_image()
        return None


def validate_env_config(overrides: dict | None = None) -> dict:
    """The env's full config with ``overrides`` merged in, checked key by key and across keys
    (:func:`qnav.envs.env_config.check_full_config`).

    Raises ``TypeError`` for a value of the wrong type and ``ValueError`` for an unknown key (the
    message lists the valid ones) or a value out of range.
    """
    if overrides is None:
        overrides = {}
    if not isinstance(overrides, dict):
        raise TypeError(f"env config must be a dict of overrides, got {overrides!r}")
    defaults = PedestrianCrossingEnv.default_config()
    return check_full_config({**defaults, **overrides}, defaults)


__all__ = [
    "ACCELERATE",
    "MAINTAIN",
    "DECELERATE",
    "ACTION_NAMES",
    "REWARD_TERMS",
    "GRID_CHANNELS",
    "PedestrianCrossingEnv",
    "Pedestrian",
    "EgoVehicle",
    "SpeedAction",
    "CarIntentionObservation",
    "validate_env_config",
]
