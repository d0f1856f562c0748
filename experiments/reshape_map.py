r"""When does SNR reshaping help? Its break-even map on the bowl, tempered reshaping, and the gradient estimators.

**Setting.** The bowl ``J(w) = wᵀw`` at ``w = g/2``, where the gradient ``∇J = g`` is exact, in the linear
regime (``σ`` small), with the value baseline ``b = J(w)`` and no evaluation noise. ``g`` is a unit
vector drawn from a *gradient family*:

- ``"gaussian"``: i.i.d. ``N(0, 1)`` entries, normalised (no coordinate stands out);
- ``"cauchy"``: i.i.d. standard Cauchy entries, normalised (heavy-tailed: a few coordinates carry most
  of ``|g|²``, the case most favourable to reshaping).

**An estimate of cosine c.** ``ĝ = c g + √(1 − c²) u⊥`` with ``u⊥`` a uniform random unit vector
orthogonal to ``g``, so ``cos(ĝ, g) = c`` exactly and the error direction carries no information.
The reshaped variances are :func:`sb3_wp.reshaping.optimal_variances` at ``ĝ`` (trace ``N σ₀²``,
floor ``x_min = floor · σ₀²``), optionally tempered (:func:`sb3_wp.reshaping.temper_variances`,
``x ∝ x*^α``). Every number is an average over independent draws of ``(g, u⊥)``; the same draws serve
every ``c``, floor and ``α`` (common random numbers, smooth curves).

**Measures, against the isotropic Gaussian of the same trace** (all closed forms of
:func:`sb3_wp.snr.anisotropic_moments`, for updates averaging ``n`` perturbations; ``n = 1`` is the
paper's Eq. 16 against ``3/(N − 1)``, ``n = 16`` the cart-pole's):

- ``snr_gain = SNR_n(x) / SNR_n(isotropic)`` at the true ``g``;
- ``step_gain``: the expected first-update cost reduction ``E[J(w) − J(w + Δw)] = η S − η² T`` (``S = Σ g_i² x_i``,
  ``T = E|Δw/η|²``) at the step ``η*`` that is best for the isotropic Gaussian, relative to the
  isotropic one: ``2 S/S_iso − T/T_iso``. This is what a user swapping ``noise="gaussian"`` for
  ``"reshaped"`` at a tuned learning rate gets on the first update.

At the step best for each distribution the first-update reduction is ``|g|² SNR_n / (4 (1 + 2/n)(1 + SNR_n))``
on this bowl (``max_η (ηS − η²T) = S²/4T``, and ``E|Δw_∥|² = (1 + 2/n) S²/|g|²`` for Gaussian
perturbations): increasing in ``SNR_n``, so its break-even is the SNR's. The Monte Carlo check measures it.

**Break-even** ``c*``: the cosine above which the mean gain stays above 1 (linear interpolation between
grid cosines); ``nan`` where reshaping loses at every cosine.

**Estimators** (:func:`estimator_run`): closed-loop reshaped WP on a linear reward ``R(w) = rᵀw``
(the bowl's linear regime: the gradient is the same at every ``w``, the most favourable case for any
average) with :class:`~sb3_wp.distributions.ReshapedGaussianPerturbation` driven by

- ``"momentum"``: the exponential average of the updates ``Δw`` (the paper's, β = 0.9);
- ``"whitened"``: the exponential average of ``Σ⁻¹ Δw`` (β = 0.9);
- ``"pairwise"``: ``Σ⁻¹ Δw`` of the last update alone (β = 0), the mean whitened term
  :class:`~sb3_wp.callbacks.SNRCallback`'s pairwise path uses;
- ``"probe"``: :class:`~sb3_wp.callbacks.SNRCallback`'s probe, a least-squares fit to ``4N + 8`` fresh
  antithetic rollouts before every update (:func:`sb3_wp.snr.probe_gradient`), a costly reference.

Each records the cosine of its estimate to the true gradient and the realised ``SNR_n`` gain of the
variances it chose.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import torch as th

from experiments.bowl import identity_bowl_cost
from experiments.figures import Check, FigureResult, RunOptions, new_figure, run_tasks
from sb3_wp import snr
from sb3_wp.distributions import ReshapedGaussianPerturbation
from sb3_wp.reshaping import optimal_variances, temper_variances

GRADIENT_FAMILIES = ("gaussian", "cauchy")
DIMS = [2, 3, 5, 10, 20, 50, 100, 288, 500, 1000, 2000]
QUICK_DIMS = [2, 10, 288]
#: 0.05 is ReshapedGaussianPerturbation's default ``min_variance_ratio``.
FLOORS = [0.05, 0.2, 0.5]
TEMPERINGS = [0.0, 0.25, 0.5, 0.75, 1.0]
#: 1: the paper's single-perturbation SNR; 16: SWINGUP_CONFIG's ``n_perturbations``.
PERTURBATIONS = [1, 16]
#: Eq. 14's ``φ = s² / (σ₀² |g|²)``: 0 is the noise-free bowl, 4 an advantage noise twice the signal's std.
NOISE_RATIOS = [0.0, 4.0]
#: ``step_gain`` at ``η*`` of the isotropic Gaussian, ``small_step_gain`` at ``η*/10`` (module doc).
MEASURES = {"snr_gain": None, "step_gain": 1.0, "small_step_gain": 0.1}
STATISTICS = ("mean", "median", "fraction_above_1")
ESTIMATORS = {
    "momentum": dict(estimator="momentum", momentum=0.9),
    "whitened": dict(estimator="whitened", momentum=0.9),
    "pairwise": dict(estimator="whitened", momentum=0.0),
    "probe": dict(),
}
#: Estimator study: the cart-pole's N and n; ``start_after`` as the distribution's default.
ESTIMATOR_STUDY = dict(n_params=288, n_perturbations=16, n_updates=60, start_after=8, noise_ratios=NOISE_RATIOS)
#: Monte Carlo checks: (family, N, c, n). σ₀² = 1e-8 / N keeps the bowl's second-order term below
#: 1e-4 of the first-order one, so the measured SNR is the linear-regime one.
MONTE_CARLO_POINTS = [
    ("gaussian", 10, 0.6, 1),
    ("gaussian", 288, 0.8, 16),
    ("cauchy", 288, 0.5, 1),
    ("gaussian", 2000, 0.9, 1),
]
DRAWS_PER_TASK = 25
#: a map cell: (family, N, floor, tempering, n, φ, measure)
Cell = tuple[str, int, float, float, int, float, str]


def _seed(*key: int) -> int:
    return int(np.random.SeedSequence(list(key)).generate_state(1)[0])


def draw_gradient(family: str, n_params: int, rng: np.random.Generator) -> np.ndarray:
    """
    :param family: ``"gaussian"`` or ``"cauchy"`` (module doc)
    :param n_params: ``N``
    :param rng: the random source
    :return: a unit gradient of that family, shape ``(N,)``
    """
    if family == "gaussian":
        grad = rng.standard_normal(n_params)
    elif family == "cauchy":
        grad = rng.standard_cauchy(n_params)
    else:
        raise ValueError(f"family must be one of {list(GRADIENT_FAMILIES)}, got {family!r}")
    return grad / np.linalg.norm(grad)


def estimates_with_cosines(grad: np.ndarray, cosines: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """
    ``ĝ = c g + √(1 − c²) u⊥``, with ``u⊥`` the part of ``direction`` orthogonal to the unit ``g``, normalised.

    :param grad: the unit gradient ``g``, shape ``(N,)``
    :param cosines: the cosines ``c``, shape ``(K,)``
    :param direction: a random vector (e.g. standard normal), shape ``(N,)``
    :return: the estimates, shape ``(K, N)``, with ``cos(ĝ_k, g) = c_k``
    """
    orthogonal = direction - (direction @ grad) * grad
    orthogonal /= np.linalg.norm(orthogonal)
    cosines = np.asarray(cosines, dtype=np.float64)[:, None]
    return cosines * grad + np.sqrt(1 - cosines**2) * orthogonal


def gains(variances: np.ndarray, grad: np.ndarray, n_perturbations: int, noise_ratio: float) -> dict[str, np.ndarray]:
    """
    The closed-form measures of the module doc, against the isotropic Gaussian of the same trace.

    :param variances: ``x``, shape ``(..., N)``, each row of trace ``N`` (the isotropic one is ``x = 1``)
    :param grad: the true unit gradient ``g``, shape ``(N,)``
    :param n_perturbations: perturbations averaged per update ``n``
    :param noise_ratio: ``φ`` (with ``σ₀ = |g| = 1``, the advantage noise ``s² = φ``)
    :return: each measure of :data:`MEASURES`, of the batch shape
    """
    parallel, perpendicular = snr.anisotropic_moments(variances, grad, noise_ratio, n_perturbations)
    iso_parallel, iso_perpendicular = snr.anisotropic_moments(np.ones(len(grad)), grad, noise_ratio, n_perturbations)
    weighted = (variances @ grad**2) / (grad @ grad)
    spread = (parallel + perpendicular) / (iso_parallel + iso_perpendicular)
    out = {}
    for name, step in MEASURES.items():
        if step is None:
            out[name] = (parallel / perpendicular) / (iso_parallel / iso_perpendicular)
        else:
            # E[J(w) - J(w + Δw)] ∝ 2κ S/S_iso - κ² T/T_iso at η = κ η*, whose isotropic value is 2κ - κ².
            out[name] = (2 * step * weighted - step**2 * spread) / (2 * step - step**2)
    return out


def map_task(family: str, n_params: int, start: int, stop: int, cosines: list[float]) -> np.ndarray:
    """
    Draws ``start..stop-1`` of the map at one ``N``.

    :param family: the gradient family
    :param n_params: ``N``
    :param start: first draw
    :param stop: one past the last draw
    :param cosines: the cosines ``c``
    :return: gains of shape ``(draws, cosines, FLOORS, TEMPERINGS, PERTURBATIONS, NOISE_RATIOS, MEASURES)``
    """
    shape = (len(cosines), len(FLOORS), len(TEMPERINGS), len(PERTURBATIONS), len(NOISE_RATIOS), len(MEASURES))
    out = np.empty((stop - start, *shape))
    for index, draw in enumerate(range(start, stop)):
        rng = np.random.default_rng(_seed(GRADIENT_FAMILIES.index(family), n_params, draw))
        grad = draw_gradient(family, n_params, rng)
        estimates = estimates_with_cosines(grad, np.asarray(cosines), rng.standard_normal(n_params))
        for k, estimate in enumerate(estimates):
            for f, floor in enumerate(FLOORS):
                optimum = optimal_variances(estimate, float(n_params), floor)
                tempered = np.stack([temper_variances(optimum, alpha, float(n_params)) for alpha in TEMPERINGS])
                for p, n in enumerate(PERTURBATIONS):
                    for q, phi in enumerate(NOISE_RATIOS):
                        measures = gains(tempered, grad, n, phi)
                        out[index, k, f, :, p, q] = np.stack([measures[name] for name in MEASURES], axis=-1)
    return out


def break_even(cosines: np.ndarray, gain: np.ndarray) -> float:
    """
    :param cosines: increasing cosines
    :param gain: the mean gain at each
    :return: the cosine above which ``gain >= 1`` everywhere (interpolated), 0 if everywhere, nan if nowhere
        at the largest cosine
    """
    if gain[-1] < 1:
        return math.nan
    losing = np.flatnonzero(gain < 1)
    if len(losing) == 0:
        return 0.0
    k = losing[-1]
    return float(cosines[k] + (1 - gain[k]) * (cosines[k + 1] - cosines[k]) / (gain[k + 1] - gain[k]))


def monte_carlo_point(family: str, n_params: int, cosine: float, n_perturbations: int, n_samples: int) -> dict:
    """
    Measure one point of the map by simulating WP updates on the exact bowl ``J = wᵀw`` at ``w = g/2``.

    :param family: the gradient family
    :param n_params: ``N``
    :param cosine: the estimate's cosine ``c``
    :param n_perturbations: perturbations averaged per update ``n``
    :param n_samples: updates simulated per distribution
    :return: closed-form and measured SNR gain and first-update cost reduction (at ``η*`` of the isotropic
        Gaussian) of the reshaped variances (floor 0.05, ``α = 1``), with standard errors
    """
    rng = np.random.default_rng(_seed(GRADIENT_FAMILIES.index(family), n_params, 10**6))
    grad = draw_gradient(family, n_params, rng)
    estimate = estimates_with_cosines(grad, np.array([cosine]), rng.standard_normal(n_params))[0]
    sigma_sq = 1e-8 / n_params
    shapes = {"isotropic": np.ones(n_params), "reshaped": optimal_variances(estimate, float(n_params), FLOORS[0])}
    iso_parallel, iso_perpendicular = snr.anisotropic_moments(
        sigma_sq * shapes["isotropic"], grad, 0.0, n_perturbations
    )
    learning_rate = sigma_sq / (2 * (iso_parallel + iso_perpendicular))
    weights = grad / 2
    point: dict[str, Any] = dict(family=family, n_params=n_params, cosine=cosine, n_perturbations=n_perturbations)
    for name, shape in shapes.items():
        variances = sigma_sq * shape
        parallel, perpendicular = snr.anisotropic_moments(variances, grad, 0.0, n_perturbations)
        point[f"{name}_snr_theory"] = float(parallel / perpendicular)
        point[f"{name}_step_theory"] = float(
            learning_rate * variances @ grad**2 - learning_rate**2 * (parallel + perpendicular)
        )
        updates, reductions = [], []
        batch = max(1, 2_000_000 // (n_perturbations * n_params))
        for start in range(0, n_samples, batch):
            count = min(batch, n_samples - start)
            z = np.sqrt(variances) * rng.standard_normal((count * n_perturbations, n_params))
            advantages = identity_bowl_cost(weights + z) - identity_bowl_cost(weights[None])
            update = -learning_rate * (advantages[:, None] * z).reshape(count, n_perturbations, n_params).mean(axis=1)
            updates.append(update)
            reductions.append(identity_bowl_cost(weights[None]) - identity_bowl_cost(weights + update))
        measured = snr.update_snr(np.concatenate(updates), grad)
        reductions = np.concatenate(reductions)
        point[f"{name}_snr_measured"], point[f"{name}_snr_stderr"] = float(measured), measured.stderr
        point[f"{name}_step_measured"] = float(reductions.mean())
        point[f"{name}_step_stderr"] = float(reductions.std(ddof=1) / np.sqrt(len(reductions)))
    return point


def estimator_run(
    family: str, estimator: str, noise_ratio: float, seed: int, n_params: int, n_perturbations: int, n_updates: int
) -> dict[str, np.ndarray]:
    """
    Closed-loop reshaped WP on the linear reward ``R(w) = rᵀw`` driven by one gradient estimator (module doc).

    ``σ₀ = 1`` and ``|r| = 1``; each evaluation (candidates and the value baseline) has Gaussian noise of
    variance ``φ/2``, so the advantage noise is ``s² = φ σ₀² |r|²`` (Eq. 14's ``φ``).

    :param family: the gradient family of ``r``
    :param estimator: a key of :data:`ESTIMATORS`
    :param noise_ratio: ``φ``
    :param seed: seed of the run
    :param n_params: ``N``
    :param n_perturbations: perturbations per update ``n``
    :param n_updates: updates
    :return: per update, the cosine to ``r`` of the current estimate (the one the variances are chosen
        for once reshaping has started; 0 before the first update) and the ``SNR_n`` gain of the variances
        used over the isotropic Gaussian
    """
    rng = np.random.default_rng(_seed(GRADIENT_FAMILIES.index(family), list(ESTIMATORS).index(estimator), seed))
    grad = draw_gradient(family, n_params, rng)
    distribution = ReshapedGaussianPerturbation(
        sigma=1.0, start_after=ESTIMATOR_STUDY["start_after"], **ESTIMATORS[estimator]
    )
    distribution.setup(n_params)
    generator = th.Generator().manual_seed(seed)
    noise_std = math.sqrt(noise_ratio / 2)
    noise_var = noise_ratio * float(grad @ grad)
    iso_snr = snr.anisotropic_snr(np.ones(n_params), grad, noise_var, n_perturbations)
    cosines, snr_gains = np.zeros(n_updates), np.empty(n_updates)
    estimate = np.zeros(n_params)
    for t in range(n_updates):
        variances = distribution.variances().numpy()
        snr_gains[t] = snr.anisotropic_snr(variances, grad, noise_var, n_perturbations) / iso_snr
        cosines[t] = estimate @ grad / max(np.linalg.norm(estimate), 1e-300)
        perturbations = distribution.sample(n_perturbations, generator)
        z = perturbations.numpy()
        noise = noise_std * rng.standard_normal(n_perturbations + 1)
        advantages = z @ grad + noise[1:] - noise[0]
        update = th.as_tensor(advantages @ z / n_perturbations)
        if estimator == "probe":
            directions = rng.standard_normal((2 * n_params + 4, n_params))
            differences = (
                directions @ grad
                + noise_std * (rng.standard_normal(len(directions)) - rng.standard_normal(len(directions))) / 2
            )
            estimate = snr.probe_gradient(directions, differences)[0]
            distribution.set_gradient_estimate(estimate)
        distribution.update(update, perturbations, th.as_tensor(advantages), 0.0)
        if estimator != "probe":
            estimate = distribution.momentum_estimate.numpy()
    return dict(cosine=cosines, snr_gain=snr_gains)


def _map(options: RunOptions) -> tuple[dict[Cell, dict[str, np.ndarray]], list[int], np.ndarray, int]:
    """The map over every cell: each statistic of the gain over draws, as a curve over the cosines."""
    dims = QUICK_DIMS if options.quick else DIMS
    cosines = np.linspace(0.0, 1.0, 6 if options.quick else 21)
    n_draws = options.count(full=200, quick=8)
    tasks = [
        dict(family=family, n_params=n, start=start, stop=min(start + DRAWS_PER_TASK, n_draws), cosines=list(cosines))
        for family in GRADIENT_FAMILIES
        for n in dims
        for start in range(0, n_draws, DRAWS_PER_TASK)
    ]
    outputs = run_tasks(map_task, tasks, options.workers, desc="reshape-map", cluster=options.cluster)
    table = {}
    for family in GRADIENT_FAMILIES:
        for n in dims:
            parts = [
                out
                for task, out in zip(tasks, outputs, strict=True)
                if (task["family"], task["n_params"]) == (family, n)
            ]
            draws = np.concatenate(parts)
            statistics = dict(
                mean=draws.mean(axis=0), median=np.median(draws, axis=0), fraction_above_1=(draws > 1).mean(axis=0)
            )
            for (f, floor), (t, alpha), (p, n_pert), (q, phi), (m, measure) in itertools.product(
                enumerate(FLOORS),
                enumerate(TEMPERINGS),
                enumerate(PERTURBATIONS),
                enumerate(NOISE_RATIOS),
                enumerate(MEASURES),
            ):
                table[family, n, floor, alpha, n_pert, phi, measure] = {
                    name: values[:, f, t, p, q, m] for name, values in statistics.items()
                }
    return table, dims, cosines, n_draws


def _estimators(options: RunOptions) -> tuple[dict[tuple[str, str, float], dict[str, Any]], dict[str, Any], int]:
    """Every estimator's runs, per family and noise ratio: mean curves and late-run averages."""
    n_runs = 2 if options.quick else 20
    study = dict(ESTIMATOR_STUDY, n_params=50) if options.quick else dict(ESTIMATOR_STUDY)
    keys = list(itertools.product(GRADIENT_FAMILIES, ESTIMATORS, study["noise_ratios"]))
    tasks = [
        dict(
            family=family,
            estimator=name,
            noise_ratio=phi,
            seed=seed,
            n_params=study["n_params"],
            n_perturbations=study["n_perturbations"],
            n_updates=study["n_updates"],
        )
        for family, name, phi in keys
        for seed in range(n_runs)
    ]
    runs = run_tasks(estimator_run, tasks, options.workers, desc="reshape-map estimators", cluster=options.cluster)
    late = slice(study["n_updates"] // 2, None)
    study["averaged_over_updates"] = f"{late.start}..{study['n_updates'] - 1}"
    results = {}
    for index, key in enumerate(keys):
        chosen = runs[index * n_runs : (index + 1) * n_runs]
        cos = np.abs(np.stack([run["cosine"] for run in chosen]))
        gain = np.stack([run["snr_gain"] for run in chosen])
        late_gain = gain[:, late].mean(axis=1)
        results[key] = dict(
            cosine_curve=cos.mean(axis=0),
            gain_curve=np.median(gain, axis=0),
            cosine=float(cos[:, late].mean()),
            cosine_std=float(cos[:, late].mean(axis=1).std(ddof=1)),
            snr_gain_median=float(np.median(late_gain)),
            snr_gain_mean=float(late_gain.mean()),
            runs_above_1=int((late_gain > 1).sum()),
        )
    return results, study, n_runs


def reshape_map(options: RunOptions) -> FigureResult:
    """
    The break-even map, tempered reshaping, the estimators, and Monte Carlo checks of the closed forms.

    :param options: ``seeds`` = draws of ``(g, u⊥)`` per map point (full 200, quick 8); the estimator
        study runs 20 seeds per curve (quick 2)
    :return: the figure
    """
    table, dims, cosines, n_draws = _map(options)
    rows = [
        dict(
            family=cell[0],
            n_params=cell[1],
            floor=cell[2],
            tempering=cell[3],
            n_perturbations=cell[4],
            noise_ratio=cell[5],
            measure=cell[6],
            cosine=float(cosine),
            **{name: float(f"{values[k]:.5g}") for name, values in statistics.items()},
        )
        for cell, statistics in table.items()
        if cell[3] > 0
        for k, cosine in enumerate(cosines)
    ]
    break_evens = {
        cell: {name: break_even(cosines, statistics[name]) for name in ("mean", "median")}
        for cell, statistics in table.items()
        if cell[3] > 0
    }

    n_samples = 4_000 if options.quick else 40_000
    points = [point for point in MONTE_CARLO_POINTS if not options.quick or point[1] <= 288]
    monte_carlo = run_tasks(
        monte_carlo_point,
        [dict(family=f, n_params=n, cosine=c, n_perturbations=k, n_samples=n_samples) for f, n, c, k in points],
        options.workers,
        desc="reshape-map Monte Carlo",
        cluster=options.cluster,
    )
    estimators, study, n_runs = _estimators(options)

    checks = _checks(table, dims, monte_carlo)
    figure = _plot(table, dims, cosines, break_evens, estimators, study)
    figure.suptitle(
        f"When reshaping helps: bowl in the linear regime, {n_draws} draws of (g, u⊥) per point, "
        f"median over draws; estimators: {n_runs} runs per curve"
    )
    summary = dict(
        protocol=dict(
            bowl="J(w) = wᵀw at w = g/2, linear regime, value baseline",
            estimate="ĝ = c g + sqrt(1 - c²) u⊥, u⊥ uniform unit orthogonal to g",
            families=GRADIENT_FAMILIES,
            dims=dims,
            cosines=cosines,
            floors=FLOORS,
            temperings=TEMPERINGS,
            n_perturbations=PERTURBATIONS,
            noise_ratios=NOISE_RATIOS,
            step_fractions={name: step for name, step in MEASURES.items() if step is not None},
            n_draws=n_draws,
            estimator_study=dict(study, runs_per_curve=n_runs),
        ),
        break_even=[
            dict(
                zip(("family", "n_params", "floor", "tempering", "n_perturbations", "noise_ratio", "measure"), cell),
                **value,
            )
            for cell, value in break_evens.items()
        ],
        monte_carlo=monte_carlo,
        estimators=[
            dict(
                family=family,
                estimator=name,
                noise_ratio=phi,
                **{k: v for k, v in value.items() if not k.endswith("_curve")},
            )
            for (family, name, phi), value in estimators.items()
        ],
    )
    return FigureResult(figure, rows, summary, checks)


def _checks(table: dict[Cell, dict[str, np.ndarray]], dims: list[int], monte_carlo: list[dict]) -> list[Check]:
    deviations = []
    for point in monte_carlo:
        for name in ("isotropic", "reshaped"):
            for measure in ("snr", "step"):
                error = point[f"{name}_{measure}_measured"] - point[f"{name}_{measure}_theory"]
                deviations.append(abs(error) / point[f"{name}_{measure}_stderr"])
    labels = ", ".join(
        f"{p['family']} N = {p['n_params']} c = {p['cosine']} n = {p['n_perturbations']}" for p in monte_carlo
    )
    at_truth = np.array(
        [
            table[family, n, floor, 1.0, 1, phi, "snr_gain"]["mean"][-1]
            for family in GRADIENT_FAMILIES
            for n in dims
            for floor in FLOORS
            for phi in NOISE_RATIOS
        ]
    )
    isotropic = np.concatenate([statistics["mean"] for cell, statistics in table.items() if cell[3] == 0.0])
    return [
        Check(
            "Monte Carlo on the exact bowl matches the closed forms (SNR, first-update cost reduction) within 4 se",
            max(deviations) <= 4.0,
            f"largest deviation {max(deviations):.2f} se over {len(deviations)} numbers ({labels})",
        ),
        Check(
            "at c = 1 the optimised variances beat the isotropic SNR (n = 1) at every N, family, floor and noise",
            bool(at_truth.min() >= 1 - 1e-9),
            f"smallest mean gain {at_truth.min():.4f} over {len(at_truth)} cells",
        ),
        Check(
            "tempering α = 0 is the isotropic Gaussian: every gain is 1",
            bool(np.abs(isotropic - 1).max() <= 1e-12),
            f"largest |gain - 1| {np.abs(isotropic - 1).max():.1e}",
        ),
    ]


def _plot(table, dims, cosines, break_evens, estimators, study):
    figure, axes = new_figure(4, width=4.6, height=3.9, n_rows=2)
    styles = {"gaussian": "-", "cauchy": "--"}
    focus = 288 if 288 in dims else dims[-1]
    shown = [n for n in (10, 288, 2000) if n in dims]

    panel = axes[0, 0]
    for family in GRADIENT_FAMILIES:
        for p, n_pert in enumerate(PERTURBATIONS):
            for phi, marker in zip(NOISE_RATIOS, ("o", "x"), strict=True):
                values = [break_evens[family, n, 0.05, 1.0, n_pert, phi, "snr_gain"]["median"] for n in dims]
                panel.plot(
                    dims,
                    values,
                    styles[family],
                    marker=marker,
                    color=f"C{p}",
                    markersize=4,
                    label=f"{family}, n = {n_pert}, φ = {phi:g}",
                )
    panel.set(
        xscale="log",
        xlabel="N",
        ylabel="break-even cosine c*",
        ylim=(0, 1.02),
        title="c*(N) of the SNR gain (floor 0.05)",
    )

    for panel, measure in ((axes[0, 1], "snr_gain"), (axes[0, 2], "small_step_gain")):
        for b, n in enumerate(shown):
            for family in GRADIENT_FAMILIES:
                panel.plot(
                    cosines,
                    table[family, n, 0.05, 1.0, 1, 0.0, measure]["median"],
                    styles[family],
                    color=f"C{b}",
                    label=f"{family}, N = {n}",
                )
        panel.axhline(1.0, color="k", linewidth=0.8)
        panel.set(
            xlabel="cosine c of the estimate",
            ylabel=f"{measure.replace('_', ' ')} (n = 1, φ = 0)",
            yscale="log",
            title=f"{measure.replace('_', ' ')} vs c, floor 0.05",
        )

    panel = axes[0, 3]
    for t, alpha in enumerate(TEMPERINGS[1:]):
        panel.plot(
            cosines,
            table["gaussian", focus, 0.05, alpha, 16, 0.0, "snr_gain"]["median"],
            color=f"C{t}",
            label=f"α = {alpha}",
        )
    panel.axhline(1.0, color="k", linewidth=0.8)
    panel.set(
        xlabel="cosine c",
        ylabel="SNR gain (n = 16, φ = 0)",
        yscale="log",
        title=f"tempered x ∝ x*^α: Gaussian g, N = {focus}",
    )

    panel = axes[1, 0]
    for f, floor in enumerate(FLOORS):
        for n_pert, line in zip(PERTURBATIONS, ("-", ":"), strict=True):
            values = [
                break_evens["gaussian", focus, floor, alpha, n_pert, 0.0, "snr_gain"]["median"]
                for alpha in TEMPERINGS[1:]
            ]
            panel.plot(TEMPERINGS[1:], values, line, marker="o", color=f"C{f}", label=f"floor {floor}, n = {n_pert}")
    panel.set(
        xlabel="tempering α",
        ylabel="break-even cosine c*",
        ylim=(0, 1.02),
        title=f"c* vs α and floor: Gaussian g, N = {focus}",
    )

    panel = axes[1, 1]
    for f, floor in enumerate(FLOORS):
        panel.plot(
            cosines,
            table["gaussian", focus, floor, 1.0, 16, 0.0, "snr_gain"]["median"],
            color=f"C{f}",
            label=f"floor {floor}",
        )
    panel.axhline(1.0, color="k", linewidth=0.8)
    panel.set(
        xlabel="cosine c",
        ylabel="SNR gain (n = 16, φ = 0)",
        yscale="log",
        title=f"the floor as a knob: Gaussian g, N = {focus}",
    )

    updates = np.arange(study["n_updates"])
    phi = study["noise_ratios"][0]
    for panel, key, label in (
        (axes[1, 2], "cosine_curve", "|cos(estimate, g)|, mean"),
        (axes[1, 3], "gain_curve", "realised SNR gain, median"),
    ):
        for e, name in enumerate(ESTIMATORS):
            for family in GRADIENT_FAMILIES:
                panel.plot(
                    updates,
                    estimators[family, name, phi][key],
                    styles[family],
                    color=f"C{e}",
                    label=f"{name}, {family}",
                )
        panel.set(
            xlabel="update",
            ylabel=label,
            title=f"estimators: N = {study['n_params']}, n = {study['n_perturbations']}, φ = {phi:g}",
        )
    axes[1, 3].set(yscale="log")
    axes[1, 3].axhline(1.0, color="k", linewidth=0.8)
    for panel in axes.flat:
        panel.grid(alpha=0.3)
        panel.legend(fontsize=6)
    return figure
