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
from sb3_wp.envs import RolloutVecEnv

ENVS = ("sb3_wp/CartPoleSwingUp-v0", "InvertedPendulum-v5")
CARTPOLE = "sb3_wp/CartPoleSwingUp-v0"
TARGETS = {
    "env_over_raw_time": Target(1.5, at_most=True),
    "subproc_2_over_1": Target(1.7),
    "batched_over_raw_batch_time": Target(1.2, at_most=True),
    "batched_2_over_1_threads": Target(1.7),
}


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
    parser.add_argument("--repeats", type=int_at_least(1), default=7)
    parser.add_argument("--steps", type=int_at_least(1), default=20_000, help="control steps per run")
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("envs")
    conditions = start_conditions()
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

    ratios = per_repeat_ratios(rates)
    result = {
        "steps_per_run": args.steps,
        "repeats": args.repeats,
        "frame_skip": {env_id: env.frame_skip for env_id, env in envs.items()},
        "cartpole_timestep": envs[CARTPOLE].model.opt.timestep,
        "bare_physics": "mujoco.batch.Batch",
        "steps_per_second": rates,
        "median_steps_per_second": {name: median(values) for name, values in rates.items()},
        "env_over_raw_time": {env_id: median(ratios[f"{env_id} env_over_raw_time"]) for env_id in envs},
        "subproc_2_over_1": median(ratios["subproc_2_over_1"]),
        "batched_over_raw_batch_time": {str(n): median(ratios[f"batched_over_raw_batch_time {n}"]) for n in batched},
        "batched_2_over_1_threads": median(ratios["batched_2_over_1_threads"]),
        "raw_batch_2_over_1_threads": median(ratios["raw_batch_2_over_1_threads"]),
        "batched_over_dummy_steps_per_second": median(ratios["batched_over_dummy_steps_per_second"]),
        "targets": {key: target.bound for key, target in TARGETS.items()},
        "wall_seconds": time.perf_counter() - start,
        "conditions": end_conditions(conditions),
    }
    publish("envs", result)
    print(markdown(result))
    return result


def per_repeat_ratios(rates: dict[str, list[float]]) -> dict[str, list[float]]:
    """:return: the measured ratios, round by round (times as inverse rates)"""

    def over(numerator: str, denominator: str) -> list[float]:
        return [n / d for n, d in zip(rates[numerator], rates[denominator])]

    ratios = {f"{env_id} env_over_raw_time": over(f"{env_id} raw", f"{env_id} env") for env_id in ENVS}
    for n_threads in (1, 2):
        ratios[f"batched_over_raw_batch_time {n_threads}"] = over(f"raw batch {n_threads}", f"batched {n_threads}")
    return {
        **ratios,
        "subproc_2_over_1": over("subproc 2", "subproc 1"),
        "batched_2_over_1_threads": over("batched 2", "batched 1"),
        "raw_batch_2_over_1_threads": over("raw batch 2", "raw batch 1"),
        "batched_over_dummy_steps_per_second": over("batched 1", "dummy"),
    }


