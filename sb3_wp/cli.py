"""The ``sb3-wp`` console script: one subcommand per job, each implemented in its own module."""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

#: subcommand -> (module:function taking the remaining argv, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("sb3_wp.demo:main", "train WP with a progress bar, TensorBoard logs and a learning-curve plot"),
    "bench": ("sb3_wp.bench:main", "run the speed benchmarks of a source checkout (benchmarks/*.py)"),
    "train": ("sb3_wp.zoo:train", "rl_zoo3's train with WP registered as `wp` and the packaged zoo_configs"),
    "enjoy": ("sb3_wp.zoo:enjoy", "rl_zoo3's enjoy: run a model saved by `sb3-wp train`"),
    "plot": ("sb3_wp.zoo:plot", "learning curves of `sb3-wp train` runs, as a PNG"),
    "compare": ("experiments.compare:main", "WP (gaussian, shell, reshaped) vs PPO and ARS on one env"),
    "reproduce": ("experiments.reproduce:main", "rerun a figure of the paper: PNG, CSV, JSON and its checks"),
}

#: the subcommands that run the paper's studies, the ``experiments`` package of a source checkout (not installed)
STUDIES = ("compare", "reproduce")

USAGE = "usage: sb3-wp {" + ",".join(SUBCOMMANDS) + "} [args ...]"


class ArgumentParser(argparse.ArgumentParser):
    """Argument errors as one line (no usage dump), exit code 2."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


def int_at_least(minimum: int, reason: str = "") -> Callable[[str], int]:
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


def nonnegative_float(text: str) -> float:
    """An argparse ``type``: a finite number ``>= 0``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {value}")
    return value


def source_checkout() -> Path | None:
    """
    :return: the source checkout holding the studies (``experiments/``): the one this package is installed from
        in editable mode, or else the current directory; None if neither is one
    """
    for root in (Path(__file__).resolve().parents[1], Path.cwd()):
        if (root / "experiments" / "__init__.py").is_file() and (root / "pyproject.toml").is_file():
            return root
    return None


def _use_studies(name: str) -> bool:
    """Put the checkout's ``experiments`` on the path of this process and of the ones it starts (worker
    processes, a local Ray); False, with the reason on stderr, without a checkout."""
    root = source_checkout()
    if root is None:
        print(
            f"sb3-wp {name}: the paper's studies (experiments/) are not installed with the package; "
            "run it from a source checkout",
            file=sys.stderr,
        )
        return False
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
        os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))
    return True


def _help() -> str:
    lines = [USAGE, "", "Weight-perturbation policy gradient for Stable-Baselines3.", "", "subcommands:"]
    lines += [f"  {name:<10} {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += ["", "Run `sb3-wp SUBCOMMAND --help` for a subcommand's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """
    Dispatch ``sb3-wp SUBCOMMAND ...``.

    :param argv: arguments without the program name (default: ``sys.argv[1:]``)
    :return: exit code
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_help())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"sb3-wp: unknown subcommand {name!r}; choose from {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    if name in STUDIES and not _use_studies(name):
        return 2
    module_name, function_name = SUBCOMMANDS[name][0].split(":")
    function = getattr(importlib.import_module(module_name), function_name)
    return int(function(rest) or 0)
