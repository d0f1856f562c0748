"""rl_zoo3's experiment manager, reading weight perturbation's configs and building its batch env."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import rl_zoo3.exp_manager
from rl_zoo3 import ALGOS
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.envs import make_batch_vec_env
from sb3_wp.zoo.configs import ALGO, DEFAULT_ENTRY, config_entries, describe_defaults, evaluate_string
from sb3_wp.zoo.errors import CONFIG_ERRORS, ConfigError, describe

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
    """

    batch_vec_env: bool = False
    n_threads: int | None = None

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
