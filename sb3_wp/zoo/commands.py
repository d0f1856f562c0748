"""The commands ``sb3-wp train``, ``enjoy`` and ``plot``: rl_zoo3's, with weight perturbation's defaults."""

from __future__ import annotations

import argparse
import difflib
import functools
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import gymnasium
import rl_zoo3.train
from huggingface_sb3 import EnvironmentName
from rl_zoo3 import ALGOS

from sb3_wp.cli import ArgumentParser
from sb3_wp.zoo.configs import ALGO, zoo_config
from sb3_wp.zoo.curves import learning_curves
from sb3_wp.zoo.errors import ConfigError, describe
from sb3_wp.zoo.manager import ZooExperimentManager
from sb3_wp.zoo.registration import register
from sb3_wp.zoo.tuning import DEFAULT_TRIAL_SEEDS

DEFAULT_LOG_FOLDER = "logs"


def train(argv: list[str]) -> int:
    """
    ``sb3-wp train [rl_zoo3 train flags] [--n-trial-seeds N]``: rl_zoo3's ``train`` with ``wp`` registered;
    ``--n-trial-seeds`` (default 2) is the number of seeds each trial of ``wp``'s ``-optimize`` trains.

    :param argv: rl_zoo3 train arguments, and ``--n-trial-seeds``
    :return: exit code
    """
    prog = "sb3-wp train"
    register()
    if "-h" in argv or "--help" in argv:
        with _argv(prog, argv):
            code = _exit_code(rl_zoo3.train.train)
        print(f"\n{prog} also takes:")
        print(f"  --n-trial-seeds N     seeds each trial of -optimize trains for wp (default {DEFAULT_TRIAL_SEEDS})")
        return code
    try:
        argv, n_trial_seeds = _trial_seeds_option(argv)
        known = _known_args(argv)
        argv = _with_defaults(argv, known, log_folder=False)
        _check_algo_and_env(known)
        if known.conf_file is None:
            argv += ["-conf", str(zoo_config(known.algo, known.env))]
        manager = functools.partial(ZooExperimentManager, n_trial_seeds=n_trial_seeds)
        with _argv(prog, argv), _experiment_manager(manager):
            return _exit_code(rl_zoo3.train.train)
    except ConfigError as error:
        return _report(prog, error)


def enjoy(argv: list[str]) -> int:
    """
    ``sb3-wp enjoy [rl_zoo3 enjoy flags]``: rl_zoo3's ``enjoy`` with ``wp`` registered.

    :param argv: rl_zoo3 enjoy arguments
    :return: exit code
    """
    prog = "sb3-wp enjoy"
    register()
    # Imported here: rl_zoo3.enjoy pulls in the Hugging Face hub client, which train does not need.
    import rl_zoo3.enjoy

    if "-h" in argv or "--help" in argv:
        with _argv(prog, argv):
            return _exit_code(rl_zoo3.enjoy.enjoy)
    known = _known_args(argv)
    try:
        argv = _with_defaults(argv, known, log_folder=True)
        _check_algo_and_env(known)
        with _argv(prog, argv):
            return _exit_code(rl_zoo3.enjoy.enjoy)
    except ConfigError as error:
        return _report(prog, error)
    except (AssertionError, ValueError, OSError) as error:
        # rl_zoo3 reports a missing experiment folder or model file this way.
        return _report(prog, error)


