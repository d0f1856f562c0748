"""What every reproduced figure shares: its options, its result and checks, parallel tasks, and writing it out."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import json
import os
import platform
import re
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import closing, contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from experiments.stats import mean_std


@dataclass(frozen=True)
class RunOptions:
    """
    How to run a figure.

    :param quick: the CI-sized run (≤ 2 minutes on a 2-core machine) instead of the full one
    :param seeds: independent runs (or Monte Carlo samples per point) overriding the figure's default
    :param updates: WP updates per run overriding the figure's default, for the figures that train WP on an env
        (fig2, fig4, reshape-grid, reshape-duel); None: the figure's
    :param workers: worker processes for the figure's tasks (1: run in this process); with ``cluster="local"``,
        the CPUs of the Ray started for them
    :param noise_std: the env's evaluation noise, for the figures that have one (fig4); None for the
        figure's default
    :param evaluator: candidate evaluator of the figures that train ``WeightPerturbation`` on an env
        (fig2, fig4), e.g. ``"ray"``; None: the default one
    :param run_cache: folder where a long study (reshape-grid) keeps each finished run, so that it resumes
        where it stopped; None: keep nothing
    :param cluster: run the figure's tasks as Ray tasks (:func:`run_tasks`): ``"local"``, ``"auto"`` or
        ``"HOST:PORT"``; None: in local worker processes
    """

    quick: bool = False
    seeds: int | None = None
    updates: int | None = None
    workers: int = 1
    noise_std: float | None = None
    evaluator: str | None = None
    run_cache: str | None = None
    cluster: str | None = None

    def __post_init__(self) -> None:
        check_cluster(self.cluster, self.workers, self.evaluator)

    def count(self, full: int, quick: int) -> int:
        """
        :param full: the figure's full-run count
        :param quick: its quick-run count
        :return: ``seeds`` if given, else the count for this mode
        """
        if self.seeds is not None:
            return self.seeds
        return quick if self.quick else full

    def update_count(self, full: int | None, quick: int) -> int | None:
        """
        :param full: the figure's full-run updates per run (None: the task's own budget)
        :param quick: its quick-run updates
        :return: ``updates`` if given, else the updates for this mode
        """
        if self.updates is not None:
            return self.updates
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


#: How often Ray reruns a study's task whose worker process or node died (an exception raised by the task
#: itself is not retried: it would be raised again).
TASK_RETRIES = 3

#: A Ray cluster's ``HOST:PORT``: a host name, an IPv4 address or a bracketed IPv6 one
_CLUSTER_ADDRESS = re.compile(r"(?P<host>[A-Za-z0-9.-]+|\[[0-9A-Fa-f:.]+\]):(?P<port>[0-9]{1,5})")


def check_cluster(cluster: str | None, workers: int, evaluator: str | None = None) -> None:
    """
    Refuse, before any work, a ``cluster`` that :func:`run_tasks` cannot use.

    :param cluster: None, ``"local"``, ``"auto"`` or ``"HOST:PORT"``
    :param workers: the worker count asked for with it (with ``"local"``: the CPUs of the local Ray;
        a running cluster has its own, so it must be 1 there)
    :param evaluator: the runs' candidate evaluator: ``"ray"`` is refused with a cluster, whose tasks
        already take every CPU (a run's own actors would wait for one)
    :raises ValueError: naming the parameter and what it accepts
    """
    if cluster is None:
        return
    address = _CLUSTER_ADDRESS.fullmatch(cluster) if isinstance(cluster, str) else None
    if cluster not in ("local", "auto") and not (address and 0 < int(address["port"]) < 65536):
        raise ValueError(f"cluster must be 'local', 'auto' or HOST:PORT (e.g. 10.0.0.1:6379), got {cluster!r}")
    if cluster != "local" and workers != 1:
        raise ValueError(
            f"workers={workers} with cluster={cluster!r}: a running cluster runs as many tasks as it has CPUs; "
            "workers sizes cluster='local' only"
        )
    if evaluator == "ray":
        raise ValueError(
            "evaluator='ray' with a cluster: the study's tasks take every CPU of the cluster, and each run's "
            "Ray workers would wait for one; run the study on the cluster or each run's candidates, not both"
        )
    if importlib.util.find_spec("ray") is None:
        raise ImportError(f'cluster={cluster!r} needs Ray, which is not installed: pip install "sb3_wp[ray]"')


def run_tasks(
    function: Callable[..., Any],
    tasks: Sequence[dict[str, Any]],
    workers: int,
    desc: str,
    cache: str | Path | None = None,
    cluster: str | None = None,
    uncached: Collection[str] = (),
) -> list[Any]:
    """
    Call ``function(**task)`` for every task, in worker processes or as Ray tasks, with a progress bar of
    the finished ones.

    Every task carries its own seed and runs with one torch and one BLAS thread wherever it runs, so the
    results do not depend on ``workers``, on ``cluster`` or on the order in which tasks finish: bit for bit.

    :param function: a module-level (picklable) function; on a cluster every node must be able to import
        its module (the package installed there)
    :param tasks: keyword arguments of each call
    :param workers: worker processes (1: call in this process); with ``cluster="local"``, the CPUs of
        the Ray started here (one task each)
    :param desc: label of the progress bar
    :param cache: folder keeping every finished task's result as JSON, under a name made of the function
        and a hash of its arguments: a task already there is read back instead of run, so a long study
        stopped half-way resumes where it stopped, with any worker count or cluster. The results must then
        be JSON data, and are returned as read back from JSON whether they were run or read. This process
        writes each result as it arrives (Ray workers on other nodes need not see the folder).
        None: keep nothing.
    :param cluster: run each task as a Ray task of one CPU: ``"local"`` starts a Ray on this machine
        with ``workers`` CPUs and stops it at the end, ``"auto"`` or ``"HOST:PORT"`` joins a running
        cluster (a Ray already initialised in this process is used as it is). A task whose worker
        process or node dies is rerun (:data:`TASK_RETRIES` times); the others are not affected.
        None: ``workers`` local processes.
    :param uncached: arguments left out of a cached result's name: those that do not change the result (e.g.
        where a task writes its logs)
    :return: the results, in the order of ``tasks``
    """
    check_cluster(cluster, workers)
    paths = [None if cache is None else _cache_path(Path(cache), function, task, uncached) for task in tasks]
    results: list[Any] = [None] * len(tasks)
    to_run = []
    for index, path in enumerate(paths):
        if path is not None and path.exists():
            results[index] = json.loads(path.read_text())
        else:
            to_run.append(index)
    pending = [tasks[index] for index in to_run]
    if cluster is not None:
        finished = _on_ray(function, pending, cluster, workers)
    elif workers == 1:
        finished = _in_this_process(function, pending)
    else:
        finished = _in_processes(function, pending, workers)
    with tqdm(total=len(tasks), initial=len(tasks) - len(to_run), desc=desc, unit="task", dynamic_ncols=True) as bar:
        with closing(finished):  # a result that cannot be kept still ends the workers (and a Ray started here)
            for position, result in finished:
                index = to_run[position]
                results[index] = result if paths[index] is None else _keep(paths[index], result)
                bar.update()
    return results


def _in_this_process(function: Callable[..., Any], tasks: Sequence[dict[str, Any]]) -> Iterator[tuple[int, Any]]:
    threads = th.get_num_threads()
    try:
        with threadpool_limits(1):
            th.set_num_threads(1)
            for position, task in enumerate(tasks):
                yield position, function(**task)
    finally:
        th.set_num_threads(threads)


def _in_processes(
    function: Callable[..., Any], tasks: Sequence[dict[str, Any]], workers: int
) -> Iterator[tuple[int, Any]]:
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker) as pool:
        futures = {pool.submit(function, **task): position for position, task in enumerate(tasks)}
        for future in as_completed(futures):
            yield futures[future], future.result()


def _on_ray(
    function: Callable[..., Any], tasks: Sequence[dict[str, Any]], cluster: str, workers: int
) -> Iterator[tuple[int, Any]]:
    if not tasks:  # all read back: no Ray to start
        return
    import ray

    with ray_session(cluster, workers):
        remote = ray.remote(_ray_call).options(num_cpus=1, max_retries=TASK_RETRIES, retry_exceptions=False)
        calls = {remote.remote(function, task): position for position, task in enumerate(tasks)}
        while calls:
            done, _ = ray.wait(list(calls), num_returns=1)
            yield calls.pop(done[0]), ray.get(done[0])


@contextmanager
def ray_session(cluster: str | None, workers: int) -> Iterator[None]:
    """
    Ray initialised in this process for ``cluster`` while the block runs, so that the :func:`run_tasks` calls
    in it share one Ray (a command with several studies starts ``"local"`` once).

    :param cluster: ``"local"`` (a Ray started here with ``workers`` CPUs), ``"auto"`` or ``"HOST:PORT"``
        (joined); None: nothing to do. A Ray already initialised in this process is used as it is.
    :param workers: the CPUs of a ``"local"`` Ray
    """
    check_cluster(cluster, workers)
    if cluster is None:
        yield
        return
    import ray

    if ray.is_initialized():
        yield
        return
    if cluster == "local":
        ray.init(num_cpus=workers, include_dashboard=False)
    else:
        ray.init(address=cluster)
    try:
        yield
    finally:
        ray.shutdown()


def _ray_call(function: Callable[..., Any], task: dict[str, Any]) -> Any:
    """``function(**task)`` on a Ray worker, with the threads of a local worker process."""
    _init_worker()
    return function(**task)


def _cache_path(cache: Path, function: Callable[..., Any], task: dict[str, Any], uncached: Collection[str]) -> Path:
    arguments = json.dumps(
        {key: value for key, value in task.items() if key not in uncached}, sort_keys=True, default=str
    )
    digest = hashlib.sha256(f"{function.__module__}.{function.__qualname__}:{arguments}".encode()).hexdigest()
    return cache / f"{function.__name__}-{digest[:20]}.json"


def _keep(path: Path, result: Any) -> Any:
    """Write ``result`` to ``path`` as JSON; :return: the result as read back from it."""
    text = json.dumps(result)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    partial.write_text(text)
    partial.replace(path)  # a run killed while writing leaves no half-written result behind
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
