"""What every reproduced figure shares: its options, its result and checks, parallel tasks, and writing it out."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import platform
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from sb3_wp.experiments.stats import mean_std


@dataclass(frozen=True)
class RunOptions:
    """
    How to run a figure.

    :param quick: the CI-sized run (≤ 2 minutes on a 2-core machine) instead of the full one
    :param seeds: independent runs (or Monte Carlo samples per point) overriding the figure's default
    :param workers: worker processes for the figure's tasks (1: run in this process)
    :param noise_std: the env's evaluation noise, for the figures that have one (fig4); None for the
        figure's default
    :param evaluator: candidate evaluator of the figures that train ``WeightPerturbation`` on an env
        (fig2, fig4), e.g. ``"ray"``; None: the default one
    :param run_cache: folder where a long study (reshape-grid) keeps each finished run, so that it resumes
        where it stopped; None: keep nothing
    """

    quick: bool = False
    seeds: int | None = None
    workers: int = 1
    noise_std: float | None = None
    evaluator: str | None = None
    run_cache: str | None = None

    def count(self, full: int, quick: int) -> int:
        """
        :param full: the figure's full-run count
        :param quick: its quick-run count
        :return: ``seeds`` if given, else the count for this mode
        """
        if self.seeds is not None:
            return self.seeds
        return quick if self.quick else full


@dataclass(frozen=True)
class Check:
    """
    One claim a figure tests, with the numbers behind the verdict.

    :param claim: what should hold, e.g. ``"measured SNR within 3% of 3/(N-1)"``
    :param passed: whether it held
    :param detail: the measured numbers
    :param required: whether a failure counts under ``reproduce --strict``; False for a claim the run is too
        small to resolve (a paper claim in a quick run with a handful of seeds), which is then only reported
    """

    claim: str
    passed: bool
    detail: str
    required: bool = True

    def __str__(self) -> str:
        verdict = "holds" if self.passed else "does not hold"
        return f"[{verdict if self.required else verdict + ', not required'}] {self.claim}: {self.detail}"


@dataclass
class FigureResult:
    """
    A reproduced figure: the picture, its numbers and the checks.

    :param figure: the matplotlib figure
    :param rows: the plotted numbers, one dict per row (written as CSV)
    :param summary: the headline numbers and the protocol (written as JSON with the checks)
    :param checks: the claims tested on the numbers
    """

    figure: Any
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(check.passed for check in self.checks if check.required)


def _init_worker() -> None:
    # The tasks' tensors are small: intra-op threads cost more than they gain (a Fig. 1a task took
    # 6.9 s with 2 threads and 0.22 s with 1 on the loaded 2-core machine), and workers are the parallelism.
    # The same holds for numpy's BLAS: a 580 × 288 least-squares probe took 1.4 s with its default
    # threads and 0.09 s with one on the loaded machine.
    th.set_num_threads(1)
    threadpool_limits(1)


def run_tasks(
    function: Callable[..., Any],
    tasks: Sequence[dict[str, Any]],
    workers: int,
    desc: str,
    cache: str | Path | None = None,
) -> list[Any]:
    """
    Call ``function(**task)`` for every task, in worker processes, with a progress bar.

    Every task carries its own seed, so the results do not depend on ``workers`` or on the order in
    which tasks finish.

    :param function: a module-level (picklable) function
    :param tasks: keyword arguments of each call
    :param workers: worker processes (1: call in this process)
    :param desc: label of the progress bar
    :param cache: folder keeping every finished task's result as JSON, under a name made of the function
        and a hash of its arguments: a task already there is read back instead of run, so a long study
        stopped half-way resumes where it stopped, with any worker count. The results must then be
        JSON data, and are returned as read back from JSON whether they were run or read. None: keep nothing.
    :return: the results, in the order of ``tasks``
    """
    paths = [None if cache is None else str(_cache_path(Path(cache), function, task)) for task in tasks]
    results: list[Any] = [None] * len(tasks)
    with tqdm(total=len(tasks), desc=desc, unit="task", dynamic_ncols=True) as progress:
        if workers == 1:
            threads = th.get_num_threads()
            try:
                with threadpool_limits(1):
                    th.set_num_threads(1)
                    for index, (task, path) in enumerate(zip(tasks, paths, strict=True)):
                        results[index] = _call(function, path, task)
                        progress.update()
            finally:
                th.set_num_threads(threads)
            return results
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker) as pool:
            futures = {
                pool.submit(_call, function, path, task): index
                for index, (task, path) in enumerate(zip(tasks, paths, strict=True))
            }
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                progress.update()
    return results


def _cache_path(cache: Path, function: Callable[..., Any], task: dict[str, Any]) -> Path:
    arguments = json.dumps(task, sort_keys=True, default=str)
    digest = hashlib.sha256(f"{function.__module__}.{function.__qualname__}:{arguments}".encode()).hexdigest()
    return cache / f"{function.__name__}-{digest[:20]}.json"


def _call(function: Callable[..., Any], path: str | None, task: dict[str, Any]) -> Any:
    """``function(**task)``, or its result kept at ``path`` (written there once run, if ``path`` is given)."""
    if path is None:
        return function(**task)
    file = Path(path)
    if file.exists():
        return json.loads(file.read_text())
    text = json.dumps(function(**task))
    file.parent.mkdir(parents=True, exist_ok=True)
    partial = file.with_suffix(".partial")
    partial.write_text(text)
    partial.replace(file)  # a run killed while writing leaves no half-written result behind
    return json.loads(text)


def chunks(total: int, size: int) -> list[tuple[int, int]]:
    """
    Split ``range(total)`` into consecutive ``(start, stop)`` blocks of at most ``size``.

    :param total: number of items
    :param size: block size
    :return: the blocks
    """
    return [(start, min(start + size, total)) for start in range(0, total, size)]


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    return value


def write_result(name: str, result: FigureResult, out: Path, options: RunOptions, wall_time: float) -> list[Path]:
    """
    Write ``NAME.png``, ``NAME.csv`` and ``NAME.json`` (protocol, summary, checks, wall time, machine).

    :param name: the figure's name, e.g. ``"fig3"``
    :param result: the figure
    :param out: output folder (created if needed)
    :param options: how it was run
    :param wall_time: seconds it took
    :return: the files written
    """
    out.mkdir(parents=True, exist_ok=True)
    png, table, report = out / f"{name}.png", out / f"{name}.csv", out / f"{name}.json"
    result.figure.savefig(png, dpi=130)
    with table.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(result.rows[0]))
        writer.writeheader()
        writer.writerows(_jsonable(row) for row in result.rows)
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    payload = {
        "figure": name,
        "options": asdict(options),
        "wall_time_s": round(wall_time, 2),
        "machine": machine,
        "summary": result.summary,
        "checks": [asdict(check) for check in result.checks],
    }
    report.write_text(json.dumps(_jsonable(payload), indent=2) + "\n")
    return [png, table, report]


def new_figure(n_axes: int, width: float = 5.0, height: float = 3.8, n_rows: int = 1) -> tuple[Any, Any]:
    """
    A figure with ``n_axes`` side-by-side axes per row, drawn off-screen.

    :param n_axes: number of panels per row
    :param width: width per panel, inches
    :param height: height per row, inches
    :param n_rows: rows of panels
    :return: the figure and its axes (an array when there is more than one panel, 2-D for several rows)
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(n_rows, n_axes, figsize=(width * n_axes, height * n_rows), layout="constrained")