def markdown(result: dict) -> str:
    """:return: the docs subsection of a stored result"""
    medians, ratios = result["median_steps_per_second"], per_repeat_ratios(result["steps_per_second"])
    overhead, scaling = result["env_over_raw_time"], result["subproc_2_over_1"]
    batched_over_raw = result["batched_over_raw_batch_time"]
    batched_scaling, raw_scaling = result["batched_2_over_1_threads"], result["raw_batch_2_over_1_threads"]
    status = {
        "overhead": TARGETS["env_over_raw_time"].status(ratios[f"{CARTPOLE} env_over_raw_time"]),
        "scaling": TARGETS["subproc_2_over_1"].status(ratios["subproc_2_over_1"]),
        **{
            n: TARGETS["batched_over_raw_batch_time"].status(ratios[f"batched_over_raw_batch_time {n}"])
            for n in ("1", "2")
        },
        "batched_scaling": TARGETS["batched_2_over_1_threads"].status(ratios["batched_2_over_1_threads"]),
    }
    raw_us = 1e6 / medians[f"{CARTPOLE} raw"]
    python_us = 1e6 / medians[f"{CARTPOLE} env"] - raw_us
    physics = result["bare_physics"]
    rows = "\n".join(
        f"| `{env_id}` | {frame_skip} | {medians[f'{env_id} env']:,.0f} | {medians[f'{env_id} raw']:,.0f} "
        f"| {1e6 / medians[f'{env_id} env']:.1f} | {1e6 / medians[f'{env_id} raw']:.1f} | {overhead[env_id]:.2f} |"
        for env_id, frame_skip in result["frame_skip"].items()
    )
    note = f"*{result['note']}*\n\n" if "note" in result else ""
    repeats = result["repeats"]
    return f"""
### Env step overhead and SubprocVecEnv scaling

{note}`python -m benchmarks.envs --repeats {repeats} --steps {result["steps_per_run"]}` (median of {repeats}
interleaved repeats; a target is met where every repeat meets it).
*raw* is `mujoco.mj_step(model, data, nstep=frame_skip)` on the env's own model: the physics alone
({result["cartpole_timestep"]} s RK4 steps for the cart-pole).

{conditions_text(result)}

| env | frame_skip | env steps/s | raw steps/s | µs per env step | µs per raw step | env / raw time |
|---|---|---|---|---|---|---|
{rows}

| measure | value | target | |
|---|---|---|---|
| cart-pole env / raw `mj_step` time | {overhead[CARTPOLE]:.2f} | {TARGETS["env_over_raw_time"]} \
| {status["overhead"]} |
| `SubprocVecEnv` 2 workers / 1 worker, steps/s | {scaling:.2f} | {TARGETS["subproc_2_over_1"]} | {status["scaling"]} |
| batched env / raw `{physics}`, time ({BATCH} sub-envs, calling thread: the default) \
| {batched_over_raw["1"]:.2f} | {TARGETS["batched_over_raw_batch_time"]} | {status["1"]} |
| batched env / raw `{physics}`, time ({BATCH} sub-envs, 2 threads) \
| {batched_over_raw["2"]:.2f} | {TARGETS["batched_over_raw_batch_time"]} | {status["2"]} |
| batched env 2 threads / calling thread, steps/s | {batched_scaling:.2f} | {TARGETS["batched_2_over_1_threads"]} \
| {status["batched_scaling"]} |
| bare `{physics}` calls 2 threads / calling thread, steps/s | {raw_scaling:.2f} | | |

`SubprocVecEnv`: {medians["subproc 1"]:,.0f} steps/s with 1 worker, {medians["subproc 2"]:,.0f} with 2.
{BATCH} cart-poles: `RolloutVecEnv` {medians["batched 1"]:,.0f} env steps/s on the calling thread,
{medians["batched 2"]:,.0f} on 2 threads; the bare `{physics}` calls {medians["raw batch 1"]:,.0f} and
{medians["raw batch 2"]:,.0f}; `DummyVecEnv` {medians["dummy"]:,.0f} (batched on the calling thread / Dummy:
{result["batched_over_dummy_steps_per_second"]:.1f}×). Fixed zero actions; one `Batch.rollout` call per control
step (the cart-pole's task reads every physics step). Between two env steps the batch's threads wait while the
Python of the step runs, then must be woken, on the same two cores; the env's default (`default_threads`) keeps a
batch this small on the calling thread.

The cart-pole's step adds {python_us:.1f} µs of Python to {raw_us:.1f} µs of physics (action check,
instability check, the three cost terms, the success counter, the `info` dict); its physics step is
cheap (two degrees of freedom, no contacts), so the fixed cost weighs more than in InvertedPendulum,
whose physics step is slower. A `SubprocVecEnv` step is a pipe round trip per worker, which costs
more than this env's physics; two workers approach 2× only where two cores are free.

Wall time of this benchmark: {result["wall_seconds"]:.0f} s.
"""


if __name__ == "__main__":
    main()
