"""Statistics over seeds, chosen to hold their stated 95% coverage at the 3-10 seeds a cell has.

Pure functions of numbers (no files, no store); every random draw comes from a generator seeded
with BOOTSTRAP_SEED, so the same values always give the same numbers.

  a cell's mean             Student-t interval                          `mean_ci`
  a difference of means     Welch interval, exact permutation p-value   `difference_ci`
  interquartile mean (IQM)  Tukey-McLaughlin trimmed-t interval         `iqm_ci`
  probability of improvement Mann-Whitney U / (n m), exact p-value;     `improvement`
                            percentile-bootstrap interval from n >= BOOTSTRAP_MIN_N only
  performance profile       fraction of runs above tau, Clopper-Pearson band   `performance_profile`

Why not the percentile bootstrap everywhere: with n values it draws from the n values alone, so at
n = 3 its interval of a mean is [min, max] and holds a normal mean about 74% of the time
(tests/test_stats.py simulates it); it reaches about 93.5% only near n = 30. The t and Welch
intervals hold 95% for normal data at every n, and, as simulated, for means of Bernoulli
evaluations (success rates) away from 0 and 1. A cell whose seeds all score the same has a
zero-width t interval: nothing in the data shows spread (a success rate of 1.0 on every seed).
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
    method: str = ""  # how the interval was made: "t", "welch", "trimmed-t", "bootstrap", "" (none)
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


def mean_ci(values: Values, bounds: Bounds = None) -> Estimate:
    """The mean over seeds and its 95% Student-t interval, mean +- t(0.975, n-1) s / sqrt(n), cut to `bounds`.

    values: per-seed scores, shape (n,). n = 0 gives NAN; n = 1 the mean without an interval.
    """
    x = _array(values)
    if len(x) == 0:
        return NAN
    m = float(x.mean())
    if len(x) < 2:
        return Estimate(m, math.nan, math.nan, 1, "t")
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return within(Estimate(m, m - half, m + half, len(x), "t"), bounds)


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


def difference_ci(a: Values, b: Values, margin: float = 0.0, bounds: Bounds = None) -> Estimate:
    """mean(a) - mean(b) with its 95% Welch interval, and the exact permutation p of it exceeding
    `margin`; the interval cut to the range of a difference of values in `bounds`.

    a: per-seed scores of one cell, shape (n,); b: of the other, shape (m,). n = min(n, m) in the
    Estimate; NAN when either is empty, no interval or p when either has one value.
    """
    x, y = _array(a), _array(b)
    if len(x) == 0 or len(y) == 0:
        return NAN
    d = float(x.mean() - y.mean())
    if min(len(x), len(y)) < 2:
        return Estimate(d, math.nan, math.nan, min(len(x), len(y)), "welch")
    _, se, df = welch(x, y)
    half = 0.0 if se == 0 else float(stats.t.ppf(0.975, df) * se)
    p, p_min = permutation_p(x, y, margin)
    return within(Estimate(d, d - half, d + half, min(len(x), len(y)), "welch", p, p_min), difference_bounds(bounds))


def iqm(values: Values) -> float:
    """Interquartile mean (rliable's robust aggregate): the mean after cutting floor(n/4) values from
    each end, so the mean itself below 4 values. values: shape (n,); nan when n = 0."""
    x = _array(values)
    return float(stats.trim_mean(x, IQM_TRIM)) if len(x) else math.nan


def iqm_ci(values: Values, bounds: Bounds = None) -> Estimate:
    """IQM with its 95% trimmed-t interval (Tukey-McLaughlin, with Yuen's standard error as in scipy's
    ttest_ind(trim=...)): IQM +- t(0.975, h-1) sqrt((n-1) sw^2 / (h (h-1))), g = floor(n/4) values cut
    from each end, h = n - 2g, sw^2 the variance (ddof 1) of the values winsorized at the cut. Below
    4 values g = 0 and it is the t interval of the mean. values: shape (n,).
    """
    x = np.sort(_array(values))
    n = len(x)
    if n == 0:
        return NAN
    centre = iqm(x)
    g = int(IQM_TRIM * n)
    h = n - 2 * g
    if n < 2 or h < 2:
        return Estimate(centre, math.nan, math.nan, n, "trimmed-t")
    w = np.clip(x, x[g], x[n - g - 1])
    half = float(stats.t.ppf(0.975, h - 1) * math.sqrt((n - 1) * w.var(ddof=1) / (h * (h - 1))))
    return within(Estimate(centre, centre - half, centre + half, n, "trimmed-t"), bounds)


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
