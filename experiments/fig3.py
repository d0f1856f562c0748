r"""Paper Fig. 3 and our shell map: the SNR of shell sampling against its radius, under measurement noise.

The bowl is ``J(w) = wᵀw`` at ``w = 1`` with the value baseline ``b = J(w)`` and additive Gaussian
noise of variance ``σ_v²`` on every evaluation of ``J(w + z)``. At each radius ``r`` the shell
``z = r u`` is compared with the Gaussian of equal expected length (``E|z| = r``, the paper's matching). Both SNRs
are Monte Carlo estimates (:func:`sb3_wp.snr.monte_carlo_snr`, no linearisation) drawn with common
random numbers, so their ratio is far more precise than either estimate.

On this bowl the shell's second-order term ``|z|² = r²`` is a constant, which acts exactly like a
baseline error: :func:`sb3_wp.snr.shell_snr` with ``s² = r⁴ + σ_v²`` is exact, and the Monte Carlo
must reproduce it (a check on the estimator). The Gaussian's ``|z|²`` fluctuates, an extra noise the
shell does not have.
"""

from __future__ import annotations

import numpy as np

from experiments.bowl import distribution_sampler, identity_bowl_cost
from experiments.figures import Check, FigureResult, RunOptions, new_figure, run_tasks
from sb3_wp import snr
from sb3_wp.distributions import GaussianPerturbation, ShellPerturbation, expected_gaussian_norm

#: Fig. 3 noise variances σ_v² (the paper: "from 0 to .65")
FIG3_NOISE_VARS = [0.0, 0.1, 0.2, 0.35, 0.5, 0.65]
SHELL_MAP_DIMS = [2, 5, 10]
SEED = 0


def radius_point(n_params: int, noise_var: float, radius: float, n_samples: int) -> dict[str, float]:
    """
    Monte Carlo SNR of the shell of radius ``r`` and of the Gaussian with ``E|z| = r``, at one noise level.

    :param n_params: dimension ``N``
    :param noise_var: evaluation-noise variance ``σ_v²``
    :param radius: shell radius ``r``
    :param n_samples: updates per estimate
    :return: both estimates with their standard errors, and the exact shell SNR
    """
    weights = np.ones(n_params)
    gradient = 2 * weights
    shell = ShellPerturbation(radius=radius)
    gaussian = GaussianPerturbation(sigma=radius / expected_gaussian_norm(n_params, 1.0))
    point = dict(n_params=n_params, noise_var=noise_var, radius=radius)
    for name, distribution in (("shell", shell), ("gaussian", gaussian)):
        distribution.setup(n_params)
        estimate = snr.monte_carlo_snr(
            identity_bowl_cost,
            weights,
            gradient,
            distribution_sampler(distribution),
            n_samples=n_samples,
            noise_std=float(np.sqrt(noise_var)),
            seed=SEED,
        )
        point[f"{name}_snr"], point[f"{name}_stderr"] = float(estimate), estimate.stderr
    point["shell_exact_snr"] = snr.shell_snr(n_params, radius, float(np.linalg.norm(gradient)), radius**4 + noise_var)
    return point


def _sweep(
    dims: list[int], noise_vars: list[float], radii: np.ndarray, n_samples: int, options: RunOptions, name: str
) -> list[dict[str, float]]:
    """:func:`radius_point` over the grid ``dims × noise_vars × radii``, in that nesting order."""
    tasks = [
        dict(n_params=n, noise_var=float(v), radius=float(r), n_samples=n_samples)
        for n in dims
        for v in noise_vars
        for r in radii
    ]
    return run_tasks(radius_point, tasks, options.workers, desc=name, cluster=options.cluster)


def _exactness_check(rows: list[dict[str, float]], tolerance: float) -> Check:
    errors = np.array([abs(row["shell_snr"] / row["shell_exact_snr"] - 1) for row in rows])
    return Check(
        f"Monte Carlo shell SNR within {tolerance:.0%} of the exact shell_snr (s² = r⁴ + σ_v²)",
        bool(errors.max() <= tolerance),
        f"largest relative error {errors.max():.2%} over {len(rows)} points",
    )


