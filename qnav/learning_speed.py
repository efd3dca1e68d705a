"""Speed of learning as a sample complexity: when does a run first reach a level, and how many runs have.

The form of Meyer et al., "Benchmarking Quantum Reinforcement Learning" (ICML 2025): a run's sample
complexity is the number of training episodes it takes to reach a performance level; runs that never
reach it within their budget are right-censored; a variant is described by the fraction of its runs
that have reached the level by episode ``t`` (with a bootstrap band over runs) and by the median of
that curve.

The level here (:class:`Level`): a trailing window of ``window`` training episodes in which at least
``share`` of the selected episodes (the yield-required ones: :mod:`qnav.envs.yield_required`) reached
the goal. Only full windows count, and a window without selected episodes has no rate and does not
reach. The reach time is the number of episodes played when the window first passes (its last episode
plus one), so a run of ``N`` episodes reaches by ``t <= N`` or is censored at ``N``.

:func:`reach_episode` reads it from a finished run's per-episode columns; :class:`LevelWatch` follows it
episode by episode while a run trains (the branching snapshot, :class:`qnav.callbacks.LevelSnapshot`),
and both give the same episode (tests/test_learning_speed.py).

With every run of a variant trained for the same ``N`` episodes, censoring happens only at ``N``, and
the fraction reached by ``t`` is exactly one minus the Kaplan-Meier survival estimate (checked against
``scipy.stats.ecdf`` on censored data in the tests).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .statistics import BOOTSTRAP_REPS, LEVEL


@dataclass(frozen=True)
class Level:
    """A trailing window of ``window`` episodes passes ``share`` of its selected episodes."""

    window: int = 500
    share: float = 0.5

    def __post_init__(self):
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise ValueError(f"Level.window must be a positive integer, got {self.window!r}")
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"Level.share must be in [0, 1], got {self.share!r}")


def reach_episode(selected, goals, level: Level) -> int | None:
    """Episodes played when a full trailing window first passes ``level`` (None: never, censored).
    ``selected``, ``goals``: per training episode, 0/1 (the episode counts for the level; it reached
    the goal)."""
    sel = np.asarray(selected, dtype=np.int64).reshape(-1)
    hit = np.asarray(goals, dtype=np.int64).reshape(-1) * sel
    if sel.shape != hit.shape:
        raise ValueError(f"selected and goals need one value per episode, got {sel.size} and {hit.size}")
    if sel.size < level.window:
        return None
    n_sel = np.cumsum(np.r_[0, sel])
    n_hit = np.cumsum(np.r_[0, hit])
    ends = np.arange(level.window, sel.size + 1)  # episodes played at each full window's end
    counted = n_sel[ends] - n_sel[ends - level.window]
    passed = n_hit[ends] - n_hit[ends - level.window]
    ok = (counted > 0) & (passed >= level.share * counted)
    return int(ends[np.argmax(ok)]) if ok.any() else None


class LevelWatch:
    """:func:`reach_episode` one episode at a time: ``add(selected, goal)`` returns True at the episode
    whose window first passes; :attr:`reached` holds the episodes played then (None before)."""

    def __init__(self, level: Level):
        self.level = level
        self.window: deque = deque()
        self.counted = self.passed = self.played = 0
        self.reached: int | None = None

    def add(self, selected: bool, goal: bool) -> bool:
        item = (int(bool(selected)), int(bool(selected) and bool(goal)))
        self.window.append(item)
        self.counted += item[0]
        self.passed += item[1]
        if len(self.window) > self.level.window:
            old = self.window.popleft()
            self.counted -= old[0]
            self.passed -= old[1]
        self.played += 1
        if (
            self.reached is None
            and len(self.window) == self.level.window
            and self.counted > 0
            and self.passed >= self.level.share * self.counted
        ):
            self.reached = self.played
            return True
        return False


def reached_fraction(times, ts) -> np.ndarray:
    """The fraction of runs that have reached the level by each episode count in ``ts``; ``times`` holds
    each run's reach time, None (or NaN) for a censored run."""
    t = _times(times)
    ts = np.asarray(ts, dtype=float)
    return (t[None, :] <= ts[:, None]).mean(axis=1)


def _times(times) -> np.ndarray:
    t = np.array([math.inf if x is None or (isinstance(x, float) and math.isnan(x)) else x for x in times], float)
    if t.size == 0:
        raise ValueError("no runs")
    return t


def median_reach(times) -> float:
    """The median of the reached-fraction curve: the first reach time by which at least half the runs have
    reached the level (Kaplan-Meier's median); ``inf`` if fewer than half ever do."""
    t = np.sort(_times(times))
    k = math.ceil(t.size / 2)  # the k-th smallest time is where the fraction first reaches 1/2
    return float(t[k - 1])