def close_figure(figure: Any) -> None:
    """:param figure: a figure already written, to free its memory"""
    import matplotlib.pyplot as plt

    plt.close(figure)


def plot_band(axes: Any, x: np.ndarray, curves: np.ndarray, label: str, color: str) -> None:
    """
    Mean curve with a shaded ``mean ± 1 std`` band across runs.

    :param axes: matplotlib axes
    :param x: abscissa, shape ``(n_points,)``
    :param curves: one curve per run, shape ``(n_runs, n_points)``
    :param label: legend label
    :param color: matplotlib color
    """
    mean, std = mean_std(curves)
    axes.plot(x, mean, color=color, label=f"{label} (mean ± std, {len(curves)} runs)")
    axes.fill_between(x, mean - std, mean + std, color=color, alpha=0.25, linewidth=0)


def per_seed_rows(curves: dict[str, np.ndarray], steps: np.ndarray, step_name: str = "update") -> list[dict[str, Any]]:
    """
    One CSV row per step with a column per curve and seed, ``{name}_seed{k}``.

    :param curves: name -> values of shape ``(n_seeds, len(steps))``
    :param steps: the x values
    :param step_name: the name of the x column
    :return: the rows
    """
    return [
        {
            step_name: int(step),
            **{
                f"{name}_seed{seed}": values[seed, index]
                for name, values in curves.items()
                for seed in range(len(values))
            },
        }
        for index, step in enumerate(steps)
    ]
