"""Interval estimates over a handful of runs (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice").

Every function takes the runs' values as arrays and a seeded generator, so
the same data and seed give the same intervals. With one task, the
stratified bootstrap of the paper is the bootstrap over runs.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import stats

LEVEL = 0.95


def iqm(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % of the runs (25 % trimmed from each end)."""
    return stats.trim_mean(values, 0.25, axis=axis)


def mean(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The plain mean (the same signature as :func:`iqm`)."""
    return np.mean(values, axis=axis)


def bootstrap_interval(values: np.ndarray, statistic: Callable[..., np.ndarray], rng: np.random.Generator,
                       resamples: int, level: float = LEVEL) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over runs (resampled with replacement)."""
    values = np.asarray(values, dtype=float)
    if values.size == 1:
        return float(values[0]), float(values[0])
    draws = values[rng.integers(0, values.size, size=(resamples, values.size))]
    estimates = statistic(draws, axis=1)
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(estimates, [tail, 100 - tail])
    return float(low), float(high)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 over every pair of a run of X and a run of Y (the Mann-Whitney U over mn)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    greater = (x[:, None] > y[None, :]).mean()
    ties = (x[:, None] == y[None, :]).mean()
    return float(greater + 0.5 * ties)


def probability_of_improvement_interval(x: np.ndarray, y: np.ndarray, rng: np.random.Generator, resamples: int,
                                        level: float = LEVEL) -> tuple[float, float]:
    """Bootstrap interval of :func:`probability_of_improvement`, the runs of X and of Y resampled separately."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    xs = x[rng.integers(0, x.size, size=(resamples, x.size))]
    ys = y[rng.integers(0, y.size, size=(resamples, y.size))]
    greater = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
    ties = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(greater + 0.5 * ties, [tail, 100 - tail])
    return float(low), float(high)
