"""harness.stats: simulated coverage of every interval at the seed counts used here (normal data,
and success rates of 100 evaluation episodes a seed spread the three ways our runs spread: equal
rates, Beta between seeds, seeds split into good and bad), and each statistic checked against
values derived independently (scipy's own tests, brute force)."""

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
    assert stats.mean_ci([1.0, 1.0, 1.0]) == stats.Estimate(1.0, 1.0, 1.0, 3, "t")  # no spread, no episodes known: zero width


# ---------------------------------------------------------------- the floor from the evaluation episodes

EPISODES = 100  # evaluation episodes behind each simulated seed's success rate
RATE_REPS = 1000  # repetitions per setting of simulated success rates: a coverage to about +- 1.4 points
BIMODAL = (0.8, 0.98, 0.3)  # seeds split: 80% of them at 0.98, 20% at 0.3 (phase-input: 0.21 / 0.33 / 0.83)


def _rates(rng: np.random.Generator, spread: str, n: int, level: float = 0.995) -> tuple[np.ndarray, float]:
    """n seeds' success rates over EPISODES episodes each, and the true mean over seeds: every seed
    at `level` (equal), seeds' rates from Beta(8, 2) (mean 0.8, sd 0.12), or BIMODAL."""
    if spread == "equal":
        p, mu = np.full(n, level), level
    elif spread == "beta":
        p, mu = rng.beta(8, 2, n), 0.8
    else:
        share, good, bad = BIMODAL
        p, mu = np.where(rng.random(n) < share, good, bad), share * good + (1 - share) * bad
    return rng.binomial(EPISODES, p) / EPISODES, mu


def _coverage(spread: str, n: int, method: str, level: float = 0.995) -> float:
    rng = np.random.default_rng(100 * n + len(spread) + int(level * 10))
    hits = 0
    for _ in range(RATE_REPS):
        x, mu = _rates(rng, spread, n, level)
        if method == "t":
            e = stats.mean_ci(x, (0.0, 1.0))
        elif method == "t+cp":
            e = stats.mean_ci(x, (0.0, 1.0), [EPISODES] * n)
        else:
            e = stats.bounded_mean_ci(x, (0.0, 1.0))
        hits += e.low <= mu <= e.high
    return hits / RATE_REPS


# (spread, n, method): the coverage range docs/statistics.md states for it. t: the Student-t interval
# alone; t+cp: with the floor of the pooled episodes (what the tables use); dkw: distribution-free.
COVERAGE = {
    ("equal", 3, "t"): (0.70, 0.80),  # 23% of intervals have zero width at a true 0.995
    ("equal", 5, "t"): (0.85, 0.94),
    ("equal", 3, "t+cp"): (0.95, 1.0),
    ("equal", 5, "t+cp"): (0.95, 1.0),
    ("equal", 10, "t+cp"): (0.95, 1.0),
    ("beta", 3, "t+cp"): (0.91, 0.97),
    ("beta", 5, "t+cp"): (0.91, 0.97),
    ("beta", 10, "t+cp"): (0.91, 0.97),
    ("bimodal", 3, "t+cp"): (0.43, 0.55),  # it holds only when a bad seed shows: 1 - 0.8^3 = 0.488
    ("bimodal", 5, "t+cp"): (0.61, 0.73),
    ("bimodal", 10, "t+cp"): (0.84, 0.92),
    ("beta", 3, "dkw"): (0.95, 1.0),
    ("bimodal", 3, "dkw"): (0.95, 1.0),
    ("bimodal", 5, "dkw"): (0.95, 1.0),
    ("bimodal", 10, "dkw"): (0.95, 1.0),
}


@pytest.mark.parametrize(("spread", "n", "method"), list(COVERAGE), ids=lambda x: str(x))
def test_coverage_of_each_method_where_seeds_spread_as_ours_do(spread: str, n: int, method: str) -> None:
    low, high = COVERAGE[(spread, n, method)]
    assert low <= _coverage(spread, n, method) <= high


@pytest.mark.parametrize("n", [3, 5, 10])
def test_the_floor_holds_equal_rates_away_from_the_edge_too(n: int) -> None:
    assert 0.95 <= _coverage("equal", n, "t+cp", level=0.6) <= 0.995


def test_no_zero_width_interval_where_the_episodes_are_known() -> None:
    """0 flags in 5 x 10 episodes is [0, 0.071] (Clopper-Pearson of 0 in 50), never [0, 0]."""
    e = stats.mean_ci([0.0] * 5, (0.0, 1.0), [10] * 5)
    assert (e.low, e.method) == (0.0, "t+cp") and e.high == pytest.approx(sp.binomtest(0, 50).proportion_ci().high)
    assert stats.mean_ci([1.0] * 3, (0.0, 1.0), [100] * 3).low == pytest.approx(sp.binomtest(300, 300).proportion_ci().low)
    assert stats.mean_ci([0.5], (0.0, 1.0), [20]).method == "cp"  # one seed: the episodes' interval alone
    assert stats.mean_ci([0.2, 0.5, 0.8], (0.0, 1.0), [100] * 3).low == stats.mean_ci([0.2, 0.5, 0.8], (0.0, 1.0)).low  # t wider
    d = stats.difference_ci([0.0] * 5, [0.0] * 5, 0.05, (0.0, 1.0), [10] * 5, [10] * 5)  # the interval difference_ci gives
    assert d.method == "welch+cp" and d.high == pytest.approx(e.high) and d.low == pytest.approx(-e.high)  # Newcombe, CP limits
    assert stats.pooled([0.5, 0.25], [10, 4]) == (6, 14) and stats.pooled([0.5], None) is None
    q = stats.iqm_ci([1.0] * 5, (0.0, 1.0), [100] * 5)  # the IQM too: the kept 3 seeds' 300 episodes
    assert q.method == "trimmed-t+cp" and q.low == pytest.approx(sp.binomtest(300, 300).proportion_ci().low)


