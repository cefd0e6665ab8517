"""Paired comparisons of two algorithms over seeds: ratio of means (Fieller interval) or mean difference (t), their
p-values, and Holm's correction over a family of comparisons."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: metrics compared by a ratio of means (positive and far from 0 by construction); the others by difference
RATIO_METRICS = ("hypervolume",)
NEAR_ZERO = 1e-6  # a denominator mean below this (relative to the values' scale) is "near 0": difference instead
WEAK_MARGIN = 0.02  # a verdict whose interval bound is within 2% of no effect is "weak"


def t_quantile(n: int, level: float = 0.95) -> float:
    """Two-sided Student-t quantile for ``n`` paired samples (n - 1 degrees of freedom)."""
    from scipy import stats

    return float(stats.t.ppf(0.5 + level / 2, n - 1))


@dataclass(frozen=True)
class Paired:
    """Result of one paired comparison of A against B (same env, budget and seeds)."""

    kind: str  # "ratio" (A mean / B mean) or "difference" (A mean - B mean)
    estimate: float
    low: float
    high: float
    n: int
    #: two-sided p-value of the paired t-test on the per-seed differences a_i - b_i (NaN below 2 seeds). For a
    #: ratio it tests mean(a) = mean(b), i.e. ratio 1: it is below 1 - level exactly where Fieller's interval
    #: (when bounded) excludes 1
    p: float = float("nan")
    #: mean of B, the scale of "within 2% of no effect" for a difference
    scale: float = float("nan")

    @property
    def verdict(self) -> str:
        """"A higher" / "B higher" when the interval excludes 1 (ratio) or 0 (difference), else "not established"."""
        null = 1.0 if self.kind == "ratio" else 0.0
        if self.n < 2 or not (np.isfinite(self.low) and np.isfinite(self.high)):
            return "not established"
        if self.low > null:
            return "A higher"
        if self.high < null:
            return "B higher"
        return "not established"

    @property
    def weak(self) -> bool:
        """True for an established verdict whose interval bound nearest no effect lies within
        :data:`WEAK_MARGIN` of it: a ratio bound in [0.98, 1.02]; a difference bound within 2% of mean(B)."""
        if self.verdict == "not established":
            return False
        bound = self.low if self.verdict == "A higher" else self.high
        if self.kind == "ratio":
            return abs(bound - 1.0) <= WEAK_MARGIN
        return np.isfinite(self.scale) and abs(bound) <= WEAK_MARGIN * abs(self.scale)


def paired_t_p(a, b) -> float:
    """Two-sided p-value of the paired t-test on the differences a_i - b_i (NaN below 2 pairs; 0 or 1 when
    every difference is the same, nonzero or zero)."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if d.size < 2:
        return float("nan")
    sd = d.std(ddof=1)
    if sd == 0:
        return 0.0 if d.mean() != 0 else 1.0
    from scipy import stats

    t = d.mean() / (sd / np.sqrt(d.size))
    return float(2 * stats.t.sf(abs(t), d.size - 1))


def holm(pvalues, alpha: float = 0.05) -> tuple[list[float], list[bool]]:
    """Holm-Bonferroni over a family of m p-values: sorted ascending, the i-th (from 0) is compared with
    alpha / (m - i) and testing stops at the first that is not below. Returns the adjusted p-values
    (max over j <= i of min(1, (m - j) p_(j)), in the input order) and which are rejected (adjusted < alpha).
    NaN p-values (comparisons that could not be tested) are not counted in m and never rejected."""
    p = np.asarray(pvalues, float)
    idx = [i for i in np.argsort(p, kind="stable") if np.isfinite(p[i])]
    m = len(idx)
    adjusted = [float("nan")] * p.size
    running = 0.0
    for rank, i in enumerate(idx):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted, [bool(np.isfinite(x) and x < alpha) for x in adjusted]


def paired_difference(a, b, level: float = 0.95) -> Paired:
    """Mean of the per-seed differences a_i - b_i with its Student-t interval."""
    d = np.asarray(a, float) - np.asarray(b, float)
    n = d.size
    scale = float(np.mean(b)) if n else float("nan")
    if n < 2:
        return Paired("difference", float(d.mean()) if n else float("nan"), float("nan"), float("nan"), n,
                      scale=scale)
    half = t_quantile(n, level) * d.std(ddof=1) / np.sqrt(n)
    return Paired("difference", float(d.mean()), float(d.mean() - half), float(d.mean() + half), n,
                  paired_t_p(a, b), scale)


def fieller_ratio(a, b, level: float = 0.95) -> Paired:
    """Ratio of means mean(a) / mean(b) of paired samples with Fieller's interval.

    The interval holds the R with |mean(a) - R mean(b)| <= t * se(a - R b), se from the paired
    per-seed values; it is unbounded (reported as infinite, "not established") when mean(b) is not
    clearly away from 0. For nonnegative A and positive B values (hypervolumes) its lower bound is cut at 0, the
    smallest ratio such means can have (the cut interval keeps the coverage of the uncut one).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = a.size
    ma, mb = a.mean(), b.mean()
    if n < 2:
        return Paired("ratio", float(ma / mb) if n and mb else float("nan"), float("nan"), float("nan"), n)
    t2 = t_quantile(n, level) ** 2
    cov = np.cov(a, b, ddof=1) / n  # variances and covariance of the two means
    saa, sbb, sab = cov[0, 0], cov[1, 1], cov[0, 1]
    qa, qb, qc = mb * mb - t2 * sbb, -2 * (ma * mb - t2 * sab), ma * ma - t2 * saa
    p = paired_t_p(a, b)
    if qa <= 0:
        return Paired("ratio", float(ma / mb), float("-inf"), float("inf"), n, p, float(mb))
    disc = max(qb * qb - 4 * qa * qc, 0.0)
    lo, hi = sorted(((-qb - np.sqrt(disc)) / (2 * qa), (-qb + np.sqrt(disc)) / (2 * qa)))
    if (a >= 0).all() and (b > 0).all():
        lo = max(lo, 0.0)  # a ratio of nonnegative means is >= 0: the interval cut to where the ratio can lie
    return Paired("ratio", float(ma / mb), float(lo), float(hi), n, p, float(mb))


def compare(metric: str, a, b, level: float = 0.95) -> Paired:
    """Ratio (Fieller) for :data:`RATIO_METRICS` when every B value is clearly positive, else the difference."""
    b_arr = np.asarray(b, float)
    scale = max(np.abs(np.asarray(a, float)).max(initial=0.0), np.abs(b_arr).max(initial=0.0), 1.0)
    if metric in RATIO_METRICS and b_arr.size and (b_arr > NEAR_ZERO * scale).all():
        return fieller_ratio(a, b, level)
    return paired_difference(a, b, level)
