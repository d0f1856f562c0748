r"""The reshaping study's gradient estimators on the cart-pole: their cosine to a large probe at fixed weights.

At the initial weights of :data:`~experiments.swingup.SWINGUP_CONFIG` (288 parameters, ``n = 16``,
the value baseline) the weights stay fixed while

- two independent probes ``A`` and ``B`` of :class:`~sb3_wp.callbacks.SNRCallback`'s size (``2N + 4``
  antithetic pairs each, :func:`sb3_wp.snr.probe_gradient`) are fitted; the *reference* is the fit to both;
- ``n_updates`` weight-perturbation updates are drawn and evaluated as the algorithm would, without
  being applied (isotropic sampling, where the ``"momentum"`` and ``"whitened"`` averages coincide up to
  the factor ``σ²``).

Each estimator is scored by its cosine to the reference: one update's ``Σ⁻¹ Δw`` (the ``"pairwise"``
estimate), the exponential average with ``β = 0.9`` after ``t`` updates (the distribution's default
momentum), and probe ``A``. The reference is itself noisy; if the probe errors are independent and of equal
size, ``cos(A, B) ≈ cos(A, g)²``, and the reference (twice the data) has
``cos(ref, g)² ≈ 1 / (1 + (1/cos(A, g)² − 1) / 2)``. The estimated cosine to the smoothed gradient ``g``
of an estimator independent of the reference is then ``cos(est, ref) / cos(ref, g)``. The reference's
:func:`participation_ratio`, beside the median of each of the study's gradient families at the same ``N``
(200 draws), places the task's gradient between them (the reference's noise spreads it, so the true
gradient is at least as concentrated).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th

from experiments.figures import Check, FigureResult, RunOptions, new_figure
from experiments.reshape_map import GRADIENT_FAMILIES, draw_gradient
from experiments.swingup import SWINGUP_CONFIG, make_model
from sb3_wp import snr

#: the distribution's default momentum β
MOMENTUM = 0.9
#: quick mode: the same task on a 2 × 3 × 2 × 2 grid (24 parameters)
QUICK_CONFIG: dict[str, Any] = {
    **SWINGUP_CONFIG,
    "policy_kwargs": {**SWINGUP_CONFIG["policy_kwargs"], "n_points": [2, 3, 2, 2]},
}


def _cosine(first: np.ndarray, second: np.ndarray) -> float:
    return float(first @ second / (np.linalg.norm(first) * np.linalg.norm(second)))


def participation_ratio(grad: np.ndarray) -> float:
    """
    How evenly a gradient spreads over its coordinates: ``(Σ g_i²)² / (N Σ g_i⁴)``.

    1 for equal magnitudes, ``1/N`` for a single coordinate, about 1/3 for i.i.d. Gaussian entries
    (the reshaping study's ``"gaussian"`` family) and near ``1/N`` for its heavy-tailed ``"cauchy"`` one.

    :param grad: the gradient, shape ``(N,)``
    :return: the ratio, in ``[1/N, 1]``
    """
    squares = grad**2
    return float(squares.sum() ** 2 / (len(grad) * (squares**2).sum()))


def noise_corrected_cosines(agreement: float) -> tuple[float, float]:
    """
    Cosines to the true gradient of one probe and of the joint fit of two, from the probes' agreement.

    With ``A = g + e_A`` and ``B = g + e_B``, independent errors of equal expected size ``|e|² = r |g|²``
    and nearly orthogonal to ``g`` and to each other (large ``N``): ``cos(A, B) ≈ 1 / (1 + r) = cos(A, g)²``,
    and the joint fit, with half the error variance, has ``cos(ref, g)² ≈ 1 / (1 + r/2)``.

    :param agreement: ``cos(A, B)``
    :return: ``(cos(A, g), cos(ref, g))``; nan for ``agreement <= 0``
    """
    if not agreement > 0:
        return math.nan, math.nan
    ratio = 1 / agreement - 1
    return math.sqrt(agreement), 1 / math.sqrt(1 + ratio / 2)


def estimator_cosines(config: dict[str, Any], n_updates: int, seed: int = 0) -> dict[str, Any]:
    """
    :param config: the cart-pole configuration (:data:`~experiments.swingup.SWINGUP_CONFIG` format)
    :param n_updates: updates drawn at the fixed weights
    :param seed: seed of the model (perturbations and env)
    :return: the raw cosines to the reference, the probes' agreement and the corrected cosines (module doc)
    """
    model = make_model(seed, config)
    weights = model.policy.flat_parameters().to(th.float64).cpu()
    n_params = len(weights)
    sigma = model.distribution.noise_scale
    generator = model.rng.generator

    def probe() -> tuple[np.ndarray, np.ndarray]:
        directions = sigma * th.randn(2 * n_params + 4, n_params, generator=generator, dtype=th.float64)
        returns = model.evaluate_candidates(th.cat([weights + directions, weights - directions])).returns
        return directions.numpy(), (returns[: len(directions)] - returns[len(directions) :]) / 2

    (first_directions, first_differences), (second_directions, second_differences) = probe(), probe()
    first = snr.probe_gradient(first_directions, first_differences)[0]
    second = snr.probe_gradient(second_directions, second_differences)[0]
    reference = snr.probe_gradient(
        np.vstack([first_directions, second_directions]), np.concatenate([first_differences, second_differences])
    )[0]

    whitened_updates = []
    for _ in range(n_updates):
        perturbations = model.distribution.sample(model.n_perturbations, generator)
        returns = model.evaluate_candidates(th.cat([weights.unsqueeze(0), weights + perturbations])).returns
        advantages = returns[1:] - returns[0]
        whitened_updates.append((advantages @ perturbations.numpy()) / len(advantages) / sigma**2)
    average = np.zeros(n_params)
    averaged_cosines = []
    for update in whitened_updates:
        average = MOMENTUM * average + (1 - MOMENTUM) * update
        averaged_cosines.append(_cosine(average, reference))

    rng = np.random.default_rng(seed)
    agreement = _cosine(first, second)
    probe_cosine, reference_cosine = noise_corrected_cosines(agreement)
    single = [_cosine(update, reference) for update in whitened_updates]
    return dict(
        n_params=n_params,
        n_perturbations=model.n_perturbations,
        sigma=sigma,
        probe_rollouts=len(first_directions) * 2,
        probe_agreement=agreement,
        probe_cosine=probe_cosine,
        reference_cosine=reference_cosine,
        single_update_cosine_raw=float(np.mean(single)),
        single_update_cosine=float(np.mean(single)) / reference_cosine,
        averaged_cosines_raw=averaged_cosines,
        averaged_cosine=averaged_cosines[-1] / reference_cosine,
        reference_participation=participation_ratio(reference),
        family_participation={
            family: float(np.median([participation_ratio(draw_gradient(family, n_params, rng)) for _ in range(200)]))
            for family in GRADIENT_FAMILIES
        },
        norms=dict(reference=float(np.linalg.norm(reference)), first=float(np.linalg.norm(first))),
    )


def reshape_cartpole(options: RunOptions) -> FigureResult:
    """
    The estimators' cosines on the cart-pole at its initial weights, against a large probe.

    :param options: quick: the 24-parameter grid and 3 updates; full: SWINGUP_CONFIG's 288 parameters and
        40 updates (``seeds`` sets the number of updates)
    :return: the figure
    """
    config = QUICK_CONFIG if options.quick else SWINGUP_CONFIG
    n_updates = options.count(full=40, quick=3)
    result = estimator_cosines(config, n_updates)
    updates = np.arange(1, n_updates + 1)
    corrected = np.array(result["averaged_cosines_raw"]) / result["reference_cosine"]
    rows = [
        dict(update=int(t), averaged_cosine_raw=raw, averaged_cosine=value)
        for t, raw, value in zip(updates, result["averaged_cosines_raw"], corrected, strict=True)
    ]
    checks = [
        Check(
            "the two independent probes agree in direction (cosine > 0)",
            result["probe_agreement"] > 0,
            f"cos(A, B) = {result['probe_agreement']:.3f} with {result['probe_rollouts']} rollouts each",
        ),
        Check(
            "averaging updates raises the cosine to the reference over one update's",
            result["averaged_cosine"] > result["single_update_cosine"],
            f"β = {MOMENTUM} average after {n_updates} updates {result['averaged_cosine']:.3f}, "
            f"one update {result['single_update_cosine']:.3f} (corrected for the reference's noise)",
            required=not options.quick,
        ),
    ]
    figure, axes = new_figure(1, width=6.5, height=4.3)
    axes.plot(updates, corrected, "o-", label=f"β = {MOMENTUM} average of Σ⁻¹Δw")
    axes.axhline(result["single_update_cosine"], color="C1", label="one update's Σ⁻¹Δw (pairwise)")
    axes.axhline(result["probe_cosine"], color="C2", label=f"probe, {result['probe_rollouts']} rollouts")
    axes.set(
        xlabel="updates averaged (weights fixed)",
        ylabel="estimated cos(estimate, g)",
        ylim=(0, 1),
        title=f"cart-pole, N = {result['n_params']}, n = {result['n_perturbations']}, σ = {result['sigma']}",
    )
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    summary = dict(
        protocol=dict(config={key: value for key, value in config.items() if key != "noise"}, n_updates=n_updates),
        **{key: value for key, value in result.items() if key != "averaged_cosines_raw"},
    )
    return FigureResult(figure, rows, summary, checks)
