"""Scripted reference drivers for ``qnav/PedestrianCrossing-v0`` that act on the observation only.

A driver is a callable ``driver(obs) -> action``. It reads nothing but the observation (the grid
and the three scalars, see :mod:`qnav.envs.pedestrian_crossing`); what it knows besides is the
env's published configuration (speed grid, decision period, speed-controller time constant, grid
geometry, the car's and the pedestrian's size), fixed before the episode starts. It keeps its own
state within an episode and resets it on the observation that ``reset()`` returns (previous
reward and previous action both 0, which no step produces: the distance term keeps every reward
of a running episode non-zero); :meth:`Driver.reset` does the same explicitly.

- :func:`cruise`: hold one speed and ignore the pedestrian (the reference the learned agents
  matched in the learning check);
- :func:`yielding`: drive at the top speed, slow down or stop for a pedestrian that walks towards
  the car's path, and drive on once the path is clear.

The yielding driver plans by prediction (a receding horizon, re-planned every decision):

1. The pedestrian's centre comes from the pedestrian channel (the mean of the occupied cells'
   centres; within about 0.15 m laterally and 0.5 m longitudinally at the default resolution).
   Its lateral speed is bracketed from the positions seen so far: by the displacement since it
   was last seen standing (it started within the last decision), or between the first and the
   latest sighting, each widened by the position error.
2. The pedestrian blocks the car's path while its footprint overlaps the car's lateral extent
   (plus ``margin_lat``): a time window from the bracketed speeds (earliest entry at the fastest,
   latest exit at the slowest), widened by ``margin_time``.
3. Candidate plans, simulated with the env's speed law (an accelerate / decelerate sets the target
   one speed step above / below the current speed on the speed grid, maintain keeps it; the speed
   follows the target with time constant ``speed_tau``, integrated per simulation frame as
   highway-env does): the first action, then decelerate ``k`` times, then accelerate. A plan is
   safe if the car's footprint (plus ``margin_long``) is not at the pedestrian's position while it
   blocks the path. The driver takes the fastest first action (accelerate, maintain, decelerate)
   that some safe plan starts with.
4. A pedestrian that stands beside the road ahead and has not crossed yet may start at any moment:
   the first action must then leave a safe plan for a start right now at each of
   ``assumed_ped_speeds``. This is what makes the car slow down on approach: from the top speed
   the car cannot stop within the 40 m the default grid shows ahead.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from qnav.envs.pedestrian_crossing import ACCELERATE, DECELERATE, MAINTAIN, PedestrianCrossingEnv

KMH = 1 / 3.6  # [m/s] per km/h
# highway-env's Vehicle.LENGTH and Vehicle.WIDTH (the env's car; module docstring of the env).
CAR_LENGTH, CAR_WIDTH = 5.0, 2.0


@dataclass(frozen=True)
class CarSpec:
    """What a driver knows before the episode: constants of the env's configuration."""

    max_speed_kmh: float
    speed_step_kmh: float
    speed_tau: float  # [s]
    policy_frequency: float  # [Hz]
    simulation_frequency: float  # [Hz]
    grid_resolution: tuple[float, float]  # [m] (longitudinal, lateral)
    grid_ahead: float  # [m]
    grid_side: float  # [m]
    ped_size: float  # [m]

    @classmethod
    def from_config(cls, config: dict | None = None) -> CarSpec:
        """From an env config: overrides of ``PedestrianCrossingEnv.default_config()`` or a resolved one."""
        cfg = {**PedestrianCrossingEnv.default_config(), **(config or {})}
        return cls(
            max_speed_kmh=float(cfg["max_speed_kmh"]),
            speed_step_kmh=float(cfg["speed_step_kmh"]),
            speed_tau=float(cfg["speed_tau"]),
            policy_frequency=float(cfg["policy_frequency"]),
            simulation_frequency=float(cfg["simulation_frequency"]),
            grid_resolution=tuple(float(r) for r in cfg["grid_resolution"]),
            grid_ahead=float(cfg["grid_ahead"]),
            grid_side=float(cfg["grid_side"]),
            ped_size=float(cfg["ped_size"]),
        )

    @property
    def dt(self) -> float:
        return 1.0 / self.policy_frequency

    @property
    def frames(self) -> int:
        return int(self.simulation_frequency // self.policy_frequency)

    @property
    def speeds(self) -> np.ndarray:
        """The target-speed grid [m/s]."""
        step = self.speed_step_kmh
        return np.arange(0.0, self.max_speed_kmh + step / 2, step) * KMH

    def speed(self, obs) -> float:
        """The car's speed [m/s] from the observation's speed scalar (speed / ``max_speed_kmh``)."""
        return float(obs["scalars"][1]) * self.max_speed_kmh * KMH


def _is_reset_obs(obs) -> bool:
    return float(obs["scalars"][0]) == 0.0 and float(obs["scalars"][2]) == 0.0


class Driver:
    """Base class: ``driver(obs) -> action`` with per-episode state, reset on a reset observation."""

    def __init__(self, spec: CarSpec) -> None:
        self.spec = spec
        self.reset()

    def reset(self) -> None:
        """Forget the episode (called on every observation that ``env.reset`` returns)."""

    def act(self, obs) -> int:
        raise NotImplementedError

    def __call__(self, obs) -> int:
        if _is_reset_obs(obs):
            self.reset()
        return self.act(obs)


class Cruise(Driver):
    """Hold ``speed_kmh`` within ``tolerance_kmh`` and ignore the pedestrian."""

    def __init__(self, speed_kmh: float, spec: CarSpec, tolerance_kmh: float = 2.5) -> None:
        if isinstance(speed_kmh, bool) or not isinstance(speed_kmh, int | float) or not math.isfinite(speed_kmh):
            raise ValueError(f"speed_kmh={speed_kmh!r} is not a number; accepted: [0, {spec.max_speed_kmh:g}] km/h")
        if not 0 <= speed_kmh <= spec.max_speed_kmh:
            raise ValueError(f"speed_kmh={speed_kmh!r} is outside [0, max_speed_kmh={spec.max_speed_kmh:g}] km/h")
        self.speed_kmh, self.tolerance_kmh = float(speed_kmh), float(tolerance_kmh)
        super().__init__(spec)

    def act(self, obs) -> int:
        speed = self.spec.speed(obs) / KMH
        if speed < self.speed_kmh - self.tolerance_kmh:
            return ACCELERATE
        return DECELERATE if speed > self.speed_kmh + self.tolerance_kmh else MAINTAIN


def cruise(speed_kmh: float, config: dict | None = None, tolerance_kmh: float = 2.5) -> Cruise:
    """A driver that holds ``speed_kmh`` and ignores the pedestrian, for the env built from ``config``."""
    return Cruise(speed_kmh, CarSpec.from_config(config), tolerance_kmh)


def _next_target(spec: CarSpec, action: np.ndarray, speed: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The env's speed law: accelerate / decelerate set the target one step above / below the speed-grid
    value nearest the current speed (highway-env's ``MDPVehicle``), maintain keeps the target."""
    speeds = spec.speeds
    top = len(speeds) - 1
    index = np.clip(np.rint(speed / (speeds[1] - speeds[0])).astype(int), 0, top)
    up, down = speeds[np.minimum(index + 1, top)], speeds[np.maximum(index - 1, 0)]
    return np.where(action == ACCELERATE, up, np.where(action == DECELERATE, down, target))


def _simulate(spec: CarSpec, action: int, speed, target) -> tuple[np.ndarray, np.ndarray]:
    """One decision: distance travelled at each of its frames (frames + 1, ...) and the final speed.

    Per frame of ``dt`` the env does ``s += v dt; v += (target - v) dt / tau`` (highway-env's
    ``Vehicle.step`` with its proportional speed controller).
    """
    dt = 1.0 / spec.simulation_frequency
    v = np.asarray(speed, dtype=float)
    tgt = _next_target(spec, np.asarray(action), v, np.asarray(target, dtype=float))
    dist = [np.zeros_like(v)]
    for _ in range(spec.frames):
        dist.append(dist[-1] + v * dt)
        v = v + (tgt - v) * dt / spec.speed_tau
    return np.stack(dist), v


@dataclass(frozen=True)
class _Tables:
    """Distance per frame and speed per decision of "accelerate (decelerate) every decision" from each
    tabulated initial speed ``speeds[i] = i * step``."""

    step: float
    speeds: np.ndarray
    acc_dist: np.ndarray  # (speeds, frames + 1)
    dec_dist: np.ndarray  # (speeds, frames + 1)
    dec_speed: np.ndarray  # (speeds, decisions + 1)


@functools.lru_cache(maxsize=8)
def _tables(spec: CarSpec, decisions: int, step: float = 0.01) -> _Tables:
    speeds = np.arange(0.0, spec.max_speed_kmh * KMH + step, step)
    out = {}
    for name, action in (("acc", ACCELERATE), ("dec", DECELERATE)):
        v, total = speeds.copy(), np.zeros_like(speeds)
        dist, vel = [total], [v]
        for _ in range(decisions):
            d, v = _simulate(spec, action, v, v)
            dist.extend(total + d[1:])
            total = dist[-1]
            vel.append(v)
        out[name] = (np.stack(dist, axis=1), np.stack(vel, axis=1))
    return _Tables(step, speeds, out["acc"][0], out["dec"][0], out["dec"][1])


def _centre_error(res: float, size: float, samples: int = 1000) -> float:
    """Largest error of the mean of the occupied cells' centres as an estimate of the footprint's
    centre, over all positions within a cell (the grid marks cells overlapping the footprint)."""
    centre = (np.arange(samples) + 0.5) / samples * res
    cells = (np.arange(-8, 9) + 0.5) * res
    occupied = np.abs(cells[None, :] - centre[:, None]) <= size / 2 + res / 2
    estimate = (occupied * cells).sum(axis=1) / occupied.sum(axis=1)
    return float(np.abs(estimate - centre).max()) + 1e-6


@dataclass
class _Track:
    """The pedestrian as seen so far in this episode (lateral positions relative to the car)."""

    first: tuple[float, float] | None = None  # (time, lateral) of the first sighting
    standing: tuple[float, float] | None = None  # the last sighting before it was seen moving
    last: tuple[float, float] | None = None
    moved: tuple[float, float] | None = None  # the first sighting that showed it moving
    lo: float = 0.0  # bounds on its walking speed so far [m/s]
    hi: float = math.inf
    moving: bool = False
    crossed: bool = False  # has walked through the car's lateral extent


class Yielding(Driver):
    """Drive at the top speed; slow down or stop for a pedestrian walking towards the car's path.

    See the module docstring for the method. Parameters (defaults measured on the training and
    test grids, docs/env.md#the-driving-environment):

    :param assumed_ped_speeds: walking speeds [m/s] a standing pedestrian is assumed to start at
    :param max_ped_speed: upper bound [m/s] on a walking pedestrian's speed before it is measured
    :param margin_long: [m] added to the car's half length and the pedestrian's half size
    :param margin_lat: [m] added to the car's half width and the pedestrian's half size
    :param margin_time: [s] added on both sides of the time the pedestrian blocks the path
    :param horizon_s: [s] how far ahead plans are simulated
    """

    def __init__(
        self,
        spec: CarSpec,
        *,
        assumed_ped_speeds: tuple[float, ...] = (0.6, 1.0, 1.5, 2.0),
        max_ped_speed: float = 3.0,
        margin_long: float = 1.0,
        margin_lat: float = 0.3,
        margin_time: float = 0.2,
        horizon_s: float = 20.0,
        near_distance: float = 15.0,
        min_ped_speed: float = 0.2,
        bracket_points: int = 7,
        assumed_delays: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 1.0),
    ) -> None:
        for name, value in (
            ("max_ped_speed", max_ped_speed),
            ("horizon_s", horizon_s),
        ):
            if not value > 0:
                raise ValueError(f"{name}={value!r} must be > 0")
        for name, value in (("margin_long", margin_long), ("margin_lat", margin_lat), ("margin_time", margin_time)):
            if not value >= 0:
                raise ValueError(f"{name}={value!r} must be >= 0")
        if not all(s > 0 for s in assumed_ped_speeds):
            raise ValueError(f"assumed_ped_speeds={assumed_ped_speeds!r}: every speed must be > 0")
        self.assumed_ped_speeds = tuple(float(s) for s in assumed_ped_speeds)
        self.max_ped_speed = float(max_ped_speed)
        self.margin_long, self.margin_lat, self.margin_time = margin_long, margin_lat, margin_time
        self.near_distance = float(near_distance)
        self.min_ped_speed, self.bracket_points = float(min_ped_speed), int(bracket_points)
        self.assumed_delays = tuple(float(d) for d in assumed_delays)
        res_long, res_lat = spec.grid_resolution
        self._res = (res_long, res_lat)
        self._lat_err = _centre_error(res_lat, spec.ped_size)
        self._half_extent_long = CAR_LENGTH / 2 + spec.ped_size / 2 + margin_long
        self._half_extent_lat = CAR_WIDTH / 2 + spec.ped_size / 2 + margin_lat
        self._decisions = int(math.ceil(horizon_s * spec.policy_frequency))
        self._ks = np.array(list(range(0, min(self._decisions, 20) + 1)) + list(range(25, self._decisions, 5)))
        super().__init__(spec)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.t = 0.0
        self.target: float | None = None  # the car's target speed [m/s], tracked from its own actions
        self.track = _Track()

    def _next_target(self, action: int, speed: float, target: float) -> float:
        return float(_next_target(self.spec, np.array(action), np.array(speed), np.array(target)))

    def _rollout(self, speed: float, target: float) -> tuple[np.ndarray, np.ndarray]:
        """Distance travelled at every simulation frame by every plan, (3 * len(ks), frames + 1), and the times.

        Plans: a first action, then ``k`` decelerates, then accelerates. After the first decision a
        plan depends only on the speed it reached, so it is pieced together from the precomputed
        "decelerate from speed v" and "accelerate from speed v" tables (nearest tabulated speed).
        """
        spec = self.spec
        tab = _tables(spec, self._decisions)
        frames, h = spec.frames, tab.step
        ks = self._ks
        f = np.arange(self._decisions * frames + 1)
        rows = []
        for first in (ACCELERATE, MAINTAIN, DECELERATE):
            s_first, v1 = _simulate(spec, first, speed, target)
            i1 = min(int(round(v1 / h)), len(tab.speeds) - 1)
            dec_f = np.clip(f - frames, 0, None)
            v_k = tab.dec_speed[i1, ks]  # speed after k decelerates
            j = np.minimum(np.rint(v_k / h).astype(int), len(tab.speeds) - 1)
            acc_f = np.clip(f[None, :] - frames * (1 + ks[:, None]), 0, None)
            dec_part = tab.dec_dist[i1, np.minimum(dec_f, frames * ks[:, None])]
            acc_part = tab.acc_dist[j[:, None], np.minimum(acc_f, tab.acc_dist.shape[1] - 1)]
            traj = s_first[-1] + dec_part + acc_part
            traj[:, :frames] = s_first[None, :frames]
            rows.append(traj)
        return np.concatenate(rows), f / spec.simulation_frequency

    # ------------------------------------------------------------------ perception
    def _pedestrian(self, grid: np.ndarray) -> tuple[float, float] | None:
        """(ahead, right) of the pedestrian's centre relative to the car's centre, or None if unseen."""
        cells = grid[1] > 0.5
        if not cells.any():
            return None
        spec = self.spec
        res_long, res_lat = self._res
        rows = np.flatnonzero(cells.any(axis=1))
        cols = np.flatnonzero(cells.any(axis=0))
        ahead = float(np.mean(spec.grid_ahead - (rows + 0.5) * res_long))
        right = float(np.mean(-spec.grid_side + (cols + 0.5) * res_lat))
        return ahead, right

    def _speed_bracket(self) -> tuple[float, float]:
        """Lower and upper bound on the walking pedestrian's speed [m/s], intersected over its sightings.

        From the last sighting before it was seen moving, ``(t0, r0)``, to the latest, ``(t, r)``: it
        covered ``|r - r0|`` (within twice the position error) in at most ``t - t0`` and, having started
        before the first sighting that showed it moving, in at least ``t - t0 - dt``. From the first
        sighting that showed it moving to the latest it walked all the time.
        """
        tr = self.track
        (t0, r0), (t1, r1), (t, r) = tr.standing, tr.moved, tr.last
        err, dt = 2 * self._lat_err, self.spec.dt
        lo = max(tr.lo, (abs(r - r0) - err) / (t - t0))
        hi = tr.hi
        if t - t0 > dt + 1e-9:
            hi = min(hi, (abs(r - r0) + err) / (t - t0 - dt))
        if t > t1:
            lo = max(lo, (abs(r - r1) - err) / (t - t1))
            hi = min(hi, (abs(r - r1) + err) / (t - t1))
        tr.lo, tr.hi = lo, hi
        lo = min(max(lo, self.min_ped_speed), self.max_ped_speed)
        return lo, min(max(hi, lo), self.max_ped_speed)

    def _observe(self, ped: tuple[float, float] | None) -> None:
        if ped is None:
            return
        tr = self.track
        now = (self.t, ped[1])
        if tr.first is None:
            tr.first = now
        elif not tr.moving and abs(ped[1] - tr.first[1]) > 2 * self._lat_err:
            tr.moving, tr.standing, tr.moved = True, tr.last, now
        tr.last = now
        # Through the car's lateral extent and out on the other side: the path is clear.
        if tr.moving and abs(ped[1]) > self._half_extent_lat and (ped[1] > 0) == (ped[1] > tr.first[1]):
            tr.crossed = True

    # ------------------------------------------------------------------ planning
    def _blocking_windows(self, right: float) -> list[tuple[float, float]]:
        """Time windows [s from now] in which the pedestrian may block the car's path."""
        h = self._half_extent_lat
        tr = self.track
        delays = (0.0,)
        if tr.moving:
            direction = 1.0 if right >= tr.first[1] else -1.0
            lo, hi = self._speed_bracket()
            speeds = [(u, u) for u in np.linspace(lo, hi, self.bracket_points)]
        else:
            direction = 1.0 if right < 0 else -1.0  # towards the path
            speeds = [(u, u) for u in self.assumed_ped_speeds]
            delays = self.assumed_delays
        pos = direction * right  # the pedestrian walks towards +pos
        windows = []
        for lo, hi in speeds:
            if pos > h:
                continue  # past the path
            enter = 0.0 if pos >= -h else (-h - pos) / hi
            leave = (h - pos) / lo
            for delay in delays:
                windows.append((enter + delay - self.margin_time, leave + delay + self.margin_time))
        return windows

    def _choose(self, speed: float, ahead: float, windows: list[tuple[float, float]], moving: bool) -> int:
        """The fastest first action that keeps the most hypotheses (windows) avoidable."""
        s, times = self._rollout(speed, self.target)
        c = self._half_extent_long
        # When the car's footprint first reaches the pedestrian, and when it is past it.
        reached = s > ahead - c
        reach = np.where(reached[:, -1], times[np.argmax(reached, axis=1)], np.inf)
        passed = s >= ahead + c
        past = np.where(passed[:, -1], times[np.argmax(passed, axis=1)], np.inf)
        enter, leave = np.array(windows).T[:, :, None]
        safe = (past[None, :] < enter) | (reach[None, :] > leave)  # (hypotheses, plans)
        covered = safe.reshape(len(windows), 3, -1).any(axis=2).sum(axis=0)  # per first action
        if moving and covered.max() == 0:
            return DECELERATE  # no safe plan: brake
        return (ACCELERATE, MAINTAIN, DECELERATE)[int(np.argmax(covered))]

    def act(self, obs) -> int:
        spec = self.spec
        speed = spec.speed(obs)
        if self.target is None:
            self.target = float(spec.speeds[np.argmin(np.abs(spec.speeds - speed))])
        ped = self._pedestrian(obs["grid"])
        self._observe(ped)
        action = ACCELERATE
        tr = self.track
        relevant = ped is not None and not tr.crossed and ped[0] > -self._half_extent_long
        if relevant and (tr.moving or ped[0] > self.near_distance):
            windows = self._blocking_windows(ped[1])
            if windows:
                action = self._choose(speed, ped[0], windows, tr.moving)
        self.target = self._next_target(action, speed, self.target)
        self.t += spec.dt
        return int(action)


def yielding(config: dict | None = None, **params) -> Yielding:
    """A driver that yields to the pedestrian, for the env built from ``config``; ``params``: see :class:`Yielding`."""
    return Yielding(CarSpec.from_config(config), **params)


__all__ = ["CarSpec", "Driver", "Cruise", "Yielding", "cruise", "yielding"]
