r"""Paper Fig. 1: the SNR predicts learning performance on the quadratic bowl ``J(w) = wᵀ A w`` (paper §4.1).

- :func:`fig1a`: SNR and cost reduction after 100 updates against the dimension ``N``, for true gradient
  descent on ``A = I``, WP on ``A = I`` and WP on 150 random ``A = BᵀB/N``.
- :func:`fig1b`: ``N = 2``, ``A = diag(5, 1)``: SNR (Eq. 16) and the first update's cost reduction as the
  variance ``σ₁² + σ₂² = 0.1`` moves from one axis to the other.
"""

from __future__ import annotations

import numpy as np
import torch as th

from experiments.bowl import BowlBatch, run_gradient_descent, run_wp, sample_batch, wp_step
from experiments.figures import Check, FigureResult, RunOptions, chunks, new_figure, run_tasks
from experiments.stats import spearman
from sb3_wp import snr
from sb3_wp.distributions import GaussianPerturbation

#: Fig. 1a protocol. σ is small enough for the linear regime the SNR formulas assume (second-order
#: terms change the SNR by < 0.1% at w₀ = 1); η σ² = 0.01 is the expected step of WP and the step of
#: gradient descent.
FIG1A = dict(dims=list(range(2, 11)), sigma=0.01, learning_rate=100.0, n_updates=100, n_matrices=150)
#: Fig. 1b protocol. η = 0.2 keeps the expected first step along the steep axis at most 20% of the
#: way to the optimum (η σ₁² g₁ ≤ 0.2 w₁), whatever the split of the variance.
FIG1B = dict(matrix=[5.0, 1.0], initial_weights=[1.0, 1.0], total_variance=0.1, learning_rate=0.2)
RUNS_PER_TASK = 500
#: the WP curves of Fig. 1a: the env's ``matrix`` argument -> label
CURVES = {"identity": "WP, A = I", "random": "WP, random A"}


def _seed(*key: int) -> int:
    return int(np.random.SeedSequence(list(key)).generate_state(1)[0])


