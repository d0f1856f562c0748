"""The ``sb3-wp`` console script: one subcommand per job, each implemented in its own module."""

from __future__ import annotations

import importlib
import sys

#: subcommand -> (module:function taking the remaining argv, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("sb3_wp.demo:main", "train WP with a progress bar, TensorBoard logs and a learning-curve plot"),
    "bench": ("sb3_wp.bench:main", "run the speed benchmarks of a source checkout (benchmarks/*.py)"),
    "train": ("sb3_wp.zoo:train", "rl_zoo3's train with WP registered as `wp` and the packaged zoo_configs"),
    "enjoy": ("sb3_wp.zoo:enjoy", "rl_zoo3's enjoy: run a model saved by `sb3-wp train`"),
    "plot": ("sb3_wp.zoo:plot", "learning curves of `sb3-wp train` runs, as a PNG"),
    "compare": ("sb3_wp.experiments.compare:main", "WP (gaussian, shell, reshaped) vs PPO and ARS on one env"),
    "reproduce": ("sb3_wp.experiments.reproduce:main", "rerun a figure of the paper: PNG, CSV, JSON and its checks"),
}

USAGE = "usage: sb3-wp {" + ",".join(SUBCOMMANDS) + "} [args ...]"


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
    module_name, function_name = SUBCOMMANDS[name][0].split(":")
    function = getattr(importlib.import_module(module_name), function_name)
    return int(function(rest) or 0)
