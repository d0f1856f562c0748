"""Throughput of the barycentric policy's batched forward: K states under K parameter vectors per call.

The grid is the swing-up's (2 × 8 × 2 × 9 vertices, 288 parameters). *Batched* is one
``forward_batch`` call for K candidates, as the evaluator makes once per vector step; *loop* is the
same K outputs from K calls with one candidate each.

*Actions per vector step* is ``batched_actions``, what the evaluator calls once per vector step (observations
in, clipped actions out): for the swing-up's 288-parameter grid at K = 17 (the WP batch), and for the
linear policy on Pendulum-v1's shapes (3 observations, 1 action) at K = 4, each by its numpy forward (the
default on CPU) and by the torch forward it reproduces bit for bit. Runs are interleaved; medians of the repeats.

    python -m benchmarks.barycentric [--repeats 7] [--calls 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
from gymnasium import spaces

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
from experiments.swingup import SWINGUP_CONFIG
from sb3_wp.cli import int_at_least
from sb3_wp.policies import BarycentricPolicy, LinearPolicy
from sb3_wp.policies.base import PerturbablePolicy

CANDIDATES = (1, 8, 64)
#: K of the barycentric policy's per-vector-step forward (the WP batch of the swing-up)
K_SWINGUP = 17
TARGETS = {
    "barycentric_actions_us_per_state_k17": Target(2.0, at_most=True),
    "linear_actions_us_per_call": Target(10.0, at_most=True),
}


def make_policy() -> BarycentricPolicy:
    observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
    action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    return BarycentricPolicy(observation_space, action_space, **SWINGUP_CONFIG["policy_kwargs"])


def actions(policy: PerturbablePolicy, obs: np.ndarray, params: th.Tensor, n_calls: int, numpy: bool) -> tuple[int]:
    """``batched_actions`` by the numpy forward, or with it switched off (the torch forward)."""
    if not numpy:
        policy.forward_batch_numpy = lambda obs, params: None
    try:
        for _ in range(n_calls):
            policy.batched_actions(obs, params)
    finally:
        policy.__dict__.pop("forward_batch_numpy", None)
    return (n_calls,)


def batched(policy: BarycentricPolicy, states: th.Tensor, params: th.Tensor, n_calls: int) -> tuple[int]:
    with th.no_grad():
        for _ in range(n_calls):
            policy.forward_batch(states, params)
    return (n_calls * len(states),)


def looped(policy: BarycentricPolicy, states: th.Tensor, params: th.Tensor, n_calls: int) -> tuple[int]:
    with th.no_grad():
        for _ in range(n_calls):
            for index in range(len(states)):
                policy.forward_batch(states[index : index + 1], params[index : index + 1])
    return (n_calls * len(states),)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int_at_least(1), default=7)
    parser.add_argument("--calls", type=int_at_least(1), default=2_000, help="batched calls per run")
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("barycentric")
    conditions = start_conditions()
    start = time.perf_counter()

    policy = make_policy()
    generator = th.Generator().manual_seed(0)
    runs = {}
    for n_candidates in CANDIDATES:
        low, high = th.tensor([-3.0, -7.0, -5.0, -12.0]), th.tensor([3.0, 7.0, 5.0, 12.0])
        states = (low + (high - low) * th.rand(n_candidates, 4, generator=generator)).float()
        params = th.randn(n_candidates, policy.n_params, generator=generator)
        # The loop makes K calls per batched call: give it fewer rounds so both runs take similar time.
        loop_calls = max(1, args.calls // n_candidates)
        runs[f"batched {n_candidates}"] = lambda s=states, p=params: timed(lambda: batched(policy, s, p, args.calls))[0]
        runs[f"loop {n_candidates}"] = lambda s=states, p=params, c=loop_calls: timed(lambda: looped(policy, s, p, c))[
            0
        ]
    swingup_policy = policy
    linear_policy = LinearPolicy(
        spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32), spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32)
    )
    action_cases = {
        "barycentric 17": (swingup_policy, 17),
        "linear 4": (linear_policy, 4),
    }
    for case, (case_policy, n_candidates) in action_cases.items():
        states = np.random.default_rng(0).uniform(-3.0, 3.0, size=(n_candidates, case_policy.obs_dim))
        params = th.randn(n_candidates, case_policy.n_params, generator=generator)
        for numpy in (True, False):
            runs[f"actions {case} {'numpy' if numpy else 'torch'}"] = (
                lambda p=case_policy, s=states, w=params, n=numpy: timed(lambda: actions(p, s, w, args.calls, n))[0]
            )
    rates = interleaved(runs, args.repeats)
    medians = {name: median(values) for name, values in rates.items()}
    call_us = {name: 1e6 / medians[name] for name in medians if name.startswith("actions")}
    speedups = {
        n_candidates: median(
            [b / loop for b, loop in zip(rates[f"batched {n_candidates}"], rates[f"loop {n_candidates}"])]
        )
        for n_candidates in CANDIDATES
    }
    result = {
        "grid": SWINGUP_CONFIG["policy_kwargs"],
        "n_params": policy.n_params,
        "calls_per_run": args.calls,
        "repeats": args.repeats,
        "states_per_second": rates,
        "median_states_per_second": medians,
        "batched_over_loop": {str(k): v for k, v in speedups.items()},
        "actions_us_per_call": call_us,
        "barycentric_actions_us_per_state_k17": call_us["actions barycentric 17 numpy"] / K_SWINGUP,
        "targets": {key: target.bound for key, target in TARGETS.items()},
        "wall_seconds": time.perf_counter() - start,
        "conditions": end_conditions(conditions),
    }
    publish("barycentric", result)
    print(markdown(result))
    return result


def markdown(result: dict) -> str:
    """:return: the docs subsections of a stored result"""
    medians, rates = result["median_states_per_second"], result["states_per_second"]
    call_us = result["actions_us_per_call"]
    speedups, n_params = result["batched_over_loop"], result["n_params"]
    rows = "\n".join(
        f"| {k} | {medians[f'batched {k}']:,.0f} | {1e6 * k / medians[f'batched {k}']:.0f} | "
        f"{medians[f'loop {k}']:,.0f} | {speedups[str(k)]:.1f} |"
        for k in CANDIDATES
    )
    repeats = result["repeats"]
    threads = result.get("conditions", {}).get("machine", {}).get("torch_threads", "?")
    per_state = result["barycentric_actions_us_per_state_k17"]
    bary_numpy, bary_torch = call_us["actions barycentric 17 numpy"], call_us["actions barycentric 17 torch"]
    linear_numpy, linear_torch = call_us["actions linear 4 numpy"], call_us["actions linear 4 torch"]
    # Every repeat's µs per state (resp. per call) of the numpy forward, the default.
    bary_status = TARGETS["barycentric_actions_us_per_state_k17"].status(
        1e6 / rate / K_SWINGUP for rate in rates["actions barycentric 17 numpy"]
    )
    linear_status = TARGETS["linear_actions_us_per_call"].status(1e6 / rate for rate in rates["actions linear 4 numpy"])
    return f"""
### Barycentric policy: batched forward

`python -m benchmarks.barycentric --repeats {repeats} --calls {result["calls_per_run"]}` (swing-up grid, {n_params}
parameters, float32, {threads} torch threads; median of {repeats} interleaved repeats; a target is met where every
repeat meets it).

{conditions_text(result)}

| K (states per call) | batched states/s | µs per batched call | K single calls, states/s | batched / loop |
|---|---|---|---|---|
{rows}

### Policy forward per vector step

`batched_actions` (observations in, actions out), µs per call, same run as above.

| policy | K | numpy forward (default) | torch forward | target | |
|---|---|---|---|---|---|
| barycentric, swing-up grid ({n_params} parameters) | {K_SWINGUP} | {bary_numpy:.1f} | {bary_torch:.1f} \
| {per_state:.2f} µs per state {TARGETS["barycentric_actions_us_per_state_k17"]} | {bary_status} |
| linear, Pendulum-v1 shapes | 4 | {linear_numpy:.1f} | {linear_torch:.1f} \
| {linear_numpy:.1f} µs per call {TARGETS["linear_actions_us_per_call"]} | {linear_status} |

Wall time of this benchmark: {result["wall_seconds"]:.0f} s.
"""


if __name__ == "__main__":
    main()
