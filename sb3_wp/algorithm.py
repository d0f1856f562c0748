"""Weight perturbation policy gradient as an SB3 algorithm."""

from __future__ import annotations

import inspect
import sys
import time
import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_wp.distributions import PerturbationDistribution, check_positive, make_distribution
from sb3_wp.evaluation import (
    CandidateEvaluator,
    Evaluation,
    VecEnvEvaluator,
    check_evaluator_kwargs,
    make_evaluator,
    resolve_evaluator,
)
from sb3_wp.evaluation.base import CandidateBatch, sample_candidates
from sb3_wp.policies import BarycentricPolicy, LinearPolicy, MlpPolicy, PerturbablePolicy, SplinePolicy
from sb3_wp.rng import TorchRNG
from sb3_wp.shaping import BASELINES, FITNESS_SHAPINGS, perturbation_weights

SelfWeightPerturbation = TypeVar("SelfWeightPerturbation", bound="WeightPerturbation")

#: The paper's update, Eq. 1 as it runs it, where the defaults differ: ``WeightPerturbation(..., **PAPER_UPDATE)``
#: with the task's own ``learning_rate`` and ``sigma`` (the paper's studies and their configs give all four).
PAPER_UPDATE: dict[str, Any] = {
    "baseline": "value",
    "antithetic": False,
    "fitness_shaping": "none",
    "normalize_observations": False,
}


def update_episodes(n_perturbations: int, antithetic: bool, baseline: str, n_eval_episodes: int) -> int:
    """
    The episodes one update runs: its candidates' and, with the value baseline, the current parameters'.

    :param n_perturbations: perturbations per update
    :param antithetic: whether each perturbation is also run negated
    :param baseline: the update's baseline (``"value"`` rolls the current parameters out too)
    :param n_eval_episodes: episodes per candidate
    :return: the episodes of one update
    """
    candidates = n_perturbations * (2 if antithetic else 1) + (baseline == "value")
    return candidates * n_eval_episodes


class NonFiniteReturnError(RuntimeError):
    """A candidate's return was NaN or infinite; the update was not applied."""


