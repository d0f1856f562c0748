"""rl_zoo3 integration: ``sb3-wp train``, ``sb3-wp enjoy`` and ``sb3-wp plot``.

rl_zoo3 has no algorithm plugin mechanism, so :func:`register` writes :class:`~sb3_wp.WeightPerturbation`
into its tables under the name ``wp`` (``ALGOS``, ``HYPERPARAMS_SAMPLER``, ``HYPERPARAMS_CONVERTER``) and
then hands over to rl_zoo3's own ``train()`` and ``enjoy()``: every rl_zoo3 flag keeps working. Only some
defaults differ from rl_zoo3's: ``--algo wp``; ``-conf`` the packaged ``zoo_configs/<algo>.yml`` when
it has an entry for the env (always for ``wp``), otherwise rl_zoo3's own file; ``--gym-packages sb3_wp``;
and for ``enjoy`` the log folder ``-f logs`` that ``train`` writes to.

Zoo configs are evaluated as Python (rl_zoo3 evaluates ``policy_kwargs`` strings and ``-params`` values;
here ``noise_kwargs`` and ``evaluator_kwargs`` strings too) and saved models are pickles: use only files you trust.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import inspect
import operator
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import optuna
import rl_zoo3.exp_manager
import rl_zoo3.train
import yaml
from huggingface_sb3 import EnvironmentName
from rl_zoo3 import ALGOS
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from sb3_contrib import ARS
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.cli import ArgumentParser
from sb3_wp.distributions import NOISE_REGISTRY
from sb3_wp.envs import make_batch_vec_env
from sb3_wp.shaping import BASELINES, FITNESS_SHAPINGS

ALGO = "wp"
CONFIG_DIR = Path(__file__).with_name("zoo_configs")
DEFAULT_LOG_FOLDER = "logs"

#: The entry rl_zoo3 trains on an env that has none of its own.
DEFAULT_ENTRY = "default"

#: WeightPerturbation's arguments that shape its update, the defaults an env without an entry trains with.
UPDATE_ARGUMENTS = (
    "learning_rate",
    "noise",
    "noise_kwargs",
    "n_perturbations",
    "baseline",
    "antithetic",
    "fitness_shaping",
    "n_top",
    "normalize_observations",
    "n_eval_episodes",
)

#: Errors that mean the configuration (YAML, ``-params``, flags) is wrong, not the code.
CONFIG_ERRORS = (
    ValueError,
    TypeError,
    KeyError,
    AssertionError,
    SyntaxError,
    NameError,
    AttributeError,
    ImportError,
    OSError,
    yaml.YAMLError,
)

#: Keys rl_zoo3 passes to every algorithm itself, so a config may not set them.
_ZOO_SUPPLIED_KWARGS = {"self", "env", "tensorboard_log", "seed", "verbose", "device"}


class ConfigError(Exception):
    """A bad command line or configuration, reported as one line without a traceback."""


def convert_wp_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn Optuna's sampled values into ``WeightPerturbation`` keyword arguments.

    :param sampled_params: ``learning_rate``, ``noise``, ``sigma`` and ``n_perturbations_pow``, and
        optionally ``fitness_shaping``, ``antithetic``, ``top_fraction`` (the share of antithetic pairs
        kept, 1 = all) and ``baseline`` (``"none"`` when not sampled)
    :return: constructor keyword arguments
    """
    hyperparams = dict(sampled_params)
    hyperparams["n_perturbations"] = 2 ** hyperparams.pop("n_perturbations_pow")
    # The shell reads ``sigma`` as the matched Gaussian's, radius = E|z| (paper Fig. 3), so one scale
    # compares all distributions at the same sampling size.
    hyperparams["noise_kwargs"] = {"sigma": hyperparams.pop("sigma")}
    top_fraction = hyperparams.pop("top_fraction", 1.0)
    if hyperparams.get("antithetic", False):
        kept = max(1, round(top_fraction * hyperparams["n_perturbations"]))
        # The entry may set n_top; a trial that keeps every pair must say so.
        hyperparams["n_top"] = kept if kept < hyperparams["n_perturbations"] else None
    elif "antithetic" in hyperparams:
        hyperparams["n_top"] = None
    if "baseline" not in hyperparams:
        # Not sampled because it cannot change the update (see sample_wp_params)
        hyperparams["baseline"] = "none"
    return hyperparams


