"""harness.stats: simulated coverage of every interval at the seed counts used here, and each
statistic checked against values derived independently (scipy's own tests, brute force)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sp

from harness import stats

REPS = 2000  # repetitions per coverage setting: a 95% coverage is estimated to about +- 1 point


def _draw(rng: np.random.Generator, kind: str, n: int, shift: float = 0.0) -> tuple[np.ndarray, float]:
    """n per-seed values and their true mean: normal, or success rates of 50 Bernoulli evaluations."""
    if kind == "normal":
        return rng.normal(0.5 + shift, 0.1, n), 0.5 + shift
    p = 0.6 + shift
    return rng.binomial(50, p, n) / 50, p


@pytest.mark.parametrize("kind", ["normal", "bernoulli"])
@pytest.mark.parametrize("n", [3, 5, 10])
def test_t_and_welch_intervals_hold_95_percent(kind: str, n: int) -> None:
    rng = np.random.default_rng(2026 + n)
    mean_hits = diff_hits = 0
    for _ in range(REPS):
        x, mu = _draw(rng, kind, n)
        y, nu = _draw(rng, kind, n, shift=0.2)
        e = stats.mean_ci(x)
        mean_hits += e.low <= mu <= e.high
        d, se, df = stats.welch(x, y)  # difference_ci's interval, without its permutation test
        half = sp.t.ppf(0.975, df) * se
        diff_hits += d - half <= mu - nu <= d + half
    assert 0.93 <= mean_hits / REPS <= 0.97, mean_hits / REPS
    assert 0.93 <= diff_hits / REPS <= 0.97, diff_hits / REPS


def test_difference_ci_interval_is_welch() -> None:
    """difference_ci's interval is the one the coverage test simulates (and scipy's Welch test gives)."""
    a, b = [0.31, 0.52, 0.47, 0.40], [0.1, 0.25, 0.2]
    est = stats.difference_ci(a, b)
    ci = sp.ttest_ind(a, b, equal_var=False).confidence_interval()
    assert (est.low, est.high) == pytest.approx((ci.low, ci.high))
    assert est.method == "welch" and est.n == 3


@pytest.mark.parametrize("n", [5, 10])
def test_trimmed_t_interval_of_the_iqm(n: int) -> None:
    """Tukey-McLaughlin's interval holds the trimmed mean of normal data near 95% (documented:
    slightly below nominal at small n; simulated here about 94%)."""
    rng = np.random.default_rng(7 + n)
    hits = 0
    for _ in range(REPS):
        e = stats.iqm_ci(rng.normal(0.5, 0.1, n))
        hits += e.low <= 0.5 <= e.high
    assert 0.92 <= hits / REPS <= 0.97, hits / REPS


def test_iqm_interval_matches_yuens_test_in_scipy() -> None:
    x = np.array([0.1, 0.5, 0.3, 0.9, 0.2, 0.4, 0.45])
    ci = sp.ttest_ind(x, np.zeros(6), trim=0.25, equal_var=False).confidence_interval()  # zero-variance partner
    est = stats.iqm_ci(x)
    assert (est.low, est.high) == pytest.approx((ci.low, ci.high))
    assert est.mean == pytest.approx(np.mean([0.2, 0.3, 0.4, 0.45, 0.5]))  # one value cut from each end
    assert stats.iqm([3.0, 1.0, 2.0]) == 2.0  # below 4 values: the mean
    assert stats.iqm_ci([1.0, 2.0, 3.0]).low == pytest.approx(stats.mean_ci([1.0, 2.0, 3.0]).low)


def test_percentile_bootstrap_is_min_max_at_three_seeds_and_holds_only_from_thirty() -> None:
    """Why tables do not bootstrap a cell's mean: at n = 3 the interval is [min, max] of the values
    (which holds the mean of a symmetric distribution 1 - 2 / 2^3 = 75% of the time), and only near
    n = BOOTSTRAP_MIN_N does it come close to 95%."""
    rng = np.random.default_rng(11)
    hits = {3: 0, stats.BOOTSTRAP_MIN_N: 0}
    for n in hits:
        for _ in range(REPS):
            x = rng.normal(0.0, 1.0, n)
            low, high = stats.percentile_bootstrap((x,), np.mean, resamples=999)
            hits[n] += low <= 0.0 <= high
    assert 0.70 <= hits[3] / REPS <= 0.78
    assert 0.92 <= hits[stats.BOOTSTRAP_MIN_N] / REPS <= 0.96
    assert all(math.isnan(v) for v in stats.bootstrap_ci((np.arange(5.0),), np.mean))  # too few to report


def test_permutation_p_is_exact() -> None:
    a, b = [0.9, 0.8, 1.0], [0.1, 0.3, 0.2]
    p, p_min = stats.permutation_p(a, b)
    assert (p, p_min) == (pytest.approx(0.05), pytest.approx(0.05))  # 3 against 3: 20 splits, the best one
    ref = sp.permutation_test(
        (a, b), lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis), permutation_type="independent",
        alternative="greater", n_resamples=math.inf,
    )  # fmt: skip
    assert p == pytest.approx(ref.pvalue)
    a2, b2 = [0.5, 0.7, 0.6, 0.55, 0.9], [0.4, 0.65, 0.5, 0.3, 0.6]
    ref2 = sp.permutation_test(
        (a2, b2), lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis), permutation_type="independent",
        alternative="greater", n_resamples=math.inf,
    )  # fmt: skip
    assert stats.permutation_p(a2, b2)[0] == pytest.approx(ref2.pvalue)
    assert stats.permutation_p(a2, b2)[1] == pytest.approx(1 / 252)
    # a margin shifts a: a - 1 lies below b everywhere, so every split is at least as large
    assert stats.permutation_p(a, b, margin=1.0)[0] == pytest.approx(1.0)


def test_difference_ci_reports_the_permutation_p() -> None:
    est = stats.difference_ci([0.9, 0.8, 1.0], [0.1, 0.3, 0.2], margin=0.2)
    assert est.p == pytest.approx(0.05) and est.p_min == pytest.approx(0.05)
    assert est.mean == pytest.approx(0.7)


def test_probability_of_improvement_is_mann_whitney_u_over_nm() -> None:
    a, b = [0.5, 0.7, 0.6, 0.55, 0.9], [0.4, 0.65, 0.5, 0.3, 0.6]
    brute = np.mean([1.0 if x > y else 0.5 if x == y else 0.0 for x, y in itertools.product(a, b)])
    u = sp.mannwhitneyu(a, b, alternative="greater").statistic
    est = stats.improvement(a, b)
    assert est.mean == pytest.approx(brute) == pytest.approx(u / 25)
    pooled = a + b  # the exact null by brute force: U over every split of the 10 values into 5 and 5

    def poi(idx: tuple[int, ...]) -> float:
        x, y = [pooled[i] for i in idx], [pooled[i] for i in range(10) if i not in idx]
        return float(np.mean([1.0 if u > v else 0.5 if u == v else 0.0 for u, v in itertools.product(x, y)]))

    null = [poi(idx) for idx in itertools.combinations(range(10), 5)]
    assert est.p == pytest.approx(np.mean([v >= brute - 1e-12 for v in null]))  # a and b tie at 0.5 and 0.6
    a3, b3 = [0.3, 0.1, 0.2], [0.05, 0.0, 0.15]  # no ties: scipy's exact null
    assert stats.improvement(a3, b3).p == pytest.approx(sp.mannwhitneyu(a3, b3, alternative="greater", method="exact").pvalue)
    assert math.isnan(est.low)  # 5 runs a side: no bootstrap interval
    assert stats.improvement([1, 1, 1], [0, 0, 0]).mean == 1.0
    assert stats.improvement([1, 1, 1], [0, 0, 0]).p == pytest.approx(0.05)
    big = stats.improvement(np.linspace(0, 1, 30) + 0.1, np.linspace(0, 1, 30))
    assert big.method == "bootstrap" and big.low < big.mean < big.high


def test_clopper_pearson_and_performance_profile() -> None:
    ci = sp.binomtest(3, 10).proportion_ci(method="exact")
    assert stats.clopper_pearson(3, 10) == pytest.approx((ci.low, ci.high))
    frac, low, high = stats.performance_profile([0.1, 0.5, 0.9, 1.0], [0.0, 0.5, 1.0])
    assert list(frac) == [1.0, 0.5, 0.0]  # strictly above tau
    assert low[0] == pytest.approx(sp.binomtest(4, 4).proportion_ci(method="exact").low) and high[0] == 1.0
    assert all(lo <= f <= hi for f, lo, hi in zip(frac, low, high, strict=True))


def test_no_interval_from_fewer_than_two_values() -> None:
    assert stats.mean_ci([]).n == 0 and math.isnan(stats.mean_ci([0.4]).low)
    assert math.isnan(stats.difference_ci([0.4], [0.1, 0.2]).low)
    assert stats.mean_ci([1.0, 1.0, 1.0]) == stats.Estimate(1.0, 1.0, 1.0, 3, "t")  # no spread: zero width
