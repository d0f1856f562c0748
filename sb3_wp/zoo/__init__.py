"""rl_zoo3 integration: ``sb3-wp train``, ``sb3-wp enjoy`` and ``sb3-wp plot``.

rl_zoo3 has no algorithm plugin mechanism, so :func:`register` writes :class:`~sb3_wp.WeightPerturbation`
into its tables under the name ``wp`` (``ALGOS``, ``HYPERPARAMS_SAMPLER``, ``HYPERPARAMS_CONVERTER``) and
then hands over to rl_zoo3's own ``train()`` and ``enjoy()``: every rl_zoo3 flag keeps working. Only some
defaults differ from rl_zoo3's: ``--algo wp``; ``-conf`` the packaged ``zoo_configs/<algo>.yml`` when
it has an entry for the env (always for ``wp``), otherwise rl_zoo3's own file; ``--gym-packages sb3_wp``;
for ``enjoy`` the log folder ``-f logs`` that ``train`` writes to; and ``-optimize`` on ``wp`` starts from the env's
ARS point, trains ``--n-trial-seeds`` seeds (default 2) per trial and, without ``-n``, the budget at which ARS's
own curve has left its start (:class:`ZooExperimentManager`).

Zoo configs are evaluated as Python (rl_zoo3 evaluates ``policy_kwargs`` strings and ``-params`` values;
here ``noise_kwargs`` and ``evaluator_kwargs`` strings too) and saved models are pickles: use only files you trust.
"""

from sb3_wp.zoo.ars import RewardOffset, wp_hyperparams_from_ars
from sb3_wp.zoo.commands import DEFAULT_LOG_FOLDER, enjoy, plot, train
from sb3_wp.zoo.configs import (
    ALGO,
    CONFIG_DIR,
    DEFAULT_ENTRY,
    UPDATE_ARGUMENTS,
    config_entries,
    describe_defaults,
    packaged_entry,
    with_update_defaults,
    zoo_config,
)
from sb3_wp.zoo.curves import learning_curves
from sb3_wp.zoo.errors import CONFIG_ERRORS, ConfigError
from sb3_wp.zoo.manager import ZooExperimentManager, entry_update_episodes
from sb3_wp.zoo.registration import register
from sb3_wp.zoo.sampler import ars_trial_params, convert_wp_params, sample_wp_params
from sb3_wp.zoo.tuning import DEFAULT_TRIAL_SEEDS, ars_trial_budget, steps_to_leave_start, trial_seeds

__all__ = [
    "ALGO",
    "CONFIG_DIR",
    "CONFIG_ERRORS",
    "DEFAULT_ENTRY",
    "DEFAULT_LOG_FOLDER",
    "DEFAULT_TRIAL_SEEDS",
    "UPDATE_ARGUMENTS",
    "ConfigError",
    "RewardOffset",
    "ZooExperimentManager",
    "ars_trial_budget",
    "ars_trial_params",
    "config_entries",
    "convert_wp_params",
    "describe_defaults",
    "enjoy",
    "entry_update_episodes",
    "learning_curves",
    "packaged_entry",
    "plot",
    "register",
    "sample_wp_params",
    "steps_to_leave_start",
    "train",
    "trial_seeds",
    "with_update_defaults",
    "wp_hyperparams_from_ars",
    "zoo_config",
]
