r"""Perturbation distributions for weight perturbation, in the ask-tell style of evosax and pycma.

A distribution draws the perturbations ``z`` that weight perturbation adds to the policy's
parameter vector ``w``; after every update it is told what happened (:meth:`update`), which is
where an adaptive distribution such as the SNR-reshaped Gaussian learns. The algorithm talks to a
distribution only through :class:`PerturbationDistribution`.

Every distribution here has zero mean and a known second moment ``Σ = E[z zᵀ]``, so the expected
weight-perturbation update in the linear regime is ``E[Δw] = η Σ ∇R`` (paper Eq. 1 in expectation):

- :class:`GaussianPerturbation`: ``z ~ N(0, σ² I)``, ``Σ = σ² I``.
- :class:`ShellPerturbation`: ``z = r u`` with ``u`` uniform on the unit sphere, ``Σ = (r² / N) I``.
- :class:`ReshapedGaussianPerturbation`: ``z_i ~ N(0, x_i)`` with SNR-optimal ``x``, ``Σ = diag(x)``.

Each also knows the closed-form SNR of its updates (:meth:`PerturbationDistribution.theoretical_snr_moments`,
from :mod:`sb3_wp.snr`), which :class:`sb3_wp.callbacks.SNRCallback` logs beside the measured one.
"""

from __future__ import annotations

import copy
import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th

from sb3_wp import snr
from sb3_wp.reshaping import SOLVERS as RESHAPING_SOLVERS
from sb3_wp.reshaping import optimal_variances, temper_variances
from sb3_wp.rng import NoiseTable

Schedule = Callable[[float], float]

#: Rows of a noise table the generic :meth:`PerturbationDistribution.weighted_sum` transforms at a time.
WEIGHTED_SUM_ROWS = 64

#: What :class:`ReshapedGaussianPerturbation` averages into its gradient estimate: the updates ``Δw``
#: (the paper's momentum) or the whitened updates ``Σ⁻¹ Δw``.
RESHAPING_ESTIMATORS = ("momentum", "whitened")

#: The distributions' default standard deviation per parameter, sb3-contrib ARS's ``delta_std``:
#: ``WeightPerturbation``'s default noise (its docstring gives the measurements behind it).
DEFAULT_SIGMA = 0.05


