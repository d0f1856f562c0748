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
run): ``T(W) = driver(K) + W · per_worker + ceil(K / W) · episode``, speed-up ``T(1) / T(W)``, for the
cart-pole and for a 10,000-parameter MLP (``MlpPolicy``, ``net_arch=[90, 90]``, 10,356 parameters) on
HalfCheetah-v5. ``driver(K)`` (sampling, serialisation and update for K candidates) and ``episode`` are
measured on this machine; ``per_worker`` is the measured scheduling cost per worker call; everything
beyond 2 workers is extrapolation.

    python -m benchmarks.ray [--repeats 5] [--updates 3]
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import time
from typing import Any

import numpy as np
import ray
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from benchmarks.common import (
    ROOT,
    Target,
    add_from_results,
    conditions_text,
    end_conditions,
    integer_at_least,
    interleaved,
    median,
    publish,
    start_conditions,
)
from experiments.plate import PLATE_CONFIG
from experiments.swingup import ENV_KEYS, SWINGUP_CONFIG
from sb3_wp import WeightPerturbation
from sb3_wp.evaluation.base import queue_clock, replay_episodes
from sb3_wp.evaluation.ray_workers import RayEvaluator, job_seeds

TARGETS = {"ray_2_over_ray_1": Target(1.8), "ray_1_over_local": Target(0.9)}
FIGURE = ROOT / "docs" / "figures" / "ray_scaling.png"
POPULATION = 1_000
MAX_WORKERS = 1_000
MLP_TASK = ("HalfCheetah-v5", {"net_arch": [90, 90]})
TASKS = {
    "cart-pole": ("sb3_wp/CartPoleSwingUp-v0", SWINGUP_CONFIG),
    "plate": ("sb3_wp/FlappingPlate-v0", PLATE_CONFIG),
}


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
            start = time.perf_counter()
            self.model.learn(1, reset_num_timesteps=False)
            self._spans["update"] = time.perf_counter() - start
            if isinstance(self.model.evaluator, RayEvaluator):
                self._spans.update(self.model.evaluator.last_timings)
            self.timings.append(self._spans)
        return self.n_updates / sum(timing["update"] for timing in self.timings[-self.n_updates :])


def serialisation_seconds(model: WeightPerturbation, n_candidates: int) -> float:
    """Pickling and unpickling one update's calls and results as Ray's serialiser does (pickle 5, numpy buffers)."""
    rows = np.zeros((n_candidates, model.policy.n_params))
    seeds = job_seeds(0, n_candidates)
    obs_shape = model.observation_space.shape
    results = (np.zeros(n_candidates), np.zeros(n_candidates, dtype=np.int64), [{"episode": {}}] * n_candidates)
    payload = (rows, seeds, results, np.zeros((n_candidates, *obs_shape)))
    start = time.perf_counter()
    for _ in range(5):
        pickle.loads(pickle.dumps(payload, protocol=5))
    return (time.perf_counter() - start) / 5


def driver_seconds(model: WeightPerturbation, n_candidates: int) -> dict[str, float]:
    """
    The driver's own work for one update of ``n_candidates`` candidates, without evaluating any:
    sampling, job seeds, the weight update, the episodes' replay to the callbacks, serialisation.
    """
    if model.ep_info_buffer is None:
        model.learn(0)  # sets up the episode buffers the replay fills, without any update
    weights = model.policy.flat_parameters().to(th.float64)
    start = time.perf_counter()
    perturbations = model.distribution.sample(n_candidates, model.rng.generator)
    candidates = (weights + perturbations).to(model.policy.dtype).numpy()
    job_seeds(0, n_candidates)
    sampled = time.perf_counter()
    returns = np.zeros(n_candidates)
    update = (th.as_tensor(returns) @ perturbations) / n_candidates
    model.distribution.update(update, perturbations, th.as_tensor(returns), 0.0)
    infos = [{"episode": {"r": 0.0, "l": 1, "t": 0.0}}] * n_candidates

    def on_step(n_env_steps: int, step_locals: dict[str, Any]) -> bool:
        model._update_info_buffer(step_locals["infos"], step_locals["dones"])
        return True

    one_step_each = queue_clock(np.ones(n_candidates, dtype=np.int64), n_candidates, count_idle=True)
    replay_episodes(on_step, one_step_each, returns, infos, np.zeros((n_candidates, 1)))
    updated = time.perf_counter()
    del candidates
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
        evaluator_kwargs={"num_workers": 1},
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


def amdahl(driver: float, per_worker: float, episode: float, workers: np.ndarray) -> np.ndarray:
    """Speed-up ``T(1) / T(W)`` of a population of :data:`POPULATION` one-episode candidates."""

    def seconds(count: np.ndarray) -> np.ndarray:
        return driver + count * per_worker + np.ceil(POPULATION / count) * episode

    return seconds(np.ones(1)) / seconds(workers)


