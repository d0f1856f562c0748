"""
When reshaping helps, on the tasks: a grid over the knobs of the SNR-reshaped Gaussian on the cart-pole
and the plate (``reshape-grid``), then the grid's best reshaped cell against the isotropic Gaussian on
fresh seeds (``reshape-duel``).

Every cell trains ``WeightPerturbation`` from the task's own configuration at its comparison budget
(:data:`~experiments.swingup.SWINGUP_CONFIG`, 1 M env steps, and
:data:`~experiments.plate.PLATE_CONFIG`, 20 updates), changing the sampling distribution only:
same ``σ₀`` (hence the same trace ``N σ₀²``), same learning rate, same seeds. The knobs are those the
bowl study (``reshape-map``) singled out: the estimator of the gradient (the paper's momentum of
updates or the whitened ``Σ⁻¹ Δw``) and the tempering ``α``; then the floor and the momentum of the
estimate, one at a time around the best of those four. The head-to-head then runs the best
reshaped cell (highest mean final score over the grid's seeds) against the Gaussian, the reshaped cell
on seeds the grid did not use, so that picking the best of several cells does not flatter it.

Each finished run is kept as a JSON file in the options' ``run_cache`` folder
(:func:`~experiments.figures.run_tasks`), so a stopped study resumes where it stopped and the
worker count can change in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from experiments import plate, swingup
from experiments.figures import Check, FigureResult, RunOptions, new_figure, plot_band, run_tasks
from experiments.stats import ConfidenceInterval, mean_difference_ci, mean_std
from sb3_wp.envs.cartpole_swingup_v1 import EPISODE_STEPS


@dataclass(frozen=True)
class Cell:
    """
    One sampling distribution of the grid.

    :param label: what the legend and the tables call it
    :param noise: the ``noise`` of ``WeightPerturbation``
    :param knobs: ``noise_kwargs`` besides the config's ``sigma``
    """

    label: str
    noise: str
    knobs: dict[str, Any] = field(default_factory=dict)


#: The grid: the isotropic baseline, estimator × tempering of the reshaped Gaussian (2 × 2), and the floor and
#: the momentum varied one at a time around the whitened, tempered cell (the best of the 2 × 2 on both tasks).
CELLS: dict[str, Cell] = {
    "gaussian": Cell("isotropic Gaussian", "gaussian"),
    "reshaped": Cell("reshaped, paper (momentum of Δw, α = 1)", "reshaped"),
    "reshaped-tempered": Cell("reshaped, momentum of Δw, α = 0.25", "reshaped", {"tempering": 0.25}),
    "whitened": Cell("reshaped, whitened Σ⁻¹Δw, α = 1", "reshaped", {"estimator": "whitened"}),
    "whitened-tempered": Cell(
        "reshaped, whitened Σ⁻¹Δw, α = 0.25", "reshaped", {"estimator": "whitened", "tempering": 0.25}
    ),
    "whitened-tempered-floor": Cell(
        "reshaped, whitened, α = 0.25, floor 0.25",
        "reshaped",
        {"estimator": "whitened", "tempering": 0.25, "min_variance_ratio": 0.25},
    ),
    "whitened-tempered-short": Cell(
        "reshaped, whitened, α = 0.25, β = 0.5",
        "reshaped",
        {"estimator": "whitened", "tempering": 0.25, "momentum": 0.5},
    ),
    "whitened-tempered-long": Cell(
        "reshaped, whitened, α = 0.25, β = 0.97",
        "reshaped",
        {"estimator": "whitened", "tempering": 0.25, "momentum": 0.97},
    ),
}
BASELINE = "gaussian"


@dataclass(frozen=True)
class Task:
    """
    A task of the study and how a run on it is scored.

    :param name: short name (``"cartpole"``, ``"plate"``)
    :param score_name: what the score is
    :param higher_is_better: whether a larger score is better (False for a cost)
    :param grid_seeds: seeds per grid cell (full run)
    :param head_to_head_seeds: seeds per arm of the head-to-head (full run)
    :param curve_name: what the training curve of a run is
    """

    name: str
    score_name: str
    higher_is_better: bool
    grid_seeds: int
    head_to_head_seeds: int
    curve_name: str


TASKS: dict[str, Task] = {
    "plate": Task(
        "plate",
        "efficiency, noise off (rad/J)",
        higher_is_better=True,
        grid_seeds=10,
        head_to_head_seeds=20,
        curve_name="efficiency, one noisy trial (rad/J)",
    ),
    "cartpole": Task(
        "cartpole",
        "episode cost",
        higher_is_better=False,
        grid_seeds=10,
        head_to_head_seeds=50,
        curve_name="episode cost, deterministic policy",
    ),
}


#: The plate's comparison budget: 20 updates of 5 rollouts of 600 steps, ``PLATE_CONFIG``'s 60 000 env steps.
PLATE_UPDATES = 20


def _with_cell(config: dict[str, Any], cell: str) -> dict[str, Any]:
    """The config with the cell's distribution: its noise, and its knobs added to the config's ``sigma``."""
    if cell not in CELLS:
        raise ValueError(f"cell must be one of {list(CELLS)}, got {cell!r}")
    return {**config, "noise": CELLS[cell].noise, "noise_kwargs": {**config["noise_kwargs"], **CELLS[cell].knobs}}


def cartpole_run(cell: str, seed: int, n_updates: int | None = None) -> dict[str, Any]:
    """
    One run of :data:`~experiments.swingup.SWINGUP_CONFIG` (``sb3_wp/CartPoleSwingUp-v0``, 288
    parameters) with the cell's distribution, its cost measured before every update (Fig. 2's protocol).

    :param cell: a key of :data:`CELLS`
    :param seed: seed of the run
    :param n_updates: WP updates (None: as many as the config's 1 M env steps take)
    :return: ``curve`` (the cost ``-R(w)`` of the deterministic policy before every update and after the
        last), ``score`` (the final cost), ``balanced`` (whether the final policy ends balanced) and ``touched_stop``
    """
    config = _with_cell({**swingup.SWINGUP_CONFIG, "n_threads": 1}, cell)
    model = swingup.make_model(seed, config)
    steps_per_update = (model.n_candidates + 1) * model.n_eval_episodes * EPISODE_STEPS
    budget = config["n_timesteps"] if n_updates is None else n_updates * steps_per_update
    recorder = swingup.LearningCurveCallback(eval_freq=steps_per_update)
    model.learn(budget, callback=recorder)
    costs = -np.asarray(recorder.returns)
    return dict(
        curve=costs.tolist(),
        score=float(costs[-1]),
        balanced=bool(recorder.success_rates[-1]),
        touched_stop=bool(recorder.stop_rates[-1]),
    )


def plate_run(cell: str, seed: int, n_updates: int | None = None) -> dict[str, Any]:
    """
    One run of :data:`~experiments.plate.PLATE_CONFIG` (``sb3_wp/FlappingPlate-v0`` with its
    evaluation noise, 5 parameters) with the cell's distribution.

    :param cell: a key of :data:`CELLS`
    :param seed: seed of the run
    :param n_updates: WP updates (None: 20, the config's 60 000 env steps)
    :return: ``curve`` (one noisy trial of the weights before every update and after the last, as in
        Fig. 4) and ``score`` (the final weights' efficiency with the noise off, mean of 2 episodes, as
        ``sb3-wp compare`` scores the plate)
    """
    config = _with_cell(plate.PLATE_CONFIG, cell)
    model = plate.make_model(seed, config)
    curve = plate.learn_with_curve(model, PLATE_UPDATES if n_updates is None else n_updates)
    eval_env = make_vec_env(plate.ENV_ID, n_envs=1, seed=seed, env_kwargs=dict(noise_std=0.0))
    score, _ = evaluate_policy(model, eval_env, n_eval_episodes=2, deterministic=True)
    return dict(curve=curve.tolist(), score=float(score))


RUNS = {"cartpole": cartpole_run, "plate": plate_run}


def grid_run(task: str, cell: str, seed: int, n_updates: int | None) -> dict[str, Any]:
    """
    :param task: a key of :data:`TASKS`
    :param cell: a key of :data:`CELLS`
    :param seed: seed of the run
    :param n_updates: WP updates (None: the task's comparison budget)
    :return: the run on that task (:func:`cartpole_run`, :func:`plate_run`)
    """
    return RUNS[task](cell, seed, n_updates)


def _run_all(tasks: list[dict[str, Any]], options: RunOptions, desc: str) -> list[dict[str, Any]]:
    return run_tasks(grid_run, tasks, options.workers, desc=desc, cache=options.run_cache, cluster=options.cluster)


def _summary(scores: np.ndarray) -> dict[str, float]:
    mean, std = mean_std(scores[:, None])
    return dict(mean=float(mean[0]), std=float(std[0]), n=len(scores))


def _n_updates(options: RunOptions) -> int | None:
    # Quick: one update past the eighth, the first reshaped one, so that the cells differ.
    return options.update_count(full=None, quick=9)


def _sign(task: Task) -> float:
    return 1.0 if task.higher_is_better else -1.0


def grid_study(task: Task, options: RunOptions) -> dict[str, Any]:
    """
    Every cell on the grid's seeds of one task.

    :param task: one of :data:`TASKS`
    :param options: seeds, workers, quick, ``run_cache``
    :return: ``runs`` and ``scores`` per cell, the best reshaped cell ``winner``, the paper's setting
        against the Gaussian (``paper``, a confidence interval) and the JSON ``summary``
    """
    n_grid = options.count(full=task.grid_seeds, quick=2)
    specs = [
        dict(task=task.name, cell=cell, seed=seed, n_updates=_n_updates(options))
        for cell in CELLS
        for seed in range(n_grid)
    ]
    outputs = _run_all(specs, options, f"reshape grid {task.name}")
    runs = {cell: [run for spec, run in zip(specs, outputs, strict=True) if spec["cell"] == cell] for cell in CELLS}
    scores = {cell: np.array([run["score"] for run in cell_runs]) for cell, cell_runs in runs.items()}
    reshaped_cells = [cell for cell in CELLS if CELLS[cell].noise == "reshaped"]
    winner = max(reshaped_cells, key=lambda cell: _sign(task) * scores[cell].mean())
    cells = {cell: dict(label=CELLS[cell].label, **_summary(cell_scores)) for cell, cell_scores in scores.items()}
    if task.name == "cartpole":
        for cell, cell_runs in runs.items():
            cells[cell]["balanced"] = sum(run["balanced"] for run in cell_runs)
            cells[cell]["touched_stop"] = sum(run["touched_stop"] for run in cell_runs)
    # The paper's claim, on the grid's seeds: its reshaped setting beats the isotropic Gaussian.
    paper = mean_difference_ci(_sign(task) * scores["reshaped"], _sign(task) * scores[BASELINE])
    summary = dict(
        score=task.score_name,
        higher_is_better=task.higher_is_better,
        seeds=n_grid,
        cells=cells,
        winner=winner,
        paper_reshaped_minus_gaussian=dict(estimate=paper.estimate, low=paper.low, high=paper.high),
    )
    return dict(runs=runs, scores=scores, winner=winner, summary=summary, paper=paper)


def head_to_head(task: Task, grid: dict[str, Any], options: RunOptions) -> dict[str, Any]:
    """
    The grid's best reshaped cell against the Gaussian, the winner on seeds the grid did not use.

    :param task: one of :data:`TASKS`
    :param grid: its :func:`grid_study`
    :param options: seeds, workers, quick, ``run_cache``
    :return: ``runs`` and ``seeds`` per arm, the ``difference`` (reshaped better: positive) and the JSON ``summary``
    """
    n_grid = options.count(full=task.grid_seeds, quick=2)
    n_head = options.count(full=task.head_to_head_seeds, quick=2)
    winner = grid["winner"]
    # The winner was picked on the grid's seeds, so its seeds are fresh ones; the Gaussian was not
    # picked, and its seeds start with the grid's (those runs are the grid's, read back from the cache).
    seeds = {BASELINE: range(n_head), winner: range(n_grid, n_grid + n_head)}
    specs = [
        dict(task=task.name, cell=cell, seed=seed, n_updates=_n_updates(options))
        for cell in seeds
        for seed in seeds[cell]
    ]
    outputs = _run_all(specs, options, f"reshape duel {task.name}")
    runs = {cell: [run for spec, run in zip(specs, outputs, strict=True) if spec["cell"] == cell] for cell in seeds}
    scores = {cell: np.array([run["score"] for run in cell_runs]) for cell, cell_runs in runs.items()}
    # Positive: the reshaped cell is better, whichever way the score points.
    difference = mean_difference_ci(_sign(task) * scores[winner], _sign(task) * scores[BASELINE])
    arms = {cell: _summary(cell_scores) for cell, cell_scores in scores.items()}
    if task.name == "cartpole":
        for cell, cell_runs in runs.items():
            arms[cell]["balanced"] = sum(run["balanced"] for run in cell_runs)
    summary = dict(
        winner=winner,
        seeds={cell: [cell_seeds.start, cell_seeds.stop - 1] for cell, cell_seeds in seeds.items()},
        arms=arms,
        reshaped_minus_gaussian=dict(
            estimate=difference.estimate,
            low=difference.low,
            high=difference.high,
            confidence=difference.confidence,
            sign="positive: the reshaped cell scores better",
        ),
    )
    return dict(runs=runs, seeds=seeds, difference=difference, summary=summary)


def _plot_scores(axes: Any, runs: dict[str, list[dict[str, Any]]], task: Task, title: str) -> None:
    """Each run's final score per cell, with the cell's mean ± std."""
    for index, (cell, cell_runs) in enumerate(runs.items()):
        scores = [run["score"] for run in cell_runs]
        axes.scatter(np.full(len(scores), index), scores, color=f"C{list(CELLS).index(cell)}", alpha=0.6, s=14)
        spread = np.std(scores, ddof=1) if len(scores) > 1 else 0.0
        axes.errorbar(index + 0.2, np.mean(scores), yerr=spread, fmt="o", color="k", capsize=3)
    axes.set_xticks(range(len(runs)), list(runs), rotation=20, fontsize=8)
    axes.set(ylabel=task.score_name, title=title)
    axes.grid(alpha=0.3)


def _plot_curves(axes: Any, runs: dict[str, list[dict[str, Any]]], task: Task, title: str) -> None:
    for cell, cell_runs in runs.items():
        curves = np.array([run["curve"] for run in cell_runs])
        plot_band(axes, np.arange(curves.shape[1]), curves, CELLS[cell].label, f"C{list(CELLS).index(cell)}")
    axes.set(xlabel="update", ylabel=task.curve_name, title=title)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7)


def _rows(task: Task, phase: str, runs: dict[str, list[dict[str, Any]]], seeds: dict[str, range]) -> list[dict]:
    return [
        dict(task=task.name, phase=phase, cell=cell, seed=seed, score=run["score"])
        for cell, cell_runs in runs.items()
        for seed, run in zip(seeds[cell], cell_runs, strict=True)
    ]


def _beats(claim: str, difference: ConfidenceInterval, n_seeds: int, options: RunOptions) -> Check:
    """The check that a reshaped cell scores better than the Gaussian: the CI of the difference above 0."""
    return Check(
        f"{claim} (difference > 0, 95% CI, better = positive)",
        difference.low > 0,
        f"{difference}, {n_seeds} seeds each",
        required=not options.quick,
    )


def reshape_grid(options: RunOptions) -> FigureResult:
    """
    The knob grid on the cart-pole and the plate: every cell on the same seeds, at the comparison budget.

    :param options: ``seeds`` = seeds per cell (full 10; quick 2, 9 updates); ``updates`` = updates per run
        (full: the task's budget; quick 9); ``run_cache`` keeps finished runs
    :return: the figure: per task, the final scores per cell and the mean training curves; checks the
        paper's claim that the reshaped Gaussian (its own setting) beats the isotropic one
    """
    figure, axes = new_figure(2, width=6.5, height=4.2, n_rows=len(TASKS))
    rows, checks, summary = [], [], {}
    for (score_axes, curve_axes), task in zip(axes, TASKS.values(), strict=True):
        grid = grid_study(task, options)
        summary[task.name] = grid["summary"]
        seeds = {cell: range(grid["summary"]["seeds"]) for cell in CELLS}
        rows.extend(_rows(task, "grid", grid["runs"], seeds))
        _plot_scores(score_axes, grid["runs"], task, f"{task.name}: {grid['summary']['seeds']} seeds per cell")
        _plot_curves(curve_axes, grid["runs"], task, f"{task.name}: training, mean ± std over seeds")
        claim = f"paper: {task.name}: the reshaped Gaussian (paper's setting) beats the isotropic one"
        checks.append(_beats(claim, grid["paper"], grid["summary"]["seeds"], options))
    return FigureResult(figure, rows, summary, checks)


def reshape_duel(options: RunOptions) -> FigureResult:
    """
    The grid's best reshaped cell against the isotropic Gaussian, on the cart-pole and the plate.

    The grid (:func:`reshape_grid`) picks the winner; with ``run_cache`` its runs are read back.

    :param options: ``seeds`` overrides both the grid's seeds per cell and the head-to-head's per arm
        (full: 10 per cell; 50 per arm on the cart-pole, 20 on the plate; quick: 2 each, 9 updates);
        ``updates`` = updates per run (full: the task's budget; quick 9); ``run_cache`` keeps finished runs
    :return: the figure: per task, the final scores and the training curves of both arms
    """
    figure, axes = new_figure(2, width=6.5, height=4.2, n_rows=len(TASKS))
    rows, checks, summary = [], [], {}
    for (score_axes, curve_axes), task in zip(axes, TASKS.values(), strict=True):
        grid = grid_study(task, options)
        duel = head_to_head(task, grid, options)
        summary[task.name] = dict(grid=grid["summary"], head_to_head=duel["summary"])
        rows.extend(_rows(task, "head-to-head", duel["runs"], duel["seeds"]))
        winner, difference = grid["winner"], duel["difference"]
        _plot_scores(score_axes, duel["runs"], task, f"{task.name}: {winner} vs gaussian")
        _plot_curves(curve_axes, duel["runs"], task, f"{task.name}: reshaped better by {difference}")
        claim = f"{task.name}: the grid's best reshaped cell ({winner}) beats the Gaussian on fresh seeds"
        checks.append(_beats(claim, difference, len(duel["runs"][BASELINE]), options))
    return FigureResult(figure, rows, summary, checks)
