"""Shared plumbing of the benchmark scripts: the conditions of a run, interleaved timing, targets, JSON and docs."""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import platform
import re
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
DOC = ROOT / "docs" / "BENCHMARKS.md"
#: The 1-minute load average at the start of a run above which its speed numbers are not claims.
QUIET_LOAD = 0.5
#: docs/BENCHMARKS.md's sections rendered from the stored results, in page order: heading -> the benchmarks
#: whose ``benchmarks/results/NAME.json`` the section shows, each by its module's ``markdown(result)``.
SECTIONS: dict[str, tuple[str, ...]] = {
    "Throughput: WP vs ARS vs a bare VecEnv loop": ("throughput",),
    "Reshaping solver and SNR callback overhead": ("reshape",),
    "Cart-pole env and barycentric policy": ("envs", "barycentric"),
    "Batch env: WP's closed loop against the physics": ("batch",),
    "Flapping plate fast path": ("plate",),
    "Demo: the cost of measuring the SNR live": ("demo",),
    "Mutation score": ("mutation",),
    "SNR estimators: error and spread over seeds": ("snr_estimators",),
    "Ray workers": ("ray",),
    "Ray driver: time per update against actors and candidates": ("ray_driver",),
}
#: Stored results rendered by another benchmark's module than their own name: NAME -> (module, function).
RENDERED_BY: dict[str, tuple[str, str]] = {"ray_driver": ("ray", "driver_markdown")}
#: Stored results measured by another command than ``python -m benchmarks.NAME``: NAME -> the command.
MEASURED_BY: dict[str, str] = {"ray_driver": "python -m benchmarks.ray --driver-scaling"}


def cpu_model() -> str:
    """:return: the CPU's model name as /proc/cpuinfo gives it, else the platform's processor or machine type"""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def machine() -> dict[str, str | int | None]:
    """What the numbers were measured on: the CPU, and the versions of what they measure."""
    import mujoco
    import stable_baselines3
    import torch

    try:
        import ray

        ray_version = ray.__version__
    except ImportError:
        ray_version = None
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count() or 0,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "mujoco": mujoco.__version__,
        "ray": ray_version,
        "torch_threads": torch.get_num_threads(),
    }


def load_average() -> list[float]:
    """:return: the 1-, 5- and 15-minute load averages, read from /proc/loadavg"""
    return [float(field) for field in Path("/proc/loadavg").read_text().split()[:3]]


def start_conditions() -> dict:
    """
    The conditions at the start of a run: the date (UTC), the machine and the load averages.

    :return: the record that :func:`end_conditions` completes and the run stores as its ``conditions``
    """
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "load_before": load_average(),
    }


def end_conditions(started: dict) -> dict:
    """:return: the conditions of a run started with ``started``, with the load averages at its end"""
    return {**started, "load_after": load_average()}


def conditions_text(result: dict) -> str:
    """
    The conditions a result recorded, in one paragraph: what is not recorded is said to be so, never filled in.

    :param result: a benchmark's stored result; its ``conditions`` as :func:`end_conditions` makes them
    """
    conditions = result.get("conditions")
    if conditions is None:
        return "Conditions not recorded (machine, versions, load and date): the speed numbers are not claims."
    info = conditions.get("machine", {})
    versions = [
        f"{label} {info[key]}"
        for key, label in (
            ("python", "Python"),
            ("torch", "torch"),
            ("mujoco", "MuJoCo"),
            ("stable_baselines3", "SB3"),
            ("ray", "Ray"),
        )
        if info.get(key)
    ]
    threads = f", {info['torch_threads']} torch threads" if "torch_threads" in info else ""
    date = conditions.get("date")
    when = f"{date.replace('T', ' ').removesuffix('+00:00')} UTC" if date else "date not recorded"
    before, after = conditions.get("load_before"), conditions.get("load_after")
    if before and after:
        load = f"load {before[0]:.2f} → {after[0]:.2f}"
    elif before:
        load = f"load {before[0]:.2f} at the start, not recorded at the end"
    elif after:
        load = f"load not recorded at the start, {after[0]:.2f} at the end"
    if before or after:
        load += " (1-minute average from /proc/loadavg, start → end of the run)"
    else:
        load = "load not recorded"
    text = (
        f"Conditions, as the run recorded them: {when}; {info.get('cores', '?')} cores, {info.get('cpu', '?')}; "
        f"{', '.join(versions)}{threads}; {load}."
    )
    if not before:
        text += " The load at the start was not recorded, so the speed numbers are not claims."
    elif before[0] > QUIET_LOAD:
        text += (
            f" The machine was not quiet at the start (load {before[0]:.2f} > {QUIET_LOAD}): the speed numbers "
            "are not claims."
        )
    return text


