"""Env steps per second of WP vs sb3-contrib ARS vs a bare VecEnv loop with fixed actions.

Same env (Pendulum-v1), same linear policy, 4 DummyVecEnv sub-envs, 16 candidates per update for
both algorithms (8 antithetic pairs), steps counted by a wrapper around every sub-env rather than
by either library. Runs are interleaved and the median of the repeats is reported.

Two rates are reported. *Env steps/s* counts every step the sub-envs take. *Candidate steps/s*
counts only the steps of the 16 candidate episodes per update that enter the update: ARS evaluates
one candidate at a time through ``evaluate_policy``, which steps all sub-envs while only one
episode counts, so its env steps/s overstates the work it gets done.

On the cart-pole, *WP / raw physics* is WP training with ``SWINGUP_CONFIG`` (17 sub-envs of
``RolloutVecEnv`` on the calling thread, its default; barycentric policy, evaluations and updates included) over bare
``mujoco.batch.Batch.step`` calls advancing the same batch for the same number of env steps on the same threads,
from rest with zero controls. *WP / replayed physics* divides by bare ``Batch.step`` calls that replay, batch by
batch, the start states and controls of a training run: the physics WP's training asked for, end stops and
their constraint solves included, with all of WP, the policy and the env's task code taken away.

    python -m benchmarks.throughput [--repeats 7] [--steps 32000] [--cartpole-steps 34000]
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import gymnasium as gym
import numpy as np
from sb3_contrib import ARS
from stable_baselines3.common.env_util import make_vec_env

from benchmarks.batch import CARTPOLE_THREADS, cartpole_model, record_physics
from benchmarks.common import (
    Target,
    add_from_results,
    conditions_text,
    end_conditions,
    interleaved,
    median,
    publish,
    start_conditions,
    timed,
)
from benchmarks.envs import bare_batch, batch_steps
from experiments.swingup import SWINGUP_CONFIG
from sb3_wp import WeightPerturbation
from sb3_wp.cli import int_at_least
from sb3_wp.envs import RolloutVecEnv

N_ENVS = 4


class StepCounter(gym.Wrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps_taken = 0

    def step(self, action):
        self.steps_taken += 1
        return super().step(action)


class CostFreeEnv(gym.Env):
    """Pendulum-v1's spaces and episode length with steps that cost nothing: what a run takes on it is its own cost."""

    observation_space = gym.spaces.Box(-8.0, 8.0, (3,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(3, dtype=np.float32), 0.0, False, False, {}


gym.register("benchmarks/CostFree-v0", entry_point=CostFreeEnv, max_episode_steps=200)


def make_env(env_id: str = "Pendulum-v1"):
    return make_vec_env(env_id, n_envs=N_ENVS, seed=0, wrapper_class=StepCounter)


def steps_of(env) -> int:
    return int(sum(env.get_attr("steps_taken")))


EPISODE_STEPS = 200
CANDIDATES = 16
TARGETS = {
    "wp_over_ars": Target(1.5),
    "wp_over_bare_loop": Target(0.8),
    "wp_cartpole_over_raw_physics": Target(0.8),
}


def run_wp(budget: int, env_id: str = "Pendulum-v1") -> tuple[int, int]:
    env = make_env(env_id)
    model = WeightPerturbation(
        "LinearPolicy",
        env,
        n_perturbations=8,
        antithetic=True,
        baseline="none",
        learning_rate=0.01,
        noise_kwargs=dict(sigma=0.1),
        fitness_shaping="none",
        normalize_observations=False,
        seed=0,
    )
    model.learn(budget)
    return steps_of(env), model._n_updates * CANDIDATES * EPISODE_STEPS


def run_ars(budget: int) -> tuple[int, int]:
    env = make_env()
    model = ARS("LinearPolicy", env, n_delta=8, policy_kwargs=dict(with_bias=False), seed=0)
    model.learn(budget)
    return steps_of(env), model._n_updates * CANDIDATES * EPISODE_STEPS


def run_bare(budget: int, env_id: str = "Pendulum-v1") -> tuple[int, int]:
    env = make_env(env_id)
    env.reset()
    actions = np.zeros((N_ENVS, *env.action_space.shape), dtype=np.float32)
    for _ in range(budget // N_ENVS):
        env.step(actions)
    return steps_of(env), steps_of(env)


def run_wp_cartpole(budget: int) -> tuple[int]:
    model = cartpole_model()
    model.learn(budget)
    return (model.num_timesteps,)


def run_raw_cartpole(venv: RolloutVecEnv, budget: int) -> tuple[int]:
    return batch_steps(venv, budget)


def record_cartpole_physics(budget: int) -> tuple[np.ndarray, np.ndarray]:
    """The physics of one WP cart-pole training run (:func:`benchmarks.batch.record_physics`)."""
    return record_physics(cartpole_model, budget)


def run_wp_cartpole_env_share(budget: int) -> tuple[float]:
    """
    :return: the share of a WP cart-pole training run's time spent inside its batch env's step
        (``RolloutVecEnv.step_resetting``, which the candidate evaluator calls directly and ``step_wait`` calls)
    """
    inside = 0.0
    step_resetting = RolloutVecEnv.step_resetting

    def timed_step(venv: RolloutVecEnv, *args, **kwargs):
        nonlocal inside
        start = time.perf_counter()
        result = step_resetting(venv, *args, **kwargs)
        inside += time.perf_counter() - start
        return result

    with mock.patch.object(RolloutVecEnv, "step_resetting", timed_step):
        start = time.perf_counter()
        run_wp_cartpole(budget)
        total = time.perf_counter() - start
    return (inside / total,)


def run_replayed_cartpole(venv: RolloutVecEnv, states: np.ndarray, controls: np.ndarray) -> tuple[int]:
    """Bare ``Batch.step`` calls over the recorded control steps of a training run, on the env's threads."""
    advance = bare_batch(venv)
    for step_states, step_controls in zip(states, controls):
        advance(step_states, step_controls)
    return (len(states) * venv.num_envs,)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int_at_least(1), default=7)
    parser.add_argument(
        "--steps",
        type=int_at_least(N_ENVS, f" (one vector step of the bare loop's {N_ENVS} sub-envs)"),
        default=32_000,
        help="env steps per run (10 updates of 16 x 200)",
    )
    parser.add_argument(
        "--cartpole-steps",
        type=int_at_least(1),
        default=34_000,
        help="cart-pole env steps per run (10 updates of 17 x 200)",
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("throughput")
    conditions = start_conditions()

    physics_env = RolloutVecEnv("sb3_wp/CartPoleSwingUp-v0", SWINGUP_CONFIG["n_envs"], n_threads=CARTPOLE_THREADS)
    recorded_states, recorded_controls = record_cartpole_physics(args.cartpole_steps)
    runners = {
        "wp": run_wp,
        "ars": run_ars,
        "bare_loop": run_bare,
        "wp_cost_free": lambda budget: run_wp(budget, "benchmarks/CostFree-v0"),
        "bare_loop_cost_free": lambda budget: run_bare(budget, "benchmarks/CostFree-v0"),
        "wp_cartpole": lambda budget: run_wp_cartpole(args.cartpole_steps),
        "raw_cartpole": lambda budget: run_raw_cartpole(physics_env, args.cartpole_steps),
        "replayed_cartpole": lambda budget: run_replayed_cartpole(physics_env, recorded_states, recorded_controls),
    }
    # Not a rate: measured in its own rounds, after the timed ones.
    env_shares = [run_wp_cartpole_env_share(args.cartpole_steps)[0] for _ in range(args.repeats)]
    rates = interleaved(
        {name: (lambda run=run: timed(lambda: run(args.steps))) for name, run in runners.items()}, args.repeats
    )
    measured = {name: [rate[0] for rate in values] for name, values in rates.items()}
    useful = {name: [rate[-1] for rate in values] for name, values in rates.items()}
    ratios = {name: median(values) for name, values in per_repeat_ratios(measured, useful).items()}
    result = {
        "env": "Pendulum-v1",
        "n_envs": N_ENVS,
        "candidates_per_update": 16,
        "steps_per_run": args.steps,
        "repeats": args.repeats,
        "steps_per_second": measured,
        "median_steps_per_second": {name: median(values) for name, values in measured.items()},
        "candidate_steps_per_second": useful,
        "median_candidate_steps_per_second": {name: median(values) for name, values in useful.items()},
        "median_ratios": ratios,
        "wp_own_us_per_vector_step": median(own_us_per_vector_step(measured)),
        "wp_cartpole_env_step_shares": env_shares,
        "bare_loop_us_per_vector_step": median([vector_step_us(b) for b in measured["bare_loop"]]),
        "targets": {key: target.bound for key, target in TARGETS.items()},
        "cartpole_steps_per_run": args.cartpole_steps,
        "cartpole_threads": CARTPOLE_THREADS,
        "bare_physics": "mujoco.batch.Batch.step",
        "conditions": end_conditions(conditions),
    }
    publish("throughput", result)
    print(markdown(result))
    return result


def vector_step_us(rate: float) -> float:
    """:return: the µs of one vector step of :data:`N_ENVS` sub-envs, at ``rate`` env steps per second"""
    return N_ENVS / rate * 1e6


def per_repeat_ratios(measured: dict[str, list[float]], useful: dict[str, list[float]]) -> dict[str, list[float]]:
    """:return: the ratios of the runs, round by round"""

    def over(numerator: str, denominator: str, rates: dict[str, list[float]] = measured) -> list[float]:
        return [n / d for n, d in zip(rates[numerator], rates[denominator])]

    return {
        "wp_over_ars": over("wp", "ars"),
        "wp_over_bare_loop": over("wp", "bare_loop"),
        "candidate_steps_wp_over_ars": over("wp", "ars", useful),
        "wp_cartpole_over_raw_physics": over("wp_cartpole", "raw_cartpole"),
        "wp_cartpole_over_replayed_physics": over("wp_cartpole", "replayed_cartpole"),
    }


def own_us_per_vector_step(measured: dict[str, list[float]]) -> list[float]:
    """WP's own cost per vector step: its run on the cost-free env less the bare loop's there, round by round."""
    cost_free = zip(measured["wp_cost_free"], measured["bare_loop_cost_free"])
    return [vector_step_us(w) - vector_step_us(b) for w, b in cost_free]


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    measured, medians = result["steps_per_second"], result["median_steps_per_second"]
    useful_medians = result["median_candidate_steps_per_second"]
    ratios = result["median_ratios"]
    status = {
        key: target.status(per_repeat_ratios(measured, result["candidate_steps_per_second"])[key])
        for key, target in TARGETS.items()
    }
    # The 0.8 target leaves WP's own cost a quarter of the bare loop's vector step, round by round.
    own_status = Target(0.0, at_most=True).status(
        own - vector_step_us(bare) / 4 for own, bare in zip(own_us_per_vector_step(measured), measured["bare_loop"])
    )
    wp_own_us, bare_step_us = result["wp_own_us_per_vector_step"], result["bare_loop_us_per_vector_step"]
    # What WP's loop adds to the Pendulum step beyond its own cost on the cost-free env (noise can make it negative).
    extra_us = vector_step_us(medians["wp"]) - bare_step_us - wp_own_us
    env_shares = result["wp_cartpole_env_step_shares"]
    n_envs, repeats = result["n_envs"], result["repeats"]
    note = f"*{result['note']}*\n\n" if "note" in result else ""
    return f"""
{note}`python -m benchmarks.throughput --repeats {repeats} --steps {result["steps_per_run"]}` (Pendulum-v1, linear
policy, {n_envs} DummyVecEnv sub-envs, 16 candidates per update, steps counted by a wrapper; median of {repeats}
interleaved repeats; a target is met where every repeat meets it).

{conditions_text(result)}

| runner | env steps/s (median) | candidate steps/s (median) |
|---|---|---|
| WP (`WeightPerturbation`, batched candidates) | {medians["wp"]:,.0f} | {useful_medians["wp"]:,.0f} |
| ARS (sb3-contrib, candidates one after another) | {medians["ars"]:,.0f} | {useful_medians["ars"]:,.0f} |
| bare `VecEnv.step` loop, fixed actions | {medians["bare_loop"]:,.0f} | — |

| ratio (median of per-repeat ratios) | value | target | |
|---|---|---|---|
| WP / ARS | {ratios["wp_over_ars"]:.2f} | {TARGETS["wp_over_ars"]} | {status["wp_over_ars"]} |
| WP / bare loop | {ratios["wp_over_bare_loop"]:.2f} | {TARGETS["wp_over_bare_loop"]} | {status["wp_over_bare_loop"]} |
| WP / ARS, candidate steps/s | {ratios["candidate_steps_wp_over_ars"]:.2f} | | |
| WP's own cost per vector step ({n_envs} sub-envs), µs | {wp_own_us:.1f} | ≤ {bare_step_us / 4:.1f} (for the 0.8) \
| {own_status} |
| cart-pole: WP training / raw batched physics, env steps/s | {ratios["wp_cartpole_over_raw_physics"]:.2f} \
| {TARGETS["wp_cartpole_over_raw_physics"]} | {status["wp_cartpole_over_raw_physics"]} |
| cart-pole: WP training / its own physics replayed, env steps/s | \
{ratios["wp_cartpole_over_replayed_physics"]:.2f} | | |
| cart-pole: share of WP's training time inside the batch env's step | {median(env_shares):.2f} | | |

*WP's own cost* is what WP adds to each `VecEnv.step`: the same two runs on an env with Pendulum's spaces and
200-step episodes whose steps cost nothing (`CostFreeEnv`), WP's time less the bare loop's, round by round.
The bare loop's Pendulum vector step takes {bare_step_us:.1f} µs, so the 0.8 target leaves WP a quarter of it,
{bare_step_us / 4:.1f} µs. Were WP's own cost all it added on Pendulum, WP / bare loop would be
`bare / (bare + own)` = {bare_step_us / (bare_step_us + wp_own_us):.2f}; the measured
{ratios["wp_over_bare_loop"]:.2f} means the same Pendulum steps take
{abs(extra_us):.1f} µs {"more" if extra_us >= 0 else "less"} inside WP's loop than in the bare one.

Cart-pole (`--cartpole-steps {result["cartpole_steps_per_run"]}`): WP with `SWINGUP_CONFIG` on `RolloutVecEnv`
(on the calling thread, its default) trains at {medians["wp_cartpole"]:,.0f} env steps/s, evaluations and updates
included; bare `{result["bare_physics"]}` calls advance the same 17 cart-poles at {medians["raw_cartpole"]:,.0f}
env steps/s on the same thread from rest with zero controls, and at {medians["replayed_cartpole"]:,.0f} env steps/s
when they replay the start states and controls of a training run (its end-stop contacts and constraint solves
included). Of WP's time, {median(env_shares):.0%} is spent inside the batch env's step.
"""


if __name__ == "__main__":
    main()
