"""Statistics over seeds, chosen to hold their stated 95% coverage at the 3-10 seeds a cell has.

Pure functions of numbers (no files, no store); every random draw comes from a generator seeded
with BOOTSTRAP_SEED, so the same values always give the same numbers.

  a cell's mean             Student-t interval, no narrower than the    `mean_ci`
                            Clopper-Pearson interval of the pooled evaluation episodes (rates)
  a difference of means     Welch interval, no narrower than Newcombe's `difference_ci`
                            interval from the two cells' pooled episodes; exact permutation p-value
  a bounded mean, any spread distribution-free (DKW / Anderson) bound  `bounded_mean_ci`, `bounded_difference_ci`
  seeds that split          two groups beyond evaluation noise          `seeds_split`
  seeds for 80% power       noncentral t, the exact test's floor        `seeds_needed`
  interquartile mean (IQM)  Tukey-McLaughlin trimmed-t interval         `iqm_ci`
  probability of improvement Mann-Whitney U / (n m), exact p-value;     `improvement`
                            percentile-bootstrap interval from n >= BOOTSTRAP_MIN_N only
  performance profile       fraction of runs above tau, Clopper-Pearson band   `performance_profile`

Why not the percentile bootstrap everywhere: with n values it draws from the n values alone, so at
n = 3 its interval of a mean is [min, max] and holds a normal mean about 74% of the time
(tests/test_stats.py simulates it); it reaches about 93.5% only near n = 30. The t and Welch
intervals hold 95% for normal data at every n, and, as simulated, for means of Bernoulli
evaluations (success rates) away from 0 and 1. Near 0 and 1 a rate's seeds often all score the
same and the t interval collapses to a point although each seed saw only k episodes: where the
evaluation episodes behind each seed are known (`trials`), the interval is widened to at least the
exact interval of the pooled episodes (0 flags in 50 episodes: [0, 0.071], never [0, 0]).
Where seeds split into good and bad runs (80% at 0.98, 20% at 0.3) no interval from 3-5 values can
hold its 95% unless it is distribution-free, and those are wide (`bounded_mean_ci`); the t interval
then covers about half the time at 3 seeds (tests/test_stats.py measures every method on equal,
Beta-spread and bimodal seeds), so the tables flag such cells (`seeds_split`) beside their values.
Every decision is one-sided at ALPHA = 0.025: each side of the 95% two-sided interval, and the
exact tests' p compared with the same level.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

BOOTSTRAP_SEED = 12345
RESAMPLES = 9999  # bootstrap resamples, where a bootstrap is used
BOOTSTRAP_MIN_N = 30  # the fewest values per group for which a percentile-bootstrap interval is reported
LOW_N = 5  # below this many seeds a verdict carries "low n"
EXACT_LIMIT = 200_000  # permutation tests enumerate every split up to this many, else draw RESAMPLES of them
Values = Sequence[float] | np.ndarray  # per-seed (or per-run) scores, shape (n,)
IQM_TRIM = 0.25  # IQM: the mean after cutting floor(0.25 n) values from each end (rliable's scipy trim_mean)
ALPHA = 0.025  # the one-sided level of every decision: each side of a 95% two-sided interval, and every p
POWER = 0.8  # the power `seeds_needed` plans for
SEEDS_MAX = 1000  # seeds_needed gives None beyond this many
SPLIT_GAP = 0.2  # seeds_split: the least gap between two groups of a bounded metric's seeds, as a share of its range
SPLIT_P = 0.001  # seeds_split: Fisher's exact p the two groups' pooled episodes must reach to differ beyond noise
Trials = Sequence[int] | np.ndarray | None  # evaluation episodes behind each seed's rate, shape (n,); None: unknown


@dataclass(frozen=True)
class Estimate:
    """A statistic with its 95% interval; n values went in (the smaller group's, for a difference).

    low and high are nan when there is no interval (fewer than two values, or a bootstrap below
    BOOTSTRAP_MIN_N). p: a one-sided exact permutation p-value where the statistic compares two
    groups (nan otherwise); p_min: the smallest p that test can give at these group sizes.
    """

    mean: float
    low: float
    high: float
    n: int
    method: str = ""  # how the interval was made: "t", "t+cp", "welch", "welch+cp", "trimmed-t", "dkw", "bootstrap", "" (none)
    p: float = math.nan
    p_min: float = math.nan


NAN = Estimate(math.nan, math.nan, math.nan, 0)
Bounds = tuple[float, float] | None  # the range a statistic cannot leave (a success rate's [0, 1]), or None


def within(est: Estimate, bounds: Bounds) -> Estimate:
    """The interval cut to `bounds`: the true value lies inside them, so coverage is kept."""
    if bounds is None or math.isnan(est.low):
        return est
    return replace(est, low=max(est.low, bounds[0]), high=min(est.high, bounds[1]))


def difference_bounds(bounds: Bounds) -> Bounds:
    """The range of a difference of two statistics in `bounds`."""
    return None if bounds is None else (bounds[0] - bounds[1], bounds[1] - bounds[0])


def _array(values: Values) -> np.ndarray:
    return np.asarray(values, dtype=float).ravel()


def pooled(values: Values, trials: Trials) -> tuple[int, int] | None:
    """(successes, episodes) of the pooled evaluation episodes of rates `values` (shape (n,)), each
    from `trials` episodes (shape (n,)); None where trials are unknown or any is not positive."""
    if trials is None:
        return None
    x, k = _array(values), np.asarray(trials, dtype=float).ravel()
    if len(k) != len(x) or len(x) == 0 or not np.all(k > 0) or not np.all(np.isfinite(k)):
        return None
    return int(round(float(np.sum(x * k)))), int(np.sum(k))


def _hull(est: Estimate, low: float, high: float, suffix: str) -> Estimate:
    """The interval widened to hold [low, high] as well; the method named with the floor's `suffix`."""
    if math.isnan(est.low):
        return replace(est, low=low, high=high, method=f"{suffix.lstrip('+')}")
    return replace(est, low=min(est.low, low), high=max(est.high, high), method=est.method + suffix)


def mean_ci(values: Values, bounds: Bounds = None, trials: Trials = None) -> Estimate:
    """The mean over seeds and its 95% Student-t interval, mean +- t(0.975, n-1) s / sqrt(n), cut to
    `bounds`; with `trials` (rates: the evaluation episodes behind each seed) widened to hold the
    Clopper-Pearson interval of the pooled episodes too (method "t+cp"), so no interval is narrower
    than the episodes allow, and one seed still gets that interval (method "cp").

    values: per-seed scores, shape (n,); trials: shape (n,) or None. n = 0 gives NAN; n = 1 the
    mean without an interval (without trials).
    """
    x = _array(values)
    if len(x) == 0:
        return NAN
    m = float(x.mean())
    counts = pooled(x, trials)
    if len(x) < 2:
        est = Estimate(m, math.nan, math.nan, 1, "t")
    else:
        half = float(stats.t.ppf(1 - ALPHA, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
        est = Estimate(m, m - half, m + half, len(x), "t")
    if counts is not None:
        est = _hull(est, *clopper_pearson(*counts), "+cp")
    return within(est, bounds)


def welch(a: Values, b: Values) -> tuple[float, float, float]:
    """(mean(a) - mean(b), its standard error, Welch-Satterthwaite degrees of freedom).

    a: shape (n,), b: shape (m,), n, m >= 2. Where both groups have zero variance the error is 0
    and the degrees of freedom inf (the interval is the point).
    """
    x, y = _array(a), _array(b)
    va, vb = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    se = math.sqrt(va + vb)
    df = math.inf if se == 0 else (va + vb) ** 2 / (va**2 / (len(x) - 1) + vb**2 / (len(y) - 1))
    return float(x.mean() - y.mean()), se, df


def permutation_p(a: Values, b: Values, margin: float = 0.0) -> tuple[float, float]:
    """One-sided p-value of mean(a) - mean(b) > margin: the fraction of the splits of a - margin and
    b into groups of their sizes whose difference of means is at least the observed one.

    a: shape (n,), b: shape (m,). Exact (every split) up to EXACT_LIMIT splits, else RESAMPLES
    random splits from the fixed generator (the observed one counted). Returns (p, p_min), p_min
    the smallest p possible: 1 / C(n+m, n), 0.05 at 3 against 3, 1/252 at 5 against 5.
    """
    x, y = _array(a) - margin, _array(b)
    pooled, n = np.concatenate([x, y]), len(x)
    total, observed = pooled.sum(), x.mean() - y.mean()
    splits = math.comb(len(pooled), n)
    if splits <= EXACT_LIMIT:
        idx = np.array(list(itertools.combinations(range(len(pooled)), n)))
        draws, p_min = idx, 1.0 / splits
    else:
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        draws = np.argsort(rng.random((RESAMPLES, len(pooled))), axis=1)[:, :n]
        p_min = 1.0 / (RESAMPLES + 1)
    sums = pooled[draws].sum(axis=1)
    diffs = sums / n - (total - sums) / (len(pooled) - n)
    hits = int(np.sum(diffs >= observed - 1e-12 * max(1.0, abs(observed))))
    p = hits / splits if splits <= EXACT_LIMIT else (hits + 1) / (RESAMPLES + 1)
    return float(p), float(p_min)


def newcombe(a: tuple[int, int], b: tuple[int, int]) -> tuple[float, float]:
    """95% interval of p_a - p_b from (successes, episodes) of each (Newcombe's square-and-add
    method with Clopper-Pearson limits, so conservative: 0 of 50 against 0 of 50 gives +-0.071)."""
    (ka, na), (kb, nb) = a, b
    pa, pb = ka / na, kb / nb
    (la, ua), (lb, ub) = clopper_pearson(ka, na), clopper_pearson(kb, nb)
    d = pa - pb
    return d - math.hypot(pa - la, ub - pb), d + math.hypot(ua - pa, pb - lb)


def difference_ci(
    a: Values, b: Values, margin: float = 0.0, bounds: Bounds = None, trials_a: Trials = None, trials_b: Trials = None
) -> Estimate:
    """mean(a) - mean(b) with its 95% Welch interval, and the exact one-sided permutation p of it
    exceeding `margin`; with both cells' `trials` (rates) widened to hold Newcombe's interval of the
    two cells' pooled episodes (method "welch+cp"); cut to the range of a difference of values in `bounds`.

    a: per-seed scores of one cell, shape (n,); b: of the other, shape (m,); trials_a, trials_b:
    shapes (n,), (m,) or None. n = min(n, m) in the Estimate; NAN when either is empty, no interval
    or p when either has one value.
    """
    x, y = _array(a), _array(b)
    if len(x) == 0 or len(y) == 0:
        return NAN
    d = float(x.mean() - y.mean())
    if min(len(x), len(y)) < 2:
        return Estimate(d, math.nan, math.nan, min(len(x), len(y)), "welch")
    _, se, df = welch(x, y)
    half = 0.0 if se == 0 else float(stats.t.ppf(1 - ALPHA, df) * se)
    p, p_min = permutation_p(x, y, margin)
    est = Estimate(d, d - half, d + half, min(len(x), len(y)), "welch", p, p_min)
    ca, cb = pooled(x, trials_a), pooled(y, trials_b)
    if ca is not None and cb is not None:
        est = _hull(est, *newcombe(ca, cb), "+cp")
    return within(est, difference_bounds(bounds))


def bounded_mean_ci(values: Values, bounds: Bounds, alpha: float = ALPHA) -> Estimate:
    """A distribution-free 95% interval of the mean of values that cannot leave `bounds` (Anderson's
    bound with the Dvoretzky-Kiefer-Wolfowitz band, Massart's constant): it holds for any spread of
    the seeds, split ones included, and is wide at few seeds (all seeds at 0.98: [0.21, 1.0] at n = 3,
    [0.56, 0.99] at n = 10). Each side moves eps = sqrt(ln(1/alpha) / (2n)) of the mass to the bound.

    values: shape (n,); bounds: (lo, hi), required (None gives an Estimate without an interval).
    """
    x = np.sort(_array(values))
    n = len(x)
    if n == 0:
        return NAN
    m = float(x.mean())
    if bounds is None or n < 2:
        return Estimate(m, math.nan, math.nan, n, "dkw")
    eps = math.sqrt(math.log(1 / alpha) / (2 * n))
    eps = min(eps, 1.0)
    # the lowest mean the band allows: eps of the mass taken off the top values and put on the lower
    # bound (the kept mass, 1/n a value from the bottom); the highest, mirrored
    low_w = np.diff(np.concatenate([[0.0], np.minimum(np.arange(1, n + 1) / n, 1 - eps)]))
    low = float(np.sum(low_w * x) + eps * bounds[0])
    high = float(np.sum(low_w[::-1] * x) + eps * bounds[1])
    return Estimate(m, max(low, bounds[0]), min(high, bounds[1]), n, "dkw")


def bounded_difference_ci(a: Values, b: Values, bounds: Bounds) -> Estimate:
    """mean(a) - mean(b) with a distribution-free 95% interval: each cell's `bounded_mean_ci` at
    half the level (Bonferroni), their extremes subtracted. a: shape (n,), b: shape (m,)."""
    ea, eb = bounded_mean_ci(a, bounds, ALPHA / 2), bounded_mean_ci(b, bounds, ALPHA / 2)
    if ea.n == 0 or eb.n == 0:
        return NAN
    return Estimate(ea.mean - eb.mean, ea.low - eb.high, ea.high - eb.low, min(ea.n, eb.n), "dkw")


def seeds_split(values: Values, trials: Trials = None, bounds: Bounds = None) -> bool:
    """Whether the seeds fall into two groups (at the widest gap between their sorted values) far
    apart: the gap at least SPLIT_GAP of `bounds`' range and twice the spread inside both groups,
    and, where the evaluation episodes are known, the groups' pooled rates different beyond their
    evaluation noise (Fisher's exact test, two-sided p < SPLIT_P). Unbounded metrics need the gap
    to be twice the spread inside the groups and half the values' range at least.

    values: shape (n,), n >= 3 (fewer never split); trials: shape (n,) or None.
    """
    x = _array(values)
    if len(x) < 3:
        return False
    order = np.argsort(x, kind="stable")
    xs = x[order]
    gaps = np.diff(xs)
    i = int(np.argmax(gaps))
    gap, inside = float(gaps[i]), float((xs[i] - xs[0]) + (xs[-1] - xs[i + 1]))
    if gap <= 0 or gap < 2 * inside:
        return False
    if bounds is not None and gap < SPLIT_GAP * (bounds[1] - bounds[0]):
        return False
    counts = None if trials is None else np.asarray(trials, dtype=float).ravel()[order]
    if counts is not None and pooled(xs, counts) is not None:
        lo, hi = pooled(xs[: i + 1], counts[: i + 1]), pooled(xs[i + 1 :], counts[i + 1 :])
        assert lo is not None and hi is not None
        table = [[lo[0], lo[1] - lo[0]], [hi[0], hi[1] - hi[0]]]
        return bool(stats.fisher_exact(table).pvalue < SPLIT_P)
    return True


def power(distance: float, sd: float, n: int, groups: int = 1, alpha: float = ALPHA) -> float:
    """Power of the one-sided t test at level alpha to see a true `distance` (> 0) from the line,
    with per-seed standard deviation `sd`, at n seeds (per side, for groups = 2: Welch with equal
    sizes and spreads, df = 2n - 2). sd = 0 gives 1 (where distance > 0)."""
    if distance <= 0 or n < 2:
        return 0.0
    if sd <= 0:
        return 1.0
    df = n - 1 if groups == 1 else 2 * n - 2
    ncp = distance / (sd * math.sqrt(groups / n))
    return float(stats.nct.sf(stats.t.ppf(1 - alpha, df), df, ncp))


def seeds_needed(distance: float, sd: float, groups: int = 1, alpha: float = ALPHA, target: float = POWER) -> int | None:
    """The fewest seeds (per side, for groups = 2) at which the one-sided t test at level alpha has
    power `target` for a true `distance` with per-seed spread `sd`, and, for two groups, at which the
    exact permutation test can reach alpha at all (1 / C(2n, n) <= alpha: 4 a side at 0.025).
    None where distance <= 0 (nothing to detect) or more than SEEDS_MAX would be needed."""
    if not distance > 0:
        return None
    floor = 2
    while groups == 2 and 1 / math.comb(2 * floor, floor) > alpha:
        floor += 1
    for n in range(floor, SEEDS_MAX + 1):
        if power(distance, sd, n, groups, alpha) >= target:
            return n
    return None


def iqm(values: Values) -> float:
    """Interquartile mean (rliable's robust aggregate): the mean after cutting floor(n/4) values from
    each end, so the mean itself below 4 values. values: shape (n,); nan when n = 0."""
    x = _array(values)
    return float(stats.trim_mean(x, IQM_TRIM)) if len(x) else math.nan


def iqm_ci(values: Values, bounds: Bounds = None, trials: Trials = None) -> Estimate:
    """IQM with its 95% trimmed-t interval (Tukey-McLaughlin, with Yuen's standard error as in scipy's
    ttest_ind(trim=...)): IQM +- t(0.975, h-1) sqrt((n-1) sw^2 / (h (h-1))), g = floor(n/4) values cut
    from each end, h = n - 2g, sw^2 the variance (ddof 1) of the values winsorized at the cut. Below
    4 values g = 0 and it is the t interval of the mean. With `trials` (rates: the evaluation
    episodes behind each seed, shape (n,)) widened to hold the Clopper-Pearson interval of the kept
    values' pooled episodes (method "trimmed-t+cp"). values: shape (n,).
    """
    raw = _array(values)
    order = np.argsort(raw, kind="stable")
    x = raw[order]
    n = len(x)
    if n == 0:
        return NAN
    centre = iqm(x)
    g = int(IQM_TRIM * n)
    h = n - 2 * g
    if n < 2 or h < 2:
        est = Estimate(centre, math.nan, math.nan, n, "trimmed-t")
    else:
        w = np.clip(x, x[g], x[n - g - 1])
        half = float(stats.t.ppf(1 - ALPHA, h - 1) * math.sqrt((n - 1) * w.var(ddof=1) / (h * (h - 1))))
        est = Estimate(centre, centre - half, centre + half, n, "trimmed-t")
    kept = None if trials is None else pooled(x[g : n - g], np.asarray(trials, dtype=float).ravel()[order][g : n - g])
    if kept is not None and len(np.asarray(trials).ravel()) == n:
        est = _hull(est, *clopper_pearson(*kept), "+cp")
    return within(est, bounds)


def percentile_bootstrap(
    data: tuple[np.ndarray, ...], statistic: Callable[..., np.ndarray], resamples: int = RESAMPLES
) -> tuple[float, float]:
    """95% percentile-bootstrap interval of statistic(*groups, axis=-1), each 1-D group resampled on
    its own (stratified) from the fixed generator, at any n (below BOOTSTRAP_MIN_N it covers less
    than it says: use bootstrap_ci)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = [d[rng.integers(0, len(d), (resamples, len(d)))] for d in data]
    values = statistic(*draws, axis=-1)
    return float(np.percentile(values, 2.5)), float(np.percentile(values, 97.5))


def bootstrap_ci(data: tuple[np.ndarray, ...], statistic: Callable[..., np.ndarray]) -> tuple[float, float]:
    """percentile_bootstrap where every group has at least BOOTSTRAP_MIN_N values, else (nan, nan)."""
    if min(len(d) for d in data) < BOOTSTRAP_MIN_N:
        return math.nan, math.nan
    return percentile_bootstrap(data, statistic)


def _poi(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(A > B) + P(A = B) / 2 over all pairs, along the last axis of a (..., n) and b (..., m)."""
    diff = a[..., :, None] - b[..., None, :]
    return np.mean((diff > 0) + 0.5 * (diff == 0), axis=(-2, -1))


def improvement(a: Values, b: Values) -> Estimate:
    """Probability of improvement of a over b (rliable): Mann-Whitney U / (n m), the chance that a
    random run of a scores above a random run of b (ties count half).

    a: shape (n,), b: shape (m,). p: the exact one-sided Mann-Whitney p of a above b (scipy's exact
    null, or its permutation version where values tie), p_min its smallest possible value. The
    interval is a stratified percentile bootstrap, reported only when both n, m >= BOOTSTRAP_MIN_N.
    """
    x, y = _array(a), _array(b)
    if len(x) == 0 or len(y) == 0:
        return NAN
    value = float(_poi(x, y))
    tied = len(np.unique(np.concatenate([x, y]))) < len(x) + len(y)
    if tied:  # the exact null assumes no ties: permute the ranks instead
        res = stats.mannwhitneyu(x, y, alternative="greater", method=stats.PermutationMethod(n_resamples=RESAMPLES, rng=BOOTSTRAP_SEED))
    else:
        res = stats.mannwhitneyu(x, y, alternative="greater", method="exact")
    low, high = bootstrap_ci((x, y), _poi)
    method = "" if math.isnan(low) else "bootstrap"
    return Estimate(value, low, high, min(len(x), len(y)), method, float(res.pvalue), 1.0 / math.comb(len(x) + len(y), len(x)))


def clopper_pearson(k: int, n: int) -> tuple[float, float]:
    """Exact 95% interval of a binomial proportion k / n (conservative: at least 95% at every n)."""
    if n == 0:
        return math.nan, math.nan
    low = 0.0 if k == 0 else float(stats.beta.ppf(0.025, k, n - k + 1))
    high = 1.0 if k == n else float(stats.beta.ppf(0.975, k + 1, n - k))
    return low, high


def performance_profile(scores: Values, taus: Values) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fraction of runs scoring above each tau (rliable's run-score distribution), with a 95%
    Clopper-Pearson band (the runs are the trials).

    scores: one value per run, shape (n,); taus: thresholds, shape (k,). Returns (fraction, low,
    high), each shape (k,); all nan when n = 0.
    """
    x, t = _array(scores), _array(taus)
    above = (x[None, :] > t[:, None]).sum(axis=1)
    bands = np.array([clopper_pearson(int(k), len(x)) for k in above]).reshape(len(t), 2)
    frac = above / len(x) if len(x) else np.full(len(t), math.nan)
    return frac, bands[:, 0], bands[:, 1]