def sample_wp_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    Optuna sampler for weight perturbation, in rl_zoo3's sampler signature.

    The update's knobs are sampled; what belongs to the task (policy, ``normalize_observations``,
    ``n_envs``) stays the config's. The baseline is sampled only where it changes the update: antithetic
    pairs cancel it, and centred ranks ignore it, so those trials use ``baseline="none"`` and save the
    evaluation of the unperturbed weights.

    :param trial: the Optuna trial
    :param n_actions: size of the action space (unused: WP perturbs parameters, not actions)
    :param n_envs: number of envs (unused)
    :param additional_args: rl_zoo3's extra arguments (unused)
    :return: constructor keyword arguments
    """
    params = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 10.0, log=True),
        "noise": trial.suggest_categorical("noise", sorted(NOISE_REGISTRY)),
        "sigma": trial.suggest_float("sigma", 1e-3, 1.0, log=True),
        "n_perturbations_pow": trial.suggest_int("n_perturbations_pow", 0, 5),
        "fitness_shaping": trial.suggest_categorical("fitness_shaping", list(FITNESS_SHAPINGS)),
        "antithetic": trial.suggest_categorical("antithetic", [False, True]),
    }
    if params["antithetic"]:
        params["top_fraction"] = trial.suggest_categorical("top_fraction", [0.25, 0.5, 1.0])
    if not params["antithetic"] and params["fitness_shaping"] != "centered_ranks":
        params["baseline"] = trial.suggest_categorical("baseline", list(BASELINES))
    return convert_wp_params(params)


class ZooExperimentManager(ExperimentManager):
    """
    rl_zoo3's experiment manager, with four changes: ``noise_kwargs`` and ``evaluator_kwargs`` may be
    Python strings in YAML, like ``policy_kwargs``; keys the algorithm does not take are rejected by name;
    the evaluation env gets the config's ``env_kwargs`` unless ``--eval-env-kwargs`` says otherwise; and a
    config may say ``vec_env: batch`` (with ``n_threads``, default chosen by the batch env; ``rollout`` is an older
    name of it) to train on :func:`~sb3_wp.envs.make_batch_vec_env`'s env, all sub-envs stepped as one MuJoCo
    batch, instead of rl_zoo3's ``DummyVecEnv`` (evaluation envs stay rl_zoo3's).
    Any error while reading the config and building the envs, callbacks and model is a :class:`ConfigError`.
    """

    batch_vec_env: bool = False
    n_threads: int | None = None

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        config = Path(self.config)
        if self.algo == ALGO and config.suffix in (".yml", ".yaml"):
            entries = config_entries(config)
            if self.env_name.gym_id not in entries and DEFAULT_ENTRY in entries:
                print(
                    f"no {config.name} entry for {self.env_name.gym_id}: training its {DEFAULT_ENTRY!r} entry, "
                    f"WeightPerturbation's defaults ({describe_defaults(entries[DEFAULT_ENTRY])})"
                )
        return super().read_hyperparameters()

    def setup_experiment(self) -> tuple[Any, dict[str, Any]] | None:
        try:
            return super().setup_experiment()
        except CONFIG_ERRORS as error:
            raise ConfigError(f"{self.algo} on {self.env_name.gym_id} ({self.config}): {_describe(error)}") from error

    def _preprocess_hyperparams(
        self, hyperparams: dict[str, Any]
    ) -> tuple[dict[str, Any], Callable | None, list[BaseCallback], Callable | None]:
        vec_env = hyperparams.pop("vec_env", "dummy")
        if vec_env not in ("dummy", "batch", "rollout"):
            raise ValueError(f"vec_env must be 'dummy' or 'batch' ('rollout' is an older name of it), got {vec_env!r}")
        self.batch_vec_env = vec_env != "dummy"
        self.n_threads = hyperparams.pop("n_threads", None)
        hyperparams, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(hyperparams)
        if self.batch_vec_env and env_wrapper is not None:
            raise ValueError(f"vec_env: {vec_env} steps the registered env itself: it takes no env_wrapper")
        if self._eval_env_kwargs_args is None:
            # rl_zoo3 chose the evaluation env's kwargs before reading the config's env_kwargs; without
            # this, an env configured in YAML (e.g. the bowl's n_params) is evaluated with its defaults.
            self.eval_env_kwargs = self.env_kwargs
        for key in ("noise_kwargs", "evaluator_kwargs"):
            if isinstance(hyperparams.get(key), str):
                hyperparams[key] = _evaluate(hyperparams[key])
        _check_keys(ALGOS[self.algo], hyperparams)
        return hyperparams, env_wrapper, callbacks, vec_env_wrapper

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> VecEnv:
        if eval_env or not self.batch_vec_env:
            return super().create_envs(n_envs, eval_env, no_log)
        gym_id, n_threads = self.env_name.gym_id, self.n_threads

        def make_batch(
            env_id: Any,
            n_envs: int,
            seed: int | None,
            env_kwargs: dict[str, Any] | None,
            monitor_dir: str | None,
            **_: Any,
        ) -> VecEnv:
            return make_batch_vec_env(
                gym_id,
                n_envs,
                seed,
                monitor_dir=monitor_dir,
                env_kwargs=env_kwargs,
                monitor_kwargs=self.monitor_kwargs,
                n_threads=n_threads,
            )

        # rl_zoo3 builds the training env with make_vec_env, then adds its VecEnv wrappers: replace the first step.
        with _replaced(rl_zoo3.exp_manager, "make_vec_env", make_batch):
            return super().create_envs(n_envs, eval_env, no_log)


def describe_defaults(entry: dict[str, Any]) -> str:
    """
    :param entry: the config's ``default`` entry
    :return: its keys, then :data:`UPDATE_ARGUMENTS` it leaves at WeightPerturbation's defaults, as ``name value``
        (the noise with its own distribution's defaults)
    """
    defaults = _defaults(WeightPerturbation)
    values = {**entry, **{name: defaults[name] for name in UPDATE_ARGUMENTS if name not in entry}}
    if values["noise_kwargs"] is None and values["noise"] in NOISE_REGISTRY:
        values["noise_kwargs"] = _defaults(NOISE_REGISTRY[values["noise"]])
    return ", ".join(
        f"{name} {value:g}" if isinstance(value, float) else f"{name} {value}" for name, value in values.items()
    )


def _defaults(cls: type) -> dict[str, Any]:
    parameters = inspect.signature(cls.__init__).parameters.values()
    return {
        parameter.name: parameter.default
        for parameter in parameters
        if parameter.default is not inspect.Parameter.empty
    }


def _check_keys(algorithm: type, hyperparams: dict[str, Any]) -> None:
    parameters = inspect.signature(algorithm.__init__).parameters
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters.values()):
        return
    accepted = set(parameters) - _ZOO_SUPPLIED_KWARGS
    unknown = sorted(set(hyperparams) - accepted)
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown} for {algorithm.__name__}; accepted: {sorted(accepted)}")


def wp_hyperparams_from_ars(ars_hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    Weight perturbation's update knobs that make its update the one ARS (V2-t, sb3-contrib) takes with these
    hyperparameters, so that a comparison can tell the algorithm from its tuning.

    ARS moves by ``α / (b σ_R) Σ (R(w + νδ) - R(w - νδ)) δ`` over its ``b = n_top`` best pairs, ``δ`` standard
    normal, ``ν = delta_std``, ``σ_R`` the sample standard deviation (``ddof=1``) of those ``2b`` returns.
    Weight perturbation with antithetic pairs ``z = σδ``, ``σ = ν``, ``"std"`` shaping (``ddof=0``) and the
    same top ``b`` moves by ``η / (2b σ_R') Σ (R+ - R-) z``; the two agree for
    ``η = (2α / ν) sqrt((2b - 1) / (2b))``. ARS's ``alive_bonus_offset`` (added to the reward of every step
    of a candidate's episode) becomes the same offset on the training env's rewards, after its ``Monitor``,
    so episode statistics and evaluations stay in the env's own rewards. Observation normalisation, the
    policy and the env count are the weight-perturbation entry's own; ARS's ``normalize`` is not read.

    :param ars_hyperparams: an rl_zoo3 ARS entry (``learning_rate``, ``delta_std``, ``n_delta``, ``n_top``,
        ``alive_bonus_offset``, ``zero_policy``; sb3-contrib's defaults where absent; constants only, no schedules)
    :return: ``learning_rate``, ``noise``, ``noise_kwargs``, ``n_perturbations``, ``antithetic``, ``n_top``,
        ``fitness_shaping`` and ``baseline`` for :class:`~sb3_wp.WeightPerturbation`, and where the offset is not
        zero an ``env_wrapper`` and ``vec_env: dummy``
    :raises ConfigError: on a schedule, a missing key, or ``zero_policy: false`` (weight perturbation's
        policies start from their ``initial_weight``)
    """
    # A key the entry leaves out takes sb3-contrib's default, as it does when rl_zoo3 builds ARS.
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(ARS.__init__).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }
    ars_hyperparams = {**defaults, **ars_hyperparams}
    values = {}
    for key in ("learning_rate", "delta_std"):
        value = ars_hyperparams[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"ARS entry: {key} must be a positive number, got {value!r}")
        values[key] = value
    n_delta = ars_hyperparams["n_delta"]
    if isinstance(n_delta, bool) or not isinstance(n_delta, int) or n_delta < 1:
        raise ConfigError(f"ARS entry: n_delta must be a positive integer, got {n_delta!r}")
    n_top = n_delta if ars_hyperparams["n_top"] is None else ars_hyperparams["n_top"]
    if isinstance(n_top, bool) or not isinstance(n_top, int) or not 1 <= n_top <= n_delta:
        raise ConfigError(f"ARS entry: n_top must be an integer in [1, n_delta={n_delta}], got {n_top!r}")
    if not ars_hyperparams["zero_policy"]:
        raise ConfigError("ARS entry: zero_policy=False has no counterpart in weight perturbation (only True maps)")
    offset = ars_hyperparams["alive_bonus_offset"]
    if isinstance(offset, bool) or not isinstance(offset, (int, float)):
        raise ConfigError(f"ARS entry: alive_bonus_offset must be a number, got {offset!r}")
    pairs = 2 * n_top
    hyperparams = {
        "learning_rate": 2 * values["learning_rate"] / values["delta_std"] * float(np.sqrt((pairs - 1) / pairs)),
        "noise": "gaussian",
        "noise_kwargs": {"sigma": float(values["delta_std"])},
        "n_perturbations": n_delta,
        "antithetic": True,
        "n_top": n_top if n_top < n_delta else None,
        "fitness_shaping": "std",
        "baseline": "none",
    }
    if offset:
        # A wrapper class and its arguments, as rl_zoo3 reads env_wrapper; SB3's make_vec_env puts it outside the
        # Monitor.
        hyperparams["env_wrapper"] = [
            {"gymnasium.wrappers.TransformReward": {"func": functools.partial(operator.add, float(offset))}}
        ]
        # A wrapper around each sub-env needs sub-envs of their own: DummyVecEnv (the batch env's trajectories are the
        # same, so the entry's vec_env: batch changes nothing but the speed).
        hyperparams["vec_env"] = "dummy"
    return hyperparams


