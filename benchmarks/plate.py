"""Candidates per second on the flapping plate: step API vs the open-loop fast path vs raw ``mujoco.rollout``.

The same K spline candidates (one episode each, 600 control steps of 20 physics steps) are evaluated

- through the step API: :class:`~sb3_wp.evaluation.VecEnvEvaluator` on a DummyVecEnv with one
  sub-env per candidate (one batched policy forward per vector step);
- through the fast path: :class:`~sb3_wp.evaluation.OpenLoopEvaluator` (one batched forward for all
  steps, then ``FlappingPlateEnv.simulate_actions``: initial states, noise, ``mujoco.rollout`` in C
  threads, scoring);
- by ``mujoco.rollout`` alone on the control sequences the fast path builds (the floor: physics only),
  with the fast path's threads and on the calling thread only.

Runs are interleaved and the median of the repeats is reported.

    python -m benchmarks.plate [--repeats 5] [--candidates 16]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import mujoco.rollout
import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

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
from sb3_wp.cli import int_at_least
from sb3_wp.evaluation import OpenLoopEvaluator, VecEnvEvaluator
from sb3_wp.policies import SplinePolicy, smoothed_square_wave

ENV_ID = "sb3_wp/FlappingPlate-v0"
TARGETS = {"fast_path_over_raw_rollout": Target(0.8), "fast_path_over_step_api": Target(10.0)}


def no_stop(n_env_steps: int, step_locals: dict) -> bool:
    return True


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int_at_least(1), default=5)
    parser.add_argument("--candidates", type=int_at_least(1), default=16)
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("plate")
    n_candidates = args.candidates

    step_env = make_vec_env(ENV_ID, n_envs=n_candidates, seed=0)
    fast_env = make_vec_env(ENV_ID, n_envs=1, seed=0)
    policy = SplinePolicy(fast_env.observation_space, fast_env.action_space)
    generator = th.Generator().manual_seed(0)
    candidates = th.tensor(smoothed_square_wave()) + 0.05 * th.randn(n_candidates, 5, generator=generator)
    step_evaluator = VecEnvEvaluator(step_env, policy)
    fast_evaluator = OpenLoopEvaluator(fast_env, policy)

    plate = fast_env.envs[0].unwrapped
    model, n_threads = plate.model, plate.n_rollout_threads
    actions = fast_evaluator.action_sequences(candidates)
    controls = np.zeros((n_candidates, plate.episode_steps, model.nu))
    controls[:, :, 0] = plate.amplitude * np.clip(actions[:, :, 0], -1, 1)
    controls = np.repeat(controls, plate.frame_skip, axis=1)
    state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    # A spinning start, as in the env's episodes: a plate at rest would stay at rest and be cheaper to simulate.
    plate.reset(seed=0)
    initial_state = np.empty(mujoco.mj_stateSize(model, state_spec))
    mujoco.mj_getState(model, plate.data, initial_state, state_spec)
    initial_state = np.tile(initial_state, (n_candidates, 1))
    raw_data = [mujoco.MjData(model) for _ in range(n_threads)]
    raw_pool = mujoco.rollout.Rollout(nthread=n_threads)
    # nthread=0 runs on the calling thread: physics alone, no threads, no Python.
    single_thread_pool = mujoco.rollout.Rollout(nthread=0)

    def step_api() -> tuple[int]:
        step_evaluator.evaluate(candidates, 1, no_stop, seed=0)
        return (n_candidates,)

    def fast_path() -> tuple[int]:
        fast_evaluator.evaluate(candidates, 1, no_stop, seed=0)
        return (n_candidates,)

    def raw_rollout() -> tuple[int]:
        raw_pool.rollout(model, raw_data, initial_state, controls, initial_warmstart=np.zeros((n_candidates, model.nv)))
        return (n_candidates,)

    def raw_rollout_one_thread() -> tuple[int]:
        single_thread_pool.rollout(
            model, raw_data[0], initial_state, controls, initial_warmstart=np.zeros((n_candidates, model.nv))
        )
        return (n_candidates,)

    runs = {
        "step_api": step_api,
        "fast_path": fast_path,
        "raw_rollout": raw_rollout,
        "raw_rollout_one_thread": raw_rollout_one_thread,
    }
    conditions = start_conditions()
    start = time.perf_counter()
    measured = interleaved({name: (lambda run=run: timed(run)[0]) for name, run in runs.items()}, args.repeats)
    wall = time.perf_counter() - start
    raw_pool.close()
    single_thread_pool.close()
    result = {
        "env": ENV_ID,
        "candidates": n_candidates,
        "episode_steps": plate.episode_steps,
        "physics_steps_per_episode": plate.episode_steps * plate.frame_skip,
        "rollout_threads": n_threads,
        "repeats": args.repeats,
        "candidates_per_second": measured,
        "median_candidates_per_second": {name: median(values) for name, values in measured.items()},
        "median_ratios": {name: median(values) for name, values in per_repeat_ratios(measured).items()},
        "targets": {key: target.bound for key, target in TARGETS.items()},
        "wall_seconds": wall,
        "conditions": end_conditions(conditions),
    }
    publish("plate", result)
    print(markdown(result))
    return result


def per_repeat_ratios(measured: dict[str, list[float]]) -> dict[str, list[float]]:
    """:return: the ratios of the runs' candidates per second, round by round"""

    def over(numerator: str, denominator: str) -> list[float]:
        return [n / d for n, d in zip(measured[numerator], measured[denominator], strict=True)]

    return {
        "fast_path_over_raw_rollout": over("fast_path", "raw_rollout"),
        "fast_path_over_step_api": over("fast_path", "step_api"),
        "raw_rollout_over_step_api": over("raw_rollout", "step_api"),
        "raw_rollout_one_thread_over_step_api": over("raw_rollout_one_thread", "step_api"),
        "raw_rollout_over_one_thread": over("raw_rollout", "raw_rollout_one_thread"),
    }


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    medians, ratios = result["median_candidates_per_second"], result["median_ratios"]
    per_repeat = per_repeat_ratios(result["candidates_per_second"])
    status = {key: target.status(per_repeat[key]) for key, target in TARGETS.items()}
    n_candidates, repeats, n_threads = result["candidates"], result["repeats"], result["rollout_threads"]
    one_thread = ratios["raw_rollout_one_thread_over_step_api"]
    table = f"""
`python -m benchmarks.plate --repeats {repeats} --candidates {n_candidates}` ({n_candidates} spline
candidates, one {result["episode_steps"]}-step episode each = {result["physics_steps_per_episode"]:,} physics steps
of 0.5 ms; median of {repeats} interleaved repeats; {n_threads} rollout threads; {result["wall_seconds"]:.0f} s wall
for the timed repeats; a target is met where every repeat meets it; JSON in `benchmarks/results/plate.json`).

{conditions_text(result)}

| runner | candidates/s (median) |
|---|---|
| step API (`VecEnvEvaluator`, DummyVecEnv × {n_candidates}) | {medians["step_api"]:.2f} |
| fast path (`OpenLoopEvaluator` → `simulate_actions`) | {medians["fast_path"]:.2f} |
| raw `mujoco.rollout` on the same controls | {medians["raw_rollout"]:.2f} |
| raw `mujoco.rollout`, calling thread only (`nthread=0`) | {medians["raw_rollout_one_thread"]:.2f} |

| ratio (median of per-repeat ratios) | measured | target | |
|---|---|---|---|
| fast path / raw rollout | {ratios["fast_path_over_raw_rollout"]:.2f} | {TARGETS["fast_path_over_raw_rollout"]} \
| {status["fast_path_over_raw_rollout"]} |
| fast path / step API | {ratios["fast_path_over_step_api"]:.2f} | {TARGETS["fast_path_over_step_api"]} \
| {status["fast_path_over_step_api"]} |
| raw rollout / step API (the ceiling of any fast path) | {ratios["raw_rollout_over_step_api"]:.2f} | | |
| raw rollout on one thread / step API (what removing Python alone buys) | {one_thread:.2f} | | |
"""
    if ratios["raw_rollout_over_step_api"] < TARGETS["fast_path_over_step_api"].bound:
        thread_gain = median(per_repeat["raw_rollout_over_one_thread"])
        table += f"""
The 10× target is out of reach on this machine: even `mujoco.rollout` alone, with no Python at all,
is only {ratios["raw_rollout_over_step_api"]:.2f}× the step API. Removing Python alone (one-thread rollout)
buys {one_thread:.2f}×, so the step API spends about {100 / one_thread:.0f} % of its time inside MuJoCo (the fluid
model on four geoms, implicitfast, 20 physics steps per control step). The C threads can multiply that by
at most {n_threads}, i.e. to ≤ {n_threads * one_thread:.1f}×; in this run they added {thread_gain:.2f}×.
"""
    return table


if __name__ == "__main__":
    main()
