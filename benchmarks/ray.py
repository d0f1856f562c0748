"""Updates per second through Ray workers, the driver's share of an update, and a speed-up model up to 1,000 workers.

Measured, on the cart-pole (``SWINGUP_CONFIG``: 17 candidates of 200 steps on 17 envs) and the flapping
plate (``PLATE_CONFIG``: 5 open-loop candidates of 600 steps):

- updates/s of the local evaluator (``VecEnvEvaluator``, resp. the open-loop fast path), of
  ``evaluator="ray"`` with 1 worker and with 2 workers (each worker gets its share of the envs), runs
  interleaved, medians of the repeats;
- the driver's time per update outside the workers: serialising the calls (pickling the candidates
  and the results as Ray does), scheduling (the rest of the time from submitting the calls until
  the slowest worker's result is back, minus that worker's own time) and the update itself
  (sampling, the weight update, the callbacks' replay of the episodes).

Modelled (Amdahl, a population of K = 1,000 candidates of one episode each, as evolution strategies
run): the driver calls the relays of ``ceil(W / g)`` groups of ``g = ceil(sqrt(W))`` workers, and the first
relay calls its ``g - 1`` members (``sb3_wp.evaluation.ray_workers.worker_groups``), so
``T(W) = driver(K) + ceil(W / g) · per_call + (g - 1) · per_member + ceil(K / W) · episode``, speed-up
``T(1) / T(W)``, for the cart-pole and for a 10,000-parameter MLP (``MlpPolicy``, ``net_arch=[90, 90]``,
10,356 parameters) on HalfCheetah-v5. ``driver(K)`` (sampling, serialisation and update for K candidates) and
``episode`` are measured on this machine; ``per_call`` (the driver's cost per call) and ``per_member`` (a
relay's cost per member) are fitted by ``--driver-scaling`` (without its results, both are the measured
2-worker scheduling cost ÷ 2); everything beyond the measured workers is extrapolation.

Measured too, a seed-level study: independent cart-pole runs as Ray tasks (``experiments.figures.run_tasks``
with ``cluster="local"``) on a local Ray of 1 CPU and of 2 CPUs, interleaved, the ratio of their wall times.

``--driver-scaling`` measures instead the driver's time per update (the CPU time of the driver process over the
update, its Ray threads included: sampling, the object store, scheduling, gathering, the update; beside it the
update's wall time less the slowest worker's own time, which on a machine with fewer cores than actors also holds
the other workers' turns on the cores) on a cost-free env with HalfCheetah's spaces and the MLP's 10,356
parameters, against the number of actors W at K = 1,000 candidates and against K at the largest W, and each
relay's CPU time relaying its members' calls (``RayEvaluator.last_timings["relays"]``); fits ``per_call`` (the
driver's slope against its calls, ``ceil(W / g)``), ``per_member`` (the relays' slope against their members)
and the per-candidate cost (the driver's slope against K) by least squares, and publishes them
(``benchmarks/results/ray_driver.json``). The main run's model takes ``per_call``, ``per_member`` and the MLP's
``driver(K)`` from that fit when the file is there.

    python -m benchmarks.ray [--repeats 5] [--updates 3] [--study-repeats 3] [--study-runs 4] [--study-updates 20]
    python -m benchmarks.ray --driver-scaling [--workers-list 1,2,4,8,16] [--candidates-list 100,300,1000]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import ray
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from benchmarks.common import (
    RESULTS,
    ROOT,
    Target,
    add_from_results,
    conditions_text,
    end_conditions,
    interleaved,
    median,
    publish,
    read_json,
    start_conditions,
)
from experiments.figures import run_tasks
from experiments.plate import PLATE_CONFIG
from experiments.swingup import ENV_KEYS, SWINGUP_CONFIG
from experiments.swingup import make_model as swingup_model
from sb3_wp import WeightPerturbation
from sb3_wp.cli import int_at_least
from sb3_wp.evaluation.base import SeededCandidates, queue_clock, replay_episodes, sample_candidates
from sb3_wp.evaluation.ray_workers import RayEvaluator, job_seeds, worker_groups
from sb3_wp.rng import NoiseTable

TARGETS = {"ray_2_over_ray_1": Target(1.6), "ray_1_over_local": Target(0.9)}
#: A seed-level study on a local Ray of 2 CPUs ÷ 1 CPU.
STUDY_TARGET = Target(1.8)
#: The driver's time per update of K = :data:`POPULATION` MLP candidates (seconds).
DRIVER_TARGET = Target(0.030, at_most=True)
#: The model's speed-up at :data:`MAX_WORKERS` workers, by the curve's name up to its first space.
MODEL_TARGETS = {"MLP": Target(500), "cart-pole": Target(50)}
FIGURE = ROOT / "docs" / "figures" / "ray_scaling.png"
POPULATION = 1_000
MAX_WORKERS = 1_000
MLP_TASK = ("HalfCheetah-v5", {"net_arch": [90, 90]})
TASKS = {
    "cart-pole": ("sb3_wp/CartPoleSwingUp-v0", SWINGUP_CONFIG),
    "plate": ("sb3_wp/FlappingPlate-v0", PLATE_CONFIG),
}


#: ``--driver-scaling``'s actor counts and populations, by default.
DRIVER_WORKERS = (1, 2, 4, 8, 16)
DRIVER_POPULATIONS = (100, 300, 1_000)


class CostFreeEnv(gym.Env):
    """One-step episodes that cost nothing, with HalfCheetah's spaces: the MLP of :data:`MLP_TASK` acts on it."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(17), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.zeros(17), 0.0, True, False, {}


