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


def test_compare_uses_a_ratio_only_for_hypervolume_away_from_zero():
    assert compare("hypervolume", [3.0, 4.0], [1.0, 2.0]).kind == "ratio"
    assert compare("hypervolume", [3.0, 4.0], [0.0, 2.0]).kind == "difference"  # a B value at 0
    assert compare("eum", [3.0, 4.0], [1.0, 2.0]).kind == "difference"
    assert compare("hypervolume", [3.0], [1.0]).verdict == "not established"  # one seed
