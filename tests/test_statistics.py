import itertools
import math

import numpy as np
import pytest
import scipy.stats

from qnav import statistics as st


def test_iqm_is_the_mean_of_the_middle_half():
    # 8 scores: the middle half is the 3rd to 6th smallest
    scores = [10.0, -3.0, 4.0, 1.0, 7.0, 2.0, 100.0, 5.0]
    assert st.iqm(scores) == pytest.approx(np.mean(sorted(scores)[2:6]))


def test_probability_of_improvement_counts_pairs():
    x, y = [3.0, 1.0, 4.0, 1.0, 5.0], [2.0, 1.0, 6.0, 0.5]
    wins = sum((a > b) + 0.5 * (a == b) for a, b in itertools.product(x, y))
    got = st.probability_of_improvement(x, y, reps=500)
    assert got.estimate == pytest.approx(wins / (len(x) * len(y)))
    assert got.low <= got.estimate <= got.high


def test_bootstrap_interval_of_the_mean_matches_the_normal_interval():
    # For many runs the percentile bootstrap of the mean approaches mean +- 1.96 s / sqrt(n).
    v = np.random.default_rng(1).normal(2.0, 1.0, 400)
    got = st.aggregate_interval(v, "mean", reps=4000)
    half = 1.96 * v.std(ddof=1) / math.sqrt(v.size)
    assert got.estimate == pytest.approx(v.mean())
    assert (got.high - got.low) / 2 == pytest.approx(half, rel=0.08)  # bootstrap error at 4000 reps ~2 %
    assert got.low < v.mean() < got.high


def test_seeded_bootstrap_intervals_do_not_depend_on_numpy_global_state():
    # rliable resamples with np.random.choice (the global generator) whatever random_state it is
    # given; qnav seeds and restores that generator around the call
    v = [-100.0, 3.0, 4.0, 5.0, 6.0, 2.0, 7.0, 100.0]
    x, y = [3.0, 1.0, 4.0, 1.0, 5.0], [2.0, 1.0, 6.0, 0.5]
    first = st.aggregate_interval(v, "iqm", reps=200), st.probability_of_improvement(x, y, reps=200)
    first_profile = st.performance_profile({"a": v}, [0.0, 4.5], reps=200)[1]["a"]
    np.random.seed(5)
    np.random.rand(7)
    state = np.random.get_state()[1].copy()
    again = st.aggregate_interval(v, "iqm", reps=200), st.probability_of_improvement(x, y, reps=200)
    assert again == first and np.array_equal(
        st.performance_profile({"a": v}, [0.0, 4.5], reps=200)[1]["a"], first_profile
    )
    assert np.array_equal(np.random.get_state()[1], state)  # the caller's generator is left as it was
    assert st.aggregate_interval(v, "iqm", reps=200, seed=1) != first[0]  # the seed does choose the resamples


def test_paired_t_interval_covers_the_true_difference_95_percent_of_the_time():
    rng = np.random.default_rng(7)
    trials, seeds, true_diff = 4000, 5, 0.3
    common = rng.normal(0, 2.0, (trials, seeds))  # a seed effect shared by both variants (pairing)
    a = common + true_diff + rng.normal(0, 0.5, (trials, seeds))
    b = common + rng.normal(0, 0.5, (trials, seeds))
    covered = np.mean([st.paired_difference(a[i], b[i]).excludes(true_diff) is False for i in range(trials)])
    se = math.sqrt(0.95 * 0.05 / trials)
    assert abs(covered - 0.95) < 3 * se


def test_paired_interval_equals_scipy_one_sample_t():
    a, b = np.array([1.0, 2.5, 0.7, 3.1]), np.array([0.2, 1.9, 0.9, 2.0])
    got = st.paired_difference(a, b)
    ref = scipy.stats.ttest_rel(a, b).confidence_interval(0.95)
    assert (got.low, got.high) == pytest.approx((ref.low, ref.high))


def test_mean_interval_equals_scipy_t_interval():
    v = np.array([3.0, 1.5, 2.2, 4.1, 2.9])
    got = st.mean_interval(v)
    ref = scipy.stats.t.interval(0.95, v.size - 1, loc=v.mean(), scale=scipy.stats.sem(v))
    assert (got.low, got.high) == pytest.approx(ref)


def test_verdict_follows_the_interval():
    higher = st.Interval(1.0, 0.2, 1.8, 5)
    lower = st.Interval(-1.0, -1.8, -0.2, 5)
    unresolved = st.Interval(0.5, -0.4, 1.4, 5)
    assert "higher" in st.verdict(higher, "A", "B", "AUC")
    assert "lower" in st.verdict(lower, "A", "B", "AUC")
    text = st.verdict(unresolved, "A", "B", "AUC")
    assert "no difference resolved" in text and "1.4" in text
    assert "no interval" in st.verdict(st.paired_difference([1.0], [0.0]), "A", "B", "AUC")


def test_performance_profile_is_the_fraction_above_each_threshold():
    scores = {"a": [0.1, 0.5, 0.9, 0.95], "b": [0.2, 0.3]}
    taus = np.array([0.0, 0.4, 0.92])
    profiles, cis = st.performance_profile(scores, taus, reps=200)
    np.testing.assert_allclose(profiles["a"], [1.0, 0.75, 0.25])
    np.testing.assert_allclose(profiles["b"], [1.0, 0.0, 0.0])
    assert cis["a"].shape == (2, 3)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="metric"):
        st.aggregate_interval([1.0, 2.0], "mode")
    with pytest.raises(ValueError, match="same seeds"):
        st.paired_difference([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="no finite"):
        st.iqm([math.nan])


def test_study_compare_pairs_runs_by_seed():
    from qnav.study import StudyResult, compare

    # b is a + 1 on every seed, with a large seed-to-seed spread: unpaired, the spread would hide it.
    a = {0: 10.0, 1: 50.0, 2: 90.0, 3: 30.0}
    b = {s: v + 1.0 + 0.01 * s for s, v in a.items()}
    runs = [{"variant": "A", "seed": s, "auc": v} for s, v in a.items()]
    runs += [{"variant": "B", "seed": s, "auc": v} for s, v in b.items()]
    result = StudyResult(out_dir=None, variants=[], curves={}, runs=runs, table=[])
    text = compare(result, "B", "A")
    assert text.startswith("B has a higher auc than A") and "4 paired seeds" in text
    ref = scipy.stats.ttest_rel(list(b.values()), list(a.values())).confidence_interval(0.95)
    assert f"[{ref.low:+.3g}, {ref.high:+.3g}]" in text
