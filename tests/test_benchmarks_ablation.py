"""The ablation report's paired statistics, checked by hand."""

from benchmarks.ablation import paired


def test_paired_ratio_with_t_interval():
    # ratios 1.2, 1.4, 1.3: mean 1.3, sd 0.1, t(0.975, 2) = 4.3027, half = 4.3027 * 0.1 / sqrt(3) = 0.2484
    out = paired({0: 120.0, 1: 140.0, 2: 130.0}, {0: 100.0, 1: 100.0, 2: 100.0}, "ratio")
    assert out.startswith("1.30 [1.05, 1.55] higher")


def test_paired_interval_crossing_one_is_not_established():
    out = paired({0: 90.0, 1: 140.0, 2: 100.0}, {0: 100.0, 1: 100.0, 2: 100.0}, "ratio")
    assert "not established" in out


def test_paired_difference_and_unpaired_seeds():
    out = paired({0: 5.0, 1: 7.0, 5: 1.0}, {0: 1.0, 1: 2.0, 2: 3.0}, "diff")
    assert out.startswith("4.50") and "n=2" in out and "s5" not in out  # only seeds 0 and 1 pair
    assert paired({3: 1.0}, {4: 1.0}, "diff") == "no paired seeds"
