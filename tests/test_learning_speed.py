"""Speed of learning (qnav.learning_speed): reach times, the reached-fraction curve and its median."""

import math

import numpy as np
import pytest
import scipy.stats

from qnav.learning_speed import Level, LevelWatch, median_reach, reach_episode, reached_band, reached_fraction


def test_reach_episode_by_hand():
    # window 4, share 0.5: selected episodes marked s, goals g
    selected = [1, 0, 1, 1, 0, 1, 1, 0]
    goals = [0, 1, 0, 1, 1, 1, 0, 0]
    # full windows end after 4..8 episodes: [0-3] 1 of 3, [1-4] 1 of 2 -> passes at 5 episodes
    assert reach_episode(selected, goals, Level(4, 0.5)) == 5
    assert reach_episode(selected, goals, Level(4, 0.6)) == 6  # [2-5]: 2 of 3
    assert reach_episode(selected, goals, Level(4, 1.0)) is None
    assert reach_episode(selected, goals, Level(9, 0.0)) is None  # no full window
    # a window without selected episodes has no rate, even at share 0
    assert reach_episode([0, 0, 1], [1, 1, 0], Level(2, 0.0)) == 3


def test_level_watch_follows_reach_episode_one_episode_at_a_time():
    rng = np.random.default_rng(0)
    for trial in range(200):
        n = int(rng.integers(1, 80))
        selected = rng.random(n) < rng.random()
        goals = rng.random(n) < rng.random()
        level = Level(int(rng.integers(1, 20)), float(rng.choice([0.0, 0.25, 0.5, 0.9, 1.0])))
        watch = LevelWatch(level)
        fired = [watch.add(s, g) for s, g in zip(selected, goals, strict=True)]
        want = reach_episode(selected, goals, level)
        assert watch.reached == want, trial
        assert sum(fired) == (want is not None) and (want is None or fired[want - 1])


def test_reached_fraction_is_one_minus_kaplan_meier_with_censoring_at_the_run_length():
    # 9 runs of 1000 episodes, 3 censored (never reached): scipy's Kaplan-Meier estimate on right-censored data
    times = [120, 480, 480, 700, 90, None, 999, None, None]
    reached = [t for t in times if t is not None]
    km = scipy.stats.ecdf(scipy.stats.CensoredData(uncensored=reached, right=[1000] * times.count(None)))
    ts = np.arange(0, 1001, 7)
    np.testing.assert_allclose(reached_fraction(times, ts), 1 - km.sf.evaluate(ts), atol=1e-12)
    # the median: the first reach time where the curve reaches 1/2 (5 of 9 runs by episode 700)
    assert median_reach(times) == 700
    assert math.isinf(median_reach([None, None, 5]))
    assert median_reach([10, 20]) == 10  # half the runs by episode 10


def test_reached_band_has_the_binomial_width_and_collapses_when_all_runs_agree():
    rng = np.random.default_rng(3)
    times = [int(t) if t < 600 else None for t in rng.integers(1, 1200, 400)]
    ts = np.array([300.0, 600.0, 900.0])
    fraction, low, high, (m_low, m_high) = reached_band(times, ts, reps=4000)
    p = reached_fraction(times, ts)
    np.testing.assert_allclose(fraction, p)
    half = 1.96 * np.sqrt(p * (1 - p) / len(times))
    np.testing.assert_allclose((high - low) / 2, half, rtol=0.1)  # percentile bootstrap of a proportion
    assert m_low <= median_reach(times) <= m_high
    f, lo, hi, (ml, mh) = reached_band([50] * 6, ts, reps=200)
    assert (f == 1).all() and (lo == 1).all() and (hi == 1).all() and ml == mh == 50


def test_level_refuses_bad_settings():
    with pytest.raises(ValueError, match="window"):
        Level(0, 0.5)
    with pytest.raises(ValueError, match="share"):
        Level(10, 1.5)


