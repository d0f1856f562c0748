"""
When reshaping helps, on the tasks: a grid over the knobs of the SNR-reshaped Gaussian on the cart-pole
and the plate, then the grid's best reshaped cell against the isotropic Gaussian on fresh seeds.

Every cell trains ``WeightPerturbation`` from the task's own configuration at its comparison budget
(:data:`~sb3_wp.experiments.swingup.SWINGUP_CONFIG`, 1 M env steps, and
:data:`~sb3_wp.experiments.plate.PLATE_CONFIG`, 20 updates), changing the sampling distribution only:
same ``σ₀`` (hence the same trace ``N σ₀²``), same learning rate, same seeds. The knobs are those the
bowl study (``reshape-map``) singled out: the estimator of the gradient (the paper's momentum of
updates or the whitened ``Σ⁻¹ Δw``) and the tempering ``α``. The head-to-head then runs the best
reshaped cell (highest mean final score over the grid's seeds) against the Gaussian, the reshaped cell
on seeds the grid did not use, so that picking the best of several cells does not flatter it.

Each finished run is kept as a JSON file in the options' ``run_cache`` folder
(:func:`~sb3_wp.experiments.figures.run_tasks`), so a stopped study resumes where it stopped and the
worker count can change in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_wp.envs.cartpole_swingup_v1 import EPISODE_STEPS
from sb3_wp.experiments import plate, swingup
from sb3_wp.experiments.figures import Check, FigureResult, RunOptions, new_figure, plot_band, run_tasks
from sb3_wp.experiments.stats import mean_difference_ci, mean_std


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


#: The grid: the isotropic baseline, and estimator × tempering of the reshaped Gaussian (2 × 2).
CELLS: dict[str, Cell] = {
    "gaussian": Cell("isotropic Gaussian", "gaussian"),
    "reshaped": Cell("reshaped, paper (momentum of Δw, α = 1)", "reshaped"),
    "reshaped-tempered": Cell("reshaped, momentum of Δw, α = 0.25", "reshaped", {"tempering": 0.25}),
    "whitened": Cell("reshaped, whitened Σ⁻¹Δw, α = 1", "reshaped", {"estimator": "whitened"}),
    "whitened-tempered": Cell(
        "reshaped, whitened Σ⁻¹Δw, α = 0.25", "reshaped", {"estimator": "whitened", "tempering": 0.25}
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


def _noise_kwargs(config: dict[str, Any], cell: Cell) -> dict[str, Any]:
    return {**config["noise_kwargs"], **cell.knobs}


def cartpole_run(cell: str, seed: int, n_updates: int | None = None) -> dict[str, Any]:
    """
    One run of :data:`~sb3_wp.experiments.swingup.SWINGUP_CONFIG` (``sb3_wp/CartPoleSwingUp-v0``, 288
    parameters) with the cell's distribution, its cost measured before every update (Fig. 2's protocol).

    :param cell: a key of :data:`CELLS`
    :param seed: seed of the run
    :param n_updates: WP updates (None: as many as the config's 1 M env steps take)
    :return: ``curve`` (the cost ``-R(w)`` of the deterministic policy before every update and after the
        last), ``score`` (the final cost), ``balanced`` (whether the final policy ends balanced) and ``touched_stop``
    """
    config = {**swingup.SWINGUP_CONFIG, "noise": CELLS[cell].noise, "n_threads": 1}
    config["noise_kwargs"] = _noise_kwargs(config, CELLS[cell])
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


def plate_run(cell: str, seed: int, n_updates: int = 20) -> dict[str, Any]:
    """
    One run of :data:`~sb3_wp.experiments.plate.PLATE_CONFIG` (``sb3_wp/FlappingPlate-v0`` with its
    evaluation noise, 5 parameters) with the cell's distribution.

    :param cell: a key of :data:`CELLS`
    :param seed: seed of the run
    :param n_updates: WP updates (20: the config's 60 000 env steps)
    :return: ``curve`` (one noisy trial of the weights before every update and after the last, as in
        Fig. 4) and ``score`` (the final weights' efficiency with the noise off, mean of 2 episodes, as
        ``sb3-wp compare`` scores the plate)
    """
    config = {**plate.PLATE_CONFIG, "noise": CELLS[cell].noise}
    config["noise_kwargs"] = _noise_kwargs(config, CELLS[cell])
    model = plate.make_model(seed, config)
    curve = plate.learn_with_curve(model, n_updates)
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
    return RUNS[task](cell, seed, n_updates) if n_updates is not None else RUNS[task](cell, seed)


def _run_all(tasks: list[dict[str, Any]], options: RunOptions, desc: str) -> list[dict[str, Any]]:
    return run_tasks(grid_run, tasks, options.workers, desc=desc, cache=options.run_cache)


def _summary(scores: np.ndarray) -> dict[str, float]:
    mean, std = mean_std(scores[:, None])
    return dict(mean=float(mean[0]), std=float(std[0]), n=len(scores))


def _study(task: Task, options: RunOptions) -> dict[str, Any]:
    """The grid on one task, then its best reshaped cell against the Gaussian on fresh seeds."""
    n_grid = options.count(full=task.grid_seeds, quick=2)
    n_head = options.count(full=task.head_to_head_seeds, quick=2)
    # Quick: one update past the eighth, the first reshaped one, so that the cells differ.
    n_updates = 9 if options.quick else None
    sign = 1.0 if task.higher_is_better else -1.0

    grid_tasks = [
        dict(task=task.name, cell=cell, seed=seed, n_updates=n_updates) for cell in CELLS for seed in range(n_grid)
    ]
    grid_runs = _run_all(grid_tasks, options, f"reshape-grid {task.name}")
    grid = {
        cell: [run for spec, run in zip(grid_tasks, grid_runs, strict=True) if spec["cell"] == cell] for cell in CELLS
    }
    grid_scores = {cell: np.array([run["score"] for run in runs]) for cell, runs in grid.items()}
    reshaped_cells = [cell for cell in CELLS if CELLS[cell].noise == "reshaped"]
    winner = max(reshaped_cells, key=lambda cell: sign * grid_scores[cell].mean())

    # The winner was picked on the grid's seeds, so its head-to-head seeds are fresh ones; the
    # Gaussian was not picked, and its seeds start with the grid's.
    seeds = {BASELINE: range(n_head), winner: range(n_grid, n_grid + n_head)}
    head_tasks = [
        dict(task=task.name, cell=cell, seed=seed, n_updates=n_updates) for cell in seeds for seed in seeds[cell]
    ]
    # The Gaussian's runs on the grid's seeds are the same runs: reuse them.
    done = {tuple(spec.items()): run for spec, run in zip(grid_tasks, grid_runs, strict=True)}
    to_run = [spec for spec in head_tasks if tuple(spec.items()) not in done]
    done.update(
        zip(
            (tuple(spec.items()) for spec in to_run),
            _run_all(to_run, options, f"reshape-grid {task.name} head-to-head"),
            strict=True,
        )
    )
    head_runs = [done[tuple(spec.items())] for spec in head_tasks]
    head = {
        cell: [run for spec, run in zip(head_tasks, head_runs, strict=True) if spec["cell"] == cell]
        for cell in (BASELINE, winner)
    }
    head_scores = {cell: np.array([run["score"] for run in runs]) for cell, runs in head.items()}
    # Positive: the reshaped cell is better, whichever way the score points.
    difference = mean_difference_ci(sign * head_scores[winner], sign * head_scores[BASELINE])

    cells = {}
    for cell, scores in grid_scores.items():
        cells[cell] = dict(label=CELLS[cell].label, **_summary(scores))
        if task.name == "cartpole":
            cells[cell]["balanced"] = sum(run["balanced"] for run in grid[cell])
            cells[cell]["touched_stop"] = sum(run["touched_stop"] for run in grid[cell])
    head_summary = {cell: _summary(scores) for cell, scores in head_scores.items()}
    if task.name == "cartpole":
        for cell in head:
            head_summary[cell]["balanced"] = sum(run["balanced"] for run in head[cell])
    return dict(
        task=task,
        grid=grid,
        head=head,
        summary=dict(
            score=task.score_name,
            higher_is_better=task.higher_is_better,
            grid_seeds=n_grid,
            cells=cells,
            winner=winner,
            head_to_head=dict(
                seeds={cell: [cell_seeds.start, cell_seeds.stop - 1] for cell, cell_seeds in seeds.items()},
                arms=head_summary,
                reshaped_minus_gaussian=dict(
                    estimate=difference.estimate,
                    low=difference.low,
                    high=difference.high,
                    confidence=difference.confidence,
                    sign="positive: the reshaped cell scores better",
                ),
            ),
        ),
        difference=difference,
    )


def reshape_grid(options: RunOptions) -> FigureResult:
    """
    The knob grid and the head-to-head on the cart-pole and the plate.

    :param options: ``seeds`` overrides both the grid's seeds per cell and the head-to-head's per arm
        (full: 10 per cell; 50 per arm on the cart-pole, 20 on the plate; quick: 2 each, 9 updates);
        ``run_cache`` keeps finished runs
    :return: the figure: per task, the grid's final scores per cell and the head-to-head's curves
    """
    studies = [_study(task, options) for task in TASKS.values()]

    figure, axes = new_figure(2, width=6.5, height=4.2, n_rows=len(studies))
    rows: list[dict[str, Any]] = []
    checks = []
    for (grid_axes, curve_axes), study in zip(axes, studies, strict=True):
        task, summary = study["task"], study["summary"]
        names = list(CELLS)
        for index, cell in enumerate(names):
            scores = [run["score"] for run in study["grid"][cell]]
            grid_axes.scatter(np.full(len(scores), index), scores, color=f"C{index}", alpha=0.6, s=14)
            grid_axes.errorbar(
                index + 0.2,
                np.mean(scores),
                yerr=np.std(scores, ddof=1) if len(scores) > 1 else 0,
                fmt="o",
                color="k",
                capsize=3,
            )
            rows.extend(
                dict(task=task.name, phase="grid", cell=cell, seed=seed, score=run["score"])
                for seed, run in enumerate(study["grid"][cell])
            )
        grid_axes.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
        grid_axes.set(ylabel=task.score_name, title=f"{task.name}: grid, {summary['grid_seeds']} seeds per cell")
        grid_axes.grid(alpha=0.3)
        for index, (cell, runs) in enumerate(study["head"].items()):
            curves = np.array([run["curve"] for run in runs])
            plot_band(curve_axes, np.arange(curves.shape[1]), curves, CELLS[cell].label, f"C{0 if index == 0 else 3}")
            first = summary["head_to_head"]["seeds"][cell][0]
            rows.extend(
                dict(task=task.name, phase="head-to-head", cell=cell, seed=first + offset, score=run["score"])
                for offset, run in enumerate(runs)
            )
        curve_axes.set(
            xlabel="update",
            ylabel=task.curve_name,
            title=f"{task.name}: {summary['winner']} vs gaussian, fresh seeds\n"
            f"reshaped better by {study['difference']}",
        )
        curve_axes.grid(alpha=0.3)
        curve_axes.legend(fontsize=7)
        checks.append(
            Check(
                f"{task.name}: the best reshaped cell ({summary['winner']}) beats the Gaussian on fresh seeds "
                "(difference > 0, 95% CI)",
                study["difference"].low > 0,
                f"{study['difference']}, {len(study['head'][BASELINE])} seeds each",
                required=not options.quick,
            )
        )
    return FigureResult(figure, rows, {study["task"].name: study["summary"] for study in studies}, checks)
