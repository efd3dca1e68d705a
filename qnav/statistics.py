"""Statistics for comparing training runs at small seed counts.

A study compares variants (backprop vs parameter-shift, exact vs noisy) over a handful of seeds. With
2-10 seeds "mean +- 2 standard errors" says little, so every comparison here is an estimate with a 95 %
confidence interval, and its conclusion is worded from the interval (:func:`verdict`).

- Aggregates over seeds use rliable (Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the
  Statistical Precipice"): the interquartile mean (IQM, the 25 % trimmed mean) with a stratified
  percentile bootstrap interval (:func:`aggregate_interval`), the probability of improvement
  ``P(X > Y)`` (Mann-Whitney U statistic over all pairs of runs, ties counted as 1/2) with its bootstrap
  interval (:func:`probability_of_improvement`), and performance profiles (:func:`performance_profile`).
- Variants of a study are paired: seed ``k`` of every variant sees the same scene sequence and the same
  initial weights. Where both variants have the same seeds, :func:`paired_difference` uses the per-seed
  differences ``a_k - b_k`` and a Student-t interval ``mean +- t_{n-1, 0.975} sd / sqrt(n)``, which is
  exact for normal differences and, unlike a bootstrap, does not shrink to a point at 2-3 seeds.
- Rates of runs (the share of runs that meet a criterion) are binomial: :func:`wilson_interval` (Wilson's
  score interval), :func:`rate_difference` (the difference of two rates with Newcombe's hybrid score
  interval, his method 10) and :func:`exact_test` (Barnard's or Fisher's exact test of equal rates, from
  scipy.stats). :func:`paired_rate_test` is McNemar's exact test for the same two rates on paired runs.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.stats

LEVEL = 0.95
BOOTSTRAP_REPS = 5000  # rliable's default is 50,000; 5,000 keeps the percentile error below ~0.3 %


@dataclass(frozen=True)
class Interval:
    """An estimate with its confidence interval, over ``n`` runs (seeds)."""

    estimate: float
    low: float
    high: float
    n: int
    level: float = LEVEL

    def excludes(self, value: float) -> bool:
        return self.low > value or self.high < value

    def format(self, digits: int = 3) -> str:
        if math.isnan(self.estimate):
            return "n/a"
        return (
            f"{self.estimate:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}] "
            f"({round(100 * self.level)} % CI, {self.n} seeds)"
        )


def _scores(values, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[~np.isnan(v)]
    if v.size == 0:
        raise ValueError(f"{name}: no finite scores")
    return v


def _rng(seed: int) -> np.random.RandomState:
    # rliable (through arch) draws from a legacy RandomState
    return np.random.RandomState(seed)


def _bootstrap(library, *args, seed: int, **kwargs):
    """rliable's ``get_interval_estimates`` with a seeded ``random_state``, reproducible.

    rliable's ``StratifiedBootstrap.update_indices`` draws its resamples with ``np.random.choice``,
    numpy's global generator, not with the ``random_state`` it is given (rliable 1.2, library.py),
    so the same call gave different intervals after other code had drawn numbers. The global
    generator is seeded from ``seed`` for the call and restored after it. Also quiet about arch's
    notice that it will move on from the ``random_state`` argument that rliable passes (a
    FutureWarning, nothing qnav can change)."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
            return library.get_interval_estimates(*args, random_state=_rng(seed), **kwargs)
    finally:
        np.random.set_state(saved)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50 % of the scores (rliable's ``aggregate_iqm``)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(_scores(values, "iqm")[:, None]))


def aggregate_interval(
    values, metric: str = "iqm", *, reps: int = BOOTSTRAP_REPS, seed: int = 0, level: float = LEVEL
) -> Interval:
    """``metric`` ("iqm", "mean" or "median") over runs with a stratified percentile-bootstrap interval
    (rliable's ``get_interval_estimates``). One score per run (one task)."""
    from rliable import library, metrics

    # rliable's aggregate_median is the median across tasks of each task's mean over runs: with qnav's one
    # task it is the mean. The median over runs is numpy's.
    funcs = {"iqm": metrics.aggregate_iqm, "mean": metrics.aggregate_mean, "median": lambda s: np.median(s)}
    if metric not in funcs:
        raise ValueError(f"metric must be one of {', '.join(funcs)}, got {metric!r}")
    v = _scores(values, metric)
    if v.size == 1:
        return Interval(float(v[0]), math.nan, math.nan, 1, level)
    point, interval = _bootstrap(
        library,
        {"x": v[:, None]},
        lambda s: np.array([funcs[metric](s)]),
        reps=reps,
        confidence_interval_size=level,
        seed=seed,
    )
    return Interval(float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0]), v.size, level)


