"""Cart-pole env overhead over raw MuJoCo (InvertedPendulum-v5 as the peer), SubprocVecEnv scaling, and the batched env.

*Env / raw* is the time of one ``env.step`` (the unwrapped env, fixed action) over the time of the
``mujoco.mj_step(model, data, nstep=frame_skip)`` call that does the same physics on the same model.
*Subproc 2 / 1* is the env steps per second of a ``SubprocVecEnv`` with two workers over one worker
(one env per worker, fixed actions, auto-reset included).

*Batched / raw batch* is the time of one ``RolloutVecEnv.step`` of 17 cart-poles over the time of the
``mujoco.batch.Batch.step`` call that does the same physics (same model, simulations and threads), on the calling
thread (the env's default) and on 2 threads; *batched 2 / 1 threads* is the batched env's steps per second on 2
threads over the calling thread, beside the same ratio for the bare ``Batch.step`` calls. Runs are interleaved;
medians of the repeats (of per-repeat ratios for the ratios).

    python -m benchmarks.envs [--repeats 7] [--steps 20000]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import mujoco.batch
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import sb3_wp  # noqa: F401  (registers the env)
from benchmarks.common import (
    RESULTS,
    integer_at_least,
    interleaved,
    machine,
    median,
    timed,
    update_doc_section,
    write_json,
)
from sb3_wp.envs import RolloutVecEnv

ENVS = ("sb3_wp/CartPoleSwingUp-v0", "InvertedPendulum-v5")
SECTION = "Cart-pole env and barycentric policy"
#: The benchmarks whose tables share the section, in order; each stores its table in its JSON.
SECTION_PARTS = ("envs", "barycentric")


def update_section() -> None:
    """Rewrite the docs section from the tables stored in the JSON results that exist."""
    parts = [RESULTS / f"{name}.json" for name in SECTION_PARTS]
    tables = [json.loads(path.read_text())["markdown"] for path in parts if path.exists()]
    update_doc_section(SECTION, "\n".join(tables))


def make_unwrapped(env_id: str) -> gym.Env:
    return gym.make(env_id).unwrapped


def env_steps(env: gym.Env, n_steps: int) -> tuple[int]:
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(n_steps):
        # InvertedPendulum terminates once the pole falls; its step cost does not depend on the state.
        env.step(action)
    return (n_steps,)


def raw_steps(env: gym.Env, n_steps: int) -> tuple[int]:
    model, data = env.model, env.data
    mujoco.mj_resetData(model, data)
    data.ctrl[:] = 0.0
    for _ in range(n_steps):
        mujoco.mj_step(model, data, nstep=env.frame_skip)
    return (n_steps,)


def vec_steps(env, n_steps: int) -> tuple[int]:
    env.reset()
    actions = np.zeros((env.num_envs, *env.action_space.shape), dtype=np.float32)
    for _ in range(n_steps // env.num_envs):
        env.step(actions)
    return (n_steps // env.num_envs * env.num_envs,)


#: The batch of the swing-up's WP configuration: 16 candidates and the unperturbed weights.
BATCH = 17


def bare_batch(venv: RolloutVecEnv) -> Callable[[np.ndarray, np.ndarray], None]:
    """
    A bare ``mujoco.batch.Batch`` of the env's model, as many simulations and threads as the env's batch.

    :return: a function of the start states ``(num_envs, nstate)`` (``mjSTATE_INTEGRATION``) and controls
        ``(num_envs, nu)`` that advances the batch from them by one control step (``frame_skip`` physics steps)
    """
    batch = mujoco.batch.Batch(venv.model, venv.num_envs, nthread=venv.batch.nthread)
    controls = batch.bind("ctrl")

    def advance(states: np.ndarray, step_controls: np.ndarray) -> None:
        batch.state[:] = states
        controls[:] = step_controls
        batch.step(nstep=venv.frame_skip)

    return advance


def batch_steps(venv: RolloutVecEnv, n_steps: int) -> tuple[int]:
    """The physics of ``n_steps // num_envs`` batched env steps from the env's states, zero controls."""
    batch = mujoco.batch.Batch(venv.model, venv.num_envs, nthread=venv.batch.nthread)
    batch.state[:] = venv.batch.state
    batch.bind("ctrl")[:] = 0.0
    for _ in range(n_steps // venv.num_envs):
        batch.step(nstep=venv.frame_skip)
    return (n_steps // venv.num_envs * venv.num_envs,)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=integer_at_least(1), default=7)
    parser.add_argument("--steps", type=integer_at_least(1), default=20_000, help="control steps per run")
    args = parser.parse_args(argv)
    start = time.perf_counter()

    envs = {env_id: make_unwrapped(env_id) for env_id in ENVS}
    runs = {}
    for env_id, env in envs.items():
        runs[f"{env_id} env"] = lambda env=env: timed(lambda: env_steps(env, args.steps))[0]
        runs[f"{env_id} raw"] = lambda env=env: timed(lambda: raw_steps(env, args.steps))[0]
    vec_envs = {
        n_workers: make_vec_env("sb3_wp/CartPoleSwingUp-v0", n_envs=n_workers, seed=0, vec_env_cls=SubprocVecEnv)
        for n_workers in (1, 2)
    }
    for n_workers, vec_env in vec_envs.items():
        runs[f"subproc {n_workers}"] = lambda vec_env=vec_env: timed(lambda: vec_steps(vec_env, args.steps))[0]
    batched = {
        n_threads: RolloutVecEnv("sb3_wp/CartPoleSwingUp-v0", BATCH, n_threads=n_threads) for n_threads in (1, 2)
    }
    for n_threads, venv in batched.items():
        runs[f"batched {n_threads}"] = lambda venv=venv: timed(lambda: vec_steps(venv, args.steps))[0]
    for n_threads, venv in batched.items():
        runs[f"raw batch {n_threads}"] = lambda venv=venv: timed(lambda: batch_steps(venv, args.steps))[0]
    dummy = make_vec_env("sb3_wp/CartPoleSwingUp-v0", n_envs=BATCH, seed=0)
    runs["dummy"] = lambda: timed(lambda: vec_steps(dummy, args.steps))[0]
    rates = interleaved(runs, args.repeats)
    for vec_env in [*vec_envs.values(), *batched.values(), dummy]:
        vec_env.close()

    overhead = {
        env_id: median([raw / env for env, raw in zip(rates[f"{env_id} env"], rates[f"{env_id} raw"])])
        for env_id in envs
    }
    scaling = median([two / one for one, two in zip(rates["subproc 1"], rates["subproc 2"])])
    batched_over_raw = {
        n_threads: median(
            [raw / env for env, raw in zip(rates[f"batched {n_threads}"], rates[f"raw batch {n_threads}"])]
        )
        for n_threads in batched
    }
    batched_scaling = median([two / one for one, two in zip(rates["batched 1"], rates["batched 2"])])
    raw_scaling = median([two / one for one, two in zip(rates["raw batch 1"], rates["raw batch 2"])])
    batched_over_dummy = median([env / dummy for env, dummy in zip(rates["batched 1"], rates["dummy"])])
    cartpole = envs["sb3_wp/CartPoleSwingUp-v0"]
    result = {
        "steps_per_run": args.steps,
        "repeats": args.repeats,
        "frame_skip": {env_id: env.frame_skip for env_id, env in envs.items()},
        "steps_per_second": rates,
        "median_steps_per_second": {name: median(values) for name, values in rates.items()},
        "env_over_raw_time": overhead,
        "subproc_2_over_1": scaling,
        "batched_over_raw_batch_time": batched_over_raw,
        "batched_2_over_1_threads": batched_scaling,
        "raw_batch_2_over_1_threads": raw_scaling,
        "batched_over_dummy_steps_per_second": batched_over_dummy,
        "targets": {
            "env_over_raw_time": 1.5,
            "subproc_2_over_1": 1.7,
            "batched_over_raw_batch_time": 1.2,
            "batched_2_over_1_threads": 1.7,
        },
        "load_average_1min": os.getloadavg()[0],
        "machine": machine(),
    }
    medians = result["median_steps_per_second"]
    met_overhead = "met" if overhead["sb3_wp/CartPoleSwingUp-v0"] <= 1.5 else "MISSED"
    met_scaling = "met" if scaling >= 1.7 else "MISSED"
    met_batched = {n: "met" if ratio <= 1.2 else "MISSED" for n, ratio in batched_over_raw.items()}
    met_batched_scaling = "met" if batched_scaling >= 1.7 else "MISSED"
    cartpole_id = "sb3_wp/CartPoleSwingUp-v0"
    raw_us = 1e6 / medians[f"{cartpole_id} raw"]
    python_us = 1e6 / medians[f"{cartpole_id} env"] - raw_us
    rows = "\n".join(
        f"| `{env_id}` | {envs[env_id].frame_skip} | {medians[f'{env_id} env']:,.0f} | {medians[f'{env_id} raw']:,.0f} "
        f"| {1e6 / medians[f'{env_id} env']:.1f} | {1e6 / medians[f'{env_id} raw']:.1f} | {overhead[env_id]:.2f} |"
        for env_id in envs
    )
    table = f"""
### Env step overhead and SubprocVecEnv scaling

`python -m benchmarks.envs --repeats {args.repeats} --steps {args.steps}` (median of {args.repeats} interleaved
repeats; {result["machine"]["cores"]}-core {result["machine"]["cpu"]}, MuJoCo {result["machine"]["mujoco"]}).
*raw* is `mujoco.mj_step(model, data, nstep=frame_skip)` on the env's own model: the physics alone
({cartpole.model.opt.timestep} s RK4 steps for the cart-pole).

| env | frame_skip | env steps/s | raw steps/s | µs per env step | µs per raw step | env / raw time |
|---|---|---|---|---|---|---|
{rows}

| measure | value | target | |
|---|---|---|---|
| cart-pole env / raw `mj_step` time | {overhead["sb3_wp/CartPoleSwingUp-v0"]:.2f} | ≤ 1.5 | {met_overhead} |
| `SubprocVecEnv` 2 workers / 1 worker, steps/s | {scaling:.2f} | ≥ 1.7 | {met_scaling} |
| batched env / raw `mujoco.batch.Batch`, time ({BATCH} sub-envs, calling thread: the default) \
| {batched_over_raw[1]:.2f} | ≤ 1.2 | {met_batched[1]} |
| batched env / raw `mujoco.batch.Batch`, time ({BATCH} sub-envs, 2 threads) \
| {batched_over_raw[2]:.2f} | ≤ 1.2 | {met_batched[2]} |
| batched env 2 threads / calling thread, steps/s | {batched_scaling:.2f} | ≥ 1.7 | {met_batched_scaling} |
| bare `Batch.step` calls 2 threads / calling thread, steps/s | {raw_scaling:.2f} | | |

`SubprocVecEnv`: {medians["subproc 1"]:,.0f} steps/s with 1 worker, {medians["subproc 2"]:,.0f} with 2.
{BATCH} cart-poles: `RolloutVecEnv` {medians["batched 1"]:,.0f} env steps/s on the calling thread,
{medians["batched 2"]:,.0f} on 2 threads; the bare `Batch.step` calls {medians["raw batch 1"]:,.0f} and
{medians["raw batch 2"]:,.0f}; `DummyVecEnv` {medians["dummy"]:,.0f} (batched on the calling thread / Dummy:
{batched_over_dummy:.1f}×). Fixed zero actions; one `Batch.rollout` call per control step (the cart-pole's task
reads every physics step). Between two env steps the batch's threads wait while the Python of the step runs,
then must be woken, on the same two cores; the env's default (`default_threads`) keeps a batch this small on the
calling thread.
Load average during the run: {result["load_average_1min"]:.1f} on {result["machine"]["cores"]} cores.

The cart-pole's step adds {python_us:.1f} µs of Python to {raw_us:.1f} µs of physics (action check,
instability check, the three cost terms, the success counter, the `info` dict); its physics step is
cheap (two degrees of freedom, no contacts), so the fixed cost weighs more than in InvertedPendulum,
whose physics step is slower. A `SubprocVecEnv` step is a pipe round trip per worker, which costs
more than this env's physics; two workers only approach 2× when two cores are free, which a loaded
machine does not give them.
"""
    table += f"\nWall time of this benchmark: {time.perf_counter() - start:.0f} s.\n"
    result["markdown"] = table.strip() + "\n"
    write_json("envs", result)
    update_section()
    print(table)
    return result


if __name__ == "__main__":
    main()