def plot(models: dict[str, dict[str, float]], measured: dict[str, float], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    workers = np.unique(np.logspace(0, math.log10(MAX_WORKERS), 200).astype(int))
    figure, axes = plt.subplots(figsize=(6.4, 4.2))
    axes.plot(workers, workers, color="0.7", lw=1, label="ideal")
    for (name, parts), color in zip(models.items(), ("C0", "C1")):
        speedup = amdahl(parts["driver"], parts["per_worker"], parts["episode"], workers)
        axes.plot(workers, speedup, color=color, ls="--", label=f"{name}: model (extrapolated)")
        if name in measured:
            axes.plot([2], [measured[name]], "o", color=color, label=f"{name}: measured, 2 workers")
    axes.set(xscale="log", yscale="log", xlabel="Ray workers", ylabel=f"speed-up over 1 worker (K = {POPULATION})")
    axes.legend(fontsize=8)
    axes.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=integer_at_least(1), default=5, help="interleaved rounds")
    parser.add_argument(
        "--updates",
        type=integer_at_least(2, " (the first update after the workers start is left out of the timings)"),
        default=3,
        help="updates per round and configuration",
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("ray")
    conditions = start_conditions()
    started = time.perf_counter()
    # One logical CPU more than the cores: the 1-worker and 2-worker models keep their workers side by
    # side for the interleaved rounds (idle between calls), which Ray would otherwise queue.
    ray.init(num_cpus=(os.cpu_count() or 1) + 1, include_dashboard=False, log_to_driver=False)
    tasks = {name: measure_task(env_id, config, args.repeats, args.updates) for name, (env_id, config) in TASKS.items()}
    mlp_episode, mlp_driver, mlp_params = mlp_episode_seconds(args.repeats)
    ray.shutdown()

    cartpole = tasks["cart-pole"]
    cartpole_model = make_model(*TASKS["cart-pole"], None)
    split = cartpole["ray_2"]["driver_split_s"]
    per_worker = split["scheduling"] / 2
    models = {
        "cart-pole (288 parameters)": {
            "driver": sum(driver_seconds(cartpole_model, POPULATION).values()),
            "per_worker": per_worker,
            "episode": cartpole["ray_1"]["driver_split_s"]["episode"],
        },
        f"MLP on {MLP_TASK[0]} ({mlp_params} parameters)": {
            "driver": sum(mlp_driver.values()),
            "per_worker": per_worker,
            "episode": mlp_episode,
        },
    }
    for parts in models.values():
        speedup = amdahl(parts["driver"], parts["per_worker"], parts["episode"], np.arange(1, MAX_WORKERS + 1))
        parts["speedup_at"] = {str(workers): round(float(speedup[workers - 1]), 1) for workers in (10, 100, 1000)}
        parts["max_speedup"] = float(speedup.max())
    plot(models, {"cart-pole (288 parameters)": cartpole["ray_2_over_ray_1"]}, FIGURE)
    result = {
        "conditions": end_conditions(conditions),
        "repeats": args.repeats,
        "updates_per_round": args.updates,
        "wall_time_s": round(time.perf_counter() - started, 1),
        "tasks": tasks,
        "model": {"population": POPULATION, "mlp_driver_s": mlp_driver, "curves": models},
        "figure": str(FIGURE.relative_to(ROOT)),
    }
    publish("ray", result)
    print(markdown(result))
    return result


def per_repeat_ratios(task: dict[str, Any]) -> dict[str, list[float]]:
    """:return: the task's ratios of updates per second, round by round"""

    def over(numerator: str, denominator: str) -> list[float]:
        return [n / d for n, d in zip(task[numerator]["updates_per_s"], task[denominator]["updates_per_s"])]

    return {"ray_2_over_ray_1": over("ray_2", "ray_1"), "ray_1_over_local": over("ray_1", "local")}


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    lines = [
        "`python -m benchmarks.ray` (one command; results in `benchmarks/results/ray.json`). Measured "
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
    model = result["model"]
    lines += [
        "",
        f"Speed-up model (extrapolated): a population of K = {model['population']} one-episode candidates, "
        "`T(W) = driver(K) + W · per_worker + ceil(K / W) · episode`, speed-up `T(1) / T(W)`. Measured inputs: "
        "`driver(K)` (sampling, job seeds, update, replay, serialisation of K candidates, timed here without "
        "evaluating them), `episode` (a worker's time per episode) and `per_worker` (the 2-worker scheduling "
        "cost per worker). Only the 2-worker point of the cart-pole is measured; the curves beyond it are the model.",
        "",
        "| policy | driver(K) ms | per worker ms | episode ms | speed-up at 10 / 100 / 1000 workers | best |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, parts in model["curves"].items():
        at = parts["speedup_at"]
        lines.append(
            f"| {name} | {1e3 * parts['driver']:.0f} | {1e3 * parts['per_worker']:.1f} "
            f"| {1e3 * parts['episode']:.1f} | {at['10']} / {at['100']} / {at['1000']} | {parts['max_speedup']:.0f} |"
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
        "machines. What bends the curves down is the driver: `W · per_worker` for the cart-pole, whose "
        "episodes are short, and for the MLP `driver(K)`, dominated by sampling and updating "
        "K × 10,356 perturbations.",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