def check_positive(value: Any, name: str) -> float:
    """
    Validate a positive, finite number.

    :param value: the value given by the user
    :param name: the parameter's name, for the error message
    :return: the value as a float
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def as_schedule(value: float | Schedule, name: str) -> Schedule:
    """
    Turn a positive constant or a schedule (a function of ``progress_remaining``, 1 → 0) into a schedule.

    A constant is validated at once; a schedule's values are validated when it is called.

    :param value: a positive finite float, or a callable ``progress_remaining -> value``
    :param name: the parameter's name, for error messages
    :return: a callable returning a validated positive float
    """
    if callable(value):
        schedule = value

        def checked(progress_remaining: float) -> float:
            return check_positive(schedule(progress_remaining), f"{name}({progress_remaining:.3f})")

        checked(1.0)
        return checked
    constant = check_positive(value, name)
    return lambda _: constant


def expected_gaussian_norm(n_params: int, sigma: float) -> float:
    r"""
    Expected length of an isotropic Gaussian sample, the shell radius that matches it (paper Fig. 3).

    .. math:: E|z| = \sigma \sqrt{2}\, \Gamma((N + 1)/2) / \Gamma(N/2), \quad z \sim N(0, \sigma^2 I_N)

    :param n_params: dimension ``N``
    :param sigma: standard deviation per coordinate
    :return: ``E|z|``
    """
    return sigma * math.sqrt(2.0) * math.exp(math.lgamma((n_params + 1) / 2) - math.lgamma(n_params / 2))


class PerturbationDistribution(ABC):
    """
    A zero-mean distribution of parameter perturbations.

    Life cycle, driven by :class:`sb3_wp.WeightPerturbation`: :meth:`setup` once the policy's size is
    known; before each update :meth:`set_progress_remaining` then :meth:`sample`; after each update
    :meth:`update` with what the update saw. Its state travels with a saved model through
    :meth:`state_dict` / :meth:`load_state_dict`.
    """

    def __init__(self) -> None:
        self.n_params: int | None = None
        self.progress_remaining = 1.0

    def setup(self, n_params: int) -> None:
        """
        Bind the distribution to a parameter vector of length ``n_params``.

        :param n_params: number of policy parameters ``N``
        """
        if isinstance(n_params, bool) or not isinstance(n_params, int) or n_params < 1:
            raise ValueError(f"n_params must be a positive integer, got {n_params!r}")
        self.n_params = n_params

    def snapshot(self) -> PerturbationDistribution:
        """
        The distribution as it is now, for perturbations rebuilt after its later updates: a copy whose tensors are
        cloned and whose other attributes are shared (:meth:`update` and the setters replace them, never change
        them in place).

        :return: the copy
        """
        copied = copy.copy(self)
        for name, value in vars(self).items():
            if isinstance(value, th.Tensor):
                setattr(copied, name, value.clone())
        return copied

    def set_progress_remaining(self, progress_remaining: float) -> None:
        """
        :param progress_remaining: training progress, from 1 (start) to 0 (end), for schedules
        """
        self.progress_remaining = progress_remaining

    def sample(self, n: int, generator: th.Generator) -> th.Tensor:
        """
        Draw perturbations: :meth:`transform` of standard-normal rows drawn from ``generator``.

        :param n: number of perturbations
        :param generator: the only source of randomness (CPU), so that runs are reproducible
        :return: float64 tensor of shape ``(n, n_params)``
        """
        return self.transform(th.randn(n, self._require_setup(), generator=generator, dtype=th.float64))

    def transform(self, noise: th.Tensor) -> th.Tensor:
        """
        The perturbations that rows of standard-normal noise stand for, row by row: the one map from noise to
        perturbations, whether the noise is drawn (:meth:`sample`) or read from a
        :class:`~sb3_wp.rng.NoiseTable` by seed (the Ray evaluator's candidates).

        :param noise: standard-normal rows, float64 tensor of shape ``(n, n_params)``
        :return: the perturbations, float64 tensor of shape ``(n, n_params)``
        """
        raise NotImplementedError(
            f"{type(self).__name__} does not implement transform(noise), which seed-based candidates (the Ray "
            "evaluator's) need: implement it, or evaluate candidates locally"
        )

    def weighted_sum(self, coefficients: np.ndarray, table: NoiseTable, offsets: np.ndarray) -> th.Tensor:
        """
        ``Σ_k c_k transform(row_k)`` over rows of a noise table, without holding all the rows at once.

        :param coefficients: ``c``, shape ``(len(offsets),)``
        :param table: the noise table
        :param offsets: the rows' offsets into it (:meth:`~sb3_wp.rng.NoiseTable.offsets`)
        :return: float64 tensor of shape ``(n_params,)``
        """
        n_params = self._require_setup()
        total = th.zeros(n_params, dtype=th.float64)
        for start in range(0, len(offsets), WEIGHTED_SUM_ROWS):
            rows = slice(start, start + WEIGHTED_SUM_ROWS)
            total += th.as_tensor(coefficients[rows], dtype=th.float64) @ self.transform(
                table.rows(offsets[rows], n_params)
            )
        return total

    @abstractmethod
    def variances(self) -> th.Tensor:
        """
        :return: ``E[z_i²]`` per parameter, float64 tensor of shape ``(n_params,)``
        """

    def covariance(self) -> th.Tensor:
        """
        :return: the second moment ``Σ = E[z zᵀ]`` (diagonal for every distribution here), ``(n_params, n_params)``
        """
        return th.diag(self.variances())

    @property
    @abstractmethod
    def noise_scale(self) -> float:
        """The distribution's scale (σ or radius) at the current progress, logged as ``train/noise_scale``."""

    def theory_state(self) -> np.ndarray:
        """
        What the closed-form SNR of the next sample depends on, to record before each update (an
        adaptive distribution changes in :meth:`update`).

        :return: the variances per parameter, float64 array of shape ``(n_params,)``
        """
        return self.variances().numpy()

    def state_variances(self, states: np.ndarray) -> np.ndarray:
        """
        :param states: recorded :meth:`theory_state` values, shape ``(..., len(state))``
        :return: their variances ``E[z_i²]``, of the same shape (an isotropic state keeps its length)
        """
        return states

    def theoretical_snr_moments(
        self, states: np.ndarray, grads: np.ndarray, noise_vars: np.ndarray, n_perturbations: int = 1
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """
        Linear-regime expected squared parallel and perpendicular norms of updates drawn from the
        recorded states (:mod:`sb3_wp.snr`), the closed form a measured SNR is compared with.

        :param states: one :meth:`theory_state` per update, shape ``(M, len(state))``
        :param grads: the reward gradient at each update, shape ``(M, n_params)``
        :param noise_vars: the noise term ``s²`` of each update's returns, shape ``(M,)``
        :param n_perturbations: perturbations averaged per update ``n`` (1: the single-perturbation SNR)
        :return: ``(E|Δw_∥|², E|Δw_⊥|²)``, each of shape ``(M,)``; None where no closed form is known
        """
        return None

    def update(  # noqa: B027  (a hook, deliberately a no-op: stateless distributions need not override it)
        self,
        update: th.Tensor,
        perturbations: th.Tensor,
        returns: th.Tensor,
        baseline: float,
    ) -> None:
        """
        Called after every weight-perturbation update; stateless distributions ignore it.

        :param update: the update ``Δw`` just applied, shape ``(n_params,)``
        :param perturbations: the perturbations behind it, shape ``(n_candidates, n_params)``: a tensor, or for
            seed-based candidates a :class:`~sb3_wp.evaluation.base.KeptPerturbations`, whose ``numpy()`` rebuilds them
        :param returns: the candidates' returns, shape ``(n_candidates,)``
        :param baseline: the baseline subtracted from the returns
        """

    def state_dict(self) -> dict[str, Any]:
        """:return: the state to restore with :meth:`load_state_dict` (tensors and numbers only)"""
        return {"progress_remaining": self.progress_remaining}

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True) -> None:
        """
        :param state_dict: a dict returned by :meth:`state_dict`
        :param strict: raise if keys are missing or unexpected
        """
        expected = set(self.state_dict())
        if strict and set(state_dict) != expected:
            raise ValueError(f"{type(self).__name__} state keys {sorted(state_dict)} != expected {sorted(expected)}")
        self._load_state(state_dict)

    def _load_state(self, state_dict: dict[str, Any]) -> None:
        self.progress_remaining = float(state_dict.get("progress_remaining", 1.0))

    def _require_setup(self) -> int:
        if self.n_params is None:
            raise RuntimeError(f"{type(self).__name__}.setup(n_params) must be called before sampling")
        return self.n_params

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise_scale={self.noise_scale:.4g}, n_params={self.n_params})"


