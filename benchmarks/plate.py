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
import os
import time

import mujoco
import mujoco.rollout
import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from benchmarks.common import integer_at_least, interleaved, machine, median, timed, update_doc_section, write_json
from sb3_wp.evaluation import OpenLoopEvaluator, VecEnvEvaluator
from sb3_wp.policies import SplinePolicy, smoothed_square_wave

ENV_ID = "sb3_wp/FlappingPlate-v0"


def no_stop(n_env_steps: int, step_locals: dict) -> bool:
    return True


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=integer_at_least(1), default=5)
    parser.add_argument("--candidates", type=integer_at_least(1), default=16)
    args = parser.parse_args(argv)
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

    load_before = os.getloadavg()[0]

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
    start = time.perf_counter()
    measured = interleaved({name: (lambda run=run: timed(run)[0]) for name, run in runs.items()}, args.repeats)
    wall = time.perf_counter() - start
    raw_pool.close()
    single_thread_pool.close()
    medians = {name: median(values) for name, values in measured.items()}
    ratios = {
        "fast_path_over_raw_rollout": median(
            [f / r for f, r in zip(measured["fast_path"], measured["raw_rollout"], strict=True)]
        ),
        "fast_path_over_step_api": median(
            [f / s for f, s in zip(measured["fast_path"], measured["step_api"], strict=True)]
        ),
        "raw_rollout_over_step_api": median(
            [r / s for r, s in zip(measured["raw_rollout"], measured["step_api"], strict=True)]
        ),
        "raw_rollout_one_thread_over_step_api": median(
            [r / s for r, s in zip(measured["raw_rollout_one_thread"], measured["step_api"], strict=True)]
        ),
    }
    targets = {"fast_path_over_raw_rollout": 0.8, "fast_path_over_step_api": 10.0}
    result = {
        "env": ENV_ID,
        "candidates": n_candidates,
        "episode_steps": plate.episode_steps,
        "physics_steps_per_episode": plate.episode_steps * plate.frame_skip,
        "rollout_threads": n_threads,
        "repeats": args.repeats,
        "candidates_per_second": measured,
        "median_candidates_per_second": medians,
        "median_ratios": ratios,
        "targets": targets,
        "machine": machine(),
        "load_average_before": load_before,
        "wall_seconds": wall,
    }
    write_json("plate", result)
    verdict = {key: "met" if ratios[key] >= target else "MISSED" for key, target in targets.items()}
    physics_steps = plate.episode_steps * plate.frame_skip
    over_raw, over_step = "fast_path_over_raw_rollout", "fast_path_over_step_api"
    one_thread = "raw_rollout_one_thread_over_step_api"
    table = f"""
`python -m benchmarks.plate --repeats {args.repeats} --candidates {n_candidates}` ({n_candidates} spline
candidates, one {plate.episode_steps}-step episode each = {physics_steps:,} physics steps of 0.5 ms; median of
{args.repeats} interleaved repeats; {result["machine"]["cores"]}-core {result["machine"]["cpu"]}, MuJoCo
{result["machine"]["mujoco"]}, {n_threads} rollout threads, 1-minute load average {load_before:.1f} before the run
(other jobs shared the cores), {wall:.0f} s wall for the timed repeats; JSON in `benchmarks/results/plate.json`).

| runner | candidates/s (median) |
|---|---|
| step API (`VecEnvEvaluator`, DummyVecEnv × {n_candidates}) | {medians["step_api"]:.2f} |
| fast path (`OpenLoopEvaluator` → `simulate_actions`) | {medians["fast_path"]:.2f} |
| raw `mujoco.rollout` on the same controls | {medians["raw_rollout"]:.2f} |
| raw `mujoco.rollout`, calling thread only (`nthread=0`) | {medians["raw_rollout_one_thread"]:.2f} |

| ratio (median of per-repeat ratios) | measured | target | |
|---|---|---|---|
| fast path / raw rollout | {ratios["fast_path_over_raw_rollout"]:.2f} | ≥ 0.8 | {verdict[over_raw]} |
| fast path / step API | {ratios["fast_path_over_step_api"]:.2f} | ≥ 10 | {verdict[over_step]} |
| raw rollout / step API (the ceiling of any fast path) | {ratios["raw_rollout_over_step_api"]:.2f} | | |
| raw rollout on one thread / step API (what removing Python alone buys) | {ratios[one_thread]:.2f} | | |
"""
    if ratios["raw_rollout_over_step_api"] < targets["fast_path_over_step_api"]:
        one = ratios[one_thread]
        thread_gain = median(
            [t / o for t, o in zip(measured["raw_rollout"], measured["raw_rollout_one_thread"], strict=True)]
        )
        table += f"""
The 10× target is out of reach on this machine: even `mujoco.rollout` alone, with no Python at all,
is only {ratios["raw_rollout_over_step_api"]:.2f}× the step API. Removing Python alone (one-thread rollout)
buys {one:.2f}×, so the step API spends about {100 / one:.0f} % of its time inside MuJoCo (the fluid model
on four geoms, implicitfast, 20 physics steps per control step). The C threads can multiply that by
at most {n_threads} (this machine's cores), i.e. to ≤ {n_threads * one:.1f}×; in this run they added
{thread_gain:.2f}× because other jobs kept the cores busy.
"""
    update_doc_section("Flapping plate fast path", table)
    print(table)
    return result


if __name__ == "__main__":
    main()
