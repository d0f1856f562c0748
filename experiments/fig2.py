"""Paper Fig. 2: cart-pole swing-up with a barycentric policy, isotropic vs SNR-reshaped Gaussian of equal trace."""

from __future__ import annotations

from typing import Any

import numpy as np

from experiments.figures import Check, FigureResult, RunOptions, new_figure, per_seed_rows, plot_band, run_tasks
from experiments.stats import mean_difference_ci
from experiments.swingup import FINE_GRID_CONFIG, LearningCurveCallback, make_model

SIGMA = FINE_GRID_CONFIG["noise_kwargs"]["sigma"]

EPISODE_STEPS = 200
#: Updates per run. The paper does not state its number of trials; the costs fall steeply for ~6
#: updates and then slowly, so 40 (32 of them reshaped) covers the learning phase. The swing-up
#: config's own budget, 294 updates per run, would take ~4 h for 2 × 50 seeds on the 2-core machine
#: (40 updates took 31 min with 2 workers).
N_UPDATES = 40
#: The paper's reshaping "began on the eighth trial": 7 isotropic updates, the 8th is reshaped.
FIRST_RESHAPED_UPDATE = 8
NOISES: dict[str, dict[str, Any]] = {
    "gaussian": dict(sigma=SIGMA),
    "reshaped": dict(sigma=SIGMA, start_after=FIRST_RESHAPED_UPDATE - 1),
}


def fig2_run(seed: int, noise: str, n_updates: int, evaluator: str | None = None) -> dict[str, Any]:
    """
    One WP run of the swing-up on the fine grid (:data:`~experiments.swingup.FINE_GRID_CONFIG`).

    :param seed: seed of the run
    :param noise: ``"gaussian"`` or ``"reshaped"`` (same ``σ₀``, hence the same trace ``N σ₀²``)
    :param n_updates: WP updates
    :param evaluator: candidate evaluator (None: the default)
    :return: the cost ``-R(w)`` before every update and after the last, and the final variances' trace
        relative to ``N σ₀²`` and their spread (max / min)
    """
    config = {**FINE_GRID_CONFIG, "noise": noise, "noise_kwargs": NOISES[noise], "evaluator": evaluator}
    model = make_model(seed, config)
    steps_per_update = (model.n_candidates + 1) * model.n_eval_episodes * EPISODE_STEPS
    recorder = LearningCurveCallback(eval_freq=steps_per_update)
    model.learn(n_updates * steps_per_update, callback=recorder)
    if model._n_updates != n_updates:
        raise RuntimeError(f"expected {n_updates} updates, the model made {model._n_updates}")
    variances = model.distribution.variances().numpy()
    return dict(
        costs=-np.array(recorder.returns),
        trace_ratio=float(variances.sum() / (len(variances) * SIGMA**2)),
        variance_spread=float(variances.max() / variances.min()),
    )


def fig2(options: RunOptions) -> FigureResult:
    """
    Fig. 2: cost vs update, mean ± std over seeds, Gaussian vs reshaped Gaussian with equal trace.

    :param options: ``seeds`` = runs per curve (full 50, the paper averaged 200; quick 2); ``updates`` = updates
        per run (full 40; quick 8, the first reshaped one)
    :return: the figure
    """
    n_seeds = options.count(full=50, quick=2)
    n_updates = options.update_count(full=N_UPDATES, quick=FIRST_RESHAPED_UPDATE)
    tasks = [
        dict(seed=seed, noise=noise, n_updates=n_updates, evaluator=options.evaluator)
        for noise in NOISES
        for seed in range(n_seeds)
    ]
    outputs = run_tasks(fig2_run, tasks, options.workers, desc="fig2", cluster=options.cluster)
    runs = {
        noise: [out for task, out in zip(tasks, outputs, strict=True) if task["noise"] == noise] for noise in NOISES
    }
    costs = {noise: np.stack([run["costs"] for run in runs[noise]]) for noise in NOISES}

    final = mean_difference_ci(costs["gaussian"][:, -1], costs["reshaped"][:, -1])
    trace_error = max(abs(run["trace_ratio"] - 1) for run in runs["reshaped"])
    spread = min(run["variance_spread"] for run in runs["reshaped"])
    checks = [
        Check(
            "reshaped variances keep the Gaussian's trace N σ₀²", trace_error < 1e-6, f"largest error {trace_error:.1e}"
        ),
        Check(
            "the reshaped Gaussian is anisotropic after reshaping",
            spread > 1.01,
            f"smallest max/min variance {spread:.3g}",
        ),
        Check(
            "paper: reshaped beats the Gaussian (final-cost difference Gaussian - reshaped > 0, 95% CI)",
            final.low > 0,
            f"{final} after {n_updates} updates, {n_seeds} seeds each",
            required=not options.quick,
        ),
    ]

    figure, axes = new_figure(1, width=7.0, height=4.5)
    updates = np.arange(n_updates + 1)
    plot_band(axes, updates, costs["gaussian"], "symmetric Gaussian", "C0")
    plot_band(axes, updates, costs["reshaped"], "SNR-reshaped Gaussian, same trace", "C3")
    axes.axvline(FIRST_RESHAPED_UPDATE, color="k", linestyle=":", linewidth=1, label="reshaping starts")
    axes.set(
        xlabel="update (trial)",
        ylabel="cost  -R(w)",
        title=f"Fig. 2: cart-pole swing-up, barycentric policy, σ₀ = {SIGMA}, {n_seeds} seeds",
    )
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    rows = per_seed_rows({noise: costs[noise] for noise in NOISES}, updates)
    summary = dict(
        protocol=dict(
            config={**FINE_GRID_CONFIG, "noise": None, "noise_kwargs": None},
            noises=NOISES,
            n_updates=n_updates,
            n_seeds=n_seeds,
        ),
        final_cost={
            noise: dict(mean=float(costs[noise][:, -1].mean()), std=float(costs[noise][:, -1].std(ddof=1)))
            for noise in NOISES
        },
        final_difference=dict(estimate=final.estimate, low=final.low, high=final.high, confidence=final.confidence),
    )
    return FigureResult(figure, rows, summary, checks)