def register() -> None:
    """
    Make ``wp`` known to rl_zoo3's training, tuning and enjoy code, and have ``rl_zoo3.train.train()``
    build its experiments with :class:`ZooExperimentManager` (idempotent).
    """
    ALGOS[ALGO] = WeightPerturbation
    HYPERPARAMS_SAMPLER[ALGO] = sample_wp_params
    HYPERPARAMS_CONVERTER[ALGO] = convert_wp_params
    rl_zoo3.train.ExperimentManager = ZooExperimentManager


def zoo_config(algo: str, env_id: str | None) -> Path:
    """
    The config ``sb3-wp train`` reads when no ``-conf`` is given.

    :param algo: rl_zoo3 algorithm name
    :param env_id: environment id
    :return: the packaged ``zoo_configs/<algo>.yml`` if it has an entry for the env (always for ``wp``),
        otherwise rl_zoo3's own file for the algorithm
    """
    packaged = CONFIG_DIR / f"{algo}.yml"
    own = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    if packaged.is_file() and (algo == ALGO or not own.is_file() or env_id in config_entries(packaged)):
        return packaged
    return own


def config_entries(path: Path) -> dict[str, Any]:
    """
    :param path: a zoo config file (YAML)
    :return: its entries, env id -> hyperparameters
    """
    try:
        return yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as error:
        raise ConfigError(f"cannot read {path}: {_describe(error)}") from error