class GaussianPerturbation(PerturbationDistribution):
    """
    Isotropic Gaussian perturbations ``z ~ N(0, σ² I)``, the paper's default sampling.

    :param sigma: standard deviation per parameter, a positive float or a schedule of
        ``progress_remaining``
    """

    def __init__(self, sigma: float | Schedule = DEFAULT_SIGMA) -> None:
        super().__init__()
        self.sigma_schedule = as_schedule(sigma, "sigma")

    @property
    def sigma(self) -> float:
        return self.sigma_schedule(self.progress_remaining)

    @property
    def noise_scale(self) -> float:
        return self.sigma

    def transform(self, noise: th.Tensor) -> th.Tensor:
        return self.sigma * noise

    def weighted_sum(self, coefficients: np.ndarray, table: NoiseTable, offsets: np.ndarray) -> th.Tensor:
        return self.sigma * table.weighted_sum(coefficients, offsets, self._require_setup())

    def variances(self) -> th.Tensor:
        return th.full((self._require_setup(),), self.sigma**2, dtype=th.float64)

    def theoretical_snr_moments(
        self, states: np.ndarray, grads: np.ndarray, noise_vars: np.ndarray, n_perturbations: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # Eq. 14 for equal variances, Eq. 16 for the reshaped ones.
        return snr.anisotropic_moments(states, grads, noise_vars, n_perturbations)


class ShellPerturbation(PerturbationDistribution):
    """
    Perturbations of fixed length: ``z = r u`` with ``u`` uniform on the unit sphere (paper §5, Fig. 3).

    :param radius: sampling radius ``r``, a positive float or a schedule of ``progress_remaining``;
        by default the expected length ``E|z|`` of a Gaussian with standard deviation ``sigma``
        (the paper's matching in Fig. 3)
    :param sigma: standard deviation of the matched Gaussian, used only when ``radius`` is None
    """

    def __init__(self, radius: float | Schedule | None = None, sigma: float | Schedule = DEFAULT_SIGMA) -> None:
        super().__init__()
        self.radius_schedule = None if radius is None else as_schedule(radius, "radius")
        self.sigma_schedule = as_schedule(sigma, "sigma")

    @property
    def radius(self) -> float:
        if self.radius_schedule is not None:
            return self.radius_schedule(self.progress_remaining)
        return expected_gaussian_norm(self._require_setup(), self.sigma_schedule(self.progress_remaining))

    @property
    def noise_scale(self) -> float:
        return self.radius

    def transform(self, noise: th.Tensor) -> th.Tensor:
        return self.radius * noise / noise.norm(dim=1, keepdim=True)

    def weighted_sum(self, coefficients: np.ndarray, table: NoiseTable, offsets: np.ndarray) -> th.Tensor:
        return self.radius * table.weighted_sum(coefficients, offsets, self._require_setup(), unit_rows=True)

    def variances(self) -> th.Tensor:
        n_params = self._require_setup()
        return th.full((n_params,), self.radius**2 / n_params, dtype=th.float64)

    def theory_state(self) -> np.ndarray:
        """:return: the radius, shape ``(1,)`` (the shell's closed form is in ``r``, as it was sampled)"""
        return np.array([self.radius])

    def state_variances(self, states: np.ndarray) -> np.ndarray:
        return states**2 / self._require_setup()

    def theoretical_snr_moments(
        self, states: np.ndarray, grads: np.ndarray, noise_vars: np.ndarray, n_perturbations: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        grad_norms = np.linalg.norm(grads, axis=1)
        return snr.shell_moments(self._require_setup(), states[:, 0], grad_norms, noise_vars, n_perturbations)


NOISE_REGISTRY: dict[str, type[PerturbationDistribution]] = {
    "gaussian": GaussianPerturbation,
    "shell": ShellPerturbation,
}


def make_distribution(
    noise: str | PerturbationDistribution, noise_kwargs: dict[str, Any] | None = None
) -> PerturbationDistribution:
    """
    Build a distribution from its registry name, or pass an instance through.

    :param noise: a name in :data:`NOISE_REGISTRY` or a :class:`PerturbationDistribution`
    :param noise_kwargs: keyword arguments for the named distribution's constructor
    :return: the distribution
    """
    if isinstance(noise, PerturbationDistribution):
        if noise_kwargs:
            raise ValueError("noise_kwargs must be empty when noise is a PerturbationDistribution instance")
        return noise
    if not isinstance(noise, str) or noise not in NOISE_REGISTRY:
        raise ValueError(
            f"noise must be one of {sorted(NOISE_REGISTRY)} or a PerturbationDistribution instance, got {noise!r}"
        )
    distribution_class = NOISE_REGISTRY[noise]
    kwargs = dict(noise_kwargs or {})
    accepted = _constructor_parameters(distribution_class)
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise ValueError(f"noise_kwargs {unknown} not accepted by noise={noise!r}; accepted: {sorted(accepted)}")
    return distribution_class(**kwargs)


def _constructor_parameters(cls: type) -> set[str]:
    return {name for name in inspect.signature(cls.__init__).parameters if name != "self"}


__all__ = [
    "NOISE_REGISTRY",
    "GaussianPerturbation",
    "PerturbationDistribution",
    "ReshapedGaussianPerturbation",
    "ShellPerturbation",
    "expected_gaussian_norm",
    "make_distribution",
]


class ReshapedGaussianPerturbation(GaussianPerturbation):
    r"""
    Anisotropic Gaussian ``z_i ~ N(0, x_i)`` whose variances maximise the SNR at a gradient estimate (paper §5.1).

    Before each update the variances ``x`` maximise Eq. 16 at the estimate ``ĝ`` under the trace of the
    isotropic Gaussian it replaces, ``Σ x_i = N σ₀²``, and a floor ``x_i ≥ x_min = min_variance_ratio · σ₀²``
    (:func:`sb3_wp.reshaping.optimal_variances`). The estimate is an exponential average of what the
    updates tell about the gradient,

    .. math:: \hat g \leftarrow \beta\, \hat g + (1 - \beta)\, v, \qquad
        v = \Delta w \ (\text{estimator} = \text{"momentum"}) \quad\text{or}\quad
        v = \Sigma^{-1} \Delta w \ (\text{"whitened"}),

    or a fixed vector given by the user. ``"momentum"`` is the paper's: since ``E[Δw] = η Σ ∇R``, it
    points at ``Σ ∇R``, so the variances it chooses feed back into the next estimate. ``"whitened"``
    divides each update by the covariance it was drawn with, an unbiased (noisier) estimate of ``η ∇R``
    whatever the shape (docs/RESULTS.md, "When reshaping helps", measures both).

    ``tempering`` ``α`` flattens the optimum: the variances are ``∝ x*^α``, rescaled to the trace, so
    ``α = 0`` is the isotropic Gaussian and ``α = 1`` the SNR optimum (the floor still holds, since
    the mean of ``x*^α`` is at most 1 by Jensen's inequality).

    The defaults are the paper's, the definition of the reshaped Gaussian. Which estimator, tempering and
    floor to choose, and what reshaping gains against the isotropic Gaussian on the bowl and on the tasks:
    docs/RESULTS.md, "When reshaping helps".

    The first ``start_after`` updates sample isotropically while the average settles; update
    ``start_after + 1`` is the first reshaped one (the paper's reshaping "began on the eighth trial",
    which is ``start_after=7``). Since ``E[Δw] = η Σ ∇R`` with ``Σ = diag(x)``, the update follows the
    natural gradient of the sampling distribution.

    Because Eq. 16 is scale-free, the state keeps the relative variances ``x / σ₀²`` (mean 1): a
    ``sigma`` schedule rescales them without a new solve. The state dict carries the settings too
    (as a torch optimiser's does), so a loaded distribution continues exactly.

    :param sigma: the isotropic standard deviation ``σ₀`` that fixes the trace, a positive float or a
        schedule of ``progress_remaining``
    :param momentum: weight ``β`` of the past in the gradient estimate, in [0, 1)
    :param start_after: number of isotropic updates before reshaping starts
    :param min_variance_ratio: the floor ``x_min / σ₀²``, in (0, 1]
    :param solver: ``"structured"`` (exact and fast at any ``N``) or ``"slsqp"`` (the paper's SQP, whose
        cost grows roughly as ``N³``; see :func:`sb3_wp.reshaping.optimal_variances`)
    :param gradient_estimate: a fixed gradient estimate (shape ``(N,)``) used instead of the momentum average
    :param estimator: what the average is taken of: ``"momentum"`` (the updates ``Δw``, the paper's) or
        ``"whitened"`` (``Σ⁻¹ Δw``)
    :param tempering: the exponent ``α`` in [0, 1] of the variances ``∝ x*^α`` (1: the SNR optimum)
    """

    def __init__(
        self,
        sigma: float | Schedule = DEFAULT_SIGMA,
        momentum: float = 0.9,
        start_after: int = 8,
        min_variance_ratio: float = 0.05,
        solver: str = "structured",
        gradient_estimate: Any = None,
        estimator: str = "momentum",
        tempering: float = 1.0,
    ) -> None:
        super().__init__(sigma)
        if isinstance(start_after, bool) or not isinstance(start_after, int) or start_after < 0:
            raise ValueError(f"start_after must be an integer >= 0, got {start_after!r}")
        if solver not in RESHAPING_SOLVERS:
            raise ValueError(f"solver must be one of {list(RESHAPING_SOLVERS)}, got {solver!r}")
        self._set_settings(momentum, min_variance_ratio, estimator, tempering)
        self.start_after = start_after
        self.solver = solver
        self._initial_estimate = None if gradient_estimate is None else th.as_tensor(gradient_estimate)
        self.gradient_estimate = th.empty(0, dtype=th.float64)
        self.momentum_estimate = th.empty(0, dtype=th.float64)
        self.relative_variances = th.empty(0, dtype=th.float64)
        self.n_updates = 0

    def _set_settings(self, momentum: float, min_variance_ratio: float, estimator: str, tempering: float) -> None:
        """Validate and set the knobs that shape the variances (from the constructor or a state dict)."""
        if isinstance(momentum, bool) or not isinstance(momentum, (int, float)) or not 0 <= momentum < 1:
            raise ValueError(f"momentum must be a number in [0, 1), got {momentum!r}")
        ratio = min_variance_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not 0 < ratio <= 1:
            raise ValueError(f"min_variance_ratio must be a number in (0, 1], got {ratio!r}")
        if estimator not in RESHAPING_ESTIMATORS:
            raise ValueError(f"estimator must be one of {list(RESHAPING_ESTIMATORS)}, got {estimator!r}")
        if isinstance(tempering, bool) or not isinstance(tempering, (int, float)) or not 0 <= tempering <= 1:
            raise ValueError(f"tempering must be a number in [0, 1], got {tempering!r}")
        self.momentum = float(momentum)
        self.min_variance_ratio = float(ratio)
        self.estimator = estimator
        self.tempering = float(tempering)

    def setup(self, n_params: int) -> None:
        super().setup(n_params)
        self.momentum_estimate = th.zeros(n_params, dtype=th.float64)
        self.relative_variances = th.ones(n_params, dtype=th.float64)
        self.n_updates = 0
        self.set_gradient_estimate(self._initial_estimate)
        if self.reshaping:
            self._reshape()

    def set_gradient_estimate(self, estimate: Any) -> None:
        """
        Fix the gradient estimate the variances are optimised for, or go back to the momentum average.

        The variances change at the next reshaping (the next update after ``start_after``).

        :param estimate: a finite vector of shape ``(n_params,)``, or None for the momentum average
        """
        n_params = self._require_setup()
        if estimate is None:
            self.gradient_estimate = th.empty(0, dtype=th.float64)
            return
        estimate = th.as_tensor(estimate, dtype=th.float64).detach().cpu().clone()
        if estimate.shape != (n_params,) or not th.isfinite(estimate).all():
            raise ValueError(f"gradient_estimate must be a finite vector of shape ({n_params},), got {estimate}")
        self.gradient_estimate = estimate

    @property
    def reshaping(self) -> bool:
        """Whether the next sample is reshaped (``start_after`` updates have been made)."""
        return self.n_updates >= self.start_after

    def transform(self, noise: th.Tensor) -> th.Tensor:
        self._require_setup()
        return self.sigma * self.relative_variances.sqrt() * noise

    def weighted_sum(self, coefficients: np.ndarray, table: NoiseTable, offsets: np.ndarray) -> th.Tensor:
        n_params = self._require_setup()
        return self.sigma * self.relative_variances.sqrt() * table.weighted_sum(coefficients, offsets, n_params)

    def variances(self) -> th.Tensor:
        self._require_setup()
        return self.sigma**2 * self.relative_variances

    def update(self, update: th.Tensor, perturbations: th.Tensor, returns: th.Tensor, baseline: float) -> None:
        self._require_setup()
        step = update.detach().to(device="cpu", dtype=th.float64)
        if self.estimator == "whitened":
            # The variances the update was drawn with: the reshaping below has not happened yet.
            step = step / self.variances()
        self.momentum_estimate = self.momentum * self.momentum_estimate + (1 - self.momentum) * step
        self.n_updates += 1
        if self.reshaping:
            self._reshape()

    def _reshape(self) -> None:
        estimate = self.gradient_estimate if len(self.gradient_estimate) else self.momentum_estimate
        n_params = self._require_setup()
        # Eq. 16 is scale-free: solving with trace N and floor min_variance_ratio gives x / σ₀² directly.
        trace = float(n_params)
        relative = optimal_variances(estimate.numpy(), trace, self.min_variance_ratio, solver=self.solver)
        self.relative_variances = th.as_tensor(temper_variances(relative, self.tempering, trace), dtype=th.float64)

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "momentum_estimate": self.momentum_estimate.clone(),
            "relative_variances": self.relative_variances.clone(),
            "gradient_estimate": self.gradient_estimate.clone(),
            "n_updates": self.n_updates,
            "momentum": self.momentum,
            "min_variance_ratio": self.min_variance_ratio,
            "estimator": self.estimator,
            "tempering": self.tempering,
        }

    def _load_state(self, state_dict: dict[str, Any]) -> None:
        super()._load_state(state_dict)
        self._set_settings(
            state_dict["momentum"], state_dict["min_variance_ratio"], state_dict["estimator"], state_dict["tempering"]
        )
        self.momentum_estimate = state_dict["momentum_estimate"].to(th.float64).clone()
        self.relative_variances = state_dict["relative_variances"].to(th.float64).clone()
        self.gradient_estimate = state_dict["gradient_estimate"].to(th.float64).clone()
        self.n_updates = int(state_dict["n_updates"])


NOISE_REGISTRY["reshaped"] = ReshapedGaussianPerturbation