def fig3(options: RunOptions) -> FigureResult:
    """
    Fig. 3: SNR vs shell radius, ``N = 2``, noise variance 0 … 0.65, the matched Gaussian on the same axes.

    :param options: ``seeds`` = Monte Carlo samples per point (full 500 000; quick 20 000)
    :return: the figure
    """
    n_samples = options.count(full=500_000, quick=20_000)
    radii = np.linspace(0.02, 2.5, 16 if options.quick else 63)
    rows = _sweep([2], FIG3_NOISE_VARS, radii, n_samples, options, "fig3")
    curves = {
        (name, v): np.array([row[f"{name}_snr"] for row in rows if row["noise_var"] == v])
        for name in ("shell", "gaussian", "shell_exact")
        for v in FIG3_NOISE_VARS
    }
    tolerance = 0.1 if options.quick else 0.03

    peaks = {v: float(radii[np.argmax(curves["shell", v])]) for v in FIG3_NOISE_VARS}
    best = {
        v: dict(
            shell=float(curves["shell", v].max()),
            gaussian=float(curves["gaussian", v].max()),
            shell_radius=peaks[v],
            gaussian_radius=float(radii[np.argmax(curves["gaussian", v])]),
            exact_shell_radius=float(radii[np.argmax(curves["shell_exact", v])]),
        )
        for v in FIG3_NOISE_VARS
    }
    peak_list = [peaks[v] for v in FIG3_NOISE_VARS]
    no_noise, loudest = FIG3_NOISE_VARS[0], FIG3_NOISE_VARS[-1]
    limits = {(name, v): float(curves[name, v][0]) for name in ("shell", "gaussian") for v in (no_noise, loudest)}
    limit_errors = {
        key: abs(value / (snr.gaussian_snr(2) if key[1] == no_noise else snr.random_walk_snr(2)) - 1)
        for key, value in limits.items()
    }
    checks = [
        Check(
            "radius of the peak shell SNR grows with the noise",
            bool(np.all(np.diff(peak_list) >= 0) and peak_list[-1] > peak_list[0]),
            "peak radius "
            + ", ".join(f"{r:.2f} (σ_v² = {v})" for v, r in zip(FIG3_NOISE_VARS, peak_list, strict=True)),
        ),
        Check(
            f"small-radius limits within {tolerance:.0%}: 3 without noise, 1 (random walk) with σ_v² = {loudest}",
            max(limit_errors.values()) <= tolerance,
            f"at r = {radii[0]}: "
            + ", ".join(f"{name} σ_v² = {v}: {value:.3f}" for (name, v), value in limits.items()),
        ),
        _exactness_check(rows, tolerance),
    ]

    figure, axes = new_figure(1, width=7.0, height=4.5)
    colors = [f"C{index}" for index in range(len(FIG3_NOISE_VARS))]
    for v, color in zip(FIG3_NOISE_VARS, colors, strict=True):
        axes.plot(radii, curves["shell", v], color=color, label=f"shell, σ_v² = {v}")
        axes.plot(radii, curves["gaussian", v], color=color, linestyle="--", linewidth=1)
        axes.plot(peaks[v], best[v]["shell"], "v", color=color)
    axes.plot([], [], "k--", linewidth=1, label="Gaussian with E|z| = r")
    axes.set(
        xlabel="sampling magnitude r",
        ylabel="SNR",
        title=f"Fig. 3: J = wᵀw, N = 2, w = (1, 1), b = J(w); {n_samples} samples per point",
    )
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    summary = dict(
        protocol=dict(n_params=2, weights=[1.0, 1.0], noise_vars=FIG3_NOISE_VARS, radii=radii, n_samples=n_samples),
        best_snr=best,
    )
    return FigureResult(figure, rows, summary, checks)


def shell_map(options: RunOptions) -> FigureResult:
    """
    Beyond the paper: ``SNR(shell) / SNR(Gaussian with E|z| = r)`` over noise variance × radius, N = 2, 5, 10.

    :param options: ``seeds`` = Monte Carlo samples per point (full 100 000; quick 5 000)
    :return: the figure
    """
    n_samples = options.count(full=100_000, quick=5_000)
    noise_vars = np.linspace(0.0, 2.0, 5 if options.quick else 16)
    radii = np.linspace(0.05, 3.0, 6 if options.quick else 24)
    rows = _sweep(SHELL_MAP_DIMS, list(noise_vars), radii, n_samples, options, "shell-map")
    for row in rows:
        row["ratio"] = row["shell_snr"] / row["gaussian_snr"]
    tolerance = 0.1 if options.quick else 0.03

    ratios = {
        n: np.array([row["ratio"] for row in rows if row["n_params"] == n]).reshape(len(noise_vars), -1)
        for n in SHELL_MAP_DIMS
    }
    corner = {n: float(ratios[n][0, 0]) for n in SHELL_MAP_DIMS}
    checks = [
        _exactness_check(rows, tolerance),
        Check(
            f"smallest radius, no noise: shell and Gaussian agree within {tolerance:.0%} (both 3/(N-1))",
            max(abs(ratio - 1) for ratio in corner.values()) <= tolerance,
            ", ".join(f"N = {n}: ratio {ratio:.3f}" for n, ratio in corner.items()),
        ),
    ]
    best = {}
    for n in SHELL_MAP_DIMS:
        noise_index, radius_index = np.unravel_index(np.argmax(ratios[n]), ratios[n].shape)
        best[n] = dict(
            max_ratio=float(ratios[n].max()),
            at_noise_var=float(noise_vars[noise_index]),
            at_radius=float(radii[radius_index]),
            fraction_above_1=float((ratios[n] > 1).mean()),
        )

    import matplotlib.colors

    figure, axes = new_figure(len(SHELL_MAP_DIMS), width=4.5, height=4.0)
    limit = max(abs(np.log2(ratio)).max() for ratio in ratios.values())
    norm = matplotlib.colors.TwoSlopeNorm(vcenter=1.0, vmin=2**-limit, vmax=2**limit)
    for panel, n in zip(axes, SHELL_MAP_DIMS, strict=True):
        image = panel.pcolormesh(radii, noise_vars, ratios[n], cmap="RdBu_r", norm=norm, shading="nearest")
        panel.contour(radii, noise_vars, ratios[n], levels=[1.0], colors="k", linewidths=1)
        panel.set(xlabel="radius r  (Gaussian: E|z| = r)", ylabel="noise variance σ_v²", title=f"N = {n}, w = 1")
    figure.colorbar(image, ax=axes, label="SNR(shell) / SNR(Gaussian)")
    figure.suptitle(f"Where the shell beats the Gaussian: J = wᵀw, b = J(w), {n_samples} samples per point")
    summary = dict(
        protocol=dict(dims=SHELL_MAP_DIMS, noise_vars=noise_vars, radii=radii, n_samples=n_samples), best=best
    )
    return FigureResult(figure, rows, summary, checks)