def test_median_difference_by_hand_and_under_censoring():
    """The paired bootstrap of the median difference, on cases with an answer by hand."""
    from qnav.learning_speed import median_difference

    # b is a shifted by 100 on every seed: every resample has the same shift
    a = [1200, 1500, 2100, 2400, 3000]
    assert median_difference(a, [t + 100 for t in a], min_seeds=5) == (-100.0, -100.0, -100.0)
    assert median_difference(a * 2, [t + 100 for t in a * 2]) == (-100.0, -100.0, -100.0)  # 10 seeds
    # two seeds: the median of two is the smaller; a resample draws seed 1 twice with probability 1/4 (a's
    # median 10), else 0, and b's is always 0, so the 2.5 % and 97.5 % points of the difference are 0 and 10
    assert median_difference([0, 10], [0, 0], min_seeds=2) == (0.0, 0.0, 10.0)
    # a censored on every seed: its median is infinite in every resample, so is the difference
    assert median_difference([None, None, None], [100, 200, 300], min_seeds=3) == (math.inf, math.inf, math.inf)
    # both censored on a seed that can make both medians infinite: the difference is undefined there
    low, high = median_difference([None, None, 100], [None, None, 300], min_seeds=3)[1:]
    assert math.isnan(low) and math.isnan(high)
    # below min_seeds, no interval: the estimate alone
    estimate, low, high = median_difference(a, [t + 100 for t in a])
    assert estimate == -100 and math.isnan(low) and math.isnan(high)
    with pytest.raises(ValueError, match="same seeds"):
        median_difference([1, 2], [1, 2, 3])


@pytest.mark.parametrize("seeds, most", [(10, 0.05), (3, None)])
def test_the_median_difference_is_not_resolved_by_chance_from_10_seeds(seeds, most):
    """Under no difference (each seed's two reach times share a seed effect, sd 300, plus independent noise,
    sd 500, about the study's spread), 200 simulated studies: from 10 seeds the 95 % interval excludes 0 in
    at most 5 % of them plus 2 standard errors of that rate (sqrt(0.05 * 0.95 / 200) = 1.5 points); at 3
    seeds it does in about 3 of 10 (and at 6 in about 7 of 100), which is why min_seeds is 10."""
    from qnav.learning_speed import median_difference

    rng = np.random.default_rng(1)
    trials, wrong = 200, 0
    for trial in range(trials):
        shared = rng.normal(0, 300, seeds)
        a, b = 2600 + shared + rng.normal(0, 500, seeds), 2600 + shared + rng.normal(0, 500, seeds)
        _, low, high = median_difference(list(a), list(b), reps=500, seed=trial, min_seeds=1)
        wrong += low > 0 or high < 0
    if most is not None:
        assert wrong / trials <= most + 2 * math.sqrt(0.05 * 0.95 / trials)
    else:
        assert wrong / trials > 0.15


def test_the_median_interval_covers_at_least_its_level():
    """By hand: of 10 runs the 95 % interval is the 2nd to the 9th smallest reach time (binomial coverage
    P(2 <= B <= 8), B ~ Bin(10, 1/2), = 1 - 2 * 11 / 1024 = 97.9 %, while the 3rd to 8th would give 89 %);
    3 censored runs of 13 put the upper bound beyond the run length; 3 runs give no interval. In 300
    simulated studies of 6, 10 and 20 normal reach times it covers the true median in at least 95 % minus
    2 standard errors (1.3 points)."""
    from qnav.learning_speed import median_interval

    times = [2600, 2400, 2900, 3100, 2200, 2500, 2700, 2800, 3300, 2000]
    assert median_interval(times) == (2200.0, 3100.0)
    assert median_interval(times + [None] * 3) == (2400.0, math.inf)
    assert all(math.isnan(x) for x in median_interval([1, 2, 3]))
    rng = np.random.default_rng(3)
    for n in (6, 10, 20):
        covered = 0
        for _ in range(300):
            low, high = median_interval(list(2600 + rng.normal(0, 583, n)))
            covered += low <= 2600 <= high
        assert covered / 300 >= 0.95 - 2 * math.sqrt(0.05 * 0.95 / 300), n
