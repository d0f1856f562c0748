r"""SNR of the training updates, measured live and logged next to its closed form (paper Eqs. 4–16)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from sb3_wp import snr
from sb3_wp.distributions import GaussianPerturbation, ReshapedGaussianPerturbation, ShellPerturbation
from sb3_wp.policies import LinearPolicy

GRADIENT_SOURCES = ("auto", "exact", "pairwise", "probe")

#: ``gradient="auto"`` without an exact gradient probes up to this many parameters (a probe costs
#: ``4N + 8`` rollouts) and uses the pairwise statistic above (whose noise shrinks as ``N`` grows).
PROBE_MAX_PARAMS = 50

# Probe rollouts are seeded this far from the training seeds, so that their evaluation noise is
# independent of the update they score (the algorithm seeds update k with seed + k * n_envs).
PROBE_SEED_OFFSET = 1_000_003_471


class SNRCallback(BaseCallback):
    r"""
    Measures the signal-to-noise ratio of weight-perturbation updates and logs it beside its theory.

    For every scored update at weights ``w`` with reward gradient ``g = ∇R(w)`` it splits two kinds of
    vectors into their parts along and across ``g``: the update as applied, ``Δw / η`` (averaging the
    ``n`` perturbations), and each single-perturbation term ``(R_k - b) z_k`` (the paper's SNR). Over a
    running window of the last ``window`` scored updates it logs ratios of means (never means of
    ratios), every ``log_freq`` scored updates (the first value after ``min(log_freq, window)`` of
    them, a partial window at the end of training if updates were scored since the last value):

    - ``snr/measured``, ``snr/theory``: the SNR of the updates as applied, beside its closed form for
      ``n`` averaged perturbations (``(n + 2)/(N - 1)`` for the noise-free isotropic Gaussian);
    - ``snr/measured_single``, ``snr/theory_single``: the single-perturbation SNR (paper Eqs. 4-5),
      beside Eq. 11 / Eq. 14 (isotropic Gaussian), the shell formula, or Eq. 16 (reshaped variances);
    - ``snr/window`` (the number of scored updates behind the value: fewer than ``window`` early in
      training and at its end), ``snr/n_params``; ``snr/measured_stderr`` and ``snr/measured_single_stderr``
      (exact and probe paths: delta-method standard errors, the latter treating the pooled terms as
      independent, although they share the update's baseline; pairwise path: jackknife over the
      window's updates), ``snr/cos_update_grad`` (mean cosine between update and
      ``g``), ``snr/phi`` (``s² / (σ² |g|²)`` with ``σ²`` the mean variance; exact path only),
      ``snr/probe_steps`` (env steps spent on probes so far; probe path only).

    The theory is the window's ratio of summed expected squared norms (:func:`sb3_wp.snr.anisotropic_moments`,
    :func:`sb3_wp.snr.shell_moments`), the exact counterpart of the measured ratio of means when ``|g|``
    or the noise change within the window. It is linear-regime theory; a measured value off it by more
    than its standard error shows curvature (``σ`` too large for the local quadratic) or unmodelled noise.

    **Gradient, exact path** (the default where it exists). On an env with an exact ``gradient(w)`` of
    its cost (``QuadraticBowl``), trained with a bias-free :class:`~sb3_wp.policies.LinearPolicy` (whose
    parameter vector is the bowl's ``w``) and unnormalised rewards, ``g = -gradient(w)`` (the reward is
    ``-J``). The env's ``noise_std`` and ``cost(w)`` give the noise term of the theory: ``s² = 2σ_v²``
    with the value baseline (candidate and baseline rollouts are both noisy), ``(R(w) - b)² + σ_v²``
    otherwise, and ``σ_v²/2`` per antithetic pair.

    Without an exact gradient the noise is unknown and the theory is the noise-free closed form (an
    upper bound for a noisy env). Two estimators then stand in for ``g``. ``"auto"`` takes the probe up
    to :data:`PROBE_MAX_PARAMS` parameters if the probe budget of the planned run (``learn``'s
    ``total_timesteps``) buys at least ``min(log_freq, window)`` probes, so that a value can be logged,
    and the pairwise statistic otherwise (the probe when ``n_perturbations < 3`` or ``eval_freq`` is given).

    **Gradient, pairwise path** (no extra rollouts). The ``n`` terms of one update are independent
    given ``w`` and ``E[t] = Σ g`` (linear regime; exact on a quadratic for Gaussian perturbations), so the
    whitened terms ``u_i = Σ⁻¹ t_i`` are unbiased gradient estimates independent of every other term.
    U-statistics over distinct indices then estimate without bias ``E[(gᵀt)²]`` (mean of
    ``(u_iᵀt_k)(u_jᵀt_k)``), ``|g|²`` (mean of ``u_iᵀu_j``), ``|m|²`` (mean of ``t_iᵀt_j``) and ``E|t|²``
    (leave-one-out scoring of each term against the others). The single-perturbation SNR is the
    window's ``Σ E[(gᵀt)²] / Σ |g|²`` against the rest of ``E|t|²``; the update-level SNR follows from
    the averaging identity of :mod:`sb3_wp.snr` with ``(ĝᵀm)² = |m|²``. *Bias*: ``g`` is the Gaussian-
    smoothed gradient (what WP follows), the ratio of pooled estimates is consistent, not unbiased, and
    ``(ĝᵀm)² = |m|²`` is exact only for isotropic noise (it overstates the reshaped update-level SNR).
    Antithetic pairs count as one term. Its variance is large at small ``N`` (the perpendicular part
    is then a small difference of large numbers); it shrinks as ``N`` grows. *Cost*: ``O(n² N)`` per
    update, no rollouts. Needs ``n_perturbations >= 3``.

    **Gradient, probe path.** The callback buys an estimate: after an update, at the new weights ``w``,
    it runs ``n_probe`` extra rollouts in antithetic pairs ``w ± δ_j``, ``δ_j ~ N(0, σ_p² I)`` (``σ_p²``
    the distribution's mean variance), and fits the central differences ``(R(w+δ_j) - R(w-δ_j))/2``
    ``≈ δ_jᵀ g`` by least squares, with covariance ``C = σ̂² (DᵀD)⁻¹`` from the residuals. The next update, taken
    at that same ``w`` from independent rollouts, is scored against it with debiased quadratic forms,
    ``(gᵀt)² ≈ (ĝᵀt)² - tᵀCt`` and ``|g|² ≈ |ĝ|² - tr C`` (each unbiased because ``ĝ`` is independent of
    ``t``). *Bias*: central differences cancel even-order terms, so on a quadratic the fit is exact up
    to noise; on other returns third-order terms bias ``ĝ`` by ``O(σ_p²)``, and the ratio of the two
    unbiased forms has an ``O(1/m)`` bias for ``m`` probe pairs. *Cost*: ``n_probe`` rollouts per scored
    update (default ``4N + 8``); with ``eval_freq=None`` probes run only while their env steps stay
    below ``probe_budget`` of the training steps, except that until the first value is logged they may
    spend that fraction of the whole planned run at once: the overhead is at most ``probe_budget``
    times the larger of the steps trained and the steps planned. The
    probes count in ``num_timesteps`` and draw from the callback's own generator: they do not change
    which perturbations the training draws.

    :param window: number of scored updates in the running window behind each logged value
    :param log_freq: log a value every this many scored updates
    :param gradient: ``"auto"`` (exact where available, else an estimator), ``"exact"``, ``"pairwise"`` or ``"probe"``
    :param eval_freq: probe path: probe every ``eval_freq`` updates; None to follow ``probe_budget``
    :param n_probe: probe path: probe rollouts per probe (even, ``> 2N``); None for ``4N + 8``
    :param probe_budget: probe path with ``eval_freq=None``: probe env steps as a fraction of training steps
    :param seed: seed of the probe perturbations; None derives it from the model's seed
    :param verbose: verbosity level: 0 no output, 1 the logged values at each window
    """

    def __init__(
        self,
        window: int = 50,
        log_freq: int = 5,
        gradient: str = "auto",
        eval_freq: int | None = None,
        n_probe: int | None = None,
        probe_budget: float = 0.05,
        seed: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        _check_int(window, "window", minimum=1)
        _check_int(log_freq, "log_freq", minimum=1)
        if gradient not in GRADIENT_SOURCES:
            raise ValueError(f"gradient must be one of {list(GRADIENT_SOURCES)}, got {gradient!r}")
        if eval_freq is not None:
            _check_int(eval_freq, "eval_freq", minimum=1)
        if n_probe is not None:
            _check_int(n_probe, "n_probe", minimum=2)
            if n_probe % 2:
                raise ValueError(f"n_probe must be even (antithetic pairs), got {n_probe}")
        if isinstance(probe_budget, bool) or not isinstance(probe_budget, (int, float)) or not 0 < probe_budget <= 1:
            raise ValueError(f"probe_budget must be a number in (0, 1], got {probe_budget!r}")
        if seed is not None:
            _check_int(seed, "seed", minimum=0)
        self.window = window
        self.log_freq = log_freq
        self.gradient = gradient
        self.eval_freq = eval_freq
        self.n_probe = n_probe
        self.probe_budget = float(probe_budget)
        self.seed = seed
        #: every logged value set, as a dict of the logged values (consecutive windows overlap)
        self.history: list[dict[str, float]] = []
        #: the gradient source in use: ``"exact"``, ``"pairwise"`` or ``"probe"`` (None until it is chosen)
        self.source: str | None = None
        self.probe_steps = 0
        self._noise_var = 0.0
        self._scale = np.zeros(0)
        self._probe: tuple[th.Tensor, np.ndarray, np.ndarray] | None = None
        self._planned_steps = 0
        self._generator = th.Generator()
        self._window: deque[ScoredUpdate] = deque(maxlen=window)
        self._unlogged = 0

    def _init_callback(self) -> None:
        self.n_params = int(self.model.policy.n_params)
        if self.n_params < 2:
            raise ValueError(f"SNRCallback needs a policy with at least 2 parameters, got {self.n_params}")
        available = self._exact_gradient_available()
        if self.gradient == "exact" and not available:
            raise ValueError(
                "gradient='exact' needs an env with gradient(w) (e.g. sb3_wp/QuadraticBowl-v0), a LinearPolicy "
                "without bias on its constant observation, and no reward normalisation"
            )
        n_units = self.model.n_perturbations
        if self.gradient == "pairwise" and n_units < 3:
            raise ValueError(f"gradient='pairwise' needs n_perturbations >= 3, the model has {n_units}")
        if self.gradient != "auto":
            self.source = self.gradient
        elif available:
            self.source = "exact"
        elif n_units < 3 or self.eval_freq is not None:
            self.source = "probe"
        elif self.n_params > PROBE_MAX_PARAMS:
            self.source = "pairwise"
        else:
            # Chosen after the first update, once the cost of a probe rollout is known.
            self.source = None
        if self.source == "exact":
            env = self.training_env
            self._noise_var = (
                float(env.get_attr("noise_std", indices=[0])[0]) ** 2 if env.has_attr("noise_std") else 0.0
            )
        elif self.source in ("probe", None):
            if self.n_probe is None:
                self.n_probe = 4 * self.n_params + 8
            elif self.n_probe <= 2 * self.n_params:
                raise ValueError(f"n_probe must exceed 2 * n_params = {2 * self.n_params}, got {self.n_probe}")
            model_seed = getattr(self.model, "seed", None)
            seed = self.seed if self.seed is not None else (0 if model_seed is None else model_seed) + PROBE_SEED_OFFSET
            self._generator.manual_seed(seed)

    def _on_training_start(self) -> None:
        self._planned_steps = int(self.locals["total_timesteps"]) - self.model._num_timesteps_at_start

    @property
    def exact(self) -> bool:
        """Whether the exact gradient of the env is used."""
        return self.source == "exact"

    def _exact_gradient_available(self) -> bool:
        env = self.training_env
        policy = self.model.policy
        normalizer = unwrap_vec_normalize(env)
        if normalizer is not None and normalizer.norm_reward:
            return False
        if not (isinstance(policy, LinearPolicy) and not policy.bias and policy.obs_dim == 1):
            return False
        if not (env.has_attr("gradient") and env.has_attr("cost")):
            return False
        return int(np.prod(env.action_space.shape)) == policy.n_params

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        # Read before the update: an adaptive distribution changes its variances in its own update().
        distribution = self.model.distribution
        if isinstance(distribution, ShellPerturbation):
            self._scale = np.array([distribution.radius])
        else:
            self._scale = distribution.variances().numpy()

    def _on_rollout_end(self) -> None:
        weights = self.locals["weights"]
        perturbations = self.locals["perturbations"].numpy()
        advantages = np.asarray(self.locals["advantages"], dtype=np.float64)
        update = self.locals["update"].numpy() / self.locals["learning_rate"]
        terms = advantages[:, None] * perturbations

        if self.source is None:
            affordable = self.probe_budget * self._planned_steps // self._probe_cost()
            self.source = "probe" if affordable >= self._first_window else "pairwise"
        scored: ScoredUpdate | None = None
        if self.source == "exact":
            w = weights.numpy()
            grad = -np.asarray(self.training_env.env_method("gradient", w, indices=[0])[0], dtype=np.float64)
            scored = self._score(update, terms, grad, None, self._single_noise_var(w))
        elif self.source == "pairwise":
            scored = self._score_pairwise(terms)
        else:
            if self._probe is not None and th.equal(self._probe[0], weights):
                _, grad, covariance = self._probe
                scored = self._score(update, terms, grad, covariance, 0.0)
            self._probe = None
            if self._probe_due():
                self._probe = self._run_probe()

        if scored is not None:
            self._window.append(scored)
            self._unlogged += 1
            if self._unlogged >= (self.log_freq if self.history else self._first_window):
                self._log_window()

    def _on_training_end(self) -> None:
        # The updates scored since the last value would otherwise never be seen.
        if self._unlogged > 0:
            self._log_window()
            self.logger.dump(self.num_timesteps)

    def _single_noise_var(self, w: np.ndarray) -> float:
        if self.model.baseline == "value":
            return 2 * self._noise_var
        value = -float(self.training_env.env_method("cost", w, indices=[0])[0])
        return (value - self.locals["baseline"]) ** 2 + self._noise_var

    def _score(
        self,
        update: np.ndarray,
        terms: np.ndarray,
        grad: np.ndarray,
        covariance: np.ndarray | None,
        single_noise_var: float,
    ) -> ScoredUpdate | None:
        """One update's parallel/perpendicular squares; None if ``|g|²`` is not resolved."""
        vectors = np.vstack([update, terms])
        squared_norms = (vectors**2).sum(axis=1)
        projections = vectors @ grad
        grad_sq = grad @ grad
        if covariance is not None:
            grad_sq -= np.trace(covariance)
            projections_sq = projections**2 - np.einsum("ki,ij,kj->k", vectors, covariance, vectors)
        else:
            projections_sq = projections**2
        if not grad_sq > 0:
            return None
        parallel = projections_sq / grad_sq
        norm = math.sqrt(squared_norms[0] * grad_sq)
        return ScoredUpdate(
            grad=grad,
            scale=self._scale,
            single_noise_var=single_noise_var,
            parallel=parallel,
            perpendicular=squared_norms - parallel,
            cosine=float(projections[0] / norm) if norm > 0 else math.nan,
        )

    def _score_pairwise(self, terms: np.ndarray) -> ScoredUpdate:
        """One update's U-statistics, scored against its mean whitened term (a gradient estimate)."""
        if self.model.antithetic:
            half = len(terms) // 2
            terms = (terms[:half] + terms[half:]) / 2
        n_units = len(terms)
        variances = self._scale if len(self._scale) == self.n_params else self._scale**2 / self.n_params
        whitened = terms / variances
        cross = whitened @ terms.T
        np.fill_diagonal(cross, 0.0)
        column_sums = cross.sum(axis=0)
        triples = float((column_sums**2 - (cross**2).sum(axis=0)).sum()) / (n_units * (n_units - 1) * (n_units - 2))
        gram = terms @ terms.T
        grad_gram = whitened @ whitened.T
        pairs = n_units * (n_units - 1)
        statistics = np.array(
            [
                triples,
                float(grad_gram.sum() - np.trace(grad_gram)) / pairs,
                float(gram.sum() - np.trace(gram)) / pairs,
                float(np.trace(gram)) / n_units,
            ]
        )
        return ScoredUpdate(grad=whitened.mean(axis=0), scale=self._scale, single_noise_var=0.0, pairwise=statistics)

    def _theory(self) -> dict[str, float]:
        """The window's theory: ratios of expected squared norms, summed like the measured ones."""
        model = self.model
        grads = np.stack([scored.grad for scored in self._window])
        scales = np.stack([scored.scale for scored in self._window])
        single_noise_vars = np.array([scored.single_noise_var for scored in self._window])
        update_noise_vars = (
            np.full_like(single_noise_vars, self._noise_var / 2) if model.antithetic else single_noise_vars
        )
        if isinstance(model.distribution, ShellPerturbation):
            radius, grad_norms = scales[:, 0], np.linalg.norm(grads, axis=1)
            single = snr.shell_moments(self.n_params, radius, grad_norms, single_noise_vars)
            averaged = snr.shell_moments(self.n_params, radius, grad_norms, update_noise_vars, model.n_perturbations)
            mean_variances = radius**2 / self.n_params
        elif isinstance(model.distribution, (GaussianPerturbation, ReshapedGaussianPerturbation)):
            single = snr.anisotropic_moments(scales, grads, single_noise_vars)
            averaged = snr.anisotropic_moments(scales, grads, update_noise_vars, model.n_perturbations)
            mean_variances = scales.mean(axis=1)
        else:
            return {}
        # Every update pools the same number of single terms, so plain sums weight them alike.
        theory = {
            "snr/theory": float(averaged[0].sum() / averaged[1].sum()),
            "snr/theory_single": float(single[0].sum() / single[1].sum()),
        }
        if self.exact:
            theory["snr/phi"] = float(np.mean(single_noise_vars / (mean_variances * (grads**2).sum(axis=1))))
        return theory

    @property
    def _first_window(self) -> int:
        """Scored updates behind the first logged value."""
        return min(self.log_freq, self.window)

    def _probe_cost(self) -> float:
        """Env steps of one probe, at the length of the last update's rollouts."""
        evaluation = self.locals["evaluation"]
        return self.n_probe * evaluation.n_steps / max(len(evaluation.returns), 1)

    def _probe_due(self) -> bool:
        if self.eval_freq is not None:
            return self.model._n_updates % self.eval_freq == 0
        training_steps = self.model.num_timesteps - self.model._num_timesteps_at_start - self.probe_steps
        # Until the first value is logged, probes may draw on the whole run's budget at once, so that the
        # value comes early; after that they follow the training steps taken.
        horizon = training_steps if self.history else max(training_steps, self._planned_steps)
        return self.probe_steps + self._probe_cost() <= self.probe_budget * horizon

    def _run_probe(self) -> tuple[th.Tensor, np.ndarray, np.ndarray] | None:
        model = self.model
        weights = model.policy.flat_parameters().to(th.float64).cpu()
        scale = math.sqrt(float(model.distribution.variances().mean()))
        directions = scale * th.randn(self.n_probe // 2, self.n_params, generator=self._generator, dtype=th.float64)
        candidates = th.cat([weights + directions, weights - directions])
        training_seed = model.seed
        if training_seed is not None:
            model.seed = training_seed + PROBE_SEED_OFFSET
        try:
            evaluation = model.evaluate_candidates(candidates)
        finally:
            model.seed = training_seed
        self.probe_steps += evaluation.n_steps
        returns = evaluation.returns
        n_pairs = len(directions)
        grad, covariance = snr.probe_gradient(directions.numpy(), (returns[:n_pairs] - returns[n_pairs:]) / 2)
        return weights, grad, covariance

    def _measured(self) -> dict[str, float]:
        window = self._window
        measured = snr.ratio_of_means(
            np.array([scored.parallel[0] for scored in window]),
            np.array([scored.perpendicular[0] for scored in window]),
        )
        single = snr.ratio_of_means(
            np.concatenate([scored.parallel[1:] for scored in window]),
            np.concatenate([scored.perpendicular[1:] for scored in window]),
        )
        return {
            "snr/measured": float(measured),
            "snr/measured_stderr": measured.stderr,
            "snr/measured_single": float(single),
            "snr/measured_single_stderr": single.stderr,
            "snr/cos_update_grad": float(np.nanmean([scored.cosine for scored in window])),
        }

    def _measured_pairwise(self) -> dict[str, float]:
        statistics = np.stack([scored.pairwise for scored in self._window])
        n_units = self.model.n_perturbations

        def update_level(rows: np.ndarray) -> float:
            return _pairwise_snrs(rows, n_units)[0]

        def single_level(rows: np.ndarray) -> float:
            return _pairwise_snrs(rows, n_units)[1]

        measured, single = _pairwise_snrs(statistics, n_units)
        return {
            "snr/measured": measured,
            "snr/measured_stderr": snr.jackknife_stderr(statistics, update_level),
            "snr/measured_single": single,
            "snr/measured_single_stderr": snr.jackknife_stderr(statistics, single_level),
        }

    def _log_window(self) -> None:
        values = self._measured_pairwise() if self.source == "pairwise" else self._measured()
        values.update({"snr/window": float(len(self._window)), "snr/n_params": float(self.n_params), **self._theory()})
        if self.source == "probe":
            values["snr/probe_steps"] = float(self.probe_steps)
        for key, value in values.items():
            if math.isfinite(value):
                self.logger.record(key, value)
        self.history.append(values)
        if self.verbose >= 1:
            print(", ".join(f"{key}={value:.4g}" for key, value in values.items()))
        self._unlogged = 0


@dataclass(frozen=True)
class ScoredUpdate:
    """
    What one scored update contributes to the window: its squares for the measured SNR, the inputs
    of its theory.

    :param grad: the gradient it was scored against (exact or estimated)
    :param scale: the distribution's variances (or the shell's radius) when it was drawn
    :param single_noise_var: the noise term ``s²`` of one perturbation's return (0 where unknown)
    :param parallel: exact and probe paths: ``|·_∥|²`` of the update, then of each single term
    :param perpendicular: exact and probe paths: ``|·_⊥|²`` likewise
    :param cosine: exact and probe paths: cosine between the update and the gradient
    :param pairwise: pairwise path: U-statistics of ``E[(gᵀt)²]``, ``|g|²``, ``|m|²`` and the mean ``|t|²``
    """

    grad: np.ndarray
    scale: np.ndarray
    single_noise_var: float
    parallel: np.ndarray | None = None
    perpendicular: np.ndarray | None = None
    cosine: float = math.nan
    pairwise: np.ndarray | None = None


def _pairwise_snrs(statistics: np.ndarray, n_units: int) -> tuple[float, float]:
    """Update-level and single-perturbation SNRs from the pooled pairwise U-statistics of some updates."""
    triples, grad_sq, mean_sq, total = statistics.T
    parallel = triples.sum() / grad_sq.sum()
    perpendicular = total.mean() - parallel
    # Averaging identity of sb3_wp.snr with (ĝᵀm)² taken as |m|²: exact when m ∥ g (isotropic noise).
    parallel_update = mean_sq.mean() + (parallel - mean_sq.mean()) / n_units
    return float(parallel_update / (perpendicular / n_units)), float(parallel / perpendicular)


def _check_int(value: Any, name: str, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


__all__ = ["SNRCallback"]
