"""Statistics over seeds: means with 95% percentile-bootstrap intervals, differences of means, IQM.

Pure functions of numbers (no files, no store). Every bootstrap draws from a generator seeded with
BOOTSTRAP_SEED, so the same values always give the same interval.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

BOOTSTRAP_SEED = 12345
RESAMPLES = 9999  # for the tables and claims
CURVE_RESAMPLES = 1999  # for each point of a learning curve


@dataclass(frozen=True)
class Estimate:
    """A mean over seeds with its 95% interval (low, high: nan when fewer than two values); n values went in."""

    mean: float
    low: float
    high: float
    n: int


def _ci(data: tuple[np.ndarray, ...], statistic: Callable[..., np.ndarray], resamples: int) -> tuple[float, float]:
    """95% percentile-bootstrap interval of `statistic` over `data`, one 1-D array per group, each
    resampled on its own; (nan, nan) when a group has fewer than two values."""
    if min(len(d) for d in data) < 2:
        return math.nan, math.nan
    res = stats.bootstrap(
        data, statistic, n_resamples=resamples, method="percentile", confidence_level=0.95, rng=np.random.default_rng(BOOTSTRAP_SEED)
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def mean_ci(values: Sequence[float] | np.ndarray, resamples: int = RESAMPLES) -> Estimate:
    """Mean over seeds and its percentile-bootstrap interval (fixed generator: the same every run).

    values: 1-D sequence of per-seed scores, shape (n,); n = 0 gives an all-nan Estimate with n 0.
    Returns an Estimate of the mean, with n = len(values).
    """
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    low, high = _ci((x,), np.mean, resamples)
    return Estimate(float(x.mean()), low, high, len(x))


def _mean_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def difference_ci(a: Sequence[float], b: Sequence[float]) -> Estimate:
    """mean(a) - mean(b), each group's seeds resampled on their own (a stratified bootstrap).

    a: 1-D sequence of per-seed scores of one cell, shape (n,); b: the same of the other, shape (m,).
    Returns an Estimate of the difference with n = min(n, m); all nan (n 0) when either is empty.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(x) == 0 or len(y) == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    low, high = _ci((x, y), _mean_difference, RESAMPLES)
    return Estimate(float(x.mean() - y.mean()), low, high, min(len(x), len(y)))


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean (rliable's robust aggregate): the mean of the middle 50%; the mean below 4 values.

    values: 1-D sequence of per-seed scores, shape (n,). Returns a float, nan when n = 0.
    """
    x = np.asarray(values, dtype=float)
    return float(stats.trim_mean(x, 0.25)) if len(x) else math.nan