def packaged_entry(algo: str, env_id: str) -> dict[str, Any]:
    """
    One entry of the packaged zoo configs, with the values rl_zoo3 trains with: every ``*_kwargs`` string
    evaluated as rl_zoo3 evaluates ``policy_kwargs``, and ``n_timesteps`` an integer, as rl_zoo3 reads it.

    :param algo: rl_zoo3 algorithm name (the packaged ``zoo_configs/<algo>.yml``)
    :param env_id: environment id
    :return: the entry's keys in the file's order
    """
    path = CONFIG_DIR / f"{algo}.yml"
    entries = config_entries(path) if path.is_file() else {}
    if env_id not in entries:
        raise ConfigError(f"the packaged {algo}.yml has no entry for {env_id!r}; entries: {sorted(entries)}")
    entry = dict(entries[env_id])
    for key, value in entry.items():
        if key.endswith("_kwargs") and isinstance(value, str):
            entry[key] = _evaluate(value)
    if "n_timesteps" in entry:
        entry["n_timesteps"] = int(entry["n_timesteps"])
    return entry


def _evaluate(text: str) -> Any:
    # As rl_zoo3 evaluates policy_kwargs: with its module's names (np, th, nn) in scope.
    return eval(text, dict(vars(rl_zoo3.exp_manager)))