@pytest.mark.parametrize("n", [3, 5, 10])
def test_the_difference_floor_holds_where_both_cells_sit_at_the_edge(n: int) -> None:
    """difference_ci's interval (without its permutation test, which the coverage does not need):
    Welch widened to hold Newcombe's interval of the pooled episodes."""
    rng = np.random.default_rng(n)
    hits = hits_plain = 0
    for _ in range(RATE_REPS):
        a, b = rng.binomial(EPISODES, 0.999, n) / EPISODES, rng.binomial(EPISODES, 0.995, n) / EPISODES
        d, se, df = stats.welch(a, b)
        half = sp.t.ppf(0.975, df) * se
        pa, pb = stats.pooled(a, [EPISODES] * n), stats.pooled(b, [EPISODES] * n)
        assert pa is not None and pb is not None
        low, high = stats.newcombe(pa, pb)
        hits += min(d - half, low) <= 0.004 <= max(d + half, high)
        hits_plain += d - half <= 0.004 <= d + half
    assert 0.95 <= hits / RATE_REPS <= 1.0 and hits_plain / RATE_REPS < 0.93  # Welch alone: 0.82 at n = 3, 0.92 at n = 10


def test_the_distribution_free_interval_is_anderson_s_bound() -> None:
    """Every seed at 0.98, 3 seeds: eps = sqrt(ln 40 / 6) of the mass moved to 0 (low) and to 1 (high)."""
    eps = math.sqrt(math.log(40) / 6)
    e = stats.bounded_mean_ci([0.98, 0.98, 0.98], (0.0, 1.0))
    assert (e.low, e.high, e.method) == (pytest.approx(0.98 * (1 - eps)), pytest.approx(0.98 * (1 - eps) + eps), "dkw")
    d = stats.bounded_difference_ci([0.9] * 10, [0.1] * 10, (0.0, 1.0))
    assert d.low < 0.8 < d.high and d.method == "dkw"
    assert math.isnan(stats.bounded_mean_ci([1.0, 2.0], None).low)  # unbounded: no distribution-free interval


def test_split_seeds_are_flagged_where_a_bad_seed_shows_and_rarely_otherwise() -> None:
    assert stats.seeds_split([0.21, 0.33, 0.83], [100] * 3, (0.0, 1.0))  # e2e-ablation's phase-input
    assert not stats.seeds_split([0.86, 1.0, 0.98, 1.0, 0.96], [50] * 5, (0.0, 1.0))  # cortex: spread, no two groups
    assert not stats.seeds_split([0.0, 0.0, 0.1], [10] * 3, (0.0, 1.0))  # 1 of 10 episodes: noise
    assert stats.seeds_split([179.2, 500, 500, 272.7, 500])  # returns: solved and unsolved seeds
    assert not stats.seeds_split([0.2, 0.8])  # two values never split
    rng = np.random.default_rng(5)
    flagged = {spread: 0 for spread in ("equal", "bimodal")}
    shown = 0
    for _ in range(500):
        for spread in flagged:
            x, _ = _rates(rng, spread, 10, 0.6)
            flagged[spread] += stats.seeds_split(x, [EPISODES] * 10, (0.0, 1.0))
            shown += spread == "bimodal" and bool(np.any(x < 0.6))
    assert flagged["equal"] <= 5 and flagged["bimodal"] >= 0.95 * shown


def test_seeds_needed_is_the_noncentral_t_power() -> None:
    """80% power at one-sided 0.025 for an effect of one sd: 10 seeds (one cell), 17 a side (two);
    two cells never fewer than the exact test needs to reach 0.025 at all (4 a side: 1/70)."""
    assert stats.seeds_needed(0.1, 0.1) == 10 and stats.seeds_needed(0.1, 0.1, groups=2) == 17
    assert stats.power(0.1, 0.1, 10) >= 0.8 > stats.power(0.1, 0.1, 9)
    rng = np.random.default_rng(3)  # the power, simulated, at 17 a side
    hits = 0
    for _ in range(REPS):
        d, se, df = stats.welch(rng.normal(0.1, 0.1, 17), rng.normal(0.0, 0.1, 17))
        hits += d - sp.t.ppf(0.975, df) * se > 0
    assert 0.77 <= hits / REPS <= 0.86
    assert stats.seeds_needed(0.5, 0.0, groups=2) == 4 and stats.seeds_needed(0.5, 0.0) == 2
    assert stats.seeds_needed(0.0, 0.1) is None and stats.seeds_needed(1e-4, 1.0) is None  # nothing to see; beyond SEEDS_MAX