def plot(argv: list[str]) -> int:
    """
    ``sb3-wp plot``: learning curves of runs saved by ``sb3-wp train``, as a PNG.

    :param argv: command-line arguments (see ``sb3-wp plot --help``)
    :return: exit code
    """
    parser = ArgumentParser(
        prog="sb3-wp plot", description="Plot learning curves of runs saved by `sb3-wp train` into a PNG."
    )
    parser.add_argument("--env", required=True, help="environment id")
    parser.add_argument("--algo", nargs="+", default=None, help="algorithms to include (default: all found)")
    parser.add_argument("-f", "--log-folder", default=DEFAULT_LOG_FOLDER, help="log folder given to `train -f`")
    parser.add_argument(
        "-y",
        "--y-axis",
        choices=["train", "eval"],
        default="train",
        help="training episode returns (monitor files) or evaluation returns (evaluations.npz, from --eval-freq)",
    )
    parser.add_argument("-x", "--x-axis", choices=["steps", "time"], default="steps", help="env steps or wall-clock")
    parser.add_argument("-w", "--episode-window", type=int, default=10, help="rolling window of training episodes")
    parser.add_argument("-o", "--out", default=None, help="output PNG (default: LOG_FOLDER/<env>_<y>.png)")
    args = parser.parse_args(argv)
    try:
        curves = learning_curves(args.log_folder, args.env, args.algo, args.y_axis, args.x_axis, args.episode_window)
    except ConfigError as error:
        return _report(parser.prog, error)
    from sb3_wp.plotting import plot_scalars

    env_name = EnvironmentName(args.env)
    out = Path(args.out or Path(args.log_folder) / f"{env_name}_{args.y_axis}.png")
    x_label = "env steps" if args.x_axis == "steps" else "wall-clock (hours)"
    y_label = "training episode return" if args.y_axis == "train" else "evaluation return (mean over episodes)"
    plot_scalars(curves, out, xlabel=x_label, ylabel=y_label, title=args.env)
    print(f"wrote {out}")
    return 0


def _known_args(argv: list[str]) -> argparse.Namespace:
    """The few flags the defaults depend on, read the way rl_zoo3's parsers read them."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default=None)
    parser.add_argument("--env", default=None)
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-f", "--log-folder", "--folder", default=None)
    parser.add_argument("--gym-packages", nargs="+", default=None)
    return parser.parse_known_args(argv)[0]


def _trial_seeds_option(argv: list[str]) -> tuple[list[str], int]:
    """:return: the arguments for rl_zoo3, without ``--n-trial-seeds``, and its value"""
    # Not abbreviated: rl_zoo3's --n-trials shares its start.
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--n-trial-seeds", default=str(DEFAULT_TRIAL_SEEDS))
    known, rest = parser.parse_known_args(argv)
    try:
        n_trial_seeds = int(known.n_trial_seeds)
    except ValueError:
        n_trial_seeds = 0
    if n_trial_seeds < 1:
        raise ConfigError(f"--n-trial-seeds must be an integer >= 1, got {known.n_trial_seeds!r}")
    return rest, n_trial_seeds


@contextmanager
def _experiment_manager(manager: Callable[..., ZooExperimentManager]) -> Iterator[None]:
    """rl_zoo3's ``train()`` builds its experiment with ``rl_zoo3.train.ExperimentManager``: ours, configured."""
    saved = rl_zoo3.train.ExperimentManager
    rl_zoo3.train.ExperimentManager = manager
    try:
        yield
    finally:
        rl_zoo3.train.ExperimentManager = saved


def _check_algo_and_env(known: argparse.Namespace) -> None:
    if known.algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {known.algo!r}; choose from {', '.join(sorted(ALGOS))}")
    if known.env is not None and EnvironmentName(known.env).gym_id not in gymnasium.registry:
        close = difflib.get_close_matches(known.env, list(gymnasium.registry), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown env id {known.env!r}{hint}")


def _with_defaults(argv: list[str], known: argparse.Namespace, log_folder: bool) -> list[str]:
    argv = list(argv)
    if known.algo is None:
        known.algo = ALGO
        argv += ["--algo", ALGO]
    if known.gym_packages is None:
        argv += ["--gym-packages", "sb3_wp"]
    else:
        for package in known.gym_packages:
            try:
                __import__(package)
            except ImportError as error:
                raise ConfigError(f"--gym-packages: cannot import {package!r}: {error}") from error
    if log_folder and known.log_folder is None:
        argv += ["-f", DEFAULT_LOG_FOLDER]
    return argv


@contextmanager
def _argv(prog: str, argv: list[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = saved


def _report(prog: str, error: BaseException) -> int:
    print(f"{prog}: error: {describe(error)}", file=sys.stderr)
    return 2


def _exit_code(entry: Callable[[], None]) -> int:
    try:
        entry()
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else 1
    return 0