def _describe(error: BaseException) -> str:
    message = " ".join(str(error).split())
    if isinstance(error, ValueError | ConfigError) and message:
        return message
    return f"{type(error).__name__}: {message}" if message else type(error).__name__


def _known_args(argv: list[str]) -> argparse.Namespace:
    """The few flags the defaults depend on, read the way rl_zoo3's parsers read them."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default=None)
    parser.add_argument("--env", default=None)
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-f", "--log-folder", "--folder", default=None)
    parser.add_argument("--gym-packages", nargs="+", default=None)
    return parser.parse_known_args(argv)[0]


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
def _replaced(module: Any, name: str, value: Any) -> Iterator[None]:
    saved = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, saved)


@contextmanager
def _argv(prog: str, argv: list[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = saved


def _report(prog: str, error: BaseException) -> int:
    print(f"{prog}: error: {_describe(error)}", file=sys.stderr)
    return 2


def train(argv: list[str]) -> int:
    """
    ``sb3-wp train [rl_zoo3 train flags]``: rl_zoo3's ``train`` with ``wp`` registered.

    :param argv: rl_zoo3 train arguments
    :return: exit code
    """
    prog = "sb3-wp train"
    register()
    if "-h" in argv or "--help" in argv:
        with _argv(prog, argv):
            return _exit_code(rl_zoo3.train.train)
    known = _known_args(argv)
    try:
        argv = _with_defaults(argv, known, log_folder=False)
        _check_algo_and_env(known)
        if known.conf_file is None:
            argv += ["-conf", str(zoo_config(known.algo, known.env))]
        with _argv(prog, argv):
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


def _exit_code(entry: Callable[[], None]) -> int:
    try:
        entry()
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else 1
    return 0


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


def learning_curves(
    log_folder: str | Path, env_id: str, algos: list[str] | None, y_axis: str, x_axis: str, window: int
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """
    Read the learning curves of every ``sb3-wp train`` run of an env under a log folder.

    :param log_folder: the folder given to ``train -f``
    :param env_id: environment id
    :param algos: algorithms to include (None: every algorithm folder)
    :param y_axis: ``"train"`` (monitor files, rolling mean over ``window`` episodes) or ``"eval"``
        (``evaluations.npz``, mean over evaluation episodes)
    :param x_axis: ``"steps"`` or ``"time"`` (hours since the run's start; training curves only)
    :param window: rolling window of training episodes
    :return: ``"algo/run"`` -> (x, y)
    """
    if y_axis == "eval" and x_axis == "time":
        raise ConfigError("evaluations.npz holds no times: use -x steps with -y eval")
    root = Path(log_folder)
    env_name = EnvironmentName(env_id)
    if algos:
        algo_dirs = [root / algo for algo in algos]
    else:
        algo_dirs = sorted(path for path in root.iterdir() if path.is_dir()) if root.is_dir() else []
    curves, too_short = {}, {}
    for algo_dir in algo_dirs:
        for run in sorted(path for path in algo_dir.glob(f"{env_name}_*") if path.is_dir()):
            name = f"{algo_dir.name}/{run.name}"
            curve = _eval_curve(run) if y_axis == "eval" else _train_episodes(run, x_axis)
            if curve is None:
                continue
            if y_axis == "train":
                if len(curve[0]) < window:
                    too_short[name] = len(curve[0])
                    continue
                curve = _rolling_mean(*curve, window)
            curves[name] = curve
    if not curves:
        raise ConfigError(
            f"no {y_axis} curves for {env_id} under {root} (algorithms: {algos or 'all'})"
            + _window_hint(too_short, window)
        )
    return curves


def _window_hint(too_short: dict[str, int], window: int) -> str:
    """What to do where the runs there are have fewer training episodes than the rolling window."""
    if not too_short:
        return ""
    counts = ", ".join(f"{name} has {count}" for name, count in too_short.items())
    most = max(too_short.values())
    advice = f"use -w {most} or less" if most > 0 else "no training episode has ended yet"
    return f": fewer training episodes than the window of {window} (-w): {counts}; {advice}"


def _eval_curve(run: Path) -> tuple[np.ndarray, np.ndarray] | None:
    if not (run / "evaluations.npz").is_file():
        return None
    data = np.load(run / "evaluations.npz")
    return data["timesteps"], data["results"].mean(axis=1)


def _train_episodes(run: Path, x_axis: str) -> tuple[np.ndarray, np.ndarray] | None:
    """:return: every training episode's end (env steps or hours) and return, None without monitor files"""
    # Imported here: SB3's monitor reader needs pandas, which training does not.
    from stable_baselines3.common.monitor import LoadMonitorResultsError, load_results
    from stable_baselines3.common.results_plotter import X_TIMESTEPS, X_WALLTIME, ts2xy

    try:
        frame = load_results(str(run))
    except LoadMonitorResultsError:
        return None
    return ts2xy(frame, X_TIMESTEPS if x_axis == "steps" else X_WALLTIME)


def _rolling_mean(x: np.ndarray, y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    from stable_baselines3.common.results_plotter import window_func

    return window_func(x, y, window, np.mean)
