"""Statistics for the figures: percentile-bootstrap confidence intervals, Spearman's rank correlation, mean ± std."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: a statistic of resampled data: arrays of shape ``(n_resamples, n)`` in, shape ``(n_resamples,)`` out
Statistic = Callable[..., np.ndarray]


def _mean(samples: np.ndarray) -> np.ndarray:
    return samples.mean(axis=-1)


def _mean_difference(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    return first.mean(axis=-1) - second.mean(axis=-1)


@dataclass(frozen=True)
class ConfidenceInterval:
    """
    A point estimate with its confidence interval.

    :param estimate: the statistic on the original data
    :param low: lower end of the interval
    :param high: upper end of the interval
    :param confidence: confidence level, e.g. 0.95
    """

    estimate: float
    low: float
    high: float
    confidence: float

    def excludes_zero(self) -> bool:
        """:return: whether zero lies outside the interval"""
        return self.low > 0 or self.high < 0

    def __str__(self) -> str:
        return f"{self.estimate:.4g} [{self.confidence:.0%} CI {self.low:.4g}, {self.high:.4g}]"


def bootstrap_ci(
    *samples: np.ndarray,
    statistic: Statistic = _mean,
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> ConfidenceInterval:
    """
    Percentile-bootstrap confidence interval of a statistic of one or more independent samples.

    Each sample is resampled with replacement on its own (independent groups, e.g. two sets of seeds).

    :param samples: one-dimensional samples, at least two values each
    :param statistic: vectorised statistic: takes one array per sample, each of shape ``(n_resamples, n_i)``,
        and reduces the last axis (default: the mean of a single sample)
    :param confidence: confidence level in (0, 1)
    :param n_resamples: number of bootstrap resamples
    :param seed: seed of the resampling
    :return: the estimate on the data and the interval
    """
    if not samples:
        raise ValueError("bootstrap_ci needs at least one sample")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    arrays = [np.asarray(sample, dtype=np.float64) for sample in samples]
    for array in arrays:
        if array.ndim != 1 or len(array) < 2:
            raise ValueError(f"every sample must be one-dimensional with at least 2 values, got shape {array.shape}")
    rng = np.random.default_rng(seed)
    resampled = [array[rng.integers(0, len(array), size=(n_resamples, len(array)))] for array in arrays]
    distribution = statistic(*resampled)
    tail = (1 - confidence) / 2
    low, high = np.quantile(distribution, [tail, 1 - tail])
    estimate = float(statistic(*(array[None, :] for array in arrays))[0])
    return ConfidenceInterval(estimate, float(low), float(high), confidence)


def mean_difference_ci(
    first: np.ndarray, second: np.ndarray, confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0
) -> ConfidenceInterval:
    """
    Bootstrap confidence interval of ``mean(first) - mean(second)`` for two independent groups.

    :param first: values of the first group (e.g. final costs of one method, one per seed)
    :param second: values of the second group
    :param confidence: confidence level in (0, 1)
    :param n_resamples: number of bootstrap resamples
    :param seed: seed of the resampling
    :return: the difference of the means and its interval
    """
    return bootstrap_ci(
        first, second, statistic=_mean_difference, confidence=confidence, n_resamples=n_resamples, seed=seed
    )


def rank(values: np.ndarray) -> np.ndarray:
    """
    Ranks from 1 to n; tied values share the mean of the ranks they span.

    :param values: one-dimensional data
    :return: float ranks, same shape
    """
    values = np.asarray(values)
    order = np.argsort(values, kind="stable")
    ordinal = np.empty(len(values), dtype=np.float64)
    ordinal[order] = np.arange(1, len(values) + 1)
    _, groups = np.unique(values, return_inverse=True)
    return (np.bincount(groups, weights=ordinal) / np.bincount(groups))[groups]


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """
    Spearman's rank correlation: the Pearson correlation of the ranks (ties get mean ranks).

    :param x: first variable, one-dimensional
    :param y: second variable, same length
    :return: ρ in [-1, 1] (NaN if either variable is constant)
    """
    x, y = np.asarray(x), np.asarray(y)
    if x.ndim != 1 or x.shape != y.shape or len(x) < 2:
        raise ValueError(f"x and y must be one-dimensional of the same length >= 2, got {x.shape} and {y.shape}")
    rank_x, rank_y = rank(x) - (len(x) + 1) / 2, rank(y) - (len(y) + 1) / 2
    denominator = np.sqrt((rank_x**2).sum() * (rank_y**2).sum())
    return float((rank_x * rank_y).sum() / denominator) if denominator > 0 else float("nan")


def mean_std(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Mean and sample standard deviation across runs, for ``mean ± 1 std`` bands.

    :param curves: shape ``(n_runs, n_points)``: one learning curve per run
    :return: mean and standard deviation (``ddof=1``; zero for a single run), each of shape ``(n_points,)``
    """
    curves = np.asarray(curves, dtype=np.float64)
    if curves.ndim != 2 or len(curves) < 1:
        raise ValueError(f"curves must have shape (n_runs, n_points), got {curves.shape}")
    std = curves.std(axis=0, ddof=1) if len(curves) > 1 else np.zeros(curves.shape[1])
    return curves.mean(axis=0), std