def probability_of_improvement(x, y, *, reps: int = BOOTSTRAP_REPS, seed: int = 0, level: float = LEVEL) -> Interval:
    """``P(X > Y)`` for a random run of each variant (ties count 1/2), with rliable's stratified
    bootstrap interval. 0.5 means no tendency either way."""
    from rliable import library, metrics

    a, b = _scores(x, "x")[:, None], _scores(y, "y")[:, None]
    point = float(metrics.probability_of_improvement(a, b))
    if min(a.size, b.size) < 2:
        return Interval(point, math.nan, math.nan, min(a.size, b.size), level)
    _, interval = _bootstrap(
        library,
        {"xy": [a, b]},
        lambda s1, s2: np.array([metrics.probability_of_improvement(s1, s2)]),
        reps=reps,
        confidence_interval_size=level,
        seed=seed,
    )
    return Interval(point, float(interval["xy"][0, 0]), float(interval["xy"][1, 0]), min(a.size, b.size), level)


def mean_interval(values, *, level: float = LEVEL) -> Interval:
    """Mean over runs with a Student-t interval ``mean +- t_{n-1} sd / sqrt(n)`` (NaN bounds for one run)."""
    v = _scores(values, "mean_interval")
    mean = float(v.mean())
    if v.size < 2:
        return Interval(mean, math.nan, math.nan, 1, level)
    half = float(scipy.stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return Interval(mean, mean - half, mean + half, int(v.size), level)


def paired_difference(a, b, *, level: float = LEVEL) -> Interval:
    """Mean of the per-seed differences ``a_k - b_k`` with a Student-t interval (paired seeds)."""
    a, b = np.asarray(a, dtype=float).reshape(-1), np.asarray(b, dtype=float).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired scores need the same seeds: got {a.size} and {b.size} scores")
    d = a - b
    if np.isnan(d).all():
        raise ValueError("paired_difference: no seed has finite scores in both variants")
    return mean_interval(d, level=level)


def performance_profile(
    scores: Mapping[str, Sequence[float]], taus, *, reps: int = 2000, seed: int = 0, level: float = LEVEL
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Fraction of runs with a score above each threshold in ``taus`` per variant, with bootstrap bands
    (rliable's ``create_performance_profile``): ``(profiles, cis)``, ``cis[name]`` of shape ``[2, len(taus)]``."""
    from rliable import library

    taus = np.asarray(taus, dtype=float)
    data = {name: _scores(v, name)[:, None] for name, v in scores.items()}
    # what create_performance_profile does, with a seeded generator (it takes none)
    return _bootstrap(
        library,
        data,
        lambda s: library.score_distributions(s, taus),
        reps=reps,
        confidence_interval_size=level,
        seed=seed,
    )


def _z(level: float) -> float:
    return float(scipy.stats.norm.ppf(0.5 + level / 2))


def _counts(k, n, name: str) -> tuple[int, int]:
    if isinstance(k, bool) or isinstance(n, bool) or int(k) != k or int(n) != n:
        raise ValueError(f"{name}: counts must be integers, got {k!r} of {n!r}")
    k, n = int(k), int(n)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"{name}: need 0 <= successes <= runs and at least one run, got {k} of {n}")
    return k, n


def wilson_interval(k: int, n: int, *, level: float = LEVEL) -> Interval:
    """The rate ``k / n`` with Wilson's score interval (Wilson 1927; Newcombe 1998, "Two-sided confidence
    intervals for the single proportion", method 3): the rates ``p`` for which ``|k/n - p| <= z
    sqrt(p (1 - p) / n)``. Unlike ``k/n +- z se`` it stays inside [0, 1] and is not a point at 0 or n."""
    k, n = _counts(k, n, "wilson_interval")
    z = _z(level)
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    return Interval(k / n, max(0.0, centre - half), min(1.0, centre + half), n, level)


def rate_difference(k1: int, n1: int, k2: int, n2: int, *, level: float = LEVEL) -> Interval:
    """``k1/n1 - k2/n2`` with Newcombe's hybrid score interval (Newcombe 1998, "Interval estimation for the
    difference between independent proportions", method 10), built from the two Wilson intervals
    ``(l1, u1)``, ``(l2, u2)``: ``[d - sqrt((p1 - l1)^2 + (u2 - p2)^2), d + sqrt((u1 - p1)^2 + (p2 - l2)^2)]``.
    ``n`` of the result is the smaller group."""
    a, b = wilson_interval(k1, n1, level=level), wilson_interval(k2, n2, level=level)
    d = a.estimate - b.estimate
    low = d - math.sqrt((a.estimate - a.low) ** 2 + (b.high - b.estimate) ** 2)
    high = d + math.sqrt((a.high - a.estimate) ** 2 + (b.estimate - b.low) ** 2)
    return Interval(d, low, high, min(n1, n2), level)


EXACT_TESTS = ("barnard", "fisher")


def exact_test(k1: int, n1: int, k2: int, n2: int, method: str = "barnard") -> float:
    """Two-sided p-value of an exact test that two groups of runs have the same rate: Barnard's
    unconditional test (pooled score statistic; ``scipy.stats.barnard_exact``) or Fisher's conditional
    one (``scipy.stats.fisher_exact``). Barnard's does not condition on the total number of successes, and
    is the more powerful one for two groups of fixed size (scipy's documentation)."""
    k1, n1 = _counts(k1, n1, "exact_test")
    k2, n2 = _counts(k2, n2, "exact_test")
    if method not in EXACT_TESTS:
        raise ValueError(f"method must be one of {', '.join(EXACT_TESTS)}, got {method!r}")
    # scipy's tables: one column per group, successes in the first row
    table = [[k1, k2], [n1 - k1, n2 - k2]]
    if method == "barnard":
        return float(scipy.stats.barnard_exact(table, alternative="two-sided").pvalue)
    return float(scipy.stats.fisher_exact(table, alternative="two-sided").pvalue)


def paired_rate_test(a, b) -> tuple[int, int, float]:
    """McNemar's exact test on paired yes/no outcomes ``a_k``, ``b_k`` (seed ``k`` of two variants):
    ``(only a, only b, p)``, the discordant pairs and the two-sided binomial p-value of ``only a`` among
    them at 1/2 (1 when there are none)."""
    a, b = np.asarray(a, dtype=bool).reshape(-1), np.asarray(b, dtype=bool).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes need the same seeds: got {a.size} and {b.size}")
    only_a, only_b = int((a & ~b).sum()), int((b & ~a).sum())
    if only_a + only_b == 0:
        return 0, 0, 1.0
    return only_a, only_b, float(scipy.stats.binomtest(only_a, only_a + only_b, 0.5).pvalue)


def verdict(diff: Interval, a: str, b: str, what: str) -> str:
    """A sentence that says only what the interval of ``a - b`` supports."""
    if diff.n < 2 or math.isnan(diff.low):
        return f"{a} vs {b}, {what}: difference {diff.estimate:+.3g} from {diff.n} seed(s), no interval possible."
    ci = f"{diff.estimate:+.3g}, 95 % CI [{diff.low:+.3g}, {diff.high:+.3g}], {diff.n} paired seeds"
    if diff.low > 0:
        return f"{a} has a higher {what} than {b} ({ci})."
    if diff.high < 0:
        return f"{a} has a lower {what} than {b} ({ci})."
    return (
        f"{a} vs {b}, {what}: no difference resolved ({ci}); the interval includes 0, so differences up to "
        f"{max(abs(diff.low), abs(diff.high)):.3g} either way are consistent with these seeds."
    )


__all__ = [
    "EXACT_TESTS",
    "Interval",
    "aggregate_interval",
    "exact_test",
    "iqm",
    "mean_interval",
    "paired_difference",
    "paired_rate_test",
    "performance_profile",
    "probability_of_improvement",
    "rate_difference",
    "verdict",
    "wilson_interval",
]