def driver_model(num_workers: int, n_candidates: int) -> WeightPerturbation:
    """The MLP on the cost-free env, ``n_candidates`` candidates (Eq. 1, no baseline) on ``num_workers`` actors."""
    envs_per_worker = math.ceil(n_candidates / num_workers)  # each worker's jobs in one vector step
    model = WeightPerturbation(
        "MlpPolicy", make_vec_env(CostFreeEnv, n_envs=1, seed=0), seed=0, n_perturbations=n_candidates,
        policy_kwargs=MLP_TASK[1], learning_rate=1.0, noise_kwargs={"sigma": 0.1}, baseline="none",
        antithetic=False, fitness_shaping="none", normalize_observations=False, evaluator="ray",
        evaluator_kwargs={"num_workers": num_workers, "envs_per_worker": envs_per_worker, "env_id": CostFreeEnv},
    )  # fmt: skip
    return model


def driver_scaling(workers: list[int], populations: list[int], n_updates: int) -> dict[str, Any]:
    """
    The driver's time per update against the actors (at K = :data:`POPULATION`, or the largest K asked for) and
    against K (at the most actors), medians over ``n_updates`` updates after the first.

    :param workers: actor counts
    :param populations: candidate counts K
    :param n_updates: updates timed per point
    :return: one row per point, with the parameter count
    """
    pickle_this_module_by_value()
    population = POPULATION if POPULATION in populations else max(populations)
    points = [(count, population) for count in workers]
    points += [(max(workers), count) for count in populations if count != population]
    rows, n_params = [], None
    ray.init(num_cpus=max(workers), include_dashboard=False, log_to_driver=False)
    try:
        for num_workers, n_candidates in points:
            timer = UpdateTimer(driver_model(num_workers, n_candidates), n_updates + 1)
            timer()
            timings = timer.timings[1:]
            update = [timing["update"] for timing in timings]
            slowest = [max(timing["workers"]) for timing in timings]
            driver = [timing["driver_cpu"] for timing in timings]
            # The groups called are those of every update: the same workers get jobs in each.
            called = timings[0]["relays"]
            rows.append(
                {
                    "workers": num_workers,
                    "candidates": n_candidates,
                    "driver_calls": len(called),
                    "update_s": median(update),
                    "workers_slowest_s": median(slowest),
                    "driver_wall_s": median([total - worker for total, worker in zip(update, slowest)]),
                    "driver_s": median(driver),
                    "driver_per_update_s": driver,
                    "relays": [
                        {
                            "members": relay["members"],
                            "seconds": median([timing["relays"][index]["seconds"] for timing in timings]),
                        }
                        for index, relay in enumerate(called)
                    ],
                }
            )
            n_params = timer.model.policy.n_params
            timer.model.evaluator.close()
    finally:
        ray.shutdown()
    return {
        "n_params": n_params,
        "updates_per_point": n_updates,
        "population": population,
        "points": rows,
        "fit": driver_fit(rows, population),
    }


def pickle_this_module_by_value() -> None:
    """Ray's workers get this module's functions by value: run as a script it is ``__main__``, not importable."""
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def fit_line(x: list[float], y: list[float]) -> tuple[float, float]:
    """:return: the slope and intercept of the least-squares line through the points ``(x, y)``"""
    slope, intercept = np.polyfit(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), 1)
    return float(slope), float(intercept)


def driver_fit(points: list[dict[str, Any]], population: int) -> dict[str, float]:
    """
    The driver's costs fitted to the medians of :func:`driver_scaling`'s points.

    :param points: its rows
    :param population: the K of its points against W
    :return: ``per_call_s`` and ``driver_s`` (slope and intercept of the driver's time against its calls at
        K = ``population``: the driver's time without any call), ``per_member_s`` and ``relay_fixed_s`` (slope and
        intercept of a relay's time against its members, every relay of the points at K = ``population``),
        ``per_candidate_s`` and ``fixed_s`` (slope and intercept of the driver's time against K at the most
        actors); a line is left out where its points have fewer than two distinct abscissae
    """
    fit: dict[str, float] = {}
    against_workers = [row for row in points if row["candidates"] == population]
    if len({row["driver_calls"] for row in against_workers}) >= 2:
        fit["per_call_s"], fit["driver_s"] = fit_line(
            [row["driver_calls"] for row in against_workers], [row["driver_s"] for row in against_workers]
        )
    relays = [relay for row in against_workers for relay in row["relays"]]
    if len({relay["members"] for relay in relays}) >= 2:
        fit["per_member_s"], fit["relay_fixed_s"] = fit_line(
            [relay["members"] for relay in relays], [relay["seconds"] for relay in relays]
        )
    most = max(row["workers"] for row in points)
    against_candidates = [row for row in points if row["workers"] == most]
    if len({row["candidates"] for row in against_candidates}) >= 2:
        fit["per_candidate_s"], fit["fixed_s"] = fit_line(
            [row["candidates"] for row in against_candidates], [row["driver_s"] for row in against_candidates]
        )
    return fit


