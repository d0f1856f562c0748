"""``sb3-wp reproduce FIG``: rerun one of the paper's figures, write its picture, numbers and checks."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys
import time
from collections.abc import Callable
from pathlib import Path

from experiments.figures import (
    FigureResult,
    RunOptions,
    check_cluster,
    close_figure,
    ray_session,
    write_result,
)
from sb3_wp.cli import ArgumentParser, int_at_least, nonnegative_float
from sb3_wp.evaluation import EVALUATORS

#: figure -> (module:function taking RunOptions, one-line description)
FIGURES: dict[str, tuple[str, str]] = {
    "fig1a": ("experiments.fig1:fig1a", "SNR and cost reduction after 100 updates vs N (quadratic bowl)"),
    "fig1b": ("experiments.fig1:fig1b", "SNR (Eq. 16) and first-update gain vs the variance split, N = 2"),
    "fig2": ("experiments.fig2:fig2", "cart-pole swing-up: Gaussian vs SNR-reshaped Gaussian of equal trace"),
    "fig3": ("experiments.fig3:fig3", "SNR vs shell radius under measurement noise, matched Gaussian"),
    "fig4": ("experiments.fig4:fig4", "flapping plate: shell vs Gaussian sampling, 20 updates"),
    "shell-map": ("experiments.fig3:shell_map", "SNR(shell) / SNR(Gaussian) over noise x radius, N = 2, 5, 10"),
    "reshape-map": (
        "experiments.reshape_map:reshape_map",
        "when reshaping helps: break-even cosine c*(N), tempering, floor, gradient estimators (bowl)",
    ),
    "reshape-cartpole": (
        "experiments.reshape_cartpole:reshape_cartpole",
        "gradient estimators for reshaping on the cart-pole: cosine to a large probe at fixed weights",
    ),
    "reshape-grid": (
        "experiments.reshape_grid:reshape_grid",
        "reshaping knobs (estimator x tempering) on the cart-pole and the plate, 10 seeds per cell",
    ),
    "reshape-duel": (
        "experiments.reshape_grid:reshape_duel",
        "the grid's best reshaped cell against the Gaussian on fresh seeds (50 cart-pole, 20 plate)",
    ),
}


#: figures whose env has an evaluation noise that ``--noise-std`` sets
NOISE_STD_FIGURES = ("fig4",)

#: figures that train WP on an env, whose updates per run ``--updates`` sets
UPDATES_FIGURES = ("fig2", "fig4", "reshape-grid", "reshape-duel")

#: figures whose runs ``--resume`` keeps under ``OUT/``, to read back those already there (the two
#: reshaping studies share their runs: the duel reads the grid's back)
RESUMABLE_FIGURES = {"reshape-grid": "reshape-runs", "reshape-duel": "reshape-runs"}


def add_evaluator_argument(parser: argparse.ArgumentParser) -> None:
    """:param parser: gets ``--evaluator``, to be checked with :func:`check_evaluator_and_workers`"""
    parser.add_argument(
        "--evaluator",
        choices=sorted(EVALUATORS),
        default=None,
        help="candidate evaluator of the WP runs (default: chosen for the env and policy); "
        "'ray' runs the candidates on Ray workers (pip install \"sb3_wp[ray]\"), with --workers 1",
    )


def _cluster(text: str) -> str:
    try:
        check_cluster(text, workers=1)
    except (ValueError, ImportError) as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def add_cluster_argument(parser: argparse.ArgumentParser) -> None:
    """:param parser: gets ``--cluster``, to be checked with :func:`check_evaluator_and_workers`"""
    parser.add_argument(
        "--cluster",
        type=_cluster,
        default=None,
        metavar="local|auto|HOST:PORT",
        help="run every run as a Ray task (pip install \"sb3_wp[ray]\"): 'local' starts a Ray here with "
        "--workers CPUs, 'auto' or HOST:PORT joins a running cluster (default: --workers local processes)",
    )


def check_evaluator_and_workers(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """
    Ray workers and worker processes do not mix: each process would start a Ray of its own. Nor do Ray
    workers and a cluster's tasks (:func:`~experiments.figures.check_cluster`).
    """
    if args.evaluator == "ray" and args.workers > 1:
        parser.error("--evaluator ray runs each run's candidates in parallel: use it with --workers 1")
    try:
        check_cluster(args.cluster, args.workers, args.evaluator)
    except (ValueError, ImportError) as error:
        parser.error(f"--cluster: {error}")


def figure_function(name: str) -> Callable[[RunOptions], FigureResult]:
    """
    :param name: a key of :data:`FIGURES`
    :return: the function that makes that figure
    """
    module_name, function_name = FIGURES[name][0].split(":")
    return getattr(importlib.import_module(module_name), function_name)


def reproduce(name: str, options: RunOptions, out: Path) -> FigureResult:
    """
    Make one figure and write ``NAME.png``, ``NAME.csv``, ``NAME.json`` into ``out``.

    :param name: a key of :data:`FIGURES`
    :param options: quick or full, seeds, workers; a ``run_cache`` (any value) keeps the runs under ``out``
        (:data:`RESUMABLE_FIGURES`)
    :param out: output folder
    :return: the figure's result
    """
    if options.run_cache is not None:
        options = dataclasses.replace(options, run_cache=str(out / RESUMABLE_FIGURES[name]))
    start = time.perf_counter()
    result = figure_function(name)(options)
    wall_time = time.perf_counter() - start
    paths = write_result(name, result, out, options, wall_time)
    close_figure(result.figure)
    print(f"{name}: {wall_time:.1f} s, wrote {', '.join(str(path) for path in paths)}")
    for check in result.checks:
        print(f"  {check}")
    return result


def main(argv: list[str] | None = None) -> int:
    """
    ``sb3-wp reproduce FIG [--quick] [--seeds N] [--updates U] [--out DIR] [--workers K] [--cluster C] [--strict]``.

    A figure that was produced is a success, whatever its checks say: a paper claim that does not hold
    in our setting is a finding (docs/RESULTS.md reports several), printed as such. ``--strict`` turns
    a required check that does not hold into a failure, for runs where a claim is expected to hold.
    An error while making a figure ends the command with a traceback and exit code 1.

    :param argv: arguments after ``reproduce``
    :return: 0 once every figure was written; 1 under ``--strict`` if a required check does not hold;
        2 for bad arguments
    """
    parser = ArgumentParser(
        prog="sb3-wp reproduce",
        description="Reproduce a figure of Roberts & Tedrake (NIPS 2008): write FIG.png, FIG.csv, FIG.json.\n\n"
        + "\n".join(f"  {name:<10} {text}" for name, (_, text) in FIGURES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("figure", choices=[*FIGURES, "all"], help="figure to make ('all': every figure in turn)")
    parser.add_argument("--quick", action="store_true", help="CI-sized run (at most 2 minutes each on 2 cores)")
    parser.add_argument(
        "--seeds", type=int_at_least(2), default=None, help="independent runs, or Monte Carlo samples per point"
    )
    parser.add_argument(
        "--updates",
        type=int_at_least(1),
        default=None,
        help=f"WP updates per run (figures {', '.join(UPDATES_FIGURES)}; default: the figure's, fewer with --quick)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output folder")
    parser.add_argument(
        "--workers",
        type=int_at_least(1),
        default=1,
        help="worker processes (with --cluster local: the CPUs of its Ray)",
    )
    parser.add_argument(
        "--strict", action="store_true", help="exit with code 1 if a required paper-claim check does not hold"
    )
    parser.add_argument(
        "--noise-std",
        type=nonnegative_float,
        default=None,
        help=f"evaluation noise of the env (figures {', '.join(NOISE_STD_FIGURES)}; default: the figure's)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help=f"keep every finished run under OUT and read back those already there, so a stopped run "
        f"continues (figures {', '.join(RESUMABLE_FIGURES)})",
    )
    add_evaluator_argument(parser)
    add_cluster_argument(parser)
    args = parser.parse_args(argv)
    check_evaluator_and_workers(parser, args)
    if args.noise_std is not None and args.figure not in NOISE_STD_FIGURES:
        parser.error(f"--noise-std applies to {', '.join(NOISE_STD_FIGURES)} only, not {args.figure!r}")
    if args.updates is not None and args.figure not in UPDATES_FIGURES:
        parser.error(f"--updates applies to {', '.join(UPDATES_FIGURES)} only, not {args.figure!r}")
    if args.resume and args.figure not in RESUMABLE_FIGURES:
        parser.error(f"--resume applies to {', '.join(RESUMABLE_FIGURES)} only, not {args.figure!r}")

    options = RunOptions(
        quick=args.quick,
        seeds=args.seeds,
        updates=args.updates,
        workers=args.workers,
        noise_std=args.noise_std,
        evaluator=args.evaluator,
        run_cache=str(args.out) if args.resume else None,
        cluster=args.cluster,
    )
    names = list(FIGURES) if args.figure == "all" else [args.figure]
    with ray_session(options.cluster, options.workers):
        not_holding = [name for name in names if not reproduce(name, options, args.out).passed]
    if not not_holding:
        return 0
    if args.strict:
        print(f"--strict: checks do not hold for: {', '.join(not_holding)}", file=sys.stderr)
        return 1
    print(f"checks that do not hold (reported, not an error; --strict makes them one): {', '.join(not_holding)}")
    return 0
