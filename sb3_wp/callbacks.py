r"""SNR of the training updates, measured live and logged next to its closed form (paper Eqs. 4–16)."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_wp import snr
from sb3_wp.policies import LinearPolicy

if TYPE_CHECKING:
    from sb3_wp.algorithm import WeightPerturbation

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
      ``n`` averaged perturbations;
    - ``snr/measured_single``, ``snr/theory_single``: the single-perturbation SNR (paper Eqs. 4-5)
      beside its closed form;
    - ``snr/window`` (the number of scored updates behind the value), ``snr/n_params``,
      ``snr/measured_stderr`` and ``snr/measured_single_stderr`` (delta method; jackknife over the
      window's updates on the pairwise path), ``snr/cos_update_grad`` (mean cosine between update and
      ``g``; exact and probe paths), ``snr/phi`` (``s² / (σ² |g|²)``, ``σ²`` the mean variance; exact
      path only), ``snr/probe_steps`` (env steps spent on probes so far; probe path only).

    The theory is the distribution's
    (:meth:`~sb3_wp.distributions.PerturbationDistribution.theoretical_snr_moments`): the window's
    ratio of summed expected squared norms, linear-regime, none for a distribution without a closed form.

    The gradient ``g`` comes from one of three sources, chosen when training starts:

    - ``"exact"`` (the default where it exists): ``-gradient(w)`` of an env with an exact gradient of
      its cost (``QuadraticBowl``), trained with a bias-free :class:`~sb3_wp.policies.LinearPolicy` and
      unnormalised rewards; the env's ``noise_std`` and ``cost(w)`` give the theory its noise term.
      Elsewhere the theory is the noise-free closed form (an upper bound for a noisy env).
    - ``"pairwise"`` (no extra rollouts, ``n_perturbations >= 3``): the update's terms scored against
      each other (:func:`sb3_wp.snr.pairwise_statistics`); noisy at small ``N``.
    - ``"probe"``: ``n_probe`` extra antithetic rollouts at the new weights after an update, a
      least-squares gradient (:func:`sb3_wp.snr.probe_gradient`) that the next update, taken there,
      is scored against with debiased quadratic forms. With ``eval_freq=None`` probes run while their
      env steps stay below ``probe_budget`` of the training steps (until the first value, of the
      planned run). They count in ``num_timesteps`` and draw from the callback's own generator: they
      do not change which perturbations the training draws.

    ``"auto"`` takes the exact gradient where it exists, else the probe up to :data:`PROBE_MAX_PARAMS`
    parameters if the probe budget of the planned run buys ``min(log_freq, window)`` probes, else the
    pairwise statistic (the probe when ``n_perturbations < 3`` or ``eval_freq`` is given). How close each
    comes to the closed form: docs/RESULTS.md, "SNR on the quadratic bowl", and docs/BENCHMARKS.md,
    "SNR estimators: error and spread over seeds".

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
        self._source: GradientSource | None = None
        # Kept across learn() calls: its probe steps add up, and a pending probe scores the next update.
        self._probe: ProbeGradient | None = None
        self._state = np.zeros(0)
        self._window: deque[ScoredUpdate] = deque(maxlen=window)
        self._unlogged = 0

    @property
    def source(self) -> str | None:
        """The gradient source in use: ``"exact"``, ``"pairwise"`` or ``"probe"`` (None until it is chosen)."""
        return None if self._source is None else self._source.name

    @property
    def exact(self) -> bool:
        """Whether the exact gradient of the env is used."""
        return self.source == "exact"

    @property
    def probe_steps(self) -> int:
        """Env steps spent on probes so far."""
        return 0 if self._probe is None else self._probe.probe_steps

    def _init_callback(self) -> None:
        model = self.model
        self.n_params = int(model.policy.n_params)
        if self.n_params < 2:
            raise ValueError(f"SNRCallback needs a policy with at least 2 parameters, got {self.n_params}")
        available = self._exact_gradient_available()
        if self.gradient == "exact" and not available:
            raise ValueError(
                "gradient='exact' needs an env with gradient(w) (e.g. sb3_wp/QuadraticBowl-v0), a LinearPolicy "
                "without bias on its constant observation, and no reward normalisation"
            )
        n_units = model.n_perturbations
        if self.gradient == "pairwise" and n_units < 3:
            raise ValueError(f"gradient='pairwise' needs n_perturbations >= 3, the model has {n_units}")
        if self.gradient != "auto":
            name = self.gradient
        elif available:
            name = "exact"
        elif n_units < 3 or self.eval_freq is not None:
            name = "probe"
        elif self.n_params > PROBE_MAX_PARAMS:
            name = "pairwise"
        else:
            # Chosen after the first update, once the cost of a probe rollout is known.
            name = None
        self._source = None
        if name == "exact":
            self._source = ExactGradient(self.training_env, model.baseline, model.antithetic)
        elif name == "pairwise":
            self._source = PairwiseGradient(model.antithetic)
        else:
            if self.n_probe is None:
                self.n_probe = 4 * self.n_params + 8
            elif self.n_probe <= 2 * self.n_params:
                raise ValueError(f"n_probe must exceed 2 * n_params = {2 * self.n_params}, got {self.n_probe}")
            model_seed = getattr(model, "seed", None)
            seed = self.seed if self.seed is not None else (0 if model_seed is None else model_seed) + PROBE_SEED_OFFSET
            if self._probe is None:
                self._probe = ProbeGradient(self.n_probe, self.eval_freq, self.probe_budget, self.history)
            self._probe.generator.manual_seed(seed)
            if name == "probe":
                self._source = self._probe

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
        self._state = self.model.distribution.theory_state()

    def _on_rollout_end(self) -> None:
        if self._source is None:
            planned_steps = self.model._total_timesteps - self.model._num_timesteps_at_start
            affordable = self.probe_budget * planned_steps // self._probe.cost(self.locals["evaluation"])
            self._source = self._probe if affordable >= self._first_window else PairwiseGradient(self.model.antithetic)
        scored = self._source.score(self.model, self.locals, self._state)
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

    @property
    def _first_window(self) -> int:
        """Scored updates behind the first logged value."""
        return min(self.log_freq, self.window)

    def _theory(self) -> dict[str, float]:
        """The window's theory: ratios of expected squared norms, summed like the measured ones."""
        distribution = self.model.distribution
        grads = np.stack([scored.grad for scored in self._window])
        states = np.stack([scored.state for scored in self._window])
        single_noise_vars = np.array([scored.single_noise_var for scored in self._window])
        update_noise_vars = np.array([scored.update_noise_var for scored in self._window])
        single = distribution.theoretical_snr_moments(states, grads, single_noise_vars)
        averaged = distribution.theoretical_snr_moments(states, grads, update_noise_vars, self.model.n_perturbations)
        if single is None or averaged is None:
            return {}
        # Every update pools the same number of single terms, so plain sums weight them alike.
        theory = {
            "snr/theory": float(averaged[0].sum() / averaged[1].sum()),
            "snr/theory_single": float(single[0].sum() / single[1].sum()),
        }
        if self._source.knows_noise:
            mean_variances = distribution.state_variances(states).mean(axis=1)
            theory["snr/phi"] = float(np.mean(single_noise_vars / (mean_variances * (grads**2).sum(axis=1))))
        return theory

    def _log_window(self) -> None:
        values = self._source.measure(self._window, self.model.n_perturbations)
        values.update({"snr/window": float(len(self._window)), "snr/n_params": float(self.n_params), **self._theory()})
        values.update(self._source.diagnostics())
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
    :param state: the distribution's :meth:`~sb3_wp.distributions.PerturbationDistribution.theory_state`
        when it was drawn
    :param single_noise_var: the noise term ``s²`` of one perturbation's return (0 where unknown)
    :param update_noise_var: the noise term of the update's terms (that of an antithetic pair's half-difference)
    :param parallel: exact and probe paths: ``|·_∥|²`` of the update, then of each single term
    :param perpendicular: exact and probe paths: ``|·_⊥|²`` likewise
    :param cosine: exact and probe paths: cosine between the update and the gradient
    :param pairwise: pairwise path: :func:`sb3_wp.snr.pairwise_statistics` of its terms
    """

    grad: np.ndarray
    state: np.ndarray
    single_noise_var: float = 0.0
    update_noise_var: float = 0.0
    parallel: np.ndarray | None = None
    perpendicular: np.ndarray | None = None
    cosine: float = math.nan
    pairwise: np.ndarray | None = None


class GradientSource(ABC):
    """Where the gradient that an update is scored against comes from, and how a window of scores is measured."""

    #: the source's name, :attr:`SNRCallback.source`
    name: ClassVar[str]
    #: whether the noise term of the returns is known (then ``snr/phi`` is logged)
    knows_noise: ClassVar[bool] = False

    @abstractmethod
    def score(self, model: WeightPerturbation, step: dict[str, Any], state: np.ndarray) -> ScoredUpdate | None:
        """
        Score one update.

        :param model: the :class:`~sb3_wp.WeightPerturbation` being trained
        :param step: the callback's locals at the end of the update (weights, perturbations, advantages, ...)
        :param state: the distribution's theory state when the update was drawn
        :return: the scored update, None if it cannot be scored
        """

    def measure(self, window: Sequence[ScoredUpdate], n_perturbations: int) -> dict[str, float]:
        """
        :param window: the scored updates
        :param n_perturbations: perturbations averaged per update
        :return: the measured SNRs, their standard errors and the mean cosine, by logger key
        """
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

    def diagnostics(self) -> dict[str, float]:
        """:return: what the source logs about itself, by logger key"""
        return {}


class ExactGradient(GradientSource):
    """
    ``g = -gradient(w)`` of an env whose reward is ``-cost(w)``, with the noise term its ``noise_std``
    and ``cost(w)`` give: ``s² = 2σ_v²`` with the value baseline (candidate and baseline rollouts are
    both noisy), ``(R(w) - b)² + σ_v²`` otherwise, and ``σ_v²/2`` per antithetic pair.

    :param env: the training env (its sub-env 0 answers)
    :param baseline: the model's baseline name
    :param antithetic: whether the model evaluates antithetic pairs
    """

    name = "exact"
    knows_noise = True

    def __init__(self, env: VecEnv, baseline: str, antithetic: bool) -> None:
        self.env = env
        self.baseline = baseline
        self.antithetic = antithetic
        self.noise_var = float(env.get_attr("noise_std", indices=[0])[0]) ** 2 if env.has_attr("noise_std") else 0.0

    def score(self, model: WeightPerturbation, step: dict[str, Any], state: np.ndarray) -> ScoredUpdate | None:
        w = step["weights"].numpy()
        grad = -np.asarray(self.env.env_method("gradient", w, indices=[0])[0], dtype=np.float64)
        if self.baseline == "value":
            single_noise_var = 2 * self.noise_var
        else:
            value = -float(self.env.env_method("cost", w, indices=[0])[0])
            single_noise_var = (value - step["baseline"]) ** 2 + self.noise_var
        update_noise_var = self.noise_var / 2 if self.antithetic else single_noise_var
        return _score_projections(step, grad, None, state, single_noise_var, update_noise_var)


class PairwiseGradient(GradientSource):
    """
    No extra rollouts: the update's terms scored against each other (:func:`sb3_wp.snr.pairwise_statistics`),
    an antithetic pair counting as one term. The gradient is the Gaussian-smoothed one (what WP follows).

    :param antithetic: whether the model evaluates antithetic pairs
    """

    name = "pairwise"

    def __init__(self, antithetic: bool) -> None:
        self.antithetic = antithetic

    def score(self, model: WeightPerturbation, step: dict[str, Any], state: np.ndarray) -> ScoredUpdate:
        terms = np.asarray(step["advantages"], dtype=np.float64)[:, None] * step["perturbations"].numpy()
        if self.antithetic:
            half = len(terms) // 2
            terms = (terms[:half] + terms[half:]) / 2
        variances = model.distribution.state_variances(state)
        statistics = snr.pairwise_statistics(terms, variances)
        # The mean whitened term estimates the gradient that the theory is evaluated at.
        return ScoredUpdate(grad=(terms / variances).mean(axis=0), state=state, pairwise=statistics)

    def measure(self, window: Sequence[ScoredUpdate], n_perturbations: int) -> dict[str, float]:
        statistics = np.stack([scored.pairwise for scored in window])

        def update_level(rows: np.ndarray) -> float:
            return snr.pairwise_snr(rows, n_perturbations)[0]

        def single_level(rows: np.ndarray) -> float:
            return snr.pairwise_snr(rows, n_perturbations)[1]

        measured, single = snr.pairwise_snr(statistics, n_perturbations)
        return {
            "snr/measured": measured,
            "snr/measured_stderr": snr.jackknife_stderr(statistics, update_level),
            "snr/measured_single": single,
            "snr/measured_single_stderr": snr.jackknife_stderr(statistics, single_level),
        }


class ProbeGradient(GradientSource):
    r"""
    A bought estimate: after an update, at the new weights ``w``, ``n_probe`` extra rollouts in
    antithetic pairs ``w ± δ_j``, ``δ_j ~ N(0, σ_p² I)`` (``σ_p²`` the distribution's mean variance),
    fitted by :func:`sb3_wp.snr.probe_gradient` with covariance ``C``. The next update, taken at that
    same ``w`` from independent rollouts, is scored with the debiased forms ``(gᵀt)² ≈ (ĝᵀt)² - tᵀCt``
    and ``|g|² ≈ |ĝ|² - tr C``.

    :param n_probe: probe rollouts per probe (even)
    :param eval_freq: probe every ``eval_freq`` updates; None to follow ``probe_budget``
    :param probe_budget: with ``eval_freq=None``: probe env steps as a fraction of training steps
    :param history: the values logged so far; until the first, probes may spend the budget of the whole
        planned run at once
    """

    name = "probe"

    def __init__(
        self, n_probe: int, eval_freq: int | None, probe_budget: float, history: list[dict[str, float]]
    ) -> None:
        self.n_probe = n_probe
        self.eval_freq = eval_freq
        self.probe_budget = probe_budget
        self.history = history
        self.generator = th.Generator()
        self.probe_steps = 0
        self._pending: tuple[th.Tensor, np.ndarray, np.ndarray] | None = None

    def cost(self, evaluation: Any) -> float:
        """
        :param evaluation: the last update's candidate evaluation
        :return: env steps of one probe, at the length of its rollouts
        """
        return self.n_probe * evaluation.n_steps / max(len(evaluation.returns), 1)

    def score(self, model: WeightPerturbation, step: dict[str, Any], state: np.ndarray) -> ScoredUpdate | None:
        scored = None
        if self._pending is not None and th.equal(self._pending[0], step["weights"]):
            _, grad, covariance = self._pending
            scored = _score_projections(step, grad, covariance, state, 0.0, 0.0)
        self._pending = None
        if self._due(model, step["evaluation"]):
            self._pending = self._run(model)
        return scored

    def diagnostics(self) -> dict[str, float]:
        return {"snr/probe_steps": float(self.probe_steps)}

    def _due(self, model: WeightPerturbation, evaluation: Any) -> bool:
        if self.eval_freq is not None:
            return model._n_updates % self.eval_freq == 0
        training_steps = model.num_timesteps - model._num_timesteps_at_start - self.probe_steps
        # Until the first value is logged, probes may draw on the whole run's budget at once, so that the
        # value comes early; after that they follow the training steps taken.
        planned_steps = model._total_timesteps - model._num_timesteps_at_start
        horizon = training_steps if self.history else max(training_steps, planned_steps)
        return self.probe_steps + self.cost(evaluation) <= self.probe_budget * horizon

    def _run(self, model: WeightPerturbation) -> tuple[th.Tensor, np.ndarray, np.ndarray]:
        weights = model.policy.flat_parameters().to(th.float64).cpu()
        scale = math.sqrt(float(model.distribution.variances().mean()))
        directions = scale * th.randn(self.n_probe // 2, len(weights), generator=self.generator, dtype=th.float64)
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


def _score_projections(
    step: dict[str, Any],
    grad: np.ndarray,
    covariance: np.ndarray | None,
    state: np.ndarray,
    single_noise_var: float,
    update_noise_var: float,
) -> ScoredUpdate | None:
    """One update's parallel/perpendicular squares against ``grad`` (debiased by its covariance, if any)."""
    perturbations = step["perturbations"].numpy()
    advantages = np.asarray(step["advantages"], dtype=np.float64)
    # Δw / η: the SNR is scale-free, and the single terms below carry no learning rate either.
    update = step["update"].numpy() / step["learning_rate"]
    vectors = np.vstack([update, advantages[:, None] * perturbations])
    squared_norms = (vectors**2).sum(axis=1)
    projections = vectors @ grad
    grad_sq = grad @ grad
    if covariance is not None:
        grad_sq -= np.trace(covariance)
        projections_sq = projections**2 - np.einsum("ki,ij,kj->k", vectors, covariance, vectors)
    else:
        projections_sq = projections**2
    # Unresolved |g|² (a probe's covariance as large as its estimate): nothing to score against.
    if not grad_sq > 0:
        return None
    parallel = projections_sq / grad_sq
    norm = math.sqrt(squared_norms[0] * grad_sq)
    return ScoredUpdate(
        grad=grad,
        state=state,
        single_noise_var=single_noise_var,
        update_noise_var=update_noise_var,
        parallel=parallel,
        perpendicular=squared_norms - parallel,
        cosine=float(projections[0] / norm) if norm > 0 else math.nan,
    )


def _check_int(value: Any, name: str, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


__all__ = ["SNRCallback"]
