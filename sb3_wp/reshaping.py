r"""SNR-optimal variances of an anisotropic Gaussian perturbation (paper §5.1).

Given a gradient estimate ``ĝ`` (``a_i = ĝ_i²``), choose ``x = σ²`` to maximise the SNR of Eq. 16.
Since ``1/SNR + 1 = |ĝ|² F(x) / 3`` with

.. math:: F(x) = \frac{\sum_j x_j}{S} + \frac{2 \sum_i a_i x_i^2}{S^2}, \qquad S = \sum_i a_i x_i,

this means minimising ``F`` subject to the trace ``Σ x_i = C`` (the isotropic Gaussian's ``N σ₀²``) and
the floor ``x_i ≥ x_min``. Two solvers:

- :func:`solve_slsqp`: ``scipy.optimize.minimize(method="SLSQP")`` with the analytic Jacobian, the
  paper's method and the reference. Its QP subproblems are dense, so its cost grows roughly as ``N³``.
- :func:`solve_structured` (the default): exact in ``O(N log N)``. The KKT conditions give
  ``x_i = max(x_min, α - γ / a_i)`` (``α`` fixed by the trace, ``γ`` the one free number: for a fixed ``S``
  the rest is a separable QP, and the 1-D search over ``S`` is one over ``γ``, since ``S`` grows with ``γ``).
  Sorting by ``a`` descending, the
  active set is always the ``k`` largest ``a``; on each of the ``N`` segments of ``γ`` with a fixed
  active set ``S`` is affine and ``Σ a x²`` quadratic in ``γ``, and ``dF/dγ = 0`` is *linear* in ``γ``
  (the ``γ²`` terms cancel). So the minimum is among ``3N`` closed-form candidates, all computed at
  once from cumulative sums.

:func:`optimal_variances` uses the structured solver unless told otherwise: it reaches the SLSQP
optimum and is faster at every ``N`` measured (``docs/BENCHMARKS.md``: about 0.5 ms at N = 10, where
SLSQP takes 1 ms, and under 1 ms at N = 1000, where SLSQP takes minutes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import minimize

#: Squared-gradient entries below this fraction of the largest are raised to it, which keeps
#: ``1 / a_i`` finite; it moves ``S`` by at most this relative amount.
RELATIVE_GRADIENT_FLOOR = 1e-12

SOLVERS = ("structured", "slsqp")


def _prepare(grad_estimate: Any, trace: float, min_variance: float) -> tuple[np.ndarray | None, float, float]:
    g = np.asarray(grad_estimate, dtype=np.float64)
    if g.ndim != 1 or len(g) < 1 or not np.all(np.isfinite(g)):
        raise ValueError(f"grad_estimate must be a finite vector of shape (N,), got shape {g.shape}")
    if not (np.isfinite(trace) and trace > 0):
        raise ValueError(f"trace must be a positive finite number, got {trace!r}")
    if not (np.isfinite(min_variance) and min_variance > 0 and min_variance * len(g) <= trace):
        raise ValueError(f"min_variance must be > 0 and at most trace / N = {trace / len(g):.6g}, got {min_variance!r}")
    a = g**2
    if a.max() == 0:
        return None, float(trace), float(min_variance)
    a = a / a.max()
    return np.maximum(a, RELATIVE_GRADIENT_FLOOR), float(trace), float(min_variance)


def snr_objective(variances: np.ndarray, squared_grad: np.ndarray) -> tuple[float, np.ndarray]:
    r"""
    ``F(x) = Σx / S + 2 Σ a x² / S²`` and its gradient, the quantity whose minimum maximises Eq. 16.

    .. math:: \frac{\partial F}{\partial x_i} = \frac{1}{S} - \frac{a_i \sum_j x_j}{S^2}
        + \frac{4 a_i x_i}{S^2} - \frac{4 a_i \sum_j a_j x_j^2}{S^3}

    :param variances: ``x``, shape ``(N,)``
    :param squared_grad: ``a = ĝ²``, shape ``(N,)``
    :return: ``(F, ∂F/∂x)``
    """
    s = squared_grad @ variances
    trace = variances.sum()
    quadratic = squared_grad @ variances**2
    value = trace / s + 2 * quadratic / s**2
    jacobian = (
        1 / s - squared_grad * trace / s**2 + 4 * squared_grad * variances / s**2 - 4 * squared_grad * quadratic / s**3
    )
    return float(value), jacobian


def solve_slsqp(
    grad_estimate: Any, trace: float, min_variance: float, ftol: float = 1e-12, maxiter: int = 500
) -> np.ndarray:
    """
    Maximise Eq. 16 by SLSQP with the analytic Jacobian, starting from the isotropic variances.

    The problem is solved in the scale-free variables ``x / C`` (trace 1) with ``a`` normalised to a
    maximum of 1, which leaves the optimum unchanged and keeps SLSQP's tolerances meaningful.

    :param grad_estimate: the gradient estimate ``ĝ``, shape ``(N,)``
    :param trace: ``C = Σ x_i``
    :param min_variance: the floor ``x_min``
    :param ftol: SLSQP's objective tolerance
    :param maxiter: SLSQP's iteration limit
    :return: the variances ``x``, shape ``(N,)``
    """
    a, trace, min_variance = _prepare(grad_estimate, trace, min_variance)
    n_params = len(np.asarray(grad_estimate))
    if a is None:
        return np.full(n_params, trace / n_params)
    floor = min_variance / trace
    result = minimize(
        snr_objective,
        np.full(n_params, 1.0 / n_params),
        args=(a,),
        jac=True,
        method="SLSQP",
        bounds=[(floor, None)] * n_params,
        constraints=[{"type": "eq", "fun": lambda y: y.sum() - 1.0, "jac": lambda y: np.ones_like(y)}],
        options={"ftol": ftol, "maxiter": maxiter},
    )
    return _project(result.x, floor) * trace


def _project(y: np.ndarray, floor: float) -> np.ndarray:
    """Clip to the floor and restore the unit trace on the coordinates above it (removes solver round-off)."""
    y = np.maximum(y, floor)
    free = y > floor
    excess = y.sum() - 1.0
    y[free] -= excess * y[free] / y[free].sum()
    return np.maximum(y, floor)


def solve_structured(grad_estimate: Any, trace: float, min_variance: float) -> np.ndarray:
    """
    Maximise Eq. 16 exactly through its KKT structure (module doc), in ``O(N log N)``.

    :param grad_estimate: the gradient estimate ``ĝ``, shape ``(N,)``
    :param trace: ``C = Σ x_i``
    :param min_variance: the floor ``x_min``
    :return: the variances ``x``, shape ``(N,)``
    """
    a, trace, floor = _prepare(grad_estimate, trace, min_variance)
    n_params = len(np.asarray(grad_estimate))
    if a is None:
        return np.full(n_params, trace / n_params)
    order = np.argsort(-a, kind="stable")
    a_sorted = a[order]
    u = 1.0 / a_sorted
    k = np.arange(1, n_params + 1, dtype=np.float64)
    a_active = np.cumsum(a_sorted)
    a_rest = a_active[-1] - a_active
    u_active = np.cumsum(u)
    mean_u = u_active / k
    budget = (trace - (n_params - k) * floor) / k

    # S(γ) = s0 + s1 γ and Σ a x² = q0 + q1 γ + q2 γ² with the k largest a active.
    s1 = mean_u * a_active - k
    s0 = budget * a_active + floor * a_rest
    q2 = mean_u**2 * a_active - u_active
    q1 = 2 * budget * s1
    q0 = budget**2 * a_active + floor**2 * a_rest

    headroom = budget - floor
    with np.errstate(divide="ignore", invalid="ignore"):
        upper = np.where(u > mean_u, headroom / (u - mean_u), np.inf)
        next_u = np.append(u[1:], np.inf)
        lower = np.where(next_u > mean_u, headroom / (next_u - mean_u), np.inf)
        lower[-1] = 0.0
        numerator = trace * s1 * s0 - 2 * q1 * s0 + 4 * s1 * q0
        denominator = -trace * s1**2 - 2 * q1 * s1 + 4 * q2 * s0
        stationary = np.where(denominator != 0, numerator / denominator, 0.0)
    # A segment whose next coordinate ties with the active ones is empty (lower = inf); one with an
    # unbounded γ range has S and Σ a x² constant in γ (s1 = q1 = q2 = 0), so its lower end stands for it.
    valid = np.isfinite(lower)
    lower = np.where(valid, lower, 0.0)
    upper = np.where(np.isfinite(upper), upper, lower)
    stationary = np.clip(np.nan_to_num(stationary, nan=0.0, posinf=0.0, neginf=0.0), lower, upper)
    gamma = np.concatenate([lower, stationary, upper])
    segment = np.tile(np.arange(n_params), 3)
    s = s0[segment] + s1[segment] * gamma
    quadratic = q0[segment] + q1[segment] * gamma + q2[segment] * gamma**2
    with np.errstate(divide="ignore", invalid="ignore"):
        objective = np.where(valid[segment] & (s > 0), trace / s + 2 * quadratic / s**2, np.inf)

    # The segment formulas cancel badly near isotropy: rank by them, decide on the exact objective.
    best = None
    for index in np.argsort(objective, kind="stable")[:4]:
        active = segment[index] + 1
        x_sorted = np.full(n_params, floor)
        x_sorted[:active] = np.maximum(budget[active - 1] + gamma[index] * (mean_u[active - 1] - u[:active]), floor)
        x_sorted = _project(x_sorted / trace, floor / trace) * trace
        value = snr_objective(x_sorted, a_sorted)[0]
        if best is None or value < best[0]:
            best = (value, x_sorted)
    variances = np.empty(n_params)
    variances[order] = best[1]
    return variances


def optimal_variances(grad_estimate: Any, trace: float, min_variance: float, solver: str = "structured") -> np.ndarray:
    """
    The variances that maximise the SNR (Eq. 16) at ``grad_estimate`` under the trace and the floor.

    :param grad_estimate: the gradient estimate ``ĝ``, shape ``(N,)``; a zero vector gives the isotropic variances
    :param trace: ``C = Σ x_i``
    :param min_variance: the floor ``x_min`` (``N x_min ≤ C``)
    :param solver: ``"structured"`` (exact, ``O(N log N)``) or ``"slsqp"`` (the paper's method, the reference)
    :return: the variances ``x``, shape ``(N,)``
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {list(SOLVERS)}, got {solver!r}")
    if solver == "slsqp":
        return solve_slsqp(grad_estimate, trace, min_variance)
    return solve_structured(grad_estimate, trace, min_variance)


def temper_variances(variances: Any, tempering: float, trace: float) -> np.ndarray:
    r"""
    Flatten variances toward isotropy: ``x ∝ x*^α``, rescaled to the trace ``Σ x = C``.

    ``α = 0`` gives the equal variances ``C / N``, ``α = 1`` returns ``x*`` itself (not a rescaled copy).
    A floor of ``x*`` at or below the mean variance still holds, since the mean of ``x*^α`` is at most
    ``mean(x*)^α`` (Jensen).

    :param variances: ``x* > 0`` with ``Σ x* = C``, shape ``(..., N)`` (a batch is tempered row by row)
    :param tempering: the exponent ``α`` in [0, 1]
    :param trace: ``C``
    :return: the tempered variances, of the same shape
    """
    x = np.asarray(variances, dtype=np.float64)
    if tempering == 1.0:
        return x
    tempered = x**tempering
    return tempered * (trace / tempered.sum(axis=-1, keepdims=True))


__all__ = ["SOLVERS", "optimal_variances", "snr_objective", "solve_slsqp", "solve_structured", "temper_variances"]
