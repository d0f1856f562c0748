"""Paper Fig. 4: the heaving plate, 20 WP updates from the smoothed square wave, shell vs Gaussian sampling."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th

from experiments.figures import Check, FigureResult, RunOptions, new_figure, per_seed_rows, plot_band, run_tasks
from experiments.plate import PLATE_CONFIG, learning_curve, make_model
from experiments.stats import mean_difference_ci
from sb3_wp import snr
from sb3_wp.distributions import expected_gaussian_norm
from sb3_wp.envs.flapping_plate_v0 import FlappingPlateEnv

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


def local_quadratic(
    function: Callable[[np.ndarray], np.ndarray], point: np.ndarray, step: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """
    Value, gradient and Hessian of a function by central differences (exact for a quadratic).

    :param function: vectorised, ``(K, N)`` points -> ``(K,)`` values
    :param point: where, shape ``(N,)``
    :param step: the difference step ``h`` (the scale the model should describe)
    :return: ``f(w)``, ``∇f(w)`` and ``∇²f(w)``, from ``1 + 2N + 4N²`` evaluations
    """
    if not step > 0:
        raise ValueError(f"step must be a positive number, got {step!r}")
    n_params = len(point)
    steps = np.eye(n_params) * step
    value = float(function(point[None, :])[0])
    gradient = (function(point + steps) - function(point - steps)) / (2 * step)
    signs = [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    corners = [point + a * steps[i] + b * steps[j] for i in range(n_params) for j in range(n_params) for a, b in signs]
    f = function(np.array(corners)).reshape(n_params, n_params, 4)
    hessian = (f[..., 0] - f[..., 1] - f[..., 2] + f[..., 3]) / (4 * step**2)
    return value, gradient, hessian


def predicted_shell_gain(noise_std: float, n_samples: int = 400_000, seed: int = 0) -> dict[str, Any]:
    """
    Fig. 3's prediction for the plate: ``SNR(shell) / SNR(Gaussian)`` of one update at the smoothed square wave.

    The return is modelled by its local quadratic (:func:`local_quadratic` of the noise-free plate with
    the step ``σ``, the perturbations' own scale), the evaluation noise as additive with the standard
    deviation ``noise_std · R(w₀)`` of the plate's log-normal factor, and the SNR of the config's
    update (4 perturbations, exact value baseline) is measured by Monte Carlo on that model for the
    Gaussian ``σ`` and the shell of radius ``E|z|`` (:func:`sb3_wp.snr.monte_carlo_snr`).

    :param noise_std: the plate's evaluation noise
    :param n_samples: Monte Carlo updates per distribution
    :param seed: seed of the Monte Carlo draws (the same for both: common random numbers)
    :return: ``ratio``, both SNRs with standard errors, the noise ratio ``φ = s² / (σ² |∇R|²)``, ``|∇R|``
        and the Hessian's eigenvalues
    """
    if not noise_std >= 0:
        raise ValueError(f"noise_std must be a number >= 0, got {noise_std!r}")
    model = make_model(0, env_kwargs=dict(noise_std=0.0))
    dtype = model.policy.flat_parameters().dtype
    weights = model.policy.flat_parameters().detach().double().numpy()
    sigma = PLATE_CONFIG["noise_kwargs"]["sigma"]

    def cost(points: np.ndarray) -> np.ndarray:
        # The cost form of the SNR analysis: J = -R.
        evaluation = model.evaluate_candidates(th.as_tensor(points, dtype=dtype))
        return -np.asarray(evaluation.returns, dtype=np.float64)

    value, gradient, hessian = local_quadratic(cost, weights, sigma)

    def quadratic(points: np.ndarray) -> np.ndarray:
        delta = points - weights
        return value + delta @ gradient + 0.5 * np.einsum("ki,ij,kj->k", delta, hessian, delta)

    noise = abs(value) * noise_std
    radius = expected_gaussian_norm(len(weights), sigma)
    samplers = {"gaussian": snr.gaussian_sampler(sigma), "shell": snr.shell_sampler(radius)}
    n_perturbations = PLATE_CONFIG["n_perturbations"]
    estimates = {
        name: snr.monte_carlo_snr(
            quadratic,
            weights,
            gradient,
            sampler,
            n_samples,
            noise_std=noise,
            n_perturbations=n_perturbations,
            seed=seed,
        )
        for name, sampler in samplers.items()
    }
    return dict(
        noise_std=noise_std,
        ratio=estimates["shell"] / estimates["gaussian"],
        snr={name: dict(value=float(estimate), stderr=estimate.stderr) for name, estimate in estimates.items()},
        noise_ratio=noise**2 / (sigma**2 * float(gradient @ gradient)),
        gradient_norm=float(np.linalg.norm(gradient)),
        hessian_eigenvalues=np.linalg.eigvalsh(hessian).tolist(),
    )


def fig4(options: RunOptions) -> FigureResult:
    """
    Fig. 4: return vs update, mean ± std over seeds, shell (radius ``E|z|``) vs Gaussian.

    :param options: ``seeds`` = runs per curve (full 20, the paper ran 5; quick 2); ``updates`` = updates per
        run (full 20; quick 5); ``noise_std`` = the plate's evaluation noise (None: the env's default)
    :return: the figure
    """
    n_seeds = options.count(full=20, quick=2)
    n_updates = options.update_count(full=20, quick=5)
    tasks = [
        dict(seed=seed, noise=noise, n_updates=n_updates, noise_std=options.noise_std, evaluator=options.evaluator)
        for noise in NOISES
        for seed in range(n_seeds)
    ]
    outputs = run_tasks(fig4_run, tasks, options.workers, desc="fig4", cluster=options.cluster)
    returns = {
        noise: np.stack([out for task, out in zip(tasks, outputs, strict=True) if task["noise"] == noise])
        for noise in NOISES
    }

    final = mean_difference_ci(returns["shell"][:, -1], returns["gaussian"][:, -1])
    noise_std = options.noise_std
    if noise_std is None:
        noise_std = inspect.signature(FlappingPlateEnv).parameters["noise_std"].default
    prediction = predicted_shell_gain(noise_std, n_samples=20_000 if options.quick else 400_000)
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

    figure, axes = new_figure(1, width=7.0, height=4.5)
    updates = np.arange(n_updates + 1)
    plot_band(axes, updates, returns["gaussian"], "Gaussian", "C0")
    plot_band(axes, updates, returns["shell"], "shell, radius E|z|", "C3")
    sigma = PLATE_CONFIG["noise_kwargs"]["sigma"]
    axes.set(
        xlabel="update",
        ylabel="return: rotational displacement / energy",
        title=f"Fig. 4: flapping plate, 5-parameter spline, σ = {sigma}, noise_std = {noise_std}, {n_seeds} seeds\n"
        f"Fig. 3's prediction at the start: SNR(shell) / SNR(Gaussian) = {prediction['ratio']:.3f}",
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
        predicted_shell_gain=prediction,
    )
    return FigureResult(figure, rows, summary, checks)