def driver_target_row(result: dict[str, Any]) -> str:
    """:return: the table row of :data:`DRIVER_TARGET`, judged on every update at the fewest actors at K = 1,000"""
    label = f"driver per update, K = {POPULATION}"
    bound = f"{'≤' if DRIVER_TARGET.at_most else '≥'} {1e3 * DRIVER_TARGET.bound:g} ms"
    at_population = [row for row in result["points"] if row["candidates"] == POPULATION]
    if not at_population:
        return f"| {label} | no point at K = {POPULATION} | {bound} | not measured |"
    row = min(at_population, key=lambda point: point["workers"])
    status = DRIVER_TARGET.status(row["driver_per_update_s"])
    return f"| {label}, {row['workers']} actor(s) | {1e3 * row['driver_s']:.1f} ms | {bound} | {status} |"


def driver_markdown(result: dict[str, Any]) -> str:
    """:return: the docs section of a stored ``--driver-scaling`` result"""
    workers = ",".join(str(count) for count in sorted({row["workers"] for row in result["points"]}))
    populations = ",".join(str(count) for count in sorted({row["candidates"] for row in result["points"]}))
    lines = [
        f"`python -m benchmarks.ray --driver-scaling --workers-list {workers} --candidates-list {populations} "
        f"--updates {result['updates_per_point']}` (results in `benchmarks/results/ray_driver.json`). The driver's "
        "time per update is the CPU time of the driver process over the update, its Ray threads included "
        "(sampling, the object store, scheduling, gathering, the update): the part that stays serial however many "
        "machines run the workers. Beside it, the update's wall time less the slowest worker's own time (its jobs, "
        "their candidates rebuilt from the update's seed included), which, with more actors than cores, also holds "
        "the other workers' turns on the cores. On a cost-free env with HalfCheetah's spaces and the MLP of "
        f"{result['n_params']} parameters, each worker stepping its share of the candidates in one vector step; "
        f"medians of {result['updates_per_point']} updates per point after the first (against W at K = "
        f"{result['population']}, against K at the most actors). The target is met where every update meets it. "
        "The driver calls one relay per group of `g = ceil(sqrt(W))` workers, and each relay calls its group's "
        "other members: the relays' CPU time submitting their members' calls and gathering their results (their "
        "own jobs aside), in the relays' processes, is the last column, one value per relay.",
        "",
        conditions_text(result),
        "",
        "| actors W | candidates K | driver calls | update (ms) | slowest worker (ms) "
        "| update less slowest worker (ms) | driver CPU (ms) | relays: members, CPU (ms) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in result["points"]:
        relays = ", ".join(f"{relay['members']}: {1e3 * relay['seconds']:.2f}" for relay in row["relays"])
        lines.append(
            f"| {row['workers']} | {row['candidates']} | {row['driver_calls']} | {1e3 * row['update_s']:.1f} | "
            f"{1e3 * row['workers_slowest_s']:.1f} | {1e3 * row['driver_wall_s']:.1f} | {1e3 * row['driver_s']:.1f} "
            f"| {relays} |"
        )
    fit = result["fit"]
    lines += ["", "| quantity | measured | target | |", "| --- | --- | --- | --- |", driver_target_row(result), ""]
    fitted = []
    if "per_call_s" in fit:
        fitted.append(
            f"against the driver's calls at K = {result['population']}: `driver = {1e3 * fit['driver_s']:.2f} ms + "
            f"calls · {1e3 * fit['per_call_s']:.3f} ms` (`per_call` {1e3 * fit['per_call_s']:.3f} ms)"
        )
    if "per_member_s" in fit:
        fitted.append(
            f"a relay against its members at K = {result['population']}: `relay = "
            f"{1e3 * fit['relay_fixed_s']:.3f} ms + members · {1e3 * fit['per_member_s']:.3f} ms` (`per_member` "
            f"{1e3 * fit['per_member_s']:.3f} ms)"
        )
    if "per_candidate_s" in fit:
        most = max(row["workers"] for row in result["points"])
        fitted.append(
            f"against K at W = {most}: `driver = {1e3 * fit['fixed_s']:.2f} ms + K · "
            f"{1e6 * fit['per_candidate_s']:.2f} µs` (per candidate {1e6 * fit['per_candidate_s']:.2f} µs)"
        )
    if fitted:
        lines.append("Least-squares lines through the medians (`numpy.polyfit`, degree 1): " + "; ".join(fitted) + ".")
    else:
        lines.append("Too few distinct W or K to fit a line.")
    if "per_call_s" in fit:
        lines += ["", call_line_reading(result)]
    return "\n".join(lines)


def call_line_reading(result: dict[str, Any]) -> str:
    """:return: how far the driver's points against its calls lie from their line, and why they can"""
    fit = result["fit"]
    against_calls = [row for row in result["points"] if row["candidates"] == result["population"]]
    worst = max(
        against_calls, key=lambda row: abs(row["driver_s"] - fit["driver_s"] - row["driver_calls"] * fit["per_call_s"])
    )
    on_line = fit["driver_s"] + worst["driver_calls"] * fit["per_call_s"]
    return (
        f"The points lie up to {1e3 * abs(worst['driver_s'] - on_line):.1f} ms off the driver's line (W = "
        f"{worst['workers']}: {1e3 * worst['driver_s']:.1f} ms measured, {1e3 * on_line:.1f} ms on the line, its "
        f"updates within {1e3 * (max(worst['driver_per_update_s']) - min(worst['driver_per_update_s'])):.1f} ms of "
        "each other): the driver's CPU time over an update also holds what its Ray threads do while it waits for "
        "the relays, which grows with the wait (the update column) rather than with the calls, and the line does "
        "not tell the two apart. The relays' times hold the same share of their own waits for their members."
    )


def integer_list(minimum: int) -> Callable[[str], list[int]]:
    """An argparse ``type`` for a comma-separated list of integers, each at least ``minimum``."""
    parse_one = int_at_least(minimum)

    def parse(text: str) -> list[int]:
        try:
            return [parse_one(part) for part in text.split(",")]
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected comma-separated integers >= {minimum}, got {text!r}") from None

    return parse


def make_model(env_id: str, config: dict[str, Any], num_workers: int | None) -> WeightPerturbation:
    """The task's model, evaluated locally (``num_workers=None``) or on that many Ray workers."""
    env = make_vec_env(env_id, n_envs=config["n_envs"], seed=0)
    hyperparameters = {key: value for key, value in config.items() if key not in ENV_KEYS}
    if num_workers is not None:
        hyperparameters.update(evaluator="ray", evaluator_kwargs={"num_workers": num_workers})
    return WeightPerturbation(env=env, seed=0, **hyperparameters)


class UpdateTimer:
    """Runs updates on one model and keeps, per update, its wall time and the Ray evaluator's timings."""

    def __init__(self, model: WeightPerturbation, n_updates: int) -> None:
        self.model, self.n_updates = model, n_updates
        self.timings: list[dict[str, Any]] = []
        self._spans: dict[str, Any] = {}
        self._evaluate = model.evaluate_candidates
        model.evaluate_candidates = self._timed_evaluate
        model.learn(1)  # starts the workers, builds the evaluator

    def _timed_evaluate(self, *args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        result = self._evaluate(*args, **kwargs)
        self._spans["evaluate"] = time.perf_counter() - start
        return result

    def __call__(self) -> float:
        for _ in range(self.n_updates):
            self._spans = {}
            start, start_cpu = time.perf_counter(), time.process_time()
            self.model.learn(1, reset_num_timesteps=False)
            self._spans["update"] = time.perf_counter() - start
            # The driver process's own CPU time, its Ray threads included: what stays serial with any number of
            # machines, where the wall time on a few cores also holds the workers' share of the same cores.
            self._spans["driver_cpu"] = time.process_time() - start_cpu
            if isinstance(self.model.evaluator, RayEvaluator):
                self._spans.update(self.model.evaluator.last_timings)
            self.timings.append(self._spans)
        return self.n_updates / sum(timing["update"] for timing in self.timings[-self.n_updates :])


def serialisation_seconds(model: WeightPerturbation, n_candidates: int) -> float:
    """
    Pickling and unpickling one update's calls and results as Ray's serialiser does (cloudpickle, protocol 5): the
    seeded candidates (weights, distribution, seed) sent once, the job seeds, and the returns, lengths, infos
    and final observations sent back.
    """
    weights = model.policy.flat_parameters().to(th.float64)
    candidates = SeededCandidates(weights, model.distribution.snapshot(), 0, n_candidates, False, False, None)
    seeds = job_seeds(0, n_candidates)
    obs_shape = model.observation_space.shape
    results = (np.zeros(n_candidates), np.zeros(n_candidates, dtype=np.int64), [{"episode": {}}] * n_candidates)
    payload = (candidates, seeds, results, np.zeros((n_candidates, *obs_shape)))
    start = time.perf_counter()
    for _ in range(5):
        ray.cloudpickle.loads(ray.cloudpickle.dumps(payload, protocol=5))
    return (time.perf_counter() - start) / 5


def driver_seconds(model: WeightPerturbation, n_candidates: int) -> dict[str, float]:
    """
    The driver's own work for one update of ``n_candidates`` candidates, without evaluating any:
    sampling (one seed, as on Ray), job seeds, the weight update (one pass over the noise table's rows), the
    episodes' replay to the callbacks, serialisation.
    """
    if model.ep_info_buffer is None:
        model.learn(0)  # sets up the episode buffers the replay fills, without any update
    weights = model.policy.flat_parameters().to(th.float64)
    table = NoiseTable()
    # Returns that are not all 0: rows of coefficient 0 are skipped by the update's pass.
    returns = np.random.default_rng(0).standard_normal(n_candidates)
    start = time.perf_counter()
    candidates = sample_candidates(model.distribution, weights, n_candidates, False, False, model.rng, table)
    job_seeds(0, n_candidates)
    sampled = time.perf_counter()
    kept = np.arange(n_candidates)
    update = candidates.weighted_sum(th.as_tensor(returns), kept) / n_candidates
    model.distribution.update(update, candidates.perturbations(kept), th.as_tensor(returns), 0.0)
    infos = [{"episode": {"r": 0.0, "l": 1, "t": 0.0}}] * n_candidates

    def on_step(n_env_steps: int, step_locals: dict[str, Any]) -> bool:
        model._update_info_buffer(step_locals["infos"], step_locals["dones"])
        return True

    one_step_each = queue_clock(np.ones(n_candidates, dtype=np.int64), n_candidates, count_idle=True)
    replay_episodes(on_step, one_step_each, returns, infos, np.zeros((n_candidates, 1)))
    updated = time.perf_counter()
    return {
        "sample": sampled - start,
        "update": updated - sampled,
        "serialise": serialisation_seconds(model, n_candidates),
    }


def measure_task(env_id: str, config: dict[str, Any], repeats: int, n_updates: int) -> dict[str, Any]:
    timers = {
        "local": UpdateTimer(make_model(env_id, config, None), n_updates),
        "ray_1": UpdateTimer(make_model(env_id, config, 1), n_updates),
        "ray_2": UpdateTimer(make_model(env_id, config, 2), n_updates),
    }
    rates = interleaved(timers, repeats)
    result: dict[str, Any] = {
        name: {"updates_per_s": values, "median": median(values)} for name, values in rates.items()
    }
    result["ray_2_over_ray_1"] = result["ray_2"]["median"] / result["ray_1"]["median"]
    result["ray_1_over_local"] = result["ray_1"]["median"] / result["local"]["median"]
    model = timers["ray_1"].model
    n_candidates = model.n_candidates + 1
    serialise = serialisation_seconds(model, n_candidates)
    for name in ("ray_1", "ray_2"):
        timings = timers[name].timings[1:]  # the first update after start-up is not representative
        slowest = [max(timing["workers"]) for timing in timings]
        per_update = {
            "update": median([timing["update"] for timing in timings]),
            "workers_slowest": median(slowest),
            "submit": median([timing["submit"] for timing in timings]),
            "scheduling": median(
                [timing["submit"] + timing["wait"] - worker - serialise for timing, worker in zip(timings, slowest)]
            ),
            "serialise": serialise,
            "driver_update": median([timing["update"] - timing["evaluate"] for timing in timings]),
            "episode": median(slowest) / math.ceil(n_candidates / int(name[-1])),
        }
        result[name]["driver_split_s"] = per_update
    for timer in timers.values():
        if isinstance(timer.model.evaluator, RayEvaluator):
            timer.model.evaluator.close()
    return result


def mlp_episode_seconds(repeats: int) -> tuple[float, dict[str, float], int]:
    """Per-episode worker time of the 10,000-parameter MLP on HalfCheetah, and the driver's costs at K = 1,000."""
    env_id, policy_kwargs = MLP_TASK
    env = make_vec_env(env_id, n_envs=1, seed=0)
    model = WeightPerturbation(
        "MlpPolicy", env, seed=0, n_perturbations=3, policy_kwargs=policy_kwargs, evaluator="ray",
        evaluator_kwargs={"num_workers": 1}, learning_rate=1.0, noise_kwargs={"sigma": 0.1}, baseline="value",
        antithetic=False, fitness_shaping="none", normalize_observations=False,
    )  # fmt: skip
    model.learn(1)
    episodes = []
    for _ in range(repeats):
        model.learn(1, reset_num_timesteps=False)
        timings = model.evaluator.last_timings
        episodes.append(max(timings["workers"]) / (model.n_candidates + 1))
    driver = driver_seconds(model, POPULATION)
    n_params = model.policy.n_params
    model.evaluator.close()
    return median(episodes), driver, n_params


def study_run(seed: int, n_updates: int) -> int:
    """
    One seed of a cart-pole study: ``n_updates`` updates of ``SWINGUP_CONFIG``.

    :return: the env steps it took
    """
    model = swingup_model(seed)
    for _ in range(n_updates):
        model.learn(1, reset_num_timesteps=False)
    return model.num_timesteps


def study_seconds(num_cpus: int, runs: int, n_updates: int) -> float:
    """
    Wall time of a study of ``runs`` seeds through ``run_tasks`` on a local Ray of ``num_cpus`` CPUs (as
    ``--cluster local --workers num_cpus`` starts it), its workers started beforehand by one short run each: a
    study pays Ray's start once, whatever its length.
    """
    ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        warm_up = [{"seed": runs + index, "n_updates": 1} for index in range(num_cpus)]
        run_tasks(study_run, warm_up, num_cpus, desc="study warm-up", cluster="local")
        tasks = [{"seed": seed, "n_updates": n_updates} for seed in range(runs)]
        start = time.perf_counter()
        run_tasks(study_run, tasks, num_cpus, desc=f"study on {num_cpus} CPU(s)", cluster="local")
        return time.perf_counter() - start
    finally:
        ray.shutdown()


def measure_study(runs: int, n_updates: int, repeats: int) -> dict[str, Any]:
    """The study's wall time on 1 and on 2 CPUs, interleaved over ``repeats`` rounds, and their ratios."""
    pickle_this_module_by_value()
    seconds = interleaved(
        {str(cpus): (lambda cpus=cpus: study_seconds(cpus, runs, n_updates)) for cpus in (1, 2)}, repeats
    )
    return {
        "repeats": repeats,
        "runs": runs,
        "updates_per_run": n_updates,
        "seconds": seconds,
        "ratios": [one / two for one, two in zip(seconds["1"], seconds["2"])],
        "ratio_of_medians": median(seconds["1"]) / median(seconds["2"]),
    }


def fitted_constants(curves: dict[str, dict[str, float]], sweep: dict[str, Any] | None) -> str:
    """
    Put the ``--driver-scaling`` fit into the model's ``curves`` where it has it: ``per_call`` and ``per_member``
    for every curve, and the MLP's ``driver(K)`` (the fit's driver time without any call, measured at
    K = :data:`POPULATION`).

    :return: where the constants came from, for the page
    """
    fit = {} if sweep is None else sweep["fit"]
    if "per_call_s" not in fit or "per_member_s" not in fit:
        return (
            "the 2-worker scheduling cost of the cart-pole ÷ 2, one driver call and one relay call "
            "(no `--driver-scaling` fit stored)"
        )
    for name, parts in curves.items():
        parts["per_call"], parts["per_member"] = fit["per_call_s"], fit["per_member_s"]
        if name.startswith("MLP") and sweep["population"] == POPULATION:
            # A driver's time is not negative: a noisy fit's intercept below 0 counts as none.
            parts["driver"] = max(fit["driver_s"], 0.0)
    return f"the `--driver-scaling` fit of {sweep['conditions']['date']} (`benchmarks/results/ray_driver.json`)"


def serial_calls(workers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:return: the driver's calls and the first (largest) group's members, for each worker count of ``workers``"""
    groups = [worker_groups(int(count)) for count in workers]
    return np.array([len(each) for each in groups]), np.array([len(each[0]) - 1 for each in groups])


def amdahl(driver: float, per_call: float, per_member: float, episode: float, workers: np.ndarray) -> np.ndarray:
    """Speed-up ``T(1) / T(W)`` of a population of :data:`POPULATION` one-episode candidates."""

    def seconds(count: np.ndarray) -> np.ndarray:
        calls, members = serial_calls(count)
        return driver + calls * per_call + members * per_member + np.ceil(POPULATION / count) * episode

    return seconds(np.ones(1, dtype=int)) / seconds(workers)


def plot(models: dict[str, dict[str, float]], measured: dict[str, float], fitted_workers: list[int], path) -> None:
    """
    The model's speed-up against the workers, with the measured 2-worker ratios.

    :param models: the curves' constants, by name
    :param measured: the measured 2-worker ratio, by curve name
    :param fitted_workers: the actor counts ``per_call`` and ``per_member`` were fitted at (none: only 2 workers
        were measured)
    :param path: where to save the figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    workers = np.unique(np.logspace(0, math.log10(MAX_WORKERS), 200).astype(int))
    figure, axes = plt.subplots(figsize=(6.4, 4.2))
    axes.plot(workers, workers, color="0.7", lw=1, label="ideal")
    if len(fitted_workers) >= 2:
        axes.axvspan(min(fitted_workers), max(fitted_workers), color="0.9", label="per_call, per_member fitted here")
    # The model is drawn solid up to the most workers its constants were measured at, dashed from there on (the
    # two lines meet there); the workers are sorted, so those measured are a prefix.
    edge = int((workers <= max(fitted_workers, default=2)).sum())
    for (name, parts), color in zip(models.items(), ("C0", "C1")):
        speedup = amdahl(parts["driver"], parts["per_call"], parts["per_member"], parts["episode"], workers)
        axes.plot(workers[:edge], speedup[:edge], color=color, label=f"{name}: model, measured workers")
        axes.plot(workers[edge - 1 :], speedup[edge - 1 :], color=color, ls="--", label=f"{name}: model (extrapolated)")
        if name in measured:
            axes.plot([2], [measured[name]], "o", color=color, label=f"{name}: measured, 2 workers")
    axes.set(xscale="log", yscale="log", xlabel="Ray workers", ylabel=f"speed-up over 1 worker (K = {POPULATION})")
    axes.legend(fontsize=7, loc="upper left")  # the curves start at the lower left
    axes.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int_at_least(1), default=5, help="interleaved rounds")
    parser.add_argument(
        "--updates",
        type=int_at_least(2, " (the first update after the workers start is left out of the timings)"),
        default=3,
        help="updates per round and configuration",
    )
    parser.add_argument("--study-repeats", type=int_at_least(1), default=3, help="interleaved study rounds")
    parser.add_argument("--study-runs", type=int_at_least(1), default=4, help="cart-pole runs of the study")
    parser.add_argument("--study-updates", type=int_at_least(1), default=20, help="updates of each study run")
    parser.add_argument(
        "--driver-scaling", action="store_true", help="measure the driver's time per update against W and K only"
    )
    parser.add_argument(
        "--workers-list", type=integer_list(1), default=list(DRIVER_WORKERS), help="--driver-scaling's actor counts"
    )
    parser.add_argument(
        "--candidates-list",
        type=integer_list(1),
        default=list(DRIVER_POPULATIONS),
        help="--driver-scaling's candidate counts K",
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("ray_driver" if args.driver_scaling else "ray")
    if args.driver_scaling:
        scaling = {
            "conditions": start_conditions(),
            **driver_scaling(args.workers_list, args.candidates_list, args.updates),
        }
        scaling["conditions"] = end_conditions(scaling["conditions"])
        publish("ray_driver", scaling)
        print(driver_markdown(scaling))
        return scaling
    conditions = start_conditions()
    started = time.perf_counter()
    study = measure_study(args.study_runs, args.study_updates, args.study_repeats)
    # One logical CPU more than the cores: the 1-worker and 2-worker models keep their workers side by
    # side for the interleaved rounds (idle between calls), which Ray would otherwise queue.
    ray.init(num_cpus=(os.cpu_count() or 1) + 1, include_dashboard=False, log_to_driver=False)
    try:
        tasks = {
            name: measure_task(env_id, config, args.repeats, args.updates) for name, (env_id, config) in TASKS.items()
        }
        mlp_episode, mlp_driver, mlp_params = mlp_episode_seconds(args.repeats)
    finally:
        ray.shutdown()

    cartpole = tasks["cart-pole"]
    cartpole_model = make_model(*TASKS["cart-pole"], None)
    # 2 workers are one group: one driver call, which its relay passes on in one call.
    per_call = cartpole["ray_2"]["driver_split_s"]["scheduling"] / 2
    models = {
        "cart-pole (288 parameters)": {
            "driver": sum(driver_seconds(cartpole_model, POPULATION).values()),
            "per_call": per_call,
            "per_member": per_call,
            "episode": cartpole["ray_1"]["driver_split_s"]["episode"],
        },
        f"MLP on {MLP_TASK[0]} ({mlp_params} parameters)": {
            "driver": sum(mlp_driver.values()),
            "per_call": per_call,
            "per_member": per_call,
            "episode": mlp_episode,
        },
    }
    sweep = read_json("ray_driver") if (RESULTS / "ray_driver.json").exists() else None
    constants = fitted_constants(models, sweep)
    for parts in models.values():
        speedup = amdahl(
            parts["driver"], parts["per_call"], parts["per_member"], parts["episode"], np.arange(1, MAX_WORKERS + 1)
        )
        parts["speedup_at"] = {str(workers): round(float(speedup[workers - 1]), 1) for workers in (10, 100, 1000)}
        parts["max_speedup"] = float(speedup.max())
    fitted_workers = (
        sorted({row["workers"] for row in sweep["points"]}) if sweep and "per_call_s" in sweep["fit"] else []
    )
    plot(models, {"cart-pole (288 parameters)": cartpole["ray_2_over_ray_1"]}, fitted_workers, FIGURE)
    result = {
        "conditions": end_conditions(conditions),
        "repeats": args.repeats,
        "updates_per_round": args.updates,
        "wall_time_s": round(time.perf_counter() - started, 1),
        "tasks": tasks,
        "study": study,
        "model": {"population": POPULATION, "mlp_driver_s": mlp_driver, "curves": models, "constants": constants},
        "figure": str(FIGURE.relative_to(ROOT)),
    }
    publish("ray", result)
    print(markdown(result))
    return result


def study_lines(study: dict[str, Any] | None) -> list[str]:
    """:return: the study's paragraph and table, or why there is none"""
    if study is None:
        return ["The seed-level study was not measured in this run."]
    seconds = study["seconds"]
    return [
        f"A seed-level study: {study['runs']} cart-pole runs of {study['updates_per_run']} updates, each a Ray task "
        'of one CPU (`run_tasks` with `cluster="local"`, as `--cluster local --workers N` runs a study), on a '
        f"local Ray of 1 and of 2 CPUs started beforehand with warm workers; {len(seconds['1'])} interleaved rounds, "
        "medians of the wall times; the target is met where every round's ratio meets it.",
        "",
        "| study | 1 CPU (s) | 2 CPUs (s) | 2 CPUs ÷ 1 | target | |",
        "| --- | --- | --- | --- | --- | --- |",
        f"| study, 2 workers ÷ 1 | {median(seconds['1']):.2f} | {median(seconds['2']):.2f} "
        f"| {study['ratio_of_medians']:.2f} | {STUDY_TARGET} | {STUDY_TARGET.status(study['ratios'])} |",
    ]


def two_worker_reading(task: dict[str, Any]) -> str:
    """
    The model against the measurement at 2 workers, for one task's candidate evaluation: the model, given this
    run's 1-worker parts (the driver's share and a worker's time per episode), against the measured ratio, and
    which part moved between the two.
    """
    one, two = task["ray_1"]["driver_split_s"], task["ray_2"]["driver_split_s"]
    jobs = round(one["workers_slowest"] / one["episode"])
    per_worker_jobs = math.ceil(jobs / 2)
    driver_one, driver_two = one["update"] - one["workers_slowest"], two["update"] - two["workers_slowest"]
    predicted = one["update"] / (driver_one + per_worker_jobs * one["episode"])
    return (
        f"At 2 workers the model, given this run's 1-worker parts of the cart-pole ({1e3 * driver_one:.1f} ms of "
        f"driver and scheduling, {1e3 * one['episode']:.1f} ms per episode for {jobs} jobs, {per_worker_jobs} on "
        f"the slower of 2 workers), predicts {predicted:.2f}× against the measured {task['ray_2_over_ray_1']:.2f}×. "
        f"The gap is in the workers: the slower of 2 took {1e3 * two['workers_slowest']:.0f} ms for its "
        f"{per_worker_jobs} jobs, {1e3 * two['episode']:.1f} ms each against {1e3 * one['episode']:.1f} ms on "
        f"one worker (×{two['episode'] / one['episode']:.2f}: {per_worker_jobs} envs per policy forward instead "
        f"of {jobs}, and two workers and the driver sharing the cores), while the driver's share went from "
        f"{1e3 * driver_one:.1f} to "
        f"{1e3 * driver_two:.1f} ms."
    )


def per_repeat_ratios(task: dict[str, Any]) -> dict[str, list[float]]:
    """:return: the task's ratios of updates per second, round by round"""

    def over(numerator: str, denominator: str) -> list[float]:
        return [n / d for n, d in zip(task[numerator]["updates_per_s"], task[denominator]["updates_per_s"])]

    return {"ray_2_over_ray_1": over("ray_2", "ray_1"), "ray_1_over_local": over("ray_1", "local")}


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    lines = [
        f"`python -m benchmarks.ray --repeats {result['repeats']} --updates {result['updates_per_round']}"
        + "".join(
            f" --study-{option} {result['study'][key]}"
            for option, key in (("repeats", "repeats"), ("runs", "runs"), ("updates", "updates_per_run"))
            if "study" in result
        )
        + "` (one command; results in `benchmarks/results/ray.json`). Measured "
        f"{result['repeats']} interleaved rounds of {result['updates_per_round']} updates per configuration, "
        "medians. Each Ray worker gets its share of the envs (17 envs: 17 on 1 worker, 9 on each of 2).",
        "The ratios are those of the medians; a target is met where every round's ratio meets it.",
        "",
        conditions_text(result),
        "",
        "| task | local updates/s | Ray 1 worker | Ray 2 workers | Ray 2 ÷ Ray 1 | target | "
        "| Ray 1 ÷ local | target | |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, task in result["tasks"].items():
        status = {key: target.status(per_repeat_ratios(task)[key]) for key, target in TARGETS.items()}
        lines.append(
            f"| {name} | {task['local']['median']:.2f} | {task['ray_1']['median']:.2f} "
            f"| {task['ray_2']['median']:.2f} | {task['ray_2_over_ray_1']:.2f} | {TARGETS['ray_2_over_ray_1']} "
            f"| {status['ray_2_over_ray_1']} | {task['ray_1_over_local']:.2f} | {TARGETS['ray_1_over_local']} "
            f"| {status['ray_1_over_local']} |"
        )
    lines += [
        "",
        "Driver's time per update (ms, medians): serialisation (pickling calls and results), scheduling (Ray's "
        "submission, transport and waiting beyond the slowest worker's own time), the update itself (sampling, "
        "weight update, replaying the episodes to the callbacks), next to the slowest worker's time.",
        "",
        "| task | workers | serialisation | scheduling | update | slowest worker | whole update |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, task in result["tasks"].items():
        for workers in ("1", "2"):
            split = task[f"ray_{workers}"]["driver_split_s"]
            lines.append(
                f"| {name} | {workers} | {1e3 * split['serialise']:.2f} | {1e3 * split['scheduling']:.1f} "
                f"| {1e3 * split['driver_update']:.1f} | {1e3 * split['workers_slowest']:.0f} "
                f"| {1e3 * split['update']:.0f} |"
            )
    lines += ["", *study_lines(result.get("study")), "", two_worker_reading(result["tasks"]["cart-pole"])]
    model = result["model"]
    constants = model.get("constants", "the 2-worker scheduling cost of the cart-pole ÷ 2")
    calls, members = (int(count[0]) for count in serial_calls(np.array([MAX_WORKERS])))
    lines += [
        "",
        f"Speed-up model (extrapolated): a population of K = {model['population']} one-episode candidates on W "
        "workers in groups of `g = ceil(sqrt(W))`, the driver calling each group's relay and the relay its "
        "`g - 1` members, "
        "`T(W) = driver(K) + ceil(W / g) · per_call + (g - 1) · per_member + ceil(K / W) · episode`, speed-up "
        "`T(1) / T(W)`. Measured inputs: "
        "`driver(K)` (sampling, job seeds, update, replay, serialisation of K candidates, timed here without "
        "evaluating them; the MLP's from the fit below where it is stored), `episode` (a worker's time per "
        f"episode), `per_call` (the driver's CPU per call) and `per_member` (a relay's CPU per member), from "
        f"{constants}. The curves beyond the measured points are the model; its targets are judged on its one "
        f"value at {MAX_WORKERS} workers ({calls} driver calls, {members} members on the first relay).",
        "",
        "| policy | driver(K) ms | per call ms | per member ms | episode ms | speed-up at 10 / 100 / 1000 workers "
        "| best | target | |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, parts in model["curves"].items():
        at = parts["speedup_at"]
        target = MODEL_TARGETS[name.split(" ")[0]]
        lines.append(
            f"| {name} | {1e3 * parts['driver']:.0f} | {1e3 * parts['per_call']:.2f} "
            f"| {1e3 * parts['per_member']:.2f} | {1e3 * parts['episode']:.1f} "
            f"| {at['10']} / {at['100']} / {at['1000']} | {parts['max_speedup']:.0f} "
            f"| {target} | {target.status([at[str(MAX_WORKERS)]])} |"
        )
    lines += [
        "",
        f"![speed-up vs workers]({os.path.relpath(ROOT / result['figure'], ROOT / 'docs')})",
        "",
        "Reading: where the load average nears the cores, 2 workers do not get a second core's worth of CPU "
        "and the 2-worker ratios say little about scaling (the load this run recorded is above); the Ray overhead "
        "(1 worker ÷ local, and the driver's milliseconds next to the worker's hundreds) is what such a run "
        "measures. "
        "The model's `episode` is the per-episode cost of a worker stepping its envs batched (17 or 9 per "
        "policy forward); with a few episodes per worker it is higher. It leaves out network latency between "
        "machines, and takes the driver's and the relays' costs per call as measured with up to 16 actors on "
        "this machine, where the relays and the workers share its cores. The candidates travel as one seed "
        "per update (each worker rebuilds its own from a noise table put once in Ray's object store), so "
        "`driver(K)` holds no K × n_params array; the serial calls at "
        f"{MAX_WORKERS} workers, `{calls} · per_call + {members} · per_member`, take "
        + ", ".join(
            f"{1e3 * (calls * parts['per_call'] + members * parts['per_member']):.0f} ms for the "
            f"{name.split(' (')[0]} (driver(K) {1e3 * parts['driver']:.0f} ms, "
            f"{MAX_WORKERS * parts['per_call']:.1f} s if the driver called every worker itself)"
            for name, parts in model["curves"].items()
        )
        + ".",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