@dataclass(frozen=True)
class Target:
    """
    A bound on a measured value that every run must meet.

    :param bound: the bound
    :param at_most: the value must be at most ``bound`` (else at least)
    """

    bound: float
    at_most: bool = False

    def __str__(self) -> str:
        return f"{'≤' if self.at_most else '≥'} {self.bound:g}"

    def status(self, values: Iterable[float] | None) -> str:
        """:return: ``"met"`` where every run's value meets the bound, ``"MISSED"`` where one does not"""
        if values is None:
            return "not recorded per run"
        values = list(values)
        meets = [value <= self.bound if self.at_most else value >= self.bound for value in values]
        return "met" if meets and all(meets) else "MISSED"


def interleaved(runs: dict[str, Callable[[], object]], repeats: int) -> dict[str, list]:
    """
    Call every run once per repeat, in turn, so that machine noise hits them alike.

    :param runs: name -> callable returning the measured quantity (e.g. steps per second)
    :param repeats: number of rounds
    :return: name -> the quantity of every round
    """
    measured: dict[str, list] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            measured[name].append(run())
    return measured


def timed(function: Callable[[], tuple[int, ...]]) -> tuple[float, ...]:
    """:return: rates per second, for a function that returns the counts of what it processed"""
    start = time.perf_counter()
    counts = function()
    elapsed = time.perf_counter() - start
    return tuple(count / elapsed for count in counts)


def median(values: list[float]) -> float:
    return statistics.median(values)


def write_json(name: str, data: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path


def read_json(name: str) -> dict:
    """:return: the stored result of the benchmark ``name``"""
    return json.loads((RESULTS / f"{name}.json").read_text())


def renderer(name: str) -> Callable[[dict], str]:
    """:return: the function rendering the stored result ``name``: as :data:`RENDERED_BY` says, else ``markdown``"""
    module, function = RENDERED_BY.get(name, (name, "markdown"))
    return getattr(importlib.import_module(f"benchmarks.{module}"), function)


def render_section(heading: str, results: Path = RESULTS) -> str:
    """
    :return: the body of the docs section ``heading``, rendered from the stored results it shows; without any,
        the command that measures them
    """
    names = SECTIONS[heading]
    parts = [
        renderer(name)(json.loads((results / f"{name}.json").read_text()))
        for name in names
        if (results / f"{name}.json").exists()
    ]
    if not parts:
        return " ".join(
            f"Not measured yet: `{MEASURED_BY.get(name, f'python -m benchmarks.{name}')}` stores "
            f"`benchmarks/results/{name}.json` and renders this section from it."
            for name in names
        )
    return "\n\n".join(part.strip() for part in parts)


def replace_section(text: str, heading: str, body: str) -> str:
    """:return: ``text`` with what is under ``## heading`` (up to the next ``## ``) replaced by ``body``"""
    pattern = re.compile(rf"(^## {re.escape(heading)}\n)(.*?)(?=^## |\Z)", re.S | re.M)
    if not pattern.search(text):
        raise ValueError(f"docs/BENCHMARKS.md has no section '## {heading}'")
    return pattern.sub(lambda match: match.group(1) + "\n" + body.strip() + "\n\n", text, count=1)


def render_page(text: str, results: Path = RESULTS) -> str:
    """:return: the page ``text`` with every section of :data:`SECTIONS` rendered from ``results``"""
    for heading in SECTIONS:
        text = replace_section(text, heading, render_section(heading, results))
    return text.rstrip("\n") + "\n"


def publish(name: str, result: dict | None = None) -> dict:
    """
    Store a benchmark's result and render its docs section from the stored results.

    :param name: the benchmark
    :param result: what it measured; ``None`` renders the section from the result already stored (``--from-results``)
    :return: the result
    """
    if result is not None:
        write_json(name, result)
    heading = next(heading for heading, names in SECTIONS.items() if name in names)
    # The page ends in one newline whichever section is last, as render_page leaves it.
    DOC.write_text(replace_section(DOC.read_text(), heading, render_section(heading)).rstrip("\n") + "\n")
    return read_json(name)


def add_from_results(parser: argparse.ArgumentParser) -> None:
    """Give a benchmark's parser ``--from-results``: render its docs section from its stored JSON, measure nothing."""
    parser.add_argument(
        "--from-results",
        action="store_true",
        help="render the docs section from benchmarks/results/NAME.json without measuring",
    )