class WeightPerturbation(BaseAlgorithm):
    r"""
    Weight perturbation (WP): a policy gradient from random perturbations of the policy's parameters.

    Each update draws perturbations ``z_1..z_n`` from a :class:`~sb3_wp.distributions.PerturbationDistribution`,
    evaluates the candidates ``w + z_i`` (and, with ``baseline="value"``, the unperturbed ``w``) and
    moves the weights along the perturbations in proportion to the return they gained, paper Eq. 1 in
    reward form:

    .. math:: \Delta w = \frac{\eta}{n} \sum_i \big(R(w + z_i) - b\big)\, z_i

    In expectation (linear regime) ``E[Δw] = η Σ ∇R`` with ``Σ = E[z zᵀ]``: gradient ascent for
    isotropic noise, the natural gradient of the sampling distribution otherwise.

    The defaults are not Eq. 1 as the paper runs it but what learns on a new task without tuning: antithetic
    pairs with returns over their standard deviation (ARS's scale-free step), running observation statistics,
    ``σ = 0.05`` and ``η = 0.8``, ARS's own step for these pairs. Measured on gymnasium's MuJoCo locomotion tasks
    against sb3-contrib ARS's defaults at 3e5 env steps (docs/USAGE.md, "Defaults":
    ``python -m experiments.defaults``, per-seed returns in ``docs/figures/defaults.json``). The paper's update is
    :data:`PAPER_UPDATE`: ``fitness_shaping="none", antithetic=False, baseline="value",
    normalize_observations=False``, with the task's own ``learning_rate`` and ``sigma``.

    Paper: J. W. Roberts and R. Tedrake, "Signal-to-Noise Ratio Analysis of Policy Gradient
    Algorithms", NIPS 2008.

    :param policy: the policy (``LinearPolicy``, ``MlpPolicy``, ``BarycentricPolicy``, ``SplinePolicy``
        or a :class:`~sb3_wp.policies.PerturbablePolicy` subclass)
    :param env: the environment to learn from (if registered in Gym, can be str)
    :param learning_rate: step size ``η``, a positive float or a schedule of ``progress_remaining``; the default
        0.8 is ARS's default step (``2 α / ν`` with its ``α = 0.02``, ``ν = 0.05``) for ``"std"`` shaping of
        antithetic pairs; with ``fitness_shaping="none"`` the step scales with the returns: choose it for the task
    :param noise: perturbation distribution: ``"gaussian"``, ``"shell"``, ``"reshaped"``, or an instance
    :param noise_kwargs: keyword arguments of the named distribution (e.g. ``sigma``, ``radius``); ``sigma``
        defaults to :data:`~sb3_wp.distributions.DEFAULT_SIGMA` (0.05, ARS's ``delta_std``)
    :param n_perturbations: distinct perturbations ``z`` per update (default 8, ARS's ``n_delta``: 16 candidates
        with antithetic pairs, two rounds of an 8-env VecEnv)
    :param baseline: ``"value"`` (one unperturbed evaluation per update, ``b = R(w)``: the paper's
        SNR-optimal baseline), ``"moving_average"`` (exponential average of past updates' mean
        candidate return) or ``"none"`` (``b = 0``, the default: antithetic pairs cancel any baseline, and
        centred ranks ignore it; with ``antithetic=False`` and ``fitness_shaping`` ``"none"`` or ``"std"`` pick
        ``"value"`` or ``"moving_average"``)
    :param baseline_momentum: weight of the past in the moving-average baseline, in [0, 1)
    :param antithetic: evaluate each perturbation in both signs, ``w ± z`` (``2 n_perturbations``
        candidates, the default); the baseline then cancels from the update exactly
    :param fitness_shaping: what the update weighs the perturbations by (:data:`~sb3_wp.shaping.FITNESS_SHAPINGS`),
        beyond the paper's Eq. 1 (ARS, evolution strategies):

        - ``"none"``: ``R_i - b`` (Eq. 1);
        - ``"std"`` (the default): ``(R_i - b) / σ_R``, ``σ_R`` the standard deviation of the returns that enter the
          update (ARS). Each update keeps Eq. 1's direction, so its SNR is unchanged; only its length
          is rescaled, an adaptive step size that makes one ``learning_rate`` work across reward scales
          (``σ_R`` comes from the same batch, so the step is not exactly linear in the returns; a batch
          of equal returns gives a zero step);
        - ``"centered_ranks"``: the returns' ranks mapped linearly onto ``[-0.5, 0.5]`` (ties share their
          mean rank; evolution strategies). Symmetric about 0, so the baseline plays no part (with
          ``baseline="value"`` its rollout is spent for nothing: prefer ``"none"``). In the linear regime
          with symmetric perturbations the expected update stays along ``Σ ∇R``, scaled by a factor that
          depends on the batch; outliers lose their weight, which raises the SNR where heavy-tailed
          evaluation noise dominates the perpendicular part.
    :param n_top: with ``antithetic=True``, update on the ``n_top`` pairs ``w ± z`` with the largest
        ``max(R(w + z), R(w - z))`` only (ARS's V1-t/V2-t), None for all pairs; ``"std"`` shaping then uses
        the standard deviation of the selected pairs' returns. A biased estimator that spends the update
        on the most informative directions; its SNR has no closed form (measure it with
        :class:`~sb3_wp.callbacks.SNRCallback`)
    :param normalize_observations: the policy acts on observations normalised by per-coordinate running
        statistics that stay frozen during an update, so that every candidate of one update is judged by
        the same function of ``w``, and are refreshed between updates from every state the update's
        rollouts visited (ARS V2). A refresh reparametrises the policy: the SNR of the update is that of
        Eq. 1 in the normalised coordinates. The statistics are buffers of the policy, saved with it
        and applied by ``predict``. Needs a policy that takes ``normalize_observations`` (``LinearPolicy``,
        ``MlpPolicy``) and an env that is not a ``VecNormalize`` with ``norm_obs=True`` (which would
        normalise twice, and update its statistics in the middle of an update). ``"auto"`` (the default): on
        where the policy takes it, the observation space is an unbounded ``Box`` (a bounded one states its
        scale, and may hold constants that normalisation would zero), no ``VecNormalize`` normalises the
        observations, and the evaluator reports every state; the model keeps the resolved bool
    :param n_eval_episodes: episodes per candidate; a candidate's return is their mean
    :param evaluator: back-end that runs the candidates: ``"vec_env"`` (the training VecEnv, step by step),
        ``"open_loop"`` (whole open-loop episodes in C threads), ``"ray"`` (Ray actors on every core or a
        cluster, see :class:`~sb3_wp.evaluation.ray_workers.RayEvaluator`), a
        :class:`~sb3_wp.evaluation.CandidateEvaluator` subclass, or None (chosen for the env and policy)
    :param evaluator_kwargs: keyword arguments of the evaluator (for ``"ray"``: ``num_workers``,
        ``envs_per_worker``, ``address``, ...)
    :param evaluator_class: former name of ``evaluator``
    :param stats_window_size: window size for the rollout logging, number of episodes to average
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: verbosity level: 0 no output, 1 info, 2 debug
    :param seed: seed for the perturbations, the policy's initialisation and the environments
    :param device: device for the policy (cpu, cuda, ...); the perturbations are drawn on the CPU
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "LinearPolicy": LinearPolicy,
        "MlpPolicy": MlpPolicy,
        "BarycentricPolicy": BarycentricPolicy,
        "SplinePolicy": SplinePolicy,
    }
    policy: PerturbablePolicy

    def __init__(
        self,
        policy: str | type[PerturbablePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 0.8,
        noise: str | PerturbationDistribution = "gaussian",
        noise_kwargs: dict[str, Any] | None = None,
        n_perturbations: int = 8,
        baseline: str = "none",
        baseline_momentum: float = 0.9,
        antithetic: bool = True,
        fitness_shaping: str = "std",
        n_top: int | None = None,
        normalize_observations: bool | str = "auto",
        n_eval_episodes: int = 1,
        evaluator: str | type[CandidateEvaluator] | None = None,
        evaluator_kwargs: dict[str, Any] | None = None,
        evaluator_class: type[CandidateEvaluator] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if callable(learning_rate):
            check_positive(learning_rate(1.0), "learning_rate(1.0)")
        else:
            check_positive(learning_rate, "learning_rate")
        _check_positive_int(n_perturbations, "n_perturbations")
        _check_positive_int(n_eval_episodes, "n_eval_episodes")
        if baseline not in BASELINES:
            raise ValueError(f"baseline must be one of {list(BASELINES)}, got {baseline!r}")
        if not (isinstance(baseline_momentum, (int, float)) and 0 <= baseline_momentum < 1):
            raise ValueError(f"baseline_momentum must be a number in [0, 1), got {baseline_momentum!r}")
        if not isinstance(antithetic, bool):
            raise ValueError(f"antithetic must be a bool, got {antithetic!r}")
        if fitness_shaping not in FITNESS_SHAPINGS:
            raise ValueError(f"fitness_shaping must be one of {list(FITNESS_SHAPINGS)}, got {fitness_shaping!r}")
        if n_top is not None:
            if not antithetic:
                raise ValueError("n_top selects antithetic pairs: it needs antithetic=True")
            _check_positive_int(n_top, "n_top")
            if n_top > n_perturbations:
                raise ValueError(f"n_top must be at most n_perturbations = {n_perturbations}, got {n_top}")
        if not (isinstance(normalize_observations, bool) or normalize_observations == "auto"):
            raise ValueError(f"normalize_observations must be a bool or 'auto', got {normalize_observations!r}")
        if noise_kwargs is not None and not isinstance(noise_kwargs, dict):
            raise ValueError(f"noise_kwargs must be a dict or None, got {noise_kwargs!r}")
        if evaluator is not None and evaluator_class is not None:
            raise ValueError("give evaluator or its former name evaluator_class, not both")
        evaluator = evaluator_class if evaluator is None else evaluator
        if evaluator_kwargs is not None and not isinstance(evaluator_kwargs, dict):
            raise ValueError(f"evaluator_kwargs must be a dict or None, got {evaluator_kwargs!r}")
        if evaluator_kwargs and evaluator is None:
            raise ValueError(f"evaluator_kwargs {sorted(evaluator_kwargs)} need an evaluator, e.g. evaluator='ray'")
        if evaluator is not None:
            check_evaluator_kwargs(resolve_evaluator(evaluator), evaluator_kwargs or {})

        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            device=device,
            seed=seed,
            supported_action_spaces=None,
            support_multi_env=True,
        )
        self.noise = noise
        self.noise_kwargs = {} if noise_kwargs is None else dict(noise_kwargs)
        self.n_perturbations = n_perturbations
        self.baseline = baseline
        self.baseline_momentum = float(baseline_momentum)
        self.antithetic = antithetic
        self.fitness_shaping = fitness_shaping
        self.n_top = n_top
        self.normalize_observations = normalize_observations
        self.n_eval_episodes = n_eval_episodes
        # The name is kept rather than the class, so that a model saved with evaluator="ray" loads without Ray.
        self.evaluator_class = evaluator
        self.evaluator_kwargs = {} if evaluator_kwargs is None else dict(evaluator_kwargs)
        self._moving_average_return: float | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        # The rate is validated in __init__ only: a loaded model may carry a zero rate on purpose
        # (rl_zoo3's enjoy loads with learning_rate=0.0 to say the model will not train).
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        if self.normalize_observations == "auto":
            self.normalize_observations = self._normalizes_by_default()
        self._check_policy_kwargs()
        if self.env is not None:
            # Stored with the user's kwargs, so that a saved model rebuilds the same policy without its env.
            self.policy_kwargs = {**self.policy_class.kwargs_from_env(self.env), **self.policy_kwargs}
        normalization = {"normalize_observations": True} if self.normalize_observations else {}
        self.policy = self.policy_class(
            self.observation_space, self.action_space, **self.policy_kwargs, **normalization
        )
        self.policy = self.policy.to(self.device)
        if self.normalize_observations:
            self._check_single_normalisation(self.env)
            self._visited = VisitedStates(self.policy.obs_dim)
        self.distribution = make_distribution(self.noise, self.noise_kwargs)
        self.distribution.setup(self.policy.n_params)
        self.rng = TorchRNG(self.seed)
        self.evaluator: CandidateEvaluator | None = None

    def _normalizes_by_default(self) -> bool:
        """
        ``normalize_observations="auto"``: normalise where the policy can, the observation space leaves the scale
        open (an unbounded ``Box``: a bounded one states the scale, and may hold constants, such as the bowl's
        ``[1.0]``, that normalisation would zero), nothing else normalises the observations (``VecNormalize``), and
        the evaluator reports every state (Ray and open-loop back-ends replay whole episodes).
        """
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, PerturbablePolicy)):
            return False  # _check_policy_kwargs names what is accepted
        takes_it = "normalize_observations" in inspect.signature(self.policy_class.__init__).parameters
        space = self.observation_space
        unbounded = isinstance(space, spaces.Box) and not np.isfinite([space.low, space.high]).all()
        normalizer = None if self.env is None else unwrap_vec_normalize(self.env)
        normalized = normalizer is not None and normalizer.norm_obs
        every_step = self.evaluator_class is None or resolve_evaluator(self.evaluator_class).reports_every_step
        return takes_it and unbounded and not normalized and every_step

    def _check_policy_kwargs(self) -> None:
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, PerturbablePolicy)):
            raise ValueError(
                f"policy must be one of {sorted(self.policy_aliases)} or a PerturbablePolicy subclass, "
                f"got {self.policy_class!r}"
            )
        accepted = set(inspect.signature(self.policy_class.__init__).parameters) - {
            "self",
            "observation_space",
            "action_space",
        }
        if self.normalize_observations and "normalize_observations" not in accepted:
            raise ValueError(
                f"normalize_observations=True needs a policy that takes normalize_observations (LinearPolicy, "
                f"MlpPolicy); {self.policy_class.__name__} acts on raw observations"
            )
        unknown = sorted(set(self.policy_kwargs) - accepted)
        if unknown:
            raise ValueError(
                f"policy_kwargs {unknown} not accepted by {self.policy_class.__name__}; accepted: {sorted(accepted)}"
            )

    def _warn_idle_sub_envs(self) -> None:
        """Warn where an update has fewer episodes than the VecEnv has sub-envs: the rest step on and count."""
        if not isinstance(self.evaluator, VecEnvEvaluator):
            return
        n_episodes = self.n_update_episodes
        n_envs = self.evaluator.env.num_envs
        if n_episodes < n_envs:
            warnings.warn(
                f"an update runs {n_episodes} episodes on {n_envs} sub-envs: {n_envs - n_episodes} sub-envs step "
                f"without a candidate, and their steps count in total_timesteps; use at most {n_episodes} sub-envs "
                f"(n_envs) or more candidates (n_perturbations, antithetic, n_eval_episodes)",
                stacklevel=3,
            )

    @property
    def n_candidates(self) -> int:
        """Candidates whose returns enter the update (the value baseline's rollout not included)."""
        return self.n_perturbations * (2 if self.antithetic else 1)

    @property
    def n_update_episodes(self) -> int:
        """Episodes one update runs: the candidates' and the value baseline's rollout (:func:`update_episodes`)."""
        return update_episodes(self.n_perturbations, self.antithetic, self.baseline, self.n_eval_episodes)

    def evaluate_candidates(
        self,
        candidates: th.Tensor | CandidateBatch,
        n_episodes: int | None = None,
        callback: BaseCallback | None = None,
    ) -> Evaluation | None:
        """
        Run candidate parameter vectors in the training env; their steps count in ``num_timesteps``.

        Used by the update and by callbacks that need extra rollouts (e.g. gradient probes).

        :param candidates: parameter vectors, shape ``(K, n_params)``, or an update's candidates
        :param n_episodes: episodes per candidate (default ``n_eval_episodes``)
        :param callback: if given, its ``on_step`` runs after every vector step and may stop the evaluation; on
            back-ends that simulate whole episodes at once (open loop, Ray), once per vector step of the equivalent
            step-by-step loop, after the batch (:func:`~sb3_wp.evaluation.base.replay_episodes`), so that
            ``n_calls`` and ``num_timesteps`` advance together as on SB3's own loop
        :return: the evaluation, or None if the callback stopped it
        """
        if not isinstance(candidates, CandidateBatch):
            # The policy's compiled forward reads each row at the policy's offsets, whatever the row's length.
            if candidates.ndim != 2 or len(candidates) == 0 or candidates.shape[1] != self.policy.n_params:
                raise ValueError(
                    f"candidates must have shape (K, {self.policy.n_params}) with K >= 1 (one parameter vector of "
                    f"the policy per row), got {tuple(candidates.shape)}"
                )
        evaluator = self._candidate_evaluator()

        def on_step(n_env_steps: int, step_locals: dict[str, Any]) -> bool:
            self.num_timesteps += n_env_steps
            if self.normalize_observations:
                self._visited.add(step_locals["new_obs"])
            # Episode statistics exist only where an episode ended: skip the scan of every info otherwise.
            if self.ep_info_buffer is not None and np.count_nonzero(step_locals["dones"]):
                self._update_info_buffer(step_locals["infos"], step_locals["dones"])
            if callback is None:
                return True
            callback.update_locals(step_locals)
            return callback.on_step()

        seed = None if self.seed is None else self.seed + (self._n_updates + 1) * self.n_envs
        n_episodes = n_episodes or self.n_eval_episodes
        if isinstance(candidates, CandidateBatch):
            return evaluator.evaluate_batch(candidates, n_episodes, on_step, seed=seed)
        candidates = candidates.to(device=self.device, dtype=self.policy.dtype)
        return evaluator.evaluate(candidates, n_episodes, on_step, seed=seed)

    def _candidate_evaluator(self) -> CandidateEvaluator:
        """:return: the evaluator, built on first use"""
        if self.evaluator is None:
            if self.env is None:
                raise ValueError("this model has no env: pass one to WeightPerturbation.load or call set_env")
            self.evaluator = make_evaluator(self.env, self.policy, self.evaluator_class, self.evaluator_kwargs)
            self._warn_idle_sub_envs()
            if self.normalize_observations and not self.evaluator.reports_every_step:
                raise ValueError(
                    f"normalize_observations=True needs every state the candidates visit; "
                    f"{type(self.evaluator).__name__} replays whole episodes, with their final observations only"
                )
        return self.evaluator

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        if self.normalize_observations:
            self._check_single_normalisation(self.env)
        self.evaluator = None

    @staticmethod
    def _check_single_normalisation(env: VecEnv | None) -> None:
        normalizer = None if env is None else unwrap_vec_normalize(env)
        if normalizer is not None and normalizer.norm_obs:
            raise ValueError(
                "normalize_observations=True on a VecNormalize with norm_obs=True would normalise the observations "
                "twice: use one of them (VecNormalize(norm_obs=False, norm_reward=...) is fine)"
            )

    def _refresh_observation_statistics(self) -> None:
        """Between updates: fold the states the last rollouts visited into the policy's normalisation."""
        count, mean, var = self._visited.moments()
        if count == 0:
            return
        statistics = self.policy.observation_statistics()
        statistics.update_from_moments(mean, var, count)
        self.policy.set_observation_statistics(statistics)
        self._visited = VisitedStates(self.policy.obs_dim)

    def _check_finite(self, returns: np.ndarray, has_value: bool) -> None:
        bad = np.flatnonzero(~np.isfinite(returns))
        if len(bad) == 0:
            return
        index = int(bad[0])
        what = "the unperturbed weights (value baseline)" if has_value and index == 0 else f"candidate {index}"
        raise NonFiniteReturnError(
            f"{what} returned {returns[index]} during update {self._n_updates + 1}; the update was not "
            f"applied and the weights are those after update {self._n_updates}"
        )

    def _update(self, callback: BaseCallback) -> bool:
        """One weight-perturbation update; False if a callback stopped it (then nothing is applied)."""
        progress = self._current_progress_remaining
        self.distribution.set_progress_remaining(progress)
        weights = self.policy.flat_parameters().to(th.float64).cpu()
        has_value = self.baseline == "value"
        # The evaluator says how the candidates travel: as vectors, or as one seed into its noise table.
        noise_table = self._candidate_evaluator().noise_table
        candidates = sample_candidates(
            self.distribution, weights, self.n_perturbations, self.antithetic, has_value, self.rng, noise_table
        )

        callback.on_rollout_start()
        evaluation = self.evaluate_candidates(candidates, callback=callback)
        if evaluation is None:
            return False
        all_returns = evaluation.returns
        self._check_finite(all_returns, has_value)
        returns = all_returns[1:] if has_value else all_returns
        value = float(all_returns[0]) if has_value else None

        # Eq. 1 with its variants (sb3_wp.shaping): delta_w = lr / n * sum over the kept i of f(R_i, b) z_i.
        learning_rate = self.lr_schedule(progress)
        baseline, self._moving_average_return = BASELINES[self.baseline](
            returns, value, self._moving_average_return, self.baseline_momentum
        )
        kept, shaped = perturbation_weights(returns, baseline, self.fitness_shaping, self.n_top)
        perturbations, returns = candidates.perturbations(kept), returns[kept]
        advantages = th.as_tensor(shaped, dtype=th.float64)
        update = learning_rate * candidates.weighted_sum(advantages, kept) / len(kept)
        self.policy.set_flat_parameters(weights + update)
        if self.normalize_observations:
            self._refresh_observation_statistics()
        self.distribution.update(update, perturbations, th.as_tensor(returns), baseline)
        self._n_updates += 1

        variances = self.distribution.variances()
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/learning_rate", learning_rate)
        self.logger.record("train/noise_scale", self.distribution.noise_scale)
        self.logger.record("train/noise_var_min", float(variances.min()))
        self.logger.record("train/noise_var_max", float(variances.max()))
        self.logger.record("train/baseline", baseline)
        self.logger.record("train/return_mean", float(returns.mean()))
        self.logger.record("train/return_std", float(returns.std()))
        self.logger.record("train/update_norm", float(update.norm()))
        self.logger.record("train/weight_norm", float((weights + update).norm()))

        callback.update_locals(
            {
                "weights": weights,
                "perturbations": perturbations,
                "returns": returns,
                "baseline": baseline,
                "advantages": advantages.numpy(),
                "update": update,
                "learning_rate": learning_rate,
                "n_updates": self._n_updates,
                "evaluation": evaluation,
            }
        )
        callback.on_rollout_end()
        return True

    def learn(
        self: SelfWeightPerturbation,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 1,
        tb_log_name: str = "WeightPerturbation",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfWeightPerturbation:
        """
        Train until the first update boundary at or after ``total_timesteps`` env steps.

        :param total_timesteps: env steps to train for (candidate and baseline rollouts included)
        :param callback: callback(s) called after every vector step, and around every update
        :param log_interval: dump the logs every this many updates (None: never, as rl_zoo3's ``--log-interval -2``)
        :param tb_log_name: the name of the run for TensorBoard logging
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich
        :return: the trained model
        """
        if log_interval is not None:
            _check_positive_int(log_interval, "log_interval")
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        try:
            while self.num_timesteps < total_timesteps:
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                if not self._update(callback):
                    break
                if log_interval is not None and self._n_updates % log_interval == 0:
                    self.dump_logs()
        finally:
            callback.on_training_end()
        return self

    def dump_logs(self) -> None:
        """Write the rollout and time statistics, then everything recorded, at the current step."""
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        if self.ep_info_buffer is not None and len(self.ep_info_buffer) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        if self.ep_success_buffer is not None and len(self.ep_success_buffer) > 0:
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.record("time/iterations", self._n_updates, exclude="tensorboard")
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "evaluator"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "distribution", "rng"], []


class VisitedStates:
    """
    Sums of the observations seen during an update, for the normalisation statistics of the next.

    :param obs_dim: size of a flattened observation
    """

    def __init__(self, obs_dim: int) -> None:
        self.count = 0
        self.sum = np.zeros(obs_dim)
        self.sum_of_squares = np.zeros(obs_dim)

    def add(self, observations: np.ndarray) -> None:
        """:param observations: a batch of observations, shape ``(batch, *obs_shape)``"""
        flat = np.asarray(observations, dtype=np.float64).reshape(len(observations), -1)
        self.count += len(flat)
        self.sum += flat.sum(axis=0)
        self.sum_of_squares += (flat**2).sum(axis=0)

    def moments(self) -> tuple[int, np.ndarray, np.ndarray]:
        """:return: count, mean and (population) variance of the observations added"""
        if self.count == 0:
            return 0, self.sum, self.sum_of_squares
        mean = self.sum / self.count
        return self.count, mean, np.maximum(self.sum_of_squares / self.count - mean**2, 0.0)


def _check_positive_int(value: Any, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
