"""rl_zoo3's experiment manager, reading weight perturbation's configs and building its batch env."""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import optuna
import rl_zoo3.exp_manager
from rl_zoo3 import ALGOS
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
from rl_zoo3.utils import get_wrapper_class
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.algorithm import update_episodes
from sb3_wp.envs import make_batch_vec_env
from sb3_wp.zoo.configs import ALGO, DEFAULT_ENTRY, config_entries, describe_defaults, evaluate_string, zoo_config
from sb3_wp.zoo.errors import CONFIG_ERRORS, ConfigError, describe
from sb3_wp.zoo.sampler import ars_trial_params
from sb3_wp.zoo.tuning import ARS_GAIN_SHARE, DEFAULT_TRIAL_SEEDS, ars_trial_budget, trial_seeds

#: Keys rl_zoo3 passes to every algorithm itself, so a config may not set them.
_ZOO_SUPPLIED_KWARGS = {"self", "env", "tensorboard_log", "seed", "verbose", "device"}


class ZooExperimentManager(ExperimentManager):
    """
    rl_zoo3's experiment manager, with four changes: ``noise_kwargs`` and ``evaluator_kwargs`` may be
    Python strings in YAML, like ``policy_kwargs``; keys the algorithm does not take are rejected by name;
    the evaluation env gets the config's ``env_kwargs`` unless ``--eval-env-kwargs`` says otherwise; and a
    config may say ``vec_env: batch`` (with ``n_threads``, default chosen by the batch env; ``rollout`` is an older
    name of it) to train on :func:`~sb3_wp.envs.make_batch_vec_env`'s env, all sub-envs stepped as one MuJoCo
    batch, instead of rl_zoo3's ``DummyVecEnv`` (evaluation envs stay rl_zoo3's).
    Any error while reading the config and building the envs, callbacks and model is a :class:`ConfigError`.

    Tuning ``wp`` (``-optimize``) cannot end below ARS's point: where the env has an ARS entry
    (:func:`~sb3_wp.zoo.configs.zoo_config` ``("ars", env)``), its update in weight perturbation's terms
    (:func:`~sb3_wp.zoo.sampler.ars_trial_params`) is the study's first trial; each trial trains
    ``n_trial_seeds`` seeds (:func:`~sb3_wp.zoo.tuning.trial_seeds`) and scores the mean of their last
    evaluations; the first seed reports the intermediate evaluations the pruner reads, so every trial is pruned
    on the same kind of curve and a pruned trial trains no further seed; and without ``-n`` each trial trains
    :func:`~sb3_wp.zoo.tuning.ars_trial_budget` env steps, where ARS's own curve on the task has left its start.
    A trial trains on no more sub-envs than its update has episodes, and a sampled ``alive_bonus_offset`` wraps
    its envs (on ``DummyVecEnv``), so that the first trial is the run ``sb3-wp compare --algos wp-ars`` makes.
    Trials run one at a time (``n_jobs`` 1): each seed's run is set on the manager itself.

    :param args: rl_zoo3's arguments, as :class:`~rl_zoo3.exp_manager.ExperimentManager` takes them
    :param n_trial_seeds: seeds each ``wp`` trial trains (``sb3-wp train --n-trial-seeds``)
    :param kwargs: rl_zoo3's keyword arguments
    """

    batch_vec_env: bool = False
    n_threads: int | None = None

    def __init__(self, *args: Any, n_trial_seeds: int = DEFAULT_TRIAL_SEEDS, **kwargs: Any) -> None:
        if isinstance(n_trial_seeds, bool) or not isinstance(n_trial_seeds, int) or n_trial_seeds < 1:
            raise ValueError(f"n_trial_seeds must be an integer >= 1, got {n_trial_seeds!r}")
        super().__init__(*args, **kwargs)
        self.n_trial_seeds = n_trial_seeds
        if self.algo == ALGO and self.optimize_hyperparameters and self.n_jobs != 1:
            raise ValueError(f"tuning {ALGO} runs one trial at a time: n_jobs must be 1, got {self.n_jobs}")

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        config = Path(self.config)
        if self.algo == ALGO and config.suffix in (".yml", ".yaml"):
            entries = config_entries(config)
            if self.env_name.gym_id not in entries and DEFAULT_ENTRY in entries:
                print(
                    f"no {config.name} entry for {self.env_name.gym_id}: training its {DEFAULT_ENTRY!r} entry, "
                    f"WeightPerturbation's defaults ({describe_defaults(entries[DEFAULT_ENTRY])})"
                )
        return super().read_hyperparameters()

    def setup_experiment(self) -> tuple[Any, dict[str, Any]] | None:
        try:
            return super().setup_experiment()
        except CONFIG_ERRORS as error:
            raise ConfigError(f"{self.algo} on {self.env_name.gym_id} ({self.config}): {describe(error)}") from error

    def _preprocess_hyperparams(
        self, hyperparams: dict[str, Any]
    ) -> tuple[dict[str, Any], Callable | None, list[BaseCallback], Callable | None]:
        if self.algo == ALGO and self.optimize_hyperparameters and self.n_timesteps <= 0:
            budget = ars_trial_budget(self.env_name.gym_id)
            if budget is not None:
                print(
                    f"trials of {budget} env steps: where ARS's mean learning curve on {self.env_name.gym_id} has "
                    f"made {ARS_GAIN_SHARE:.0%} of its final gain (-n sets another budget)"
                )
                self.n_timesteps = budget
        vec_env = hyperparams.pop("vec_env", "dummy")
        if vec_env not in ("dummy", "batch", "rollout"):
            raise ValueError(f"vec_env must be 'dummy' or 'batch' ('rollout' is an older name of it), got {vec_env!r}")
        self.batch_vec_env = vec_env != "dummy"
        self.n_threads = hyperparams.pop("n_threads", None)
        hyperparams, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(hyperparams)
        if self.batch_vec_env and env_wrapper is not None:
            raise ValueError(f"vec_env: {vec_env} steps the registered env itself: it takes no env_wrapper")
        if self._eval_env_kwargs_args is None:
            # rl_zoo3 chose the evaluation env's kwargs before reading the config's env_kwargs; without
            # this, an env configured in YAML (e.g. the bowl's n_params) is evaluated with its defaults.
            self.eval_env_kwargs = self.env_kwargs
        for key in ("noise_kwargs", "evaluator_kwargs"):
            if isinstance(hyperparams.get(key), str):
                hyperparams[key] = evaluate_string(hyperparams[key])
        _check_keys(ALGOS[self.algo], hyperparams)
        return hyperparams, env_wrapper, callbacks, vec_env_wrapper

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> VecEnv:
        if not eval_env:
            # A trial may run fewer sub-envs than its entry (see _trial_run), after rl_zoo3's objective read n_envs.
            n_envs = min(n_envs, self.n_envs)
        if eval_env or not self.batch_vec_env:
            return super().create_envs(n_envs, eval_env, no_log)
        gym_id, n_threads = self.env_name.gym_id, self.n_threads

        def make_batch(
            env_id: Any,
            n_envs: int,
            seed: int | None,
            env_kwargs: dict[str, Any] | None,
            monitor_dir: str | None,
            **_: Any,
        ) -> VecEnv:
            return make_batch_vec_env(
                gym_id,
                n_envs,
                seed,
                monitor_dir=monitor_dir,
                env_kwargs=env_kwargs,
                monitor_kwargs=self.monitor_kwargs,
                n_threads=n_threads,
            )

        # rl_zoo3 builds the training env with make_vec_env, then adds its VecEnv wrappers: replace the first step.
        with _replaced(rl_zoo3.exp_manager, "make_vec_env", make_batch):
            return super().create_envs(n_envs, eval_env, no_log)

    def hyperparameters_optimization(self) -> None:
        point = self._ars_point() if self.algo == ALGO else None
        if point is None:
            return super().hyperparameters_optimization()
        create_study = optuna.create_study

        def create_study_from_ars_point(*args: Any, **kwargs: Any) -> optuna.Study:
            study = create_study(*args, **kwargs)
            # A study resumed from its storage holds the point already.
            study.enqueue_trial(point, skip_if_exists=True)
            return study

        # rl_zoo3 creates the study and optimises it in one method: enqueue as it is created.
        with _replaced(optuna, "create_study", create_study_from_ars_point):
            return super().hyperparameters_optimization()

    def objective(self, trial: optuna.Trial) -> float:
        if self.algo != ALGO:
            return super().objective(trial)
        seeds = trial_seeds(self.seed, trial.number, self.n_trial_seeds)
        trial.set_user_attr("seeds", seeds)
        values = []
        for index, seed in enumerate(seeds):
            with self._trial_run(seed):
                values.append(super().objective(trial if index == 0 else _UnreportedTrial(trial)))
        trial.set_user_attr("seed_values", values)
        return float(np.mean(values))

    def _ars_point(self) -> dict[str, Any] | None:
        """The study's first trial: the env's ARS entry in the sampler's space, None (and why) where there is none."""
        gym_id = self.env_name.gym_id
        path = zoo_config("ars", gym_id)
        entry = config_entries(path).get(gym_id)
        if entry is None:
            print(f"no ARS entry for {gym_id} in {path}: no trial enqueued")
            return None
        try:
            point = ars_trial_params(entry)
        except ConfigError as error:
            print(f"the ARS entry for {gym_id} in {path} is not enqueued: {error}")
            return None
        print(f"trial 0: the ARS entry for {gym_id} in {path}, as {ALGO}'s update: {point}")
        return point

    @contextmanager
    def _trial_run(self, seed: int) -> Iterator[None]:
        """One seed's run of a trial: the model and its envs seeded, and the envs as the sampled values make them."""
        entry_envs = self.env_wrapper, self.batch_vec_env, self.n_envs
        sampler, algorithm = HYPERPARAMS_SAMPLER[ALGO], ALGOS[ALGO]

        def sample(trial: optuna.Trial, *args: Any) -> dict[str, Any]:
            # rl_zoo3 passes the sampled values to the model only: those that make the envs go to the manager.
            hyperparams = sampler(trial, *args)
            self.env_wrapper = _chained(entry_envs[0], get_wrapper_class(hyperparams))
            hyperparams.pop("env_wrapper", None)
            # A trial's wrapper needs sub-envs of their own (see reward_offset_hyperparams).
            self.batch_vec_env = hyperparams.pop("vec_env", None) != "dummy" and entry_envs[1]
            # No more sub-envs than an update has episodes, as `sb3-wp compare` runs wp-ars: an idle sub-env's steps
            # count against the trial's budget.
            self.n_envs = min(entry_envs[2], entry_update_episodes(algorithm, {**self._hyperparams, **hyperparams}))
            # The report says how many, for an entry made from the trial.
            trial.set_user_attr("n_envs", self.n_envs)
            return hyperparams

        def seeded(**kwargs: Any) -> Any:
            # rl_zoo3 builds every trial's model with seed=None.
            return algorithm(**{**kwargs, "seed": seed})

        def seed_folder(*args: Any, best_model_save_path: str | None, log_path: str | None, **kwargs: Any) -> Any:
            # rl_zoo3 names a trial's log folder by the trial alone: each seed gets its own inside it, or the later
            # seeds' evaluations and best model would overwrite the earlier ones'.
            def inside(path: str | None) -> str | None:
                return None if path is None else os.path.join(path, f"seed_{seed}")

            return trial_eval_callback(
                *args, best_model_save_path=inside(best_model_save_path), log_path=inside(log_path), **kwargs
            )

        trial_eval_callback = rl_zoo3.exp_manager.TrialEvalCallback
        saved_seed = self.seed
        self.seed = seed
        try:
            with (
                _replaced_item(HYPERPARAMS_SAMPLER, ALGO, sample),
                _replaced_item(ALGOS, ALGO, seeded),
                _replaced(rl_zoo3.exp_manager, "TrialEvalCallback", seed_folder),
            ):
                yield
        finally:
            self.seed = saved_seed
            self.env_wrapper, self.batch_vec_env, self.n_envs = entry_envs


