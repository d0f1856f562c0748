"""Paper Fig. 4: the heaving plate, 20 WP updates from the smoothed square wave, shell vs Gaussian sampling."""

from __future__ import annotations

import inspect

import numpy as np

from sb3_wp.envs.flapping_plate_v0 import FlappingPlateEnv
from sb3_wp.experiments.figures import Check, FigureResult, RunOptions, new_figure, per_seed_rows, plot_band, run_tasks
from sb3_wp.experiments.plate import PLATE_CONFIG, learning_curve
from sb3_wp.experiments.stats import mean_difference_ci

#: Shell radius = E|z| of the Gaussian: ShellPerturbation's default for the same ``noise_kwargs``.
NOISES = ("gaussian", "shell")


def fig4_run(
    seed: int, noise: str, n_updates: int, noise_std: float | None = None, evaluator: str | None = None
) -> np.ndarray:
    """
    :param seed: seed of the run
    :param noise: ``"gaussian"`` or ``"shell"``
    :param n_updates: WP updates
    :param noise_std: the plate's evaluation noise; None for the env's default
    :param evaluator: candidate evaluator (None: the default)
    :return: the return ``R(w_t)`` (efficiency, one noisy trial) before every update and after the last
    """
    env_kwargs = None if noise_std is None else dict(noise_std=noise_std)
    return learning_curve(seed, n_updates, env_kwargs=env_kwargs, noise=noise, evaluator=evaluator)


def fig4(options: RunOptions) -> FigureResult:
    """
    Fig. 4: return vs update, mean ± std over seeds, shell (radius ``E|z|``) vs Gaussian.

    :param options: ``seeds`` = runs per curve (full 20, the paper ran 5; quick 2); ``noise_std`` = the
        plate's evaluation noise (None: the env's default)
    :return: the figure
    """
    n_seeds = options.count(full=20, quick=2)
    n_updates = 5 if options.quick else 20
    tasks = [
        dict(seed=seed, noise=noise, n_updates=n_updates, noise_std=options.noise_std, evaluator=options.evaluator)
        for noise in NOISES
        for seed in range(n_seeds)
    ]
    outputs = run_tasks(fig4_run, tasks, options.workers, desc="fig4")
    returns = {
        noise: np.stack([out for task, out in zip(tasks, outputs, strict=True) if task["noise"] == noise])
        for noise in NOISES
    }

    final = mean_difference_ci(returns["shell"][:, -1], returns["gaussian"][:, -1])
    gains = {noise: float(returns[noise][:, -1].mean() - returns[noise][:, 0].mean()) for noise in NOISES}
    checks = [
        Check(
            "both distributions improve on the smoothed square wave (mean return)",
            min(gains.values()) > 0,
            ", ".join(f"{noise}: {gain:+.3g}" for noise, gain in gains.items()),
        ),
        Check(
            f"paper: shell beats the Gaussian at update {n_updates} (difference shell - Gaussian > 0, 95% CI)",
            final.low > 0,
            f"{final}, {n_seeds} seeds each",
            required=not options.quick,
        ),
    ]

    noise_std = options.noise_std
    if noise_std is None:
        noise_std = inspect.signature(FlappingPlateEnv).parameters["noise_std"].default
    figure, axes = new_figure(1, width=7.0, height=4.5)
    updates = np.arange(n_updates + 1)
    plot_band(axes, updates, returns["gaussian"], "Gaussian", "C0")
    plot_band(axes, updates, returns["shell"], "shell, radius E|z|", "C3")
    sigma = PLATE_CONFIG["noise_kwargs"]["sigma"]
    axes.set(
        xlabel="update",
        ylabel="return: rotational displacement / energy",
        title=f"Fig. 4: flapping plate, 5-parameter spline, σ = {sigma}, noise_std = {noise_std}, {n_seeds} seeds",
    )
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    rows = per_seed_rows({noise: returns[noise] for noise in NOISES}, updates)
    summary = dict(
        protocol=dict(
            config={**PLATE_CONFIG, "noise": None},
            noises=NOISES,
            n_updates=n_updates,
            n_seeds=n_seeds,
            noise_std=noise_std,
        ),
        final_return={
            noise: dict(mean=float(returns[noise][:, -1].mean()), std=float(returns[noise][:, -1].std(ddof=1)))
            for noise in NOISES
        },
        final_difference=dict(estimate=final.estimate, low=final.low, high=final.high, confidence=final.confidence),
    )
    return FigureResult(figure, rows, summary, checks)
