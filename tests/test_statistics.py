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


def test_probability_of_improvement_of_one_run_has_its_point_and_no_interval():
    # one run of x: the share of y's runs it beats (a tie counts 1/2); no bootstrap interval
    for y, share in (([1.0, 1.5], 1.0), ([3.0, 2.0], 0.25), ([4.0], 0.0)):
        got = st.probability_of_improvement([2.0], y)
        assert got.estimate == share and math.isnan(got.low) and math.isnan(got.high) and got.n == 1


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


@pytest.mark.slow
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


# -- rates of runs: Wilson, Newcombe, exact tests --------------------------------------------------------------


def test_wilson_interval_matches_newcombes_worked_example_and_statsmodels():
    # Newcombe (1998), "Two-sided confidence intervals for the single proportion", Table II: 81 of 263,
    # score method (3): 0.2553 to 0.3662; 15 of 148: 0.0624 to 0.1605; 0 of 20: 0 to 0.1611
    for (k, n), (low, high) in {
        (81, 263): (0.2553, 0.3662),
        (15, 148): (0.0624, 0.1605),
        (0, 20): (0.0, 0.1611),
    }.items():
        got = st.wilson_interval(k, n)
        assert got.estimate == k / n
        assert (got.low, got.high) == pytest.approx((low, high), abs=5e-5)
    proportion = pytest.importorskip("statsmodels.stats.proportion")
    for k, n in [(0, 3), (1, 3), (3, 3), (7, 20), (20, 20), (13, 40)]:
        got = st.wilson_interval(k, n)
        assert (got.low, got.high) == pytest.approx(proportion.proportion_confint(k, n, method="wilson"), abs=1e-12)


def test_rate_difference_is_newcombes_method_10():
    # Newcombe (1998), "Interval estimation for the difference between independent proportions", Table II,
    # example (a) 56/70 - 48/80: method 10 gives +0.0524 to +0.3339; (b) 9/10 - 3/10: +0.1705 to +0.8090
    for (k1, n1, k2, n2), (low, high) in {(56, 70, 48, 80): (0.0524, 0.3339), (9, 10, 3, 10): (0.1705, 0.8090)}.items():
        got = st.rate_difference(k1, n1, k2, n2)
        assert got.estimate == pytest.approx(k1 / n1 - k2 / n2)
        assert (got.low, got.high) == pytest.approx((low, high), abs=5e-5)
    proportion = pytest.importorskip("statsmodels.stats.proportion")
    for k1, n1, k2, n2 in [(3, 20, 10, 20), (0, 20, 0, 20), (20, 20, 1, 20), (5, 6, 1, 6)]:
        got = st.rate_difference(k1, n1, k2, n2)
        want = proportion.confint_proportions_2indep(k1, n1, k2, n2, compare="diff", method="newcomb")
        assert (got.low, got.high) == pytest.approx(want, abs=1e-12)


def _barnard_by_hand(k1, n1, k2, n2, grid=20001):
    """Barnard's two-sided test from its definition: the pooled score statistic of every table with the
    same group sizes, and the largest, over the common rate, binomial probability of the tables at least
    as extreme as the observed one (a fine grid over the rate instead of scipy's optimiser)."""
    x1, x2 = np.arange(n1 + 1)[:, None], np.arange(n2 + 1)[None, :]
    p1, p2, pooled = x1 / n1, x2 / n2, (x1 + x2) / (n1 + n2)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (p1 - p2) / np.sqrt(pooled * (1 - pooled) * (1 / n1 + 1 / n2))
    z[np.broadcast_to(p1 == p2, z.shape)] = 0.0
    extreme = np.abs(z) >= abs(z[k1, k2]) - 1e-12
    rates = np.linspace(0, 1, grid)
    prob = scipy.stats.binom.pmf(x1[None], n1, rates[:, None, None]) * scipy.stats.binom.pmf(
        x2[None], n2, rates[:, None, None]
    )
    return float((prob * extreme[None]).sum(axis=(1, 2)).max())


def _fisher_by_hand(k1, n1, k2, n2):
    """Fisher's two-sided test: hypergeometric probabilities of the tables with the same margins that are
    no more likely than the observed one (scipy's relative tolerance 1e-7 for ties)."""
    total = k1 + k2
    xs = np.arange(max(0, total - n2), min(total, n1) + 1)
    pmf = scipy.stats.hypergeom.pmf(xs, n1 + n2, total, n1)
    observed = scipy.stats.hypergeom.pmf(k1, n1 + n2, total, n1)
    return float(pmf[pmf <= observed * (1 + 1e-7)].sum())


@pytest.mark.parametrize("k1, n1, k2, n2", [(1, 6, 3, 6), (4, 6, 2, 6), (2, 20, 9, 20), (0, 5, 4, 5), (6, 6, 6, 6)])
def test_exact_tests_equal_their_definitions(k1, n1, k2, n2):
    assert st.exact_test(k1, n1, k2, n2, "fisher") == pytest.approx(_fisher_by_hand(k1, n1, k2, n2), rel=1e-9)
    assert st.exact_test(k1, n1, k2, n2, "barnard") == pytest.approx(_barnard_by_hand(k1, n1, k2, n2), abs=2e-4)
    # the learning check's fourth round: 3 of 6 against 1 of 6, Fisher p = 0.55
    assert st.exact_test(3, 6, 1, 6, "fisher") == pytest.approx(0.5455, abs=5e-5)


