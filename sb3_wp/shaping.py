r"""
From the candidates' returns to the weights of the perturbations in the update.

The update of :class:`~sb3_wp.WeightPerturbation` is paper Eq. 1 in reward form,

.. math:: \Delta w = \frac{\eta}{n} \sum_{i \in \text{kept}} f(R_i, b)\, z_i,

with three parts that this module names:

- a **baseline** ``b`` (:data:`BASELINES`), a function
  ``(returns, value, average, momentum) -> (b, average)``: ``returns`` are the candidates' returns,
  ``value`` the unperturbed weights' return (None when it was not evaluated), ``average`` the running
  average carried from update to update (None before the first) and ``momentum`` its weight of the past;
- the **kept pairs** (:func:`top_pairs`): every candidate, or ARS's ``n_top`` best antithetic pairs;
- a **fitness shaping** ``f`` (:data:`FITNESS_SHAPINGS`), a function ``(returns, b) -> weights`` of the kept
  candidates' returns, one weight per candidate.

Every function is pure: the same arguments give the same bits.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.stats import rankdata

Baseline = Callable[[np.ndarray, float | None, float | None, float], tuple[float, float | None]]
FitnessShaping = Callable[[np.ndarray, float], np.ndarray]


def value_baseline(
    returns: np.ndarray, value: float | None, average: float | None, momentum: float
) -> tuple[float, float | None]:
    """
    ``b = R(w)``, the return of the unperturbed weights: the paper's SNR-optimal baseline.

    :param returns: the candidates' returns, shape ``(K,)``
    :param value: the unperturbed weights' return
    :param average: the running average, passed through unchanged
    :param momentum: unused
    :return: the baseline and the running average
    """
    if value is None:
        raise ValueError("the value baseline needs the return of the unperturbed weights (value), got None")
    return value, average


def moving_average_baseline(
    returns: np.ndarray, value: float | None, average: float | None, momentum: float
) -> tuple[float, float | None]:
    """
    ``b`` = the exponential average of past updates' mean candidate return (this update's mean at the first).

    :param returns: the candidates' returns, shape ``(K,)``
    :param value: unused
    :param average: the running average after the previous update, None before the first
    :param momentum: weight of the past in the average, in [0, 1)
    :return: the baseline (the average before this update's returns enter it) and the updated average
    """
    mean = float(returns.mean())
    # No history yet: the current mean is the only estimate there is.
    baseline = mean if average is None else average
    return baseline, momentum * baseline + (1 - momentum) * mean


def no_baseline(
    returns: np.ndarray, value: float | None, average: float | None, momentum: float
) -> tuple[float, float | None]:
    """
    ``b = 0``.

    :param returns: unused
    :param value: unused
    :param average: the running average, passed through unchanged
    :param momentum: unused
    :return: the baseline and the running average
    """
    return 0.0, average


#: Baselines by the name ``WeightPerturbation(baseline=...)`` takes.
BASELINES: dict[str, Baseline] = {
    "value": value_baseline,
    "moving_average": moving_average_baseline,
    "none": no_baseline,
}


def top_pairs(returns: np.ndarray, n_top: int | None) -> np.ndarray:
    """
    The candidates the update keeps: all, or the ``n_top`` antithetic pairs of largest ``max(R(w + z), R(w - z))``.

    :param returns: the candidates' returns, shape ``(K,)``; with ``n_top``, the ``K / 2`` returns of
        ``w + z_j`` followed by those of ``w - z_j`` in the same order
    :param n_top: pairs to keep (ARS's top b), None for every candidate
    :return: indices into ``returns``, in draw order, the ``w + z`` of the kept pairs before their ``w - z``
    """
    if n_top is None:
        return np.arange(len(returns))
    n_pairs = len(returns) // 2
    if len(returns) != 2 * n_pairs or not 1 <= n_top <= n_pairs:
        raise ValueError(f"n_top must be in [1, {n_pairs}] for {len(returns)} antithetic returns, got {n_top}")
    best = np.maximum(returns[:n_pairs], returns[n_pairs:])
    # A stable sort breaks ties by draw order, so the selection is a function of the returns alone.
    pairs = np.sort(np.argsort(-best, kind="stable")[:n_top])
    return np.concatenate([pairs, pairs + n_pairs])


def no_shaping(returns: np.ndarray, baseline: float) -> np.ndarray:
    """
    ``R_i - b``: paper Eq. 1.

    :param returns: the kept candidates' returns, shape ``(K,)``
    :param baseline: ``b``
    :return: the weights, shape ``(K,)``
    """
    return returns - baseline


def std_shaping(returns: np.ndarray, baseline: float) -> np.ndarray:
    """
    ``(R_i - b) / σ_R``, ``σ_R`` the (population) standard deviation of ``returns`` (ARS); zeros if it is 0.

    :param returns: the kept candidates' returns, shape ``(K,)``
    :param baseline: ``b``
    :return: the weights, shape ``(K,)``
    """
    advantages = returns - baseline
    spread = returns.std()
    return advantages / spread if spread > 0 else np.zeros_like(advantages)


def centered_ranks(returns: np.ndarray, baseline: float) -> np.ndarray:
    """
    The returns' ranks mapped linearly onto ``[-0.5, 0.5]``, ties sharing their mean rank; a single return weighs 0.

    :param returns: the kept candidates' returns, shape ``(K,)``
    :param baseline: unused: the weights are symmetric about 0 whatever ``b``
    :return: the weights, shape ``(K,)``
    """
    if len(returns) == 1:
        return np.zeros(1)
    return (rankdata(returns) - 1) / (len(returns) - 1) - 0.5


#: Fitness shapings by the name ``WeightPerturbation(fitness_shaping=...)`` takes.
FITNESS_SHAPINGS: dict[str, FitnessShaping] = {
    "none": no_shaping,
    "std": std_shaping,
    "centered_ranks": centered_ranks,
}


def perturbation_weights(
    returns: np.ndarray, baseline: float, fitness_shaping: str, n_top: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """
    The kept candidates and their weights in Eq. 1: :func:`top_pairs`, then the named shaping of their returns.

    :param returns: the candidates' returns, shape ``(K,)``
    :param baseline: ``b``
    :param fitness_shaping: a key of :data:`FITNESS_SHAPINGS`
    :param n_top: pairs to keep (see :func:`top_pairs`), None for every candidate
    :return: the kept candidates' indices into ``returns`` and their weights, both of the same length
    """
    if fitness_shaping not in FITNESS_SHAPINGS:
        raise ValueError(f"fitness_shaping must be one of {list(FITNESS_SHAPINGS)}, got {fitness_shaping!r}")
    kept = top_pairs(returns, n_top)
    return kept, FITNESS_SHAPINGS[fitness_shaping](returns[kept], baseline)
