"""The zoo configs: which file ``sb3-wp train`` reads, the entries in it, and WeightPerturbation's defaults."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import rl_zoo3.exp_manager
import yaml

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.distributions import NOISE_REGISTRY
from sb3_wp.zoo.errors import ConfigError, describe

ALGO = "wp"
# The packaged configs live beside this package, in sb3_wp/zoo_configs.
CONFIG_DIR = Path(__file__).parent.with_name("zoo_configs")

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
        raise ConfigError(f"cannot read {path}: {describe(error)}") from error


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
            entry[key] = evaluate_string(value)
    if "n_timesteps" in entry:
        entry["n_timesteps"] = int(entry["n_timesteps"])
    return entry


def with_update_defaults(entry: dict[str, Any]) -> dict[str, Any]:
    """
    :param entry: a WP entry
    :return: its keys, then :data:`UPDATE_ARGUMENTS` it leaves out, at WeightPerturbation's defaults
    """
    defaults = _defaults(WeightPerturbation)
    return {**entry, **{name: defaults[name] for name in UPDATE_ARGUMENTS if name not in entry}}


def describe_defaults(entry: dict[str, Any]) -> str:
    """
    :param entry: the config's ``default`` entry
    :return: its keys, then :data:`UPDATE_ARGUMENTS` it leaves at WeightPerturbation's defaults, as ``name value``
        (the noise with its own distribution's defaults)
    """
    values = with_update_defaults(entry)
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


def evaluate_string(text: str) -> Any:
    """
    :param text: a ``*_kwargs`` string of a zoo config
    :return: its value, evaluated as rl_zoo3 evaluates ``policy_kwargs``: with its module's names (``np``, ``th``,
        ``nn``) in scope
    """
    return eval(text, dict(vars(rl_zoo3.exp_manager)))
