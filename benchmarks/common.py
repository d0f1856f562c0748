"""Shared plumbing of the benchmark scripts: machine description, interleaved timing, JSON and docs output."""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
DOC = ROOT / "docs" / "BENCHMARKS.md"


def integer_at_least(minimum: int, reason: str = "") -> Callable[[str], int]:
    """
    An argparse ``type`` for a count: argparse names the argument, the message says what it accepts.

    :param minimum: the smallest value accepted
    :param reason: why smaller values are refused, appended to the message, e.g. ``" (a spread needs two)"``
    :return: the parser of one command-line value
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}{reason}, got {text!r}")
        return value

    return parse


def machine() -> dict[str, str | int]:
    """What the numbers were measured on."""
    import mujoco
    import stable_baselines3
    import torch

    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count() or 0,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "mujoco": mujoco.__version__,
        "torch_threads": torch.get_num_threads(),
    }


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


def update_doc_section(heading: str, body: str) -> None:
    """Replace the text under ``## heading`` in docs/BENCHMARKS.md (up to the next ``## ``) with ``body``."""
    text = DOC.read_text()
    pattern = re.compile(rf"(^## {re.escape(heading)}\n)(.*?)(?=^## |\Z)", re.S | re.M)
    if not pattern.search(text):
        raise ValueError(f"docs/BENCHMARKS.md has no section '## {heading}'")
    DOC.write_text(pattern.sub(lambda match: match.group(1) + "\n" + body.strip() + "\n\n", text, count=1))