def test_paired_rate_test_counts_discordant_seeds():
    a = [True, True, False, True, False, True]
    b = [False, True, False, False, False, False]
    only_a, only_b, p = st.paired_rate_test(a, b)
    assert (only_a, only_b) == (3, 0)
    assert p == pytest.approx(2 * 0.5**3)  # two-sided binomial: 3 of 3 at 1/2
    assert st.paired_rate_test([True], [True]) == (0, 0, 1.0)


@pytest.mark.parametrize("args", [(3, 2), (-1, 2), (1, 0), (1.5, 3), (True, 3)])
def test_rates_refuse_impossible_counts(args):
    with pytest.raises(ValueError, match="wilson_interval"):
        st.wilson_interval(*args)
    with pytest.raises(ValueError, match="method"):
        st.exact_test(1, 2, 1, 2, "chi2")
    for counts in ((*args, 1, 2), (1, 2, *args)):  # either group's impossible counts, named by the test
        with pytest.raises(ValueError, match="^exact_test: "):
            st.exact_test(*counts)


def test_wilson_interval_at_another_level_against_scipy():
    """At 90 %: the bounds of scipy's Wilson interval (``binomtest(...).proportion_ci``), and the level
    and the number of runs carried on."""
    for k, n in [(0, 5), (3, 10), (13, 40), (20, 20)]:
        got = st.wilson_interval(k, n, level=0.9)
        ref = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=0.9, method="wilson")
        assert (got.low, got.high) == pytest.approx((ref.low, ref.high), abs=1e-12)
        assert (got.n, got.level) == (n, 0.9)


def test_aggregate_interval_carries_the_finite_run_count_and_the_level():
    """Six scores, one NaN: five runs; the level asked for, not the default."""
    got = st.aggregate_interval([3.0, 1.0, math.nan, 4.0, 1.0, 5.0], "mean", reps=200, level=0.9)
    assert (got.n, got.level) == (5, 0.9)
    assert got.estimate == pytest.approx(14.0 / 5)


def test_mean_interval_of_two_runs_is_the_cauchy_quantile():
    """Two runs already give an interval: t with one degree of freedom is the Cauchy distribution, whose
    quantile is ``tan(pi (p - 1/2))``; for 1 and 3 the mean is 2 and ``sd / sqrt(n)`` is 1."""
    got = st.mean_interval([1.0, 3.0])
    half = math.tan(math.pi * 0.475)  # 12.706...
    assert (got.estimate, got.n) == (2.0, 2)
    assert (got.low, got.high) == pytest.approx((2.0 - half, 2.0 + half), rel=1e-12)


def test_paired_scores_are_flattened_alike():
    """Scores given as a column (one row per seed, as a column of a seeds-by-metrics table) pair seed by
    seed as a flat list does: the differences by hand are 0.8, 0.6, -0.2, 1.1."""
    a, b = [1.0, 2.5, 0.7, 3.1], [0.2, 1.9, 0.9, 2.0]
    for x, y in ((np.array(a)[:, None], b), (a, np.array(b)[:, None])):
        got = st.paired_difference(x, y)
        assert (got.estimate, got.n) == (pytest.approx(2.3 / 4), 4)


def test_an_interval_is_written_with_its_level_and_its_seeds():
    """By hand: the estimate, the bounds, the confidence level in percent and the number of seeds."""
    assert st.Interval(0.5, 0.25, 0.75, 5, 0.9).format(2) == "0.50 [0.25, 0.75] (90 % CI, 5 seeds)"
    assert st.Interval(-1.0, -2.5, 0.5, 3).format() == "-1.000 [-2.500, 0.500] (95 % CI, 3 seeds)"
    assert st.Interval(math.nan, math.nan, math.nan, 0).format() == "n/a"


def test_aggregate_interval_metrics_against_numpy_and_the_one_run_case():
    """IQM is the default metric; mean and median equal numpy's; one run is its own estimate with NaN
    bounds; a bad metric's error lists the valid ones; scores with none finite are named."""
    v = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]
    assert st.aggregate_interval(v, reps=200).estimate == pytest.approx(np.mean(sorted(v)[2:6]))  # 8 runs: IQM
    assert st.aggregate_interval(v, "mean", reps=200).estimate == pytest.approx(np.mean(v))
    assert st.aggregate_interval(v, "median", reps=200).estimate == pytest.approx(np.median(v))
    one = st.aggregate_interval([2.5, math.nan], "mean")
    assert (one.estimate, one.n, one.level) == (2.5, 1, 0.95) and math.isnan(one.low) and math.isnan(one.high)
    with pytest.raises(ValueError, match="metric must be one of iqm, mean, median, got 'mode'"):
        st.aggregate_interval(v, "mode")
    with pytest.raises(ValueError, match="^broken: no finite scores$"):
        st.performance_profile({"fine": [1.0, 2.0], "broken": [math.nan]}, [0.5])


def test_an_interval_excludes_only_values_outside_its_closed_bounds():
    interval = st.Interval(0.5, 0.0, 1.0, 3)
    assert not interval.excludes(0.0) and not interval.excludes(1.0) and not interval.excludes(0.5)
    assert interval.excludes(-1e-9) and interval.excludes(1.0 + 1e-9)


def test_one_seed_supports_no_claim_and_empty_scores_are_named():
    """From one seed no interval exists, whatever bounds an interval carries; scores with none finite are
    named in the error."""
    assert st.verdict(st.Interval(0.3, 0.1, 0.5, 1), "A", "B", "AUC").endswith("from 1 seed(s), no interval possible.")
    with pytest.raises(ValueError, match="^x: no finite scores$"):
        st.probability_of_improvement([math.nan], [1.0, 2.0])
    with pytest.raises(ValueError, match="^y: no finite scores$"):
        st.probability_of_improvement([1.0, 2.0], [math.nan])
