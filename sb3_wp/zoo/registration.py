"""Registration of weight perturbation in rl_zoo3's tables under the name ``wp``."""

from __future__ import annotations

import rl_zoo3.train
from rl_zoo3 import ALGOS
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.zoo.configs import ALGO
from sb3_wp.zoo.manager import ZooExperimentManager
from sb3_wp.zoo.sampler import convert_wp_params, sample_wp_params


def register() -> None:
    """
    Make ``wp`` known to rl_zoo3's training, tuning and enjoy code, and have ``rl_zoo3.train.train()``
    build its experiments with :class:`ZooExperimentManager` (idempotent).
    """
    ALGOS[ALGO] = WeightPerturbation
    HYPERPARAMS_SAMPLER[ALGO] = sample_wp_params
    HYPERPARAMS_CONVERTER[ALGO] = convert_wp_params
    rl_zoo3.train.ExperimentManager = ZooExperimentManager
