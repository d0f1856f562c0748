"""Accuracy of SNRCallback's gradient estimators: relative error against the closed form, spread over seeds.

On the quadratic bowl (``w = 1``, ``σ = 0.01``, η = 1e-3, so ``w`` barely moves and the truth is Eq. 14 at
the start), each configuration trains with ``SNRCallback(gradient=...)`` once per seed and scores one
window; the error of the single-perturbation SNR (``snr/measured_single``) and of the update-level SNR
(``snr/measured``) is taken relative to ``noisy_gaussian_snr``. The mean and the sample standard
deviation of the errors over the seeds size the per-configuration tolerances of tests/core/test_callbacks.py.

    python -m benchmarks.snr_estimators [--seeds 6] [--updates N]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch as th
from stable_baselines3.common.env_util import make_vec_env

from benchmarks.common import (
    add_from_results,
    conditions_text,
    end_conditions,
    publish,
    start_conditions,
)
from sb3_wp import WeightPerturbation, snr
from sb3_wp.callbacks import SNRCallback
from sb3_wp.cli import int_at_least

SIGMA = 0.01
# (gradient source, n_params, noise on, n_perturbations, scored updates)
CONFIGS = (
    [("probe", n, noise, 32, 200) for n in (2, 5, 10) for noise in (False, True)]
    # A longer window, where the update-level SNR's spread must resolve the probe's covariance correction.
    + [("probe", n, True, 32, 800) for n in (5, 10)]
    + [("pairwise", n, noise, 16, 300) for n in (10, 30) for noise in (False, True)]
)


def run(source: str, n_params: int, noise: bool, n_perturbations: int, n_updates: int, seed: int) -> dict:
    """:return: relative errors of the single-perturbation and update-level SNR of one window"""
    # Noise with φ = 2σ_v² / (σ² |g|²) = 1 at w = 1 (|g|² = 4N).
    noise_std = math.sqrt(SIGMA**2 * 4 * n_params / 2) if noise else 0.0
    n_candidates = n_perturbations + 1
    env = make_vec_env(
        "sb3_wp/QuadraticBowl-v0",
        n_envs=n_candidates,
        seed=0,
        env_kwargs=dict(n_params=n_params, noise_std=noise_std),
    )
    model = WeightPerturbation(
        "LinearPolicy",
        env,
        learning_rate=1e-3,
        noise_kwargs=dict(sigma=SIGMA),
        n_perturbations=n_perturbations,
        baseline="value",
        antithetic=False,
        fitness_shaping="none",
        seed=seed,
    )
    model.policy.set_flat_parameters(th.ones(n_params))
    if source == "probe":
        callback = SNRCallback(window=n_updates, gradient="probe", eval_freq=1)
        probe_waves = math.ceil((4 * n_params + 8) / n_candidates)
        # A few probes are too ill-conditioned to resolve |g|² and score nothing: some spare updates.
        model.learn((n_updates + 20) * n_candidates * (1 + probe_waves), callback=callback)
    else:
        callback = SNRCallback(window=n_updates, gradient="pairwise")
        model.learn(n_updates * n_candidates, callback=callback)
    logged = callback.history[-1]
    phi = 2 * noise_std**2 / (SIGMA**2 * 4 * n_params)
    return {
        "single": logged["snr/measured_single"] / snr.noisy_gaussian_snr(n_params, phi) - 1,
        "update": logged["snr/measured"] / snr.noisy_gaussian_snr(n_params, phi, n_perturbations) - 1,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.snr_estimators", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--seeds",
        type=int_at_least(2, " (the spread over seeds needs two runs)"),
        default=6,
        help="training runs per configuration",
    )
    parser.add_argument(
        "--updates",
        type=int_at_least(20, " (in shorter windows the update-level SNR of the noisy probe runs can be undefined)"),
        default=None,
        help="scored updates of every configuration's window (default: each configuration's own, 200 to 800)",
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        publish("snr_estimators")
        return
    conditions = start_conditions()
    start = time.perf_counter()
    results = []
    for source, n_params, noise, n_perturbations, config_updates in CONFIGS:
        n_updates = args.updates or config_updates
        errors = [run(source, n_params, noise, n_perturbations, n_updates, seed) for seed in range(args.seeds)]
        entry = dict(source=source, n_params=n_params, noise=noise, n_perturbations=n_perturbations)
        entry["n_updates"] = n_updates
        for level in ("single", "update"):
            values = [error[level] for error in errors]
            entry[level] = dict(mean=statistics.mean(values), std=statistics.stdev(values), errors=values)
        results.append(entry)
        print(
            f"{source} N={n_params} noise={noise}: single {entry['single']['mean']:+.3f} ± {entry['single']['std']:.3f}"
            f", update {entry['update']['mean']:+.3f} ± {entry['update']['std']:.3f}",
            flush=True,
        )
    result = {
        "seeds": args.seeds,
        "updates": args.updates,
        "configs": results,
        "wall_seconds": time.perf_counter() - start,
        "conditions": end_conditions(conditions),
    }
    publish("snr_estimators", result)


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    updates = f" --updates {result['updates']}" if result["updates"] else ""
    lines = [
        f"Relative error of the logged SNR against the closed form, mean ± standard deviation over {result['seeds']} "
        f"seeds (one window each; `python -m benchmarks.snr_estimators --seeds {result['seeds']}{updates}`, "
        f"{result['wall_seconds']:.0f} s). φ = 1 where noisy.",
        "",
        conditions_text(result),
        "",
        "| gradient | N | noise | n | updates | `snr/measured_single` | `snr/measured` (update) |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for entry in result["configs"]:
        lines.append(
            f"| {entry['source']} | {entry['n_params']} | {'φ = 1' if entry['noise'] else 'none'} "
            f"| {entry['n_perturbations']} | {entry['n_updates']} "
            f"| {entry['single']['mean']:+.3f} ± {entry['single']['std']:.3f} "
            f"| {entry['update']['mean']:+.3f} ± {entry['update']['std']:.3f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