class _UnreportedTrial:
    """
    A trial as its later seeds see it: the same parameters, no intermediate values, never pruned (its first seed's
    evaluations are the ones the pruner compares across trials).

    :param trial: the Optuna trial
    """

    def __init__(self, trial: optuna.Trial) -> None:
        self._trial = trial

    def __getattr__(self, name: str) -> Any:
        return getattr(self._trial, name)

    def report(self, value: float, step: int) -> None:
        pass

    def should_prune(self) -> bool:
        return False


def entry_update_episodes(algorithm: type, hyperparams: dict[str, Any]) -> int:
    """
    :param algorithm: the algorithm's class (WeightPerturbation or one taking the same update arguments)
    :param hyperparams: its keyword arguments, those not given at their defaults
    :return: the episodes one update with these hyperparameters runs: its candidates' and the value baseline's
    """
    defaults = {name: parameter.default for name, parameter in inspect.signature(algorithm.__init__).parameters.items()}
    values = {**defaults, **hyperparams}
    return update_episodes(
        values["n_perturbations"], values["antithetic"], values["baseline"], values["n_eval_episodes"]
    )


def _chained(
    inner: Callable[[gymnasium.Env], gymnasium.Env] | None, outer: Callable[[gymnasium.Env], gymnasium.Env] | None
) -> Callable[[gymnasium.Env], gymnasium.Env] | None:
    """:return: the wrapper applying ``inner`` then ``outer``, either of which may be None"""
    if inner is None or outer is None:
        return inner or outer
    return lambda env: outer(inner(env))


def _check_keys(algorithm: type, hyperparams: dict[str, Any]) -> None:
    parameters = inspect.signature(algorithm.__init__).parameters
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters.values()):
        return
    accepted = set(parameters) - _ZOO_SUPPLIED_KWARGS
    unknown = sorted(set(hyperparams) - accepted)
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown} for {algorithm.__name__}; accepted: {sorted(accepted)}")


@contextmanager
def _replaced(module: Any, name: str, value: Any) -> Iterator[None]:
    saved = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, saved)


@contextmanager
def _replaced_item(mapping: dict[str, Any], key: str, value: Any) -> Iterator[None]:
    saved = mapping[key]
    mapping[key] = value
    try:
        yield
    finally:
        mapping[key] = saved
