"""tools/mutation.py's seeded samples: the same sample when the scope grows, nested sizes, and a fresh
sample disjoint from an earlier seed's (docs/test-strength.md#how-it-is-run)."""

import runpy
from pathlib import Path

import numpy as np

sample_of = runpy.run_path(str(Path(__file__).resolve().parent.parent / "tools" / "mutation.py"))["sample_of"]
NAMES = [f"qnav.m.x_f__mutmut_{i}" for i in range(40)]


def test_a_sample_is_nested_and_stable_when_other_mutants_are_added():
    small, large = sample_of(NAMES, 4, 1), sample_of(NAMES, 10, 1)
    assert len(small) == 4 and set(small) < set(large) and small == sorted(small)
    grown = NAMES + [f"qnav.other.x_g__mutmut_{i}" for i in range(40)]
    assert set(sample_of(grown, 10, 1)) & set(NAMES) <= set(large)
    assert sample_of(NAMES, 4, 2) != small  # another seed, another sample
    assert sample_of(NAMES, None, 1) == sorted(NAMES) == sample_of(NAMES, 99, 1)


def test_a_sample_excluding_a_seed_is_disjoint_from_it_and_keeps_the_rest_of_its_own():
    excluded = set(sample_of(NAMES, 10, 0))
    fresh = sample_of(NAMES, 10, 1, exclude_seeds=[0])
    assert len(fresh) == 10 and not set(fresh) & excluded
    # what seed 1 alone sampled outside seed 0's sample stays; only the overlap is replaced
    assert set(sample_of(NAMES, 10, 1)) - excluded <= set(fresh)


def test_a_sample_excluding_another_seed_is_uniform():
    """Each name's chance to be in a sample of k of n is k/n, excluded seed or not (a fresh sample of
    the others, each of which escapes the excluded sample with chance (n - k)/n): counts over 2,000
    seeds within 5 binomial standard errors."""
    k, n, draws = 4, len(NAMES), 2000
    counts = {name: 0 for name in NAMES}
    for seed in range(draws):
        for name in sample_of(NAMES, k, seed, exclude_seeds=[seed + draws]):
            counts[name] += 1
    p = k / n
    worst = max(abs(c - draws * p) for c in counts.values())
    assert worst < 5 * np.sqrt(draws * p * (1 - p))
