"""``sb3-wp compare``: weight perturbation (Gaussian, shell, reshaped) against PPO and ARS on one env.

Every run is built by rl_zoo3's experiment manager from a zoo config entry, exactly as ``sb3-wp train``
builds it (same envs, wrappers, normalisation and hyperparameters): the env's entry in the packaged zoo
configs, updated by the variant's hyperparameters or replaced by an entry of the variant's own (the
``*-defaults`` variants), trained for the same budget of env steps. One callback scores every algorithm the
same way: the mean return of deterministic evaluation episodes on a separate env, at the start, every
``budget / n_evals`` env steps and at the end; the training wall-clock is timed with the evaluations left out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from contextlib import redirect_stdout
from copy import deepcopy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import yaml
from huggingface_sb3 import EnvironmentName
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, unwrap_vec_normalize, unwrap_vec_wrapper

from experiments.figures import _jsonable, check_cluster, close_figure, new_figure, run_tasks
from experiments.reproduce import (
    add_cluster_argument,
    add_evaluator_argument,
    check_evaluator_and_workers,
)
from experiments.stats import mean_std
from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.cli import ArgumentParser, int_at_least
from sb3_wp.distributions import NOISE_REGISTRY
from sb3_wp.zoo import (
    ALGO,
    DEFAULT_ENTRY,
    ConfigError,
    ZooExperimentManager,
    config_entries,
    entry_update_episodes,
    register,
    with_update_defaults,
    wp_hyperparams_from_ars,
    zoo_config,
)


class ZooEntry(dict):
    """
    A variant's whole zoo config entry: trained in place of the env's own entry (where the plain dict of a
    variant updates it), as rl_zoo3 trains an entry read from its file.
    """


#: Keys of an env's WP entry that make its task and its training env, not the algorithm's update.
TASK_KEYS = ("env_kwargs", "n_envs", "vec_env", "n_threads")


def _no_idle_sub_envs(entry: dict[str, Any]) -> dict[str, Any]:
    """
    :param entry: a WP entry (rl_zoo3's keys and WeightPerturbation's, those not left at their defaults)
    :return: ``{"n_envs": episodes of one update}`` if the entry runs more sub-envs than that, else nothing: a
        sub-env without a candidate steps on, and its steps count against the budget
    """
    n_episodes = entry_update_episodes(WeightPerturbation, entry)
    return {"n_envs": n_episodes} if entry.get("n_envs", 1) > n_episodes else {}


def ars_entry_for_wp(env_id: str) -> dict[str, Any]:
    """
    The update of the ``ars`` variant in weight perturbation's terms (:func:`~sb3_wp.zoo.wp_hyperparams_from_ars`),
    on no more sub-envs than the update has candidates, as ARS spends every step on a candidate.

    :param env_id: environment id with an ARS zoo config entry
    :return: hyperparameters replacing those of the env's WP entry
    """
    path = zoo_config("ars", env_id)
    entries = config_entries(path)
    if env_id not in entries:
        raise ConfigError(f"wp-ars: no {env_id!r} entry in {path}")
    hyperparams = wp_hyperparams_from_ars(entries[env_id])
    wp_entry = config_entries(zoo_config(ALGO, env_id)).get(env_id, {})
    return {**hyperparams, **_no_idle_sub_envs({**wp_entry, **hyperparams})}


def wp_defaults_entry(env_id: str) -> ZooEntry:
    """
    What ``sb3-wp train`` trains on an env without an entry of its own: the ``default`` entry of the packaged
    ``wp.yml`` and WeightPerturbation's defaults, written out (:func:`~sb3_wp.zoo.with_update_defaults`: a kept
    run is trained again when they change), here on the task and the training env of the env's own entry where it
    has one (its :data:`TASK_KEYS`: e.g. the locomotion entries' batch env), with no more sub-envs than the
    defaults' update has episodes.

    :param env_id: environment id
    :return: the whole entry
    """
    entries = config_entries(zoo_config(ALGO, env_id))
    own = entries.get(env_id, {})
    entry = {**with_update_defaults(entries[DEFAULT_ENTRY]), **{key: own[key] for key in TASK_KEYS if key in own}}
    return ZooEntry({**entry, **_no_idle_sub_envs(entry)})


def ars_defaults_entry(env_id: str) -> ZooEntry:
    """
    sb3-contrib ARS with its defaults, ``ARS("LinearPolicy", env)`` on one env as ``experiments/defaults.py``
    trains it, on the task of the env's ARS entry (its ``env_kwargs``, where it has any).

    :param env_id: environment id
    :return: the whole entry
    """
    own = config_entries(zoo_config("ars", env_id)).get(env_id, {})
    return ZooEntry(policy="LinearPolicy", **{key: own[key] for key in ("env_kwargs",) if key in own})


#: name -> (rl_zoo3 algorithm, hyperparameters updating its zoo config's entry for the env, or a
#: :class:`ZooEntry` replacing it, or a function of the env id that returns either)
VARIANTS: dict[str, tuple[str, dict[str, Any] | Callable[[str], dict[str, Any]]]] = {
    "wp": ("wp", {}),
    "wp-gaussian": ("wp", {"noise": "gaussian"}),
    "wp-shell": ("wp", {"noise": "shell"}),
    "wp-reshaped": ("wp", {"noise": "reshaped"}),
    "wp-ars": ("wp", ars_entry_for_wp),
    "wp-defaults": ("wp", wp_defaults_entry),
    "ppo": ("ppo", {}),
    "ars": ("ars", {}),
    "ars-defaults": ("ars", ars_defaults_entry),
}


def variant_hyperparams(variant: str, env_id: str) -> tuple[str, dict[str, Any]]:
    """
    :param variant: a key of :data:`VARIANTS`
    :param env_id: environment id
    :return: the variant's rl_zoo3 algorithm and its hyperparameters: a :class:`ZooEntry` replacing the env's zoo
        config entry, or a dict updating it
    """
    algo, hyperparams = VARIANTS[variant]
    hyperparams = hyperparams(env_id) if callable(hyperparams) else hyperparams
    return algo, ZooEntry(hyperparams) if isinstance(hyperparams, ZooEntry) else dict(hyperparams)


def variant_entry(variant: str, env_id: str) -> tuple[str, dict[str, Any]]:
    """
    :param variant: a key of :data:`VARIANTS`
    :param env_id: environment id
    :return: the variant's rl_zoo3 algorithm and the whole entry it trains: the env's entry in
        :func:`~sb3_wp.zoo.zoo_config` updated by the variant's hyperparameters, or the variant's own
        :class:`ZooEntry`
    """
    algo, hyperparams = variant_hyperparams(variant, env_id)
    if isinstance(hyperparams, ZooEntry):
        return algo, dict(hyperparams)
    path = zoo_config(algo, env_id)
    entries = config_entries(path)
    if env_id not in entries:
        raise ConfigError(f"{variant}: no {env_id!r} entry in {path}")
    return algo, {**entries[env_id], **hyperparams}


#: The three distributions against the baselines.
DEFAULT_VARIANTS = ["wp-gaussian", "wp-shell", "wp-reshaped", "ppo", "ars"]


@dataclass(frozen=True)
class Metric:
    """
    How runs on an env are scored: ``sign × mean evaluation return``.

    :param name: what the score is, for the table and the plots
    :param sign: +1 if the score is the return, -1 if it is a cost (the env's reward is its negative)
    :param threshold: score whose first crossing the table reports, in env steps (None: not reported)
    :param eval_env_kwargs: env arguments of the evaluation env only (e.g. evaluation noise off)
    """

    name: str
    sign: float = 1.0
    threshold: float | None = None
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def higher_is_better(self) -> bool:
        return self.sign > 0

    def reached(self, score: float) -> bool:
        """:return: whether ``score`` is at or past the threshold"""
        assert self.threshold is not None
        return score >= self.threshold if self.higher_is_better else score <= self.threshold


METRICS: dict[str, Metric] = {
    # Hanging still costs 4π² ≈ 39.5 (the env's docstring); a swing-up held to the end costs far less.
    "sb3_wp/CartPoleSwingUp-v0": Metric("episode cost", sign=-1.0, threshold=15.0),
    # v1 charges a stop touch as hanging for the time left: the same scale, the same mark.
    "sb3_wp/CartPoleSwingUp-v1": Metric("episode cost", sign=-1.0, threshold=15.0),
    # The starting smoothed square wave scores about 1.9 rad/J with the noise off: twice that is the mark.
    "sb3_wp/FlappingPlate-v0": Metric("efficiency (rad/J)", threshold=4.0, eval_env_kwargs={"noise_std": 0.0}),
    "sb3_wp/QuadraticBowl-v0": Metric("cost J(w)", sign=-1.0),
    # The locomotion suite: the thresholds of Mania, Guy & Recht (2018), Table 1.
    "Swimmer-v5": Metric("return", threshold=325.0),
    "Hopper-v5": Metric("return", threshold=3120.0),
    "HalfCheetah-v5": Metric("return", threshold=3430.0),
    "Walker2d-v5": Metric("return", threshold=4390.0),
    "Ant-v5": Metric("return", threshold=3580.0),
}


def metric_for(env_id: str, threshold: float | None = None) -> Metric:
    """
    :param env_id: environment id
    :param threshold: replaces the env's default threshold, if given
    :return: the env's metric (the plain return for envs without one)
    """
    metric = METRICS.get(env_id, Metric("return"))
    if threshold is None:
        return metric
    return Metric(metric.name, metric.sign, threshold, metric.eval_env_kwargs)


class LearningCurveRecorder(BaseCallback):
    """
    Evaluates the model at the start of training, every ``eval_every`` env steps and at the end.

    :param eval_env: the evaluation env (its normalisation statistics are synced from the training env)
    :param eval_every: env steps between evaluations
    :param n_eval_episodes: deterministic episodes per evaluation
    """

    def __init__(self, eval_env: VecEnv, eval_every: int, n_eval_episodes: int) -> None:
        super().__init__()
        self.eval_env = eval_env
        self.eval_every = eval_every
        self.n_eval_episodes = n_eval_episodes
        self.steps: list[int] = []
        self.seconds: list[float] = []
        self.returns: list[float] = []
        self.success_rates: list[float] = []
        #: per evaluation, how many of its episodes touched an end stop (None: the env does not report it)
        self.stop_episodes: list[int | None] = []
        #: per evaluation, training episodes finished so far (None: the training env keeps no Monitor)
        self.episodes: list[int | None] = []

    def _on_training_start(self) -> None:
        self._clock = time.perf_counter()
        self._eval_seconds = 0.0
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps[-1] + self.eval_every:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        # rl_zoo3 may call this twice (its learn() ends the first callback again): evaluate once.
        if self.steps and self.steps[-1] != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        started = time.perf_counter()
        self.steps.append(self.num_timesteps)
        self.seconds.append(started - self._clock - self._eval_seconds)
        self.episodes.append(self._training_episodes())
        sync_normalization(self.training_env, self.eval_env)
        successes: list[bool] = []
        # Per sub-env: None until the env reports end-stop contact, then whether this episode touched a stop.
        touching: list[bool | None] = [None] * self.eval_env.num_envs
        touched_episodes: list[bool] = []

        def record_success(step_locals: dict[str, Any], _: dict[str, Any]) -> None:
            env_index, info = step_locals["i"], step_locals["info"]
            if "touching_stop" in info:
                touching[env_index] = bool(touching[env_index]) or bool(info["touching_stop"])
            if step_locals["done"]:
                if "is_success" in info:
                    successes.append(bool(info["is_success"]))
                if touching[env_index] is not None:
                    touched_episodes.append(bool(touching[env_index]))
                    touching[env_index] = False

        returns, _ = evaluate_policy(
            self.model,
            self.eval_env,
            n_eval_episodes=self.n_eval_episodes,
            deterministic=True,
            return_episode_rewards=True,
            callback=record_success,
        )
        self.returns.append(float(np.mean(returns)))
        self.success_rates.append(float(np.mean(successes)) if successes else math.nan)
        self.stop_episodes.append(sum(touched_episodes) if touched_episodes else None)
        self._eval_seconds += time.perf_counter() - started

    def _training_episodes(self) -> int | None:
        # Every algorithm's training episodes pass through the batch env's VecMonitor or the sub-envs' Monitors
        # (rl_zoo3 wraps each one), whether the algorithm steps the VecEnv (PPO, WP) or runs its own loop on it (ARS).
        monitor = unwrap_vec_wrapper(self.training_env, VecMonitor)
        if monitor is not None:
            return monitor.episode_count
        try:
            return sum(len(returns) for returns in self.training_env.get_attr("episode_returns"))
        except AttributeError:
            return None


def sync_normalization(training_env: VecEnv, eval_env: VecEnv) -> None:
    """
    Give the evaluation env the training env's ``VecNormalize`` statistics, where the training env has a
    ``VecNormalize``, as SB3's ``EvalCallback`` does. Unlike SB3's ``sync_envs_normalization``, the two envs need
    not be wrapped alike below it: a batch env trains under a ``VecMonitor``, while the evaluation env is rl_zoo3's
    (a ``Monitor`` on each sub-env) for every algorithm, so that all are scored on the same env.

    :param training_env: the training env
    :param eval_env: the evaluation env
    """
    training = unwrap_vec_normalize(training_env)
    if training is None:
        return
    evaluation = unwrap_vec_normalize(eval_env)
    if evaluation is None:
        raise ValueError(f"the training env normalises its observations, the evaluation env {eval_env} does not")
    if hasattr(training, "obs_rms"):
        evaluation.obs_rms = deepcopy(training.obs_rms)
    evaluation.ret_rms = deepcopy(training.ret_rms)


def train_and_evaluate(
    env_id: str,
    variant: str,
    seed: int,
    budget: int,
    eval_every: int,
    n_eval_episodes: int,
    log_folder: str,
    evaluator: str | None = None,
    entry: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    Train one variant for one seed from its zoo config entry, recording its learning curve.

    :param env_id: environment id
    :param variant: a key of :data:`VARIANTS`
    :param seed: seed of the run
    :param budget: env steps to train for
    :param eval_every: env steps between evaluations (besides those at the start and the end)
    :param n_eval_episodes: episodes per evaluation
    :param log_folder: where rl_zoo3 writes the run (model, config, monitor files, ``train.log``)
    :param evaluator: candidate evaluator of a WP variant (None: the default)
    :param entry: the whole zoo entry to train (None: the variant's, :func:`variant_entry`)
    :return: the learning curve and its run's details
    """
    register()
    algo = VARIANTS[variant][0]
    entry = {**(variant_entry(variant, env_id)[1] if entry is None else entry), "n_timesteps": budget}
    if algo == ALGO and evaluator is not None:
        entry["evaluator"] = evaluator
    metric = metric_for(env_id)
    folder = Path(log_folder)
    folder.mkdir(parents=True, exist_ok=True)
    # rl_zoo3 reads the env's entry from a file, then updates it with the hyperparameters it is given: an empty
    # entry, updated with the whole of the run's (which may hold objects YAML cannot, e.g. wp-ars' reward offset).
    config = folder / "entry.yml"
    config.write_text(yaml.safe_dump({env_id: {}}))
    args = argparse.Namespace(algo=algo, env=env_id, seed=seed, n_timesteps=budget, hyperparams=entry)
    with open(folder / "train.log", "w") as log, redirect_stdout(log):
        manager = ZooExperimentManager(
            args,
            algo,
            env_id,
            str(folder),
            n_timesteps=budget,
            eval_freq=-1,
            log_interval=-1,
            hyperparams=dict(entry),
            seed=seed,
            verbose=0,
            config=str(config),
        )
        model, _ = manager.setup_experiment()
        manager.eval_env_kwargs = {**manager.env_kwargs, **metric.eval_env_kwargs}
        recorder = LearningCurveRecorder(manager.create_envs(1, eval_env=True), eval_every, n_eval_episodes)
        manager.callbacks.append(recorder)
        manager.learn(model)
        manager.save_trained_model(model)
    return {
        "variant": variant,
        "seed": seed,
        "steps": recorder.steps,
        "seconds": recorder.seconds,
        "returns": recorder.returns,
        "success_rates": recorder.success_rates,
        "stop_episodes": recorder.stop_episodes,
        "episodes": recorder.episodes,
        "n_eval_episodes": n_eval_episodes,
        "algo": algo,
        # The entry as rl_zoo3 saves it in the run's config.yml, readable (a wrapper's function by its repr).
        "entry": json.loads(json.dumps(entry, default=repr)),
    }


def steps_to_threshold(steps: np.ndarray, scores: np.ndarray, metric: Metric) -> float:
    """
    :param steps: env steps (or training episodes) of the evaluations
    :param scores: the metric at those steps
    :param metric: the metric, with a threshold
    :return: ``steps`` of the first evaluation at or past the threshold (NaN if never reached)
    """
    reached = [step for step, score in zip(steps, scores, strict=True) if metric.reached(score)]
    return float(reached[0]) if reached else math.nan


def band(curves: list[tuple[np.ndarray, np.ndarray]], n_points: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Mean ± std over runs whose curves were sampled at different x: interpolated onto a shared grid.

    :param curves: (x, y) of every run, x increasing
    :param n_points: points of the grid, from 0 to the smallest of the runs' last x
    :return: grid, mean, standard deviation (ddof=1)
    """
    grid = np.linspace(0.0, min(float(x[-1]) for x, _ in curves), n_points)
    mean, std = mean_std(np.stack([np.interp(grid, x, y) for x, y in curves]))
    return grid, mean, std


def _mean_std_text(values: list[float], digits: int = 3) -> str:
    finite = np.asarray([value for value in values if math.isfinite(value)])
    if len(finite) == 0:
        return "—"
    mean, std = mean_std(finite[:, None])
    return f"{mean[0]:.{digits}g} ± {std[0]:.{digits}g}"


def summarize(runs: list[dict[str, Any]], metric: Metric) -> list[dict[str, Any]]:
    """
    One table row per variant: final score, env steps to the threshold, success rate, end-stop contact, wall-clock.

    :param runs: results of :func:`train_and_evaluate`
    :param metric: how the runs are scored
    :return: rows, in the order the variants first appear in ``runs``
    """
    rows = []
    for variant in dict.fromkeys(run["variant"] for run in runs):
        mine = [run for run in runs if run["variant"] == variant]
        finals = [metric.sign * run["returns"][-1] for run in mine]
        per_100k = [1e5 * run["seconds"][-1] / run["steps"][-1] for run in mine]
        row = {
            "variant": variant,
            "seeds": len(mine),
            "final": finals,
            "success_rate": [run["success_rates"][-1] for run in mine],
            # Final evaluation: (episodes that touched an end stop, episodes), for envs that report it.
            "stop_episodes": [
                (run["stop_episodes"][-1], run["n_eval_episodes"])
                for run in mine
                if run.get("stop_episodes") and run["stop_episodes"][-1] is not None
            ],
            "seconds_per_100k_steps": per_100k,
        }
        if metric.threshold is not None:
            row["steps_to_threshold"] = [
                steps_to_threshold(np.asarray(run["steps"]), metric.sign * np.asarray(run["returns"]), metric)
                for run in mine
            ]
            # The same crossing counted in training episodes, as random-search papers report it.
            counted = [run for run in mine if None not in run.get("episodes", [None])]
            if counted:
                row["episodes_to_threshold"] = [
                    steps_to_threshold(np.asarray(run["episodes"]), metric.sign * np.asarray(run["returns"]), metric)
                    for run in counted
                ]
        rows.append(row)
    return rows


def markdown_table(rows: list[dict[str, Any]], metric: Metric, budget: int, eval_every: int) -> str:
    """
    :param rows: from :func:`summarize`
    :param metric: how the runs are scored
    :param budget: env steps of training
    :param eval_every: env steps between evaluations
    :return: the comparison as a markdown table (mean ± std over seeds)
    """
    has_success = any(math.isfinite(rate) for row in rows for rate in row["success_rate"])
    header = ["algorithm", "seeds", f"final {metric.name}"]
    has_episodes = any("episodes_to_threshold" in row for row in rows)
    if metric.threshold is not None:
        mark = f"{metric.name} {'≥' if metric.higher_is_better else '≤'} {metric.threshold:g}"
        header.append(f"env steps to {mark}")
        if has_episodes:
            header.append(f"training episodes to {mark}")
    has_stops = any(row["stop_episodes"] for row in rows)
    if has_success:
        header.append("final success rate")
    if has_stops:
        header.append("episodes that touched a stop")
    header.append("wall-clock s / 100k steps")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [row["variant"], str(row["seeds"]), _mean_std_text(row["final"])]
        if metric.threshold is not None:
            for key in ("steps_to_threshold", "episodes_to_threshold")[: 1 + has_episodes]:
                counts = row.get(key, [])
                reached = [count for count in counts if math.isfinite(count)]
                cells.append(f"{_mean_std_text(reached)} ({len(reached)}/{len(counts)} reached)")
        if has_success:
            cells.append(_mean_std_text(row["success_rate"], digits=2))
        if has_stops:
            touched, episodes = np.sum(row["stop_episodes"], axis=0, dtype=int) if row["stop_episodes"] else (0, 0)
            cells.append(f"{touched}/{episodes}")
        cells.append(_mean_std_text(row["seconds_per_100k_steps"]))
        lines.append("| " + " | ".join(cells) + " |")
    stops_note = "episodes that touched a stop: at the final evaluation, over all seeds; " if has_stops else ""
    lines.append("")
    lines.append(
        f"Budget {budget:g} env steps per run; final = last deterministic evaluation; mean ± std over seeds; "
        f"evaluations every {eval_every:g} env steps, so steps to the threshold are resolved to that; {stops_note}"
        "wall-clock is training only (evaluations excluded)."
    )
    return "\n".join(lines) + "\n"


def plot_curves(runs: list[dict[str, Any]], metric: Metric, title: str, path: Path) -> Path:
    """
    Learning curves vs env steps and vs wall-clock, mean ± 1 std over seeds.

    :param runs: results of :func:`train_and_evaluate`
    :param metric: how the runs are scored
    :param title: figure title
    :param path: the PNG to write
    :return: the path
    """
    figure, axes = new_figure(2)
    for variant in dict.fromkeys(run["variant"] for run in runs):
        mine = [run for run in runs if run["variant"] == variant]
        for axis, x_key in zip(axes, ("steps", "seconds"), strict=True):
            curves = [(np.asarray(run[x_key], float), metric.sign * np.asarray(run["returns"])) for run in mine]
            grid, mean, std = band(curves)
            (line,) = axis.plot(grid, mean, label=f"{variant} ({len(mine)} seeds)")
            axis.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    for axis, x_label in zip(axes, ("env steps", "training wall-clock (s)"), strict=True):
        axis.set(xlabel=x_label, ylabel=metric.name)
        if metric.threshold is not None:
            axis.axhline(metric.threshold, color="gray", linestyle=":", linewidth=1)
        axis.grid(alpha=0.3)
    axes[0].legend()
    figure.suptitle(title)
    figure.savefig(path, dpi=130)
    close_figure(figure)
    return path


def default_budget(env_id: str) -> int:
    """
    :param env_id: environment id
    :return: ``n_timesteps`` of the env's entry in the packaged ``wp.yml``
    """
    path = zoo_config("wp", env_id)
    entries = config_entries(path)
    if env_id not in entries:
        raise ConfigError(f"no --budget given and no {env_id!r} entry in {path} to take it from")
    return int(float(entries[env_id]["n_timesteps"]))


def compare(
    env_id: str,
    variants: list[str],
    seeds: int,
    budget: int,
    out: Path,
    workers: int = 1,
    n_evals: int = 10,
    n_eval_episodes: int = 5,
    threshold: float | None = None,
    evaluator: str | None = None,
    resume: bool = False,
    cluster: str | None = None,
) -> dict[str, Path]:
    """
    Train every variant for every seed, then write the curves (PNG), the table (markdown) and all numbers (JSON).

    :param env_id: environment id
    :param variants: keys of :data:`VARIANTS`
    :param seeds: seeds per variant (0 … seeds - 1)
    :param budget: env steps per run
    :param out: output folder
    :param workers: worker processes
    :param n_evals: evaluations per run (plus one at the start)
    :param n_eval_episodes: episodes per evaluation
    :param threshold: replaces the env's default threshold of its metric
    :param evaluator: candidate evaluator of the WP variants (e.g. ``"ray"``; None: the default)
    :param resume: keep every finished run's curve in ``out/results`` (small JSON files, one per run) and read
        back those already there with the same env, variant, seed, budget, evaluations, evaluator and whole zoo
        entry, so a stopped comparison continues where it stopped; a run whose entry has changed since (an
        edited zoo config or variant) is trained again. The models and logs go to ``out/runs``, which git
        ignores under ``docs/figures``: the results may be kept in the repository, the rest is not
    :param cluster: run every run as a Ray task there (``"local"``, ``"auto"`` or ``"HOST:PORT"``,
        :func:`~experiments.figures.run_tasks`); None: in ``workers`` local processes
    :return: the files written, by kind
    """
    check_cluster(cluster, workers, evaluator)
    metric = metric_for(env_id, threshold)
    env_name = EnvironmentName(env_id)
    eval_every = max(1, budget // n_evals)
    entries = {variant: variant_entry(variant, env_id)[1] for variant in variants}
    tasks = [
        dict(
            env_id=env_id,
            variant=variant,
            seed=seed,
            budget=budget,
            eval_every=eval_every,
            n_eval_episodes=n_eval_episodes,
            log_folder=str(out / "runs" / variant / f"seed_{seed}"),
            evaluator=evaluator,
            entry=entries[variant],
        )
        for variant in variants
        for seed in range(seeds)
    ]
    start = time.perf_counter()
    cache = out / "results" if resume else None
    # A kept run is named by what it trained, not by where its logs went: a copy of OUT elsewhere resumes too.
    runs = run_tasks(
        train_and_evaluate,
        tasks,
        workers,
        desc=f"compare {env_id}",
        cache=cache,
        cluster=cluster,
        uncached=("log_folder",),
    )
    wall_time = time.perf_counter() - start
    rows = summarize(runs, metric)
    paths = {
        "png": plot_curves(runs, metric, f"{env_id}: {budget:g} env steps", out / f"compare_{env_name}.png"),
        "table": out / f"compare_{env_name}.md",
        "json": out / f"compare_{env_name}.json",
    }
    paths["table"].write_text(markdown_table(rows, metric, budget, eval_every))
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    report = {
        "env_id": env_id,
        "metric": {"name": metric.name, "sign": metric.sign, "threshold": metric.threshold},
        "budget": budget,
        "seeds": seeds,
        "workers": workers,
        "cluster": cluster,
        "n_evals": n_evals,
        "n_eval_episodes": n_eval_episodes,
        "wall_time_s": round(wall_time, 1),
        "machine": machine,
        "rows": rows,
        "runs": runs,
    }
    paths["json"].write_text(json.dumps(_jsonable(report), indent=1) + "\n")
    return paths


def main(argv: list[str] | None = None) -> int:
    """
    ``sb3-wp compare --env ENV [--algos ...] [--seeds N] [--budget STEPS] [--out DIR] [--workers K] [--cluster C]``.

    :param argv: arguments after ``compare``
    :return: exit code
    """
    parser = ArgumentParser(prog="sb3-wp compare", description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True, help="environment id (with entries in the packaged zoo configs)")
    parser.add_argument(
        "--algos",
        nargs="+",
        choices=list(VARIANTS),
        default=DEFAULT_VARIANTS,
        help="what to train: 'wp' is the zoo entry as it stands, wp-<noise> the entry with that noise, wp-ars the "
        "entry with the update of the env's ARS entry, wp-defaults WeightPerturbation's defaults (on the entry's "
        "env), ars-defaults sb3-contrib ARS's defaults "
        f"(default: {' '.join(DEFAULT_VARIANTS)})",
    )
    parser.add_argument("--seeds", type=int_at_least(1), default=5, help="seeds per algorithm")
    parser.add_argument("--budget", type=int_at_least(1), default=None, help="env steps per run (default: wp.yml's)")
    parser.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder")
    parser.add_argument(
        "--workers",
        type=int_at_least(1),
        default=1,
        help="worker processes (with --cluster local: the CPUs of its Ray)",
    )
    parser.add_argument("--n-evals", type=int_at_least(1), default=10, help="evaluations per run, besides the first")
    parser.add_argument("--eval-episodes", type=int_at_least(1), default=5, help="episodes per evaluation")
    parser.add_argument("--threshold", type=float, default=None, help="metric threshold for 'env steps to threshold'")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep every finished run in OUT/results and read back those already there with the same settings and "
        "zoo entry (a stopped comparison continues; a run whose entry changed is trained again)",
    )
    add_evaluator_argument(parser)
    add_cluster_argument(parser)
    args = parser.parse_args(argv)
    check_evaluator_and_workers(parser, args)
    try:
        budget = args.budget or default_budget(args.env)
        _check_runs(args.env, args.algos)
        start = time.perf_counter()
        paths = compare(
            args.env, args.algos, args.seeds, budget, args.out, args.workers, args.n_evals, args.eval_episodes,
            args.threshold, args.evaluator, args.resume, args.cluster,
        )  # fmt: skip
    except ConfigError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    print(f"compare {args.env}: {time.perf_counter() - start:.1f} s, wrote {', '.join(map(str, paths.values()))}")
    print(paths["table"].read_text())
    return 0


def _check_runs(env_id: str, variants: list[str]) -> None:
    """Fail fast, before any worker starts, on an env or algorithm without a zoo config entry."""
    if env_id not in gymnasium.registry:
        raise ConfigError(f"unknown env id {env_id!r}")
    for variant in variants:
        _, entry = variant_entry(variant, env_id)
        if entry.get("noise", "gaussian") not in NOISE_REGISTRY:
            raise ConfigError(f"{variant}: noise {entry['noise']!r} is not available")
