"""Reshaping solvers vs N, and the per-update cost of reshaping and of SNRCallback during training.

*Solvers*: time of one SNR-optimal variance solve (``sb3_wp.reshaping``) at a random gradient
estimate, SLSQP (the paper's method, dense QP subproblems) beside the structured KKT solver, and the
SNR each reaches. *Training overhead*: the same training run with ``noise="gaussian"`` vs
``noise="reshaped"`` (reshaping from the first update) and without vs with ``SNRCallback()``
(default settings), on the quadratic bowl
(``LinearPolicy``, N = 10, one sub-env, 8 perturbations) and the cart-pole swing-up
(``BarycentricPolicy``, N = 1 800, ``SWINGUP_CONFIG``). Two measures: the wall-time ratio of
interleaved runs (median of the per-repeat ratios), and the time spent inside the reshaping solve or
the callback's hooks divided by the run's time (robust to machine noise). Medians of the repeats.

    python -m benchmarks.reshape [--repeats 5] [--slsqp-max 1000]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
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
)
from experiments.swingup import SWINGUP_CONFIG, make_model
from sb3_wp import WeightPerturbation
from sb3_wp.callbacks import SNRCallback
from sb3_wp.cli import int_at_least
from sb3_wp.reshaping import solve_slsqp, solve_structured
from sb3_wp.snr import anisotropic_snr

SIZES = (10, 30, 100, 300, 1000, 2000)
TARGETS = {"slsqp_seconds_at_1000": Target(0.5, at_most=True), "snr_callback_overhead": Target(0.10, at_most=True)}


def solve_times(sizes: tuple[int, ...], slsqp_max: int, repeats: int) -> dict[str, dict]:
    rng = np.random.default_rng(0)
    problems = {n: rng.normal(size=n) * np.exp(rng.normal(0, 1, size=n)) for n in sizes}
    results = {}
    for n_params, grad in problems.items():
        solvers: dict[str, Callable[[], np.ndarray]] = {
            "structured": lambda grad=grad, n=n_params: solve_structured(grad, float(n), 0.05)
        }
        if n_params <= slsqp_max:
            solvers["slsqp"] = lambda grad=grad, n=n_params: solve_slsqp(grad, float(n), 0.05)

        def timed_solve(solve: Callable[[], np.ndarray], grad: np.ndarray = grad) -> tuple[float, float]:
            start = time.perf_counter()
            variances = solve()
            return time.perf_counter() - start, float(anisotropic_snr(variances, grad))

        runs = interleaved({name: (lambda solve=solve: timed_solve(solve)) for name, solve in solvers.items()}, repeats)
        results[str(n_params)] = {
            name: {
                "seconds": [value[0] for value in values],
                "median_seconds": median([value[0] for value in values]),
                "snr": values[0][1],
            }
            for name, values in runs.items()
        }
        results[str(n_params)]["isotropic_snr"] = 3 / (n_params - 1)
    return results


class Stopwatch:
    """Accumulates the time spent inside wrapped methods of an object."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def wrap(self, owner: object, name: str) -> None:
        method = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start

        setattr(owner, name, timed)


def noise_kwargs(noise: str, sigma: float) -> dict:
    # Reshape from the first update on, so that every timed update pays for a solve.
    return {"sigma": sigma, "start_after": 0} if noise == "reshaped" else {"sigma": sigma}


def bowl_model(noise: str) -> WeightPerturbation:
    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=1, seed=0, env_kwargs=dict(n_params=10))
    return WeightPerturbation(
        "LinearPolicy",
        env,
        learning_rate=1.0,
        noise=noise,
        noise_kwargs=noise_kwargs(noise, 0.05),
        n_perturbations=8,
        baseline="value",
        antithetic=False,
        fitness_shaping="none",
        seed=0,
    )


def cartpole_model(noise: str) -> WeightPerturbation:
    config = {
        **SWINGUP_CONFIG,
        "noise": noise,
        "noise_kwargs": noise_kwargs(noise, SWINGUP_CONFIG["noise_kwargs"]["sigma"]),
    }
    return make_model(seed=0, config=config)


def training_run(build: Callable[[str], WeightPerturbation], steps: int, noise: str, with_callback: bool):
    """:return: (wall seconds, seconds inside the reshaping solve or the callback hooks)"""
    model = build(noise)
    stopwatch = Stopwatch()
    callback = None
    if noise == "reshaped":
        stopwatch.wrap(model.distribution, "update")
    if with_callback:
        callback = SNRCallback()
        for hook in ("on_step", "on_rollout_start", "on_rollout_end", "on_training_start"):
            stopwatch.wrap(callback, hook)
    start = time.perf_counter()
    model.learn(steps, callback=callback)
    return time.perf_counter() - start, stopwatch.seconds, model._n_updates