def reached_band(
    times, ts, *, reps: int = BOOTSTRAP_REPS, seed: int = 0, level: float = LEVEL
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
    """``(fraction, low, high, median_interval)``: :func:`reached_fraction` at ``ts`` with its percentile
    bootstrap band over runs (resampling runs with replacement, ``reps`` times, seeded), and the bootstrap
    interval of :func:`median_reach` (``inf`` where the resampled medians are censored)."""
    t = _times(times)
    ts = np.asarray(ts, dtype=float)
    rng = np.random.default_rng(seed)
    draws = t[rng.integers(0, t.size, size=(reps, t.size))]
    curves = (draws[:, None, :] <= ts[None, :, None]).mean(axis=2)
    alpha = (1 - level) / 2
    low, high = np.quantile(curves, [alpha, 1 - alpha], axis=0)
    medians = np.sort(draws, axis=1)[:, math.ceil(t.size / 2) - 1]
    m_low, m_high = np.quantile(medians, [alpha, 1 - alpha], method="inverted_cdf")
    return reached_fraction(t, ts), low, high, (float(m_low), float(m_high))


def median_interval(times, *, level: float = LEVEL) -> tuple[float, float]:
    """A distribution-free ``level`` interval for the population median of the reach time: the pair of
    order statistics whose binomial coverage is at least ``level`` (``scipy.stats.quantile_test``'s
    ``confidence_interval``, Conover's interval), with censored runs as ``inf`` (every one of them lies
    beyond every reach time, which is all the order statistics need). ``inf`` as the upper bound: the
    median may lie beyond the run length. NaN bounds where no pair covers ``level`` (fewer than 6 runs at
    95 %). Unlike a bootstrap percentile interval of the median, which covered only 78-91 % of simulated
    studies at 3-20 runs, it never covers less than ``level``
    (``test_the_median_interval_covers_at_least_its_level``)."""
    import scipy.stats

    t = _times(times)
    if t.size < 2:
        return math.nan, math.nan
    # q is the tested value, which the interval does not depend on
    interval = scipy.stats.quantile_test(t, q=0.0, p=0.5).confidence_interval(confidence_level=level)
    return float(interval.low), float(interval.high)


MEDIAN_DIFFERENCE_MIN_SEEDS = 10


def median_difference(
    a,
    b,
    *,
    reps: int = BOOTSTRAP_REPS,
    seed: int = 0,
    level: float = LEVEL,
    min_seeds: int = MEDIAN_DIFFERENCE_MIN_SEEDS,
) -> tuple[float, float, float]:
    """``(difference, low, high)``: :func:`median_reach` of ``a`` minus that of ``b``, two variants' reach
    times on the same seeds (``a[k]`` and ``b[k]`` are seed ``k``'s), with a paired percentile bootstrap
    interval: the seeds are resampled with replacement, the same draw for both, so each keeps its pair.
    A censored median (``inf``) on either side makes a draw's difference undefined; such draws count as
    unbounded (``+inf`` when only ``a``'s median is censored, ``-inf`` when only ``b``'s, NaN when both, and
    a NaN bound then), so the interval is never narrower than the censoring allows.

    With fewer than ``min_seeds`` pairs the bounds are NaN: a bootstrap of a median of a handful of values
    takes only a few distinct values and covers less than ``level``. Under no difference (paired normal
    reach times, 200 simulated studies, two draws of them) its 95 % interval excluded 0 in 28-29 % of them at
    3 seeds, 7-7.5 % at 6, 3.5-4 % at 10 and 1.5-2 % at 20
    (``test_the_median_difference_is_not_resolved_by_chance_from_10_seeds``)."""
    ta, tb = _times(a), _times(b)
    if ta.shape != tb.shape:
        raise ValueError(f"paired reach times need the same seeds: got {ta.size} and {tb.size}")
    if ta.size < min_seeds:
        with np.errstate(invalid="ignore"):
            return float(median_reach(ta) - median_reach(tb)), math.nan, math.nan
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, ta.size, size=(reps, ta.size))
    k = math.ceil(ta.size / 2) - 1
    ma, mb = np.sort(ta[draws], axis=1)[:, k], np.sort(tb[draws], axis=1)[:, k]
    with np.errstate(invalid="ignore"):
        diffs = ma - mb  # inf - inf is NaN
    alpha = (1 - level) / 2
    if np.isnan(diffs).any():
        low = high = math.nan
    else:
        low, high = (float(x) for x in np.quantile(diffs, [alpha, 1 - alpha], method="inverted_cdf"))
    with np.errstate(invalid="ignore"):
        return float(median_reach(ta) - median_reach(tb)), low, high


__all__ = [
    "Level",
    "LevelWatch",
    "MEDIAN_DIFFERENCE_MIN_SEEDS",
    "median_difference",
    "median_interval",
    "median_reach",
    "reach_episode",
    "reached_band",
    "reached_fraction",
]
