r"""Signal-to-noise ratio of weight-perturbation updates: closed forms and estimators (paper Eqs. 4–16).

With ``g = ∇J(w)``, ``ĝ = g / |g|``, ``Δw_∥ = (ĝᵀΔw) ĝ`` and ``Δw_⊥ = Δw - Δw_∥``, the SNR of an update is
the ratio of expectations

.. math:: \mathrm{SNR} = \frac{E|\Delta w_\parallel|^2}{E|\Delta w_\perp|^2}

(paper Eqs. 4-5). It depends neither on ``η`` nor on the sign convention (cost or reward), so every
function here takes ``η = 1``.

The closed forms are first-order (linear-regime) results for the update
``Δw = (1/n) Σ_k (gᵀz_k + ξ_k) z_k`` averaging ``n`` independent perturbations ``z_k``, where
``ξ_k = J(w) - b + v_k`` is the baseline error plus zero-mean evaluation noise, with
``s² = E[ξ²] = (J(w) - b)² + σ_v²``. ``n = 1`` is the paper's single-perturbation SNR. Each closed
form is the ratio of two expected squared norms (``*_moments`` functions), which lets an estimator
that pools updates taken at different ``w`` compare its ratio of means with the matching ratio of
expected means.

Averaging ``n`` perturbations: if one term has ``E|t_∥|² = P₁``, ``E|t|² = T₁`` and mean ``m = E[t]``,
the average of ``n`` independent terms has

.. math::

    E|\Delta w_\parallel|^2 = (\hat g^\top m)^2 + \frac{P_1 - (\hat g^\top m)^2}{n}, \qquad
    E|\Delta w|^2 = |m|^2 + \frac{T_1 - |m|^2}{n}

which for the isotropic Gaussian without noise gives ``SNR_n = (n + 2) / (N - 1)``.

The estimators (:func:`update_snr`, :func:`monte_carlo_snr`) make no linearisation: they measure
what a batch of updates actually does, second-order terms and all. Without the true gradient,
:func:`probe_gradient` fits one from extra rollouts and :func:`pairwise_statistics` scores the terms
of an update against each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

#: ``sampler(rng, n, n_params) -> (n, n_params)`` array of perturbations.
Sampler = Callable[[np.random.Generator, int, int], np.ndarray]


class SNREstimate(float):
    """
    An SNR estimate: a float that also carries its standard error and sample count.

    :param value: the estimate (ratio of means)
    :param stderr: its delta-method standard error
    :param n_samples: number of updates it was measured from
    """

    stderr: float
    n_samples: int

    def __new__(cls, value: float, stderr: float, n_samples: int) -> SNREstimate:
        estimate = super().__new__(cls, value)
        estimate.stderr = float(stderr)
        estimate.n_samples = int(n_samples)
        return estimate

    def __repr__(self) -> str:
        return f"SNREstimate({float(self):.6g} ± {self.stderr:.2g}, n_samples={self.n_samples})"


def _check_n_params(n_params: Any) -> int:
    if isinstance(n_params, bool) or not isinstance(n_params, (int, np.integer)) or n_params < 2:
        raise ValueError(f"n_params must be an integer >= 2 (the SNR needs a perpendicular space), got {n_params!r}")
    return int(n_params)


def _check_n_perturbations(n_perturbations: Any) -> int:
    if isinstance(n_perturbations, bool) or not isinstance(n_perturbations, (int, np.integer)) or n_perturbations < 1:
        raise ValueError(f"n_perturbations must be an integer >= 1, got {n_perturbations!r}")
    return int(n_perturbations)


def _check_nonnegative(value: Any, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return array


def _check_positive(value: Any, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return array


def _averaged_moments(
    parallel_single: np.ndarray,
    total_single: np.ndarray,
    mean_parallel_sq: np.ndarray,
    mean_sq: np.ndarray,
    n_perturbations: int,
) -> tuple[np.ndarray, np.ndarray]:
    parallel = mean_parallel_sq + (parallel_single - mean_parallel_sq) / n_perturbations
    total = mean_sq + (total_single - mean_sq) / n_perturbations
    return parallel, total - parallel


def gaussian_snr(n_params: int, n_perturbations: int = 1) -> float:
    r"""
    SNR of isotropic Gaussian weight perturbation with the value baseline ``b = J(w)`` and no noise (Eq. 11).

    .. math:: \mathrm{SNR} = \frac{3}{N - 1}, \qquad \mathrm{SNR}_n = \frac{n + 2}{N - 1}

    Assumes the linear regime (``σ`` small against the curvature scale); independent of ``σ`` and ``|g|``.

    :param n_params: dimension ``N`` (>= 2)
    :param n_perturbations: perturbations averaged per update ``n`` (1: the paper's SNR)
    :return: the SNR
    """
    n_params = _check_n_params(n_params)
    n_perturbations = _check_n_perturbations(n_perturbations)
    return (n_perturbations + 2) / (n_params - 1)


def noise_ratio(value_error: float, noise_var: float, sigma: float, grad_norm: float) -> float:
    r"""
    The noise-to-signal ratio ``φ`` of Eq. 14.

    .. math:: \varphi = \frac{s^2}{\sigma^2 |g|^2}, \qquad s^2 = (J(w) - b)^2 + \sigma_v^2

    :param value_error: baseline error ``J(w) - b``
    :param noise_var: variance ``σ_v²`` of the additive evaluation noise on ``J(w + z)``
    :param sigma: standard deviation of the isotropic Gaussian perturbation
    :param grad_norm: ``|∇J(w)|``
    :return: ``φ`` (``inf`` for a zero gradient)
    """
    if not math.isfinite(value_error):
        raise ValueError(f"value_error must be finite, got {value_error!r}")
    _check_nonnegative(noise_var, "noise_var")
    _check_positive(sigma, "sigma")
    _check_nonnegative(grad_norm, "grad_norm")
    signal = sigma**2 * grad_norm**2
    noise = value_error**2 + noise_var
    return math.inf if signal == 0 else noise / signal


def noisy_gaussian_snr(n_params: int, phi: float, n_perturbations: int = 1) -> float:
    r"""
    SNR of isotropic Gaussian weight perturbation with baseline error and evaluation noise (Eq. 14).

    .. math::

        \mathrm{SNR} = \frac{\varphi + 3}{(N - 1)(\varphi + 1)}, \qquad
        \mathrm{SNR}_n = \frac{\varphi + n + 2}{(N - 1)(\varphi + 1)}

    with ``φ`` from :func:`noise_ratio`. Linear regime; ``φ = 0`` gives Eq. 11, ``φ → ∞`` the random walk.

    :param n_params: dimension ``N`` (>= 2)
    :param phi: ``φ = s² / (σ² |g|²)`` (>= 0, may be ``inf``)
    :param n_perturbations: perturbations averaged per update ``n``
    :return: the SNR
    """
    n_params = _check_n_params(n_params)
    n_perturbations = _check_n_perturbations(n_perturbations)
    if isinstance(phi, bool) or not isinstance(phi, (int, float, np.floating, np.integer)) or not phi >= 0:
        raise ValueError(f"phi must be a number >= 0 (inf allowed), got {phi!r}")
    if math.isinf(phi):
        return random_walk_snr(n_params)
    return (phi + n_perturbations + 2) / ((n_params - 1) * (phi + 1))


def random_walk_snr(n_params: int) -> float:
    r"""
    SNR of an update whose direction is independent of ``J`` (Eq. 15): any isotropic random walk.

    .. math:: \mathrm{SNR} = \frac{1}{N - 1}

    :param n_params: dimension ``N`` (>= 2)
    :return: the SNR
    """
    return 1.0 / (_check_n_params(n_params) - 1)


def anisotropic_moments(
    variances: Any, grad: Any, noise_var: Any = 0.0, n_perturbations: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    r"""
    Expected squared parallel and perpendicular norms of the update under ``z_i ~ N(0, x_i)``.

    With ``a_i = g_i²``, ``S = Σ a_i x_i``, single perturbation:

    .. math::

        E|\Delta w_\parallel|^2 = \frac{3 S^2 + s^2 S}{|g|^2}, \qquad
        E|\Delta w|^2 = S \sum_j x_j + 2 \sum_i a_i x_i^2 + s^2 \sum_j x_j

    and the mean update ``m = x ∘ g`` (``(ĝᵀm)² = S²/|g|²``, ``|m|² = Σ a_i x_i²``) for averaging (module doc).

    :param variances: ``x = σ²``, shape ``(..., N)`` (a batch of variance vectors is fine)
    :param grad: gradient ``g``, shape ``(N,)`` or broadcastable against ``variances``
    :param noise_var: ``s²``, broadcastable against the batch shape
    :param n_perturbations: perturbations averaged per update ``n``
    :return: ``(E|Δw_∥|², E|Δw_⊥|²)``, each of the batch shape
    """
    x = _check_nonnegative(variances, "variances")
    g = np.asarray(grad, dtype=np.float64)
    if x.ndim == 0 or x.shape[-1] < 2:
        raise ValueError(f"variances must have a last axis of length N >= 2, got shape {x.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("grad must be finite")
    s2 = _check_nonnegative(noise_var, "noise_var")
    n_perturbations = _check_n_perturbations(n_perturbations)
    a = g**2
    grad_sq = a.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        weighted = (a * x).sum(axis=-1)
        trace = x.sum(axis=-1)
        parallel_single = (3 * weighted**2 + s2 * weighted) / grad_sq
        total_single = weighted * trace + 2 * (a * x**2).sum(axis=-1) + s2 * trace
        return _averaged_moments(
            parallel_single, total_single, weighted**2 / grad_sq, (a * x**2).sum(axis=-1), n_perturbations
        )


def anisotropic_snr(variances: Any, grad: Any, noise_var: Any = 0.0, n_perturbations: int = 1) -> np.ndarray | float:
    r"""
    SNR of an anisotropic Gaussian ``z_i ~ N(0, x_i)`` (paper Eq. 16 with its lost factor 2 restored).

    With ``a_i = g_i²`` and no noise:

    .. math::

        \frac{1}{\mathrm{SNR}} + 1 = |g|^2 \,
        \frac{(\sum_i a_i x_i)(\sum_j x_j) + 2 \sum_i a_i x_i^2}{3 (\sum_i a_i x_i)^2}

    It reduces to ``3/(N-1)`` for equal ``x_i`` and depends only on the direction of ``g`` and the
    relative sizes of the ``x_i``. With ``noise_var = s² > 0`` or ``n > 1`` it is the ratio of
    :func:`anisotropic_moments`. Linear regime; a zero gradient gives ``nan``.

    :param variances: ``x = σ²``, shape ``(N,)`` or a batch ``(..., N)``
    :param grad: gradient ``g``, shape ``(N,)`` or broadcastable against ``variances``
    :param noise_var: ``s² = (J(w) - b)² + σ_v²``
    :param n_perturbations: perturbations averaged per update ``n``
    :return: the SNR, a float for one variance vector, else an array of the batch shape
    """
    parallel, perpendicular = anisotropic_moments(variances, grad, noise_var, n_perturbations)
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = parallel / perpendicular
    return float(snr) if np.ndim(snr) == 0 else snr


def shell_moments(
    n_params: int, radius: Any, grad_norm: Any, noise_var: Any = 0.0, n_perturbations: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    r"""
    Expected squared parallel and perpendicular norms of the update under ``z = r u``, ``u`` uniform on the sphere.

    Single perturbation (``E u_1⁴ = 3/(N(N+2))``, ``E u_1² u_2² = 1/(N(N+2))``):

    .. math::

        E|\Delta w_\parallel|^2 = \frac{3 r^4 |g|^2}{N(N+2)} + \frac{s^2 r^2}{N}, \qquad
        E|\Delta w|^2 = \frac{r^4 |g|^2}{N} + s^2 r^2

    and the mean update ``m = (r²/N) g`` for averaging.

    :param n_params: dimension ``N`` (>= 2)
    :param radius: sampling radius ``r`` (arrays broadcast)
    :param grad_norm: ``|g|``
    :param noise_var: ``s² = (J(w) - b)² + σ_v²``
    :param n_perturbations: perturbations averaged per update ``n``
    :return: ``(E|Δw_∥|², E|Δw_⊥|²)``, of the broadcast shape
    """
    n = _check_n_params(n_params)
    r2 = _check_positive(radius, "radius") ** 2
    g2 = _check_nonnegative(grad_norm, "grad_norm") ** 2
    s2 = _check_nonnegative(noise_var, "noise_var")
    n_perturbations = _check_n_perturbations(n_perturbations)
    mean_sq = (r2 / n) ** 2 * g2
    return _averaged_moments(
        3 * r2**2 * g2 / (n * (n + 2)) + s2 * r2 / n, r2**2 * g2 / n + s2 * r2, mean_sq, mean_sq, n_perturbations
    )


def shell_snr(
    n_params: int, radius: float, grad_norm: float, noise_var: float = 0.0, n_perturbations: int = 1
) -> float:
    r"""
    SNR of shell sampling ``z = r u`` (``u`` uniform on the unit sphere) with noise (the setting of paper Fig. 3).

    .. math::

        \mathrm{SNR} = \frac{3 |g|^2 r^2 / (N + 2) + s^2}{(N - 1)\,(|g|^2 r^2 / (N + 2) + s^2)}

    ``s² = 0`` gives ``3/(N-1)``, as for every isotropic distribution; ``r → 0`` with ``s² > 0`` tends to
    the random walk ``1/(N-1)``. Linear regime (on a quadratic cost the second-order term acts like
    extra noise that grows with ``r``: :func:`monte_carlo_snr` captures it).

    :param n_params: dimension ``N`` (>= 2)
    :param radius: sampling radius ``r``
    :param grad_norm: ``|g|``
    :param noise_var: ``s² = (J(w) - b)² + σ_v²`` (``σ_v²`` alone with the value baseline ``b = J(w)``)
    :param n_perturbations: perturbations averaged per update ``n``
    :return: the SNR (``nan`` if both ``|g|`` and ``s²`` are zero)
    """
    parallel, perpendicular = shell_moments(n_params, radius, grad_norm, noise_var, n_perturbations)
    return float(parallel / perpendicular) if perpendicular > 0 else math.nan


def _split_updates(updates: Any, grad: Any) -> tuple[np.ndarray, np.ndarray]:
    """Squared parallel and perpendicular norms of each update against its gradient."""
    u = np.asarray(updates, dtype=np.float64)
    g = np.asarray(grad, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] < 2:
        raise ValueError(f"updates must have shape (M, N) with N >= 2, got {u.shape}")
    if g.shape not in ((u.shape[1],), u.shape):
        raise ValueError(f"grad must have shape ({u.shape[1]},) or {u.shape}, got {g.shape}")
    norms = np.linalg.norm(g, axis=-1, keepdims=True)
    if np.any(norms == 0) or not np.all(np.isfinite(norms)):
        raise ValueError("grad must be finite and nonzero")
    parallel = ((u * (g / norms)).sum(axis=1)) ** 2
    perpendicular = np.maximum((u**2).sum(axis=1) - parallel, 0.0)
    return parallel, perpendicular


def ratio_of_means(parallel: np.ndarray, perpendicular: np.ndarray) -> SNREstimate:
    r"""
    ``Σ p / Σ q`` with its delta-method standard error (the SNR is a ratio of expectations).

    .. math:: \mathrm{se}^2 \approx \frac{\mathrm{Var}(p - R q)}{M \bar q^2}, \qquad R = \sum p / \sum q

    :param parallel: ``|Δw_∥|²`` per update, shape ``(M,)``
    :param perpendicular: ``|Δw_⊥|²`` per update, shape ``(M,)``
    :return: the estimate
    """
    p = np.asarray(parallel, dtype=np.float64)
    q = np.asarray(perpendicular, dtype=np.float64)
    count = len(p)
    if count < 2 or q.sum() <= 0:
        return SNREstimate(math.nan, math.nan, count)
    ratio = p.sum() / q.sum()
    residual = p - ratio * q
    stderr = math.sqrt(residual.var(ddof=1) / count) / q.mean()
    return SNREstimate(ratio, stderr, count)


def jackknife_stderr(samples: Any, statistic: Callable[[np.ndarray], float]) -> float:
    r"""
    Leave-one-out jackknife standard error of a statistic of independent samples.

    .. math:: \mathrm{se}^2 = \frac{M - 1}{M} \sum_i \big(\theta_{(i)} - \bar\theta_{(\cdot)}\big)^2

    with ``θ_(i)`` the statistic without sample ``i``. For smooth statistics (ratios of pooled means
    such as the SNR estimators) it agrees with the delta method without its derivative.

    :param samples: one row per independent sample, shape ``(M, ...)``
    :param statistic: maps a stack of rows to a number
    :return: the standard error (NaN for fewer than 2 samples)
    """
    rows = np.asarray(samples, dtype=np.float64)
    count = len(rows)
    if count < 2:
        return math.nan
    leave_one_out = np.array([statistic(np.delete(rows, index, axis=0)) for index in range(count)])
    return math.sqrt((count - 1) / count * float(((leave_one_out - leave_one_out.mean()) ** 2).sum()))


def pairwise_statistics(terms: Any, variances: Any) -> np.ndarray:
    r"""
    Unbiased U-statistics of one update's independent single-perturbation terms ``t_i = (R_i - b) z_i``.

    With ``E[t] = Σ g`` (linear regime), the whitened terms ``u_i = Σ⁻¹ t_i`` are unbiased gradient
    estimates independent of every other term, so means over distinct indices estimate without bias

    .. math::

        E[(g^\top t)^2] \approx \overline{(u_i^\top t_k)(u_j^\top t_k)}, \quad
        |g|^2 \approx \overline{u_i^\top u_j}, \quad
        |m|^2 \approx \overline{t_i^\top t_j} \quad (i \ne j \ne k), \qquad
        E|t|^2 \approx \overline{|t_i|^2}

    Costs ``O(n² N)``.

    :param terms: the terms ``t_i``, shape ``(n, N)`` with ``n >= 3``
    :param variances: the diagonal of ``Σ``, shape ``(N,)`` (or ``(1,)`` for an isotropic one)
    :return: the four statistics, in that order, shape ``(4,)``
    """
    terms = np.asarray(terms, dtype=np.float64)
    n_terms = len(terms)
    if terms.ndim != 2 or n_terms < 3:
        raise ValueError(f"terms must have shape (n, N) with n >= 3, got {terms.shape}")
    whitened = terms / _check_positive(variances, "variances")
    cross = whitened @ terms.T
    np.fill_diagonal(cross, 0.0)
    column_sums = cross.sum(axis=0)
    triples = float((column_sums**2 - (cross**2).sum(axis=0)).sum()) / (n_terms * (n_terms - 1) * (n_terms - 2))
    gram = terms @ terms.T
    grad_gram = whitened @ whitened.T
    pairs = n_terms * (n_terms - 1)
    return np.array(
        [
            triples,
            float(grad_gram.sum() - np.trace(grad_gram)) / pairs,
            float(gram.sum() - np.trace(gram)) / pairs,
            float(np.trace(gram)) / n_terms,
        ]
    )


def pairwise_snr(statistics: Any, n_perturbations: int) -> tuple[float, float]:
    r"""
    Update-level and single-perturbation SNRs from the :func:`pairwise_statistics` of some updates, pooled.

    The single-perturbation SNR is ``Σ E[(gᵀt)²] / Σ |g|²`` against the rest of the mean ``E|t|²``; the
    update-level SNR follows from the averaging identity (module doc) with ``(ĝᵀm)²`` taken as ``|m|²``,
    exact when ``m ∥ g`` (isotropic noise; it overstates an anisotropic update-level SNR). A ratio of
    pooled unbiased estimates: consistent, not unbiased.

    :param statistics: one row of :func:`pairwise_statistics` per update, shape ``(M, 4)``
    :param n_perturbations: perturbations averaged per update ``n``
    :return: ``(SNR_n, SNR)``
    """
    triples, grad_sq, mean_sq, total = np.asarray(statistics, dtype=np.float64).T
    n_perturbations = _check_n_perturbations(n_perturbations)
    parallel = triples.sum() / grad_sq.sum()
    perpendicular = total.mean() - parallel
    parallel_update = mean_sq.mean() + (parallel - mean_sq.mean()) / n_perturbations
    return float(parallel_update / (perpendicular / n_perturbations)), float(parallel / perpendicular)


def update_snr(updates: Any, grad: Any) -> SNREstimate:
    r"""
    Empirical SNR of a batch of updates against the true gradient: mean over mean (Eqs. 4-5).

    .. math:: \widehat{\mathrm{SNR}} = \frac{\sum_m |\Delta w_{m,\parallel}|^2}{\sum_m |\Delta w_{m,\perp}|^2}

    Unbiased in numerator and denominator (consistent as a ratio); scale and sign of ``Δw`` do not
    matter. For a gradient that changes between updates pass one gradient per update.

    :param updates: updates ``Δw``, shape ``(M, N)``
    :param grad: the true gradient, shape ``(N,)``, or one per update, shape ``(M, N)``
    :return: the estimate, with its delta-method standard error
    """
    return ratio_of_means(*_split_updates(updates, grad))


def probe_gradient(directions: Any, differences: Any) -> tuple[np.ndarray, np.ndarray]:
    r"""
    Least-squares gradient from antithetic probes: fit ``(R(w + δ_j) - R(w - δ_j)) / 2 ≈ δ_jᵀ g``.

    Central differences cancel the even-order terms, so on a quadratic the fit is exact up to the
    evaluation noise; the covariance of the estimate is ``C = σ̂² (DᵀD)⁻¹`` with ``σ̂²`` the residual variance.

    :param directions: the probe directions ``δ_j`` as the rows of ``D``, shape ``(m, N)`` with ``m > N``
    :param differences: the central differences, shape ``(m,)``
    :return: the estimate ``ĝ``, shape ``(N,)``, and its covariance ``C``, shape ``(N, N)``
    """
    design = np.asarray(directions, dtype=np.float64)
    differences = np.asarray(differences, dtype=np.float64)
    n_pairs, n_params = design.shape
    if n_pairs <= n_params or differences.shape != (n_pairs,):
        raise ValueError(f"need more probe pairs than parameters and one difference each, got {design.shape}")
    grad, *_ = np.linalg.lstsq(design, differences, rcond=None)
    residual_var = float(((differences - design @ grad) ** 2).sum()) / (n_pairs - n_params)
    return grad, residual_var * np.linalg.pinv(design.T @ design)


def gaussian_sampler(sigma: float) -> Sampler:
    """
    :param sigma: standard deviation per coordinate
    :return: a sampler of ``z ~ N(0, σ² I)`` for :func:`monte_carlo_snr`
    """
    sigma = float(_check_positive(sigma, "sigma"))

    def sample(rng: np.random.Generator, n: int, n_params: int) -> np.ndarray:
        return sigma * rng.standard_normal((n, n_params))

    return sample


def anisotropic_gaussian_sampler(variances: Any) -> Sampler:
    """
    :param variances: per-coordinate variances ``x = σ²``, shape ``(N,)``
    :return: a sampler of ``z_i ~ N(0, x_i)`` for :func:`monte_carlo_snr`
    """
    std = np.sqrt(_check_nonnegative(variances, "variances"))

    def sample(rng: np.random.Generator, n: int, n_params: int) -> np.ndarray:
        if n_params != len(std):
            raise ValueError(f"sampler has {len(std)} variances, the cost has {n_params} parameters")
        return std * rng.standard_normal((n, n_params))

    return sample


def shell_sampler(radius: float) -> Sampler:
    """
    :param radius: sampling radius ``r``
    :return: a sampler of ``z = r u``, ``u`` uniform on the unit sphere, for :func:`monte_carlo_snr`
    """
    radius = float(_check_positive(radius, "radius"))

    def sample(rng: np.random.Generator, n: int, n_params: int) -> np.ndarray:
        directions = rng.standard_normal((n, n_params))
        return radius * directions / np.linalg.norm(directions, axis=1, keepdims=True)

    return sample


def monte_carlo_snr(
    cost: Callable[[np.ndarray], np.ndarray],
    weights: Any,
    grad: Any,
    sampler: Sampler,
    n_samples: int = 200_000,
    baseline: float | None = None,
    noise_std: float = 0.0,
    n_perturbations: int = 1,
    antithetic: bool = False,
    seed: int = 0,
    batch_size: int = 65_536,
) -> SNREstimate:
    r"""
    Monte Carlo SNR of weight perturbation on any cost, exact beyond the linear regime.

    Each sample is one update (cost form, ``η = 1``)

    .. math:: \Delta w = -\frac{1}{n} \sum_{k=1}^{n} \big(J(w + z_k) + v_k - b\big)\, z_k,
        \quad z_k \sim \text{sampler}, \; v_k \sim N(0, \sigma_v^2)

    (antithetic: ``-(1/n) Σ_k (J(w + z_k) + v_k⁺ - J(w - z_k) - v_k⁻) z_k / 2``), scored against the true
    gradient by :func:`update_snr`'s ratio of means. Fully vectorised: ``cost`` receives a whole batch.

    :param cost: vectorised cost, ``(K, N)`` array of parameter vectors -> ``(K,)`` costs
    :param weights: the point ``w``, shape ``(N,)``
    :param grad: the true gradient ``∇J(w)``, shape ``(N,)``
    :param sampler: ``sampler(rng, n, n_params) -> (n, n_params)`` perturbations, e.g. :func:`gaussian_sampler`,
        :func:`shell_sampler`, :func:`anisotropic_gaussian_sampler`
    :param n_samples: number of updates
    :param baseline: ``b``; None for the exact value baseline ``b = J(w)`` (noise-free)
    :param noise_std: standard deviation ``σ_v`` of additive Gaussian noise on each evaluation of ``J(w + z)``
    :param n_perturbations: perturbations averaged per update ``n``
    :param antithetic: evaluate ``w ± z_k`` (the baseline cancels)
    :param seed: seed of the numpy generator (same seed, same result)
    :param batch_size: perturbations drawn per vectorised batch (bounds memory)
    :return: the estimate with its standard error
    """
    w = np.asarray(weights, dtype=np.float64)
    g = np.asarray(grad, dtype=np.float64)
    if w.ndim != 1 or w.shape[0] < 2 or g.shape != w.shape:
        raise ValueError(f"weights and grad must have the same shape (N,) with N >= 2, got {w.shape} and {g.shape}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 2:
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    n_perturbations = _check_n_perturbations(n_perturbations)
    noise_std = float(_check_nonnegative(noise_std, "noise_std"))
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    if not callable(sampler):
        raise ValueError(f"sampler must be a callable (rng, n, n_params) -> (n, n_params) array, got {sampler!r}")
    n_params = len(w)
    rng = np.random.default_rng(seed)
    b = float(np.asarray(cost(w[None, :]), dtype=np.float64).reshape(-1)[0]) if baseline is None else float(baseline)
    updates_per_batch = max(1, batch_size // n_perturbations)
    parallel_parts, perpendicular_parts = [], []
    for start in range(0, n_samples, updates_per_batch):
        n_updates = min(updates_per_batch, n_samples - start)
        z = np.asarray(sampler(rng, n_updates * n_perturbations, n_params), dtype=np.float64)
        if z.shape != (n_updates * n_perturbations, n_params):
            raise ValueError(f"sampler returned shape {z.shape}, expected ({n_updates * n_perturbations}, {n_params})")
        if antithetic:
            plus = cost(w + z) + noise_std * rng.standard_normal(len(z))
            minus = cost(w - z) + noise_std * rng.standard_normal(len(z))
            advantages = (plus - minus) / 2
        else:
            advantages = cost(w + z) + noise_std * rng.standard_normal(len(z)) - b
        terms = (-advantages[:, None] * z).reshape(n_updates, n_perturbations, n_params)
        parallel, perpendicular = _split_updates(terms.mean(axis=1), g)
        parallel_parts.append(parallel)
        perpendicular_parts.append(perpendicular)
    return ratio_of_means(np.concatenate(parallel_parts), np.concatenate(perpendicular_parts))


__all__ = [
    "SNREstimate",
    "anisotropic_gaussian_sampler",
    "anisotropic_moments",
    "anisotropic_snr",
    "gaussian_sampler",
    "gaussian_snr",
    "jackknife_stderr",
    "monte_carlo_snr",
    "noise_ratio",
    "noisy_gaussian_snr",
    "pairwise_snr",
    "pairwise_statistics",
    "probe_gradient",
    "random_walk_snr",
    "ratio_of_means",
    "shell_moments",
    "shell_sampler",
    "shell_snr",
    "update_snr",
]