def fig1a_task(n_params: int, matrix: str, start: int, stop: int, runs_per_matrix: int) -> dict[str, np.ndarray]:
    """
    WP runs ``start..stop-1`` of one Fig. 1a curve.

    :param n_params: dimension ``N``
    :param matrix: ``"identity"`` or ``"random"`` (run ``r`` uses the env's random matrix with
        ``matrix_seed = r // runs_per_matrix``)
    :param start: first run
    :param stop: one past the last run
    :param runs_per_matrix: runs sharing one random matrix
    :return: per-run cost reduction in decades, ``log10(J(w₀) / J(w₁₀₀))``, and the SNR of the runs' updates
    """
    bowl = BowlBatch.from_env_matrices(n_params, matrix, [run // runs_per_matrix for run in range(start, stop)])
    distribution = GaussianPerturbation(FIG1A["sigma"])
    distribution.setup(n_params)
    generator = th.Generator().manual_seed(_seed(n_params, list(CURVES).index(matrix), start))
    costs, updates, gradients = run_wp(
        bowl, th.ones(n_params), distribution, FIG1A["learning_rate"], FIG1A["n_updates"], generator
    )
    estimate = snr.update_snr(updates.reshape(-1, n_params).numpy(), gradients.reshape(-1, n_params).numpy())
    decades = th.log10(costs[:, 0] / costs[:, -1]).numpy()
    return dict(decades=decades, snr=float(estimate), snr_stderr=estimate.stderr, snr_samples=estimate.n_samples)


def _pool(estimates: list[dict[str, np.ndarray]]) -> tuple[float, float]:
    """Sample-weighted mean of the tasks' SNR estimates and its standard error."""
    weights = np.array([estimate["snr_samples"] for estimate in estimates], dtype=np.float64)
    values = np.array([estimate["snr"] for estimate in estimates])
    errors = np.array([estimate["snr_stderr"] for estimate in estimates])
    return float(weights @ values / weights.sum()), float(np.sqrt(weights**2 @ errors**2) / weights.sum())


def fig1a(options: RunOptions) -> FigureResult:
    """
    Fig. 1a: SNR and cost reduction after 100 updates vs ``N``.

    :param options: ``seeds`` = runs per curve (full 15 000, as in the paper; quick 1 500)
    :return: the figure
    """
    n_runs = options.count(full=15_000, quick=1_500)
    n_matrices = min(FIG1A["n_matrices"], n_runs)
    runs_per_matrix = n_runs // n_matrices
    n_runs = n_matrices * runs_per_matrix
    tasks = [
        dict(n_params=n, matrix=matrix, start=start, stop=stop, runs_per_matrix=runs_per_matrix)
        for n in FIG1A["dims"]
        for matrix in CURVES
        for start, stop in chunks(n_runs, RUNS_PER_TASK)
    ]
    outputs = run_tasks(fig1a_task, tasks, options.workers, desc="fig1a", cluster=options.cluster)

    step_size = FIG1A["learning_rate"] * FIG1A["sigma"] ** 2
    rows, tolerance = [], 0.08 if options.quick else 0.03
    for n in FIG1A["dims"]:
        row = dict(n_params=n, snr_theory=snr.gaussian_snr(n))
        # Gradient descent on the same random matrices separates their spectrum's effect from the SNR's.
        for key, n_bowls in (("identity", 1), ("random", n_matrices)):
            bowl = BowlBatch.from_env_matrices(n, key, list(range(n_bowls)))
            descent = run_gradient_descent(bowl, th.ones(n), step_size, FIG1A["n_updates"])
            row[f"gd_{key}_decades"] = float(th.log10(descent[:, 0] / descent[:, -1]).mean())
        for key in CURVES:
            parts = [
                out for task, out in zip(tasks, outputs, strict=True) if task["n_params"] == n and task["matrix"] == key
            ]
            decades = np.concatenate([part["decades"] for part in parts])
            row[f"{key}_snr"], row[f"{key}_snr_stderr"] = _pool(parts)
            row[f"{key}_decades_mean"], row[f"{key}_decades_std"] = float(decades.mean()), float(decades.std(ddof=1))
        rows.append(row)

    checks = []
    for key, label in CURVES.items():
        errors = [abs(row[f"{key}_snr"] / row["snr_theory"] - 1) for row in rows]
        checks.append(
            Check(
                f"{label}: measured SNR within {tolerance:.0%} of 3/(N-1) for N = 2..10",
                max(errors) <= tolerance,
                f"largest relative error {max(errors):.2%} (N = {rows[int(np.argmax(errors))]['n_params']})",
            )
        )
        means = [row[f"{key}_decades_mean"] for row in rows]
        checks.append(
            Check(
                f"{label}: cost reduction after {FIG1A['n_updates']} updates decreasing in N",
                bool(np.all(np.diff(means) < 0)),
                "decades " + ", ".join(f"{mean:.3f}" for mean in means),
            )
        )

    figure, (snr_axes, cost_axes) = new_figure(2)
    dims = np.array(FIG1A["dims"])
    snr_axes.plot(dims, [row["snr_theory"] for row in rows], "k-", label="Eq. 11: 3/(N-1)")
    cost_axes.plot(dims, [row["gd_identity_decades"] for row in rows], "k--", label="true gradient descent, A = I")
    cost_axes.plot(dims, [row["gd_random_decades"] for row in rows], "k:", label="gradient descent, random A (ours)")
    for (key, label), marker in zip(CURVES.items(), ("o", "s"), strict=True):
        snr_axes.errorbar(
            dims,
            [r[f"{key}_snr"] for r in rows],
            [r[f"{key}_snr_stderr"] for r in rows],
            fmt=marker,
            label=f"measured, {label}",
            capsize=2,
        )
        mean, std = (np.array([r[f"{key}_decades_{part}"] for r in rows]) for part in ("mean", "std"))
        cost_axes.plot(dims, mean, marker=marker, label=label)
        cost_axes.fill_between(dims, mean - std, mean + std, alpha=0.2)
    snr_axes.set(xlabel="number of parameters N", ylabel="SNR", yscale="log", title="SNR of the WP update")
    cost_axes.set(
        xlabel="number of parameters N",
        ylabel="log10 J(w0) / J(w100)  (mean ± std)",
        title=f"cost reduction after {FIG1A['n_updates']} updates",
    )
    for axes in (snr_axes, cost_axes):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    figure.suptitle(
        f"Fig. 1a: quadratic bowl, w0 = 1, σ = {FIG1A['sigma']}, η = {FIG1A['learning_rate']:g}, "
        f"{n_runs} runs per curve ({n_matrices} random A)"
    )
    summary = dict(protocol=dict(FIG1A, n_runs=n_runs, runs_per_matrix=runs_per_matrix, step_size=step_size))
    return FigureResult(figure, rows, summary, checks)


def fig1b_task(variance_1: float, n_updates: int) -> dict[str, float]:
    """
    First updates from ``w₀ = (1, 1)`` on ``A = diag(5, 1)`` with ``σ₁² = variance_1``, ``σ₂² = C - σ₁²``.

    Every point uses the same seed (common random numbers), so the curves are smooth in ``σ₁²``.

    :param variance_1: ``σ₁²``
    :param n_updates: independent first updates
    :return: the Eq. 16 SNR, the measured SNR and the mean first-update cost reduction ``J(w₀) - J(w₁)``
    """
    variances = th.tensor([variance_1, FIG1B["total_variance"] - variance_1], dtype=th.float64)
    bowl = BowlBatch(th.diag(th.tensor(FIG1B["matrix"], dtype=th.float64)).expand(n_updates, 2, 2))
    weights = th.tensor(FIG1B["initial_weights"], dtype=th.float64).expand(n_updates, 2)
    standard = GaussianPerturbation(1.0)
    standard.setup(2)
    # z_i ~ N(0, σ_i²): the isotropic unit Gaussian scaled per coordinate.
    perturbations = variances.sqrt() * sample_batch(standard, n_updates, 1, th.Generator().manual_seed(_seed(1)))
    updates = wp_step(bowl, weights, perturbations, FIG1B["learning_rate"])
    gradient = bowl.gradient(weights)[0].numpy()
    gains = bowl.cost(weights) - bowl.cost(weights + updates)
    measured = snr.update_snr(updates.numpy(), gradient)
    return dict(
        variance_1=variance_1,
        snr_eq16=snr.anisotropic_snr(variances.numpy(), gradient),
        snr_measured=float(measured),
        snr_measured_stderr=measured.stderr,
        gain_mean=float(gains.mean()),
        gain_stderr=float(gains.std() / np.sqrt(n_updates)),
    )


def fig1b(options: RunOptions) -> FigureResult:
    """
    Fig. 1b: SNR (Eq. 16) and first-update cost reduction vs ``σ₁²``.

    :param options: ``seeds`` = updates per point (full 200 000, the paper used 15 000; quick 20 000)
    :return: the figure
    """
    n_updates = options.count(full=200_000, quick=20_000)
    n_points = 11 if options.quick else 21
    grid = np.linspace(0.0, FIG1B["total_variance"], n_points)
    rows = run_tasks(
        fig1b_task,
        [dict(variance_1=float(x), n_updates=n_updates) for x in grid],
        options.workers,
        "fig1b",
        cluster=options.cluster,
    )

    tolerance = 0.08 if options.quick else 0.03
    errors = np.array([abs(row["snr_measured"] / row["snr_eq16"] - 1) for row in rows])
    rho = spearman(np.array([row["snr_eq16"] for row in rows]), np.array([row["gain_mean"] for row in rows]))
    worst = int(np.argmax(errors))
    checks = [
        Check(
            f"measured SNR within {tolerance:.0%} of Eq. 16",
            bool(errors.max() <= tolerance),
            f"largest relative error {errors.max():.2%} at σ₁² = {grid[worst]:.3f}",
        ),
        Check("Spearman ρ(SNR, first-update gain) > 0.9", rho > 0.9, f"ρ = {rho:.3f} over {n_points} values of σ₁²"),
    ]

    figure, snr_axes = new_figure(1, width=6.0)
    snr_axes.plot(grid, [row["snr_eq16"] for row in rows], "b-", label="SNR, Eq. 16")
    snr_axes.plot(grid, [row["snr_measured"] for row in rows], "bo", markersize=4, label="SNR, measured")
    snr_axes.set(xlabel="σ₁²  (σ₁² + σ₂² = 0.1)", ylabel="SNR", yscale="log")
    gain_axes = snr_axes.twinx()
    gain_axes.errorbar(
        grid,
        [row["gain_mean"] for row in rows],
        [2 * row["gain_stderr"] for row in rows],
        color="r",
        marker="s",
        markersize=4,
        capsize=2,
        label="J(w0) - J(w1), mean ± 2 se",
    )
    gain_axes.set_ylabel("first-update cost reduction", color="r")
    snr_axes.grid(alpha=0.3)
    figure.legend(loc="upper left", bbox_to_anchor=(0.1, 0.95), fontsize=8)
    snr_axes.set_title(
        f"Fig. 1b: A = diag(5, 1), w0 = (1, 1), η = {FIG1B['learning_rate']}, {n_updates} updates per point"
    )
    summary = dict(protocol=dict(FIG1B, n_updates=n_updates, n_points=n_points), spearman_rho=rho)
    return FigureResult(figure, rows, summary, checks)
