"""Paired comparisons against hand-computed intervals."""

import numpy as np
import pytest

from benchmarks.stats import compare, fieller_ratio, paired_difference


def test_paired_difference_t_interval():
    p = paired_difference([3.0, 5.0, 7.0], [1.0, 2.0, 3.0])
    # differences 2, 3, 4: mean 3, sd 1, t(0.975, 2) = 4.3027, half-width 4.3027 / sqrt(3) = 2.4841
    assert p.kind == "difference" and p.estimate == pytest.approx(3.0)
    assert (p.low, p.high) == pytest.approx((3 - 2.48414, 3 + 2.48414), rel=1e-4)
    assert p.verdict == "A higher"
    assert paired_difference([1.0, 3.0], [2.0, 1.0]).verdict == "not established"


def test_fieller_ratio_hand_computed():
    # B constant: the interval is A's t interval divided by mean(B): (31,000 -+ 12.706 * 1,000) / 14,000
    p = fieller_ratio([30_000.0, 32_000.0], [14_000.0, 14_000.0])
    assert p.estimate == pytest.approx(31 / 14)
    assert (p.low, p.high) == pytest.approx(((31_000 - 12_706.2) / 14_000, (31_000 + 12_706.2) / 14_000), rel=1e-4)
    # perfectly proportional pairs: A = 2 B on every seed gives the point interval [2, 2]
    q = fieller_ratio([20.0, 22.0, 24.0], [10.0, 11.0, 12.0])
    assert (q.low, q.high) == pytest.approx((2.0, 2.0))
    # a denominator mean not clearly away from 0 (here 2 +- 4.30 * 0.58): unbounded, even for A = 2 B
    r = fieller_ratio([2.0, 4.0, 6.0], [1.0, 2.0, 3.0])
    assert r.high == np.inf and r.verdict == "not established"


def test_fiellers_lower_bound_is_cut_at_zero_for_nonnegative_values():
    # B constant at 10, A = 0, 10, 20 (mean 10, sd 10): (10 -+ 4.303 * 10 / sqrt(3)) / 10 = [-1.484, 3.484],
    # cut to [0, 3.484]: a ratio of nonnegative means cannot be negative
    p = fieller_ratio([0.0, 10.0, 20.0], [10.0, 10.0, 10.0])
    assert p.estimate == pytest.approx(1.0)
    assert (p.low, p.high) == (0.0, pytest.approx(1 + 4.302653 / np.sqrt(3), rel=1e-5))
    # a negative A value (a difference-like quantity): the interval is left as Fieller's
    q = fieller_ratio([-10.0, 10.0, 30.0], [10.0, 10.0, 10.0])
    assert q.low == pytest.approx(1 - 4.302653 * 20 / np.sqrt(3) / 10, rel=1e-5) and q.low < 0


def test_compare_uses_a_ratio_only_for_hypervolume_away_from_zero():
    assert compare("hypervolume", [3.0, 4.0], [1.0, 2.0]).kind == "ratio"
    assert compare("hypervolume", [3.0, 4.0], [0.0, 2.0]).kind == "difference"  # a B value at 0
    assert compare("eum", [3.0, 4.0], [1.0, 2.0]).kind == "difference"
    assert compare("hypervolume", [3.0], [1.0]).verdict == "not established"  # one seed


def test_holm_hand_computed():
    from benchmarks.stats import holm

    # sorted 0.01, 0.03, 0.04: 0.01 * 3 = 0.03 < 0.05 rejected; 0.03 * 2 = 0.06 stops; 0.04 * 1 = 0.04 but
    # the adjusted p is monotone: max(0.06, 0.04) = 0.06, not rejected
    adjusted, rejected = holm([0.01, 0.04, 0.03], 0.05)
    assert adjusted == pytest.approx([0.03, 0.06, 0.06])
    assert rejected == [True, False, False]
    # unadjusted, all three would be below 0.05; Bonferroni (x3) would keep only the first as well
    adjusted, rejected = holm([0.001, 0.02, 0.2, 0.013], 0.05)
    # sorted 0.001 x4 = 0.004; 0.013 x3 = 0.039; 0.02 x2 = 0.04; 0.2 x1 = 0.2
    assert adjusted == pytest.approx([0.004, 0.04, 0.2, 0.039])
    assert rejected == [True, True, False, True]
    # a comparison that could not be tested is not counted in m
    adjusted, rejected = holm([0.02, float("nan"), 0.02])
    assert adjusted[0] == pytest.approx(0.04) and np.isnan(adjusted[1]) and rejected == [True, False, True]


def test_p_values_of_the_paired_t_test():
    from benchmarks.stats import paired_t_p

    # differences 2, 3, 4: t = 3 / (1 / sqrt 3) = 5.196, 2 df: two-sided p = 0.0351
    p = paired_difference([3.0, 5.0, 7.0], [1.0, 2.0, 3.0])
    assert p.p == pytest.approx(0.0351, abs=1e-4) and paired_t_p([3.0, 5.0, 7.0], [1.0, 2.0, 3.0]) == p.p
    # differences 1, -2: t = -0.5 / (2.1213 / sqrt 2) = -0.333, 1 df: p = 0.795
    assert paired_difference([1.0, 3.0], [0.0, 5.0]).p == pytest.approx(0.7952, abs=1e-3)
    assert np.isnan(paired_difference([1.0], [0.0]).p)


def test_the_ratio_p_rejects_exactly_where_fiellers_interval_excludes_one():
    rng = np.random.default_rng(0)
    for _ in range(200):
        b = rng.uniform(50.0, 100.0, size=3)
        a = b * rng.uniform(0.9, 1.2, size=3) + rng.normal(0.0, 2.0, size=3)
        q = fieller_ratio(a, b)
        if not np.isfinite(q.high):
            continue
        assert (q.p < 0.05) == (q.low > 1.0 or q.high < 1.0)


def test_weak_verdicts():
    b = [100.0, 102.0, 98.0]
    # A about 1.5% above B on every seed: established, Fieller's lower bound 1.012, within 2% of 1
    weak = fieller_ratio([101.5, 103.4, 99.6], b)
    assert weak.verdict == "A higher" and 1.0 < weak.low <= 1.02 and weak.weak
    strong = fieller_ratio([131.0, 134.0, 128.0], b)
    assert strong.verdict == "A higher" and strong.low > 1.02 and not strong.weak
    crossing = fieller_ratio([101.0, 101.9, 99.1], b)
    assert crossing.verdict == "not established" and not crossing.weak
    # a difference: weak when its bound is within 2% of B's mean (here 1% of 100)
    d = paired_difference([101.0, 101.1, 100.9], [100.0, 100.0, 100.0])
    assert d.verdict == "A higher" and d.weak
    assert not paired_difference([110.0, 111.0, 109.0], [100.0, 100.0, 100.0]).weak