def overheads(name: str, build: Callable[[str], WeightPerturbation], steps: int, repeats: int) -> dict:
    variants = {
        "gaussian": ("gaussian", False),
        "reshaped": ("reshaped", False),
        "gaussian_snr_callback": ("gaussian", True),
    }
    runs = interleaved(
        {key: (lambda spec=spec: training_run(build, steps, *spec)) for key, spec in variants.items()}, repeats
    )
    base = [run[0] for run in runs["gaussian"]]

    def summary(key: str) -> dict:
        wall = [run[0] for run in runs[key]]
        inside = [run[1] / run[0] for run in runs[key]]
        return {
            "wall_seconds": wall,
            "median_wall_ratio": median([value / reference for value, reference in zip(wall, base)]),
            "inside_fractions": inside,
            "median_inside_fraction": median(inside),
            "updates": runs[key][0][2],
        }

    return {
        "env": name,
        "steps": steps,
        "gaussian_median_seconds": median(base),
        "reshaped": summary("reshaped"),
        "snr_callback": summary("gaussian_snr_callback"),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int_at_least(1), default=5)
    parser.add_argument("--slsqp-max", type=int_at_least(0), default=1000, help="largest N solved by SLSQP")
    parser.add_argument("--solver-repeats", type=int_at_least(1), default=3)
    parser.add_argument(
        "--bowl-steps", type=int_at_least(1), default=9_000, help="bowl env steps per run (1 000 updates)"
    )
    parser.add_argument(
        "--cartpole-steps", type=int_at_least(1), default=17 * 200 * 6, help="cart-pole env steps per run"
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("reshape")
    conditions = start_conditions()

    start = time.perf_counter()
    solvers = solve_times(SIZES, args.slsqp_max, args.solver_repeats)
    training = [
        overheads("sb3_wp/QuadraticBowl-v0 (N=10)", bowl_model, args.bowl_steps, args.repeats),
        overheads("sb3_wp/CartPoleSwingUp-v0 (N=1800)", cartpole_model, args.cartpole_steps, args.repeats),
    ]
    result = {
        "solvers": solvers,
        "training": training,
        "repeats": args.repeats,
        "solver_repeats": args.solver_repeats,
        "slsqp_max": args.slsqp_max,
        "targets": {key: target.bound for key, target in TARGETS.items()},
        "wall_seconds": time.perf_counter() - start,
        "conditions": end_conditions(conditions),
    }
    publish("reshape", result)
    print(markdown(result))
    return result


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    solvers, training = result["solvers"], result["training"]
    rows = []
    for n_params, entry in solvers.items():
        slsqp = entry.get("slsqp")
        slsqp_cells = (
            f"{slsqp['median_seconds']:.4f} | {slsqp['snr']:.5g}"
            if slsqp
            else f"not run (N > {result['slsqp_max']}) | —"
        )
        structured = entry["structured"]
        rows.append(
            f"| {n_params} | {slsqp_cells} | {structured['median_seconds']:.5f} | {structured['snr']:.5g} "
            f"| {entry['isotropic_snr']:.4g} |"
        )
    at_1000 = solvers.get("1000", {}).get("slsqp")
    slsqp_target = TARGETS["slsqp_seconds_at_1000"]
    if at_1000 is None:
        slsqp_verdict = "not measured (`--slsqp-max` below 1000)"
    else:
        slsqp_verdict = (
            f"**{slsqp_target.status(at_1000['seconds'])}** ({at_1000['median_seconds']:.3g} s, "
            f"{at_1000['median_seconds'] / slsqp_target.bound:.3g}× the target)"
        )
    callback_target = TARGETS["snr_callback_overhead"]
    training_rows = []
    for entry in training:
        for key, label in (
            ("reshaped", 'reshaping (`noise="reshaped"` vs `"gaussian"`)'),
            ("snr_callback", "`SNRCallback()`"),
        ):
            status = callback_target.status(entry[key].get("inside_fractions")) if key == "snr_callback" else ""
            training_rows.append(
                f"| {entry['env']} | {label} | {entry['gaussian_median_seconds']:.2f} "
                f"| {entry[key]['median_wall_ratio'] - 1:+.1%} | {entry[key]['median_inside_fraction']:.2%} "
                f"| {f'≤ {callback_target.bound:.0%} inside' if status else ''} | {status} |"
            )
    repeats = result["repeats"]
    bowl, cartpole = training
    return f"""
`python -m benchmarks.reshape --repeats {repeats} --solver-repeats {result["solver_repeats"]} \
--slsqp-max {result["slsqp_max"]}`
(medians of interleaved repeats; a target is met where every repeat meets it; the whole run took
{result["wall_seconds"] / 60:.0f} min).

{conditions_text(result)}

One solve at a random gradient estimate, trace N, floor 0.05:

| N | SLSQP s | SLSQP SNR | structured s | structured SNR | isotropic SNR |
|---|---|---|---|---|---|
{chr(10).join(rows)}

SLSQP at N = 1000 against its target ({slsqp_target} s): {slsqp_verdict}.
The structured solver reaches the SLSQP optimum (same SNR to the digits shown; `tests/core/test_reshaping.py` checks it
to 1e-7 on random problems) in O(N log N), which is why it is the default (`solver="structured"`).

Training overhead ({repeats} interleaved repeats; bowl: {bowl["steps"]} env steps per run, cart-pole:
{cartpole["steps"]}). *Wall* is the median ratio to the plain Gaussian run minus 1 (machine noise
included); *inside* is the time spent in the reshaping solve or the callback's hooks over the run's time, the
measure of the callback's target (< 10 % of training time).

| env | what | Gaussian run s | wall | inside | target | |
|---|---|---|---|---|---|---|
{chr(10).join(training_rows)}

SLSQP's QP subproblems are dense over all N bounds, so its time grows roughly as N³; the structured solver's
grows as N log N. On the bowl an update is nine one-step rollouts (a few ms), so even a sub-millisecond solve is
a visible fraction of it; on the cart-pole (200-step episodes) it is lost in the noise. The *inside* fractions
are the measure that machine noise moves least.
"""


if __name__ == "__main__":
    main()
