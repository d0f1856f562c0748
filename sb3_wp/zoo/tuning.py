"""How ``-optimize`` spends weight perturbation's trials: their seeds, and their budget from ARS's learning curve."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from huggingface_sb3 import EnvironmentName

from sb3_wp.cli import source_checkout
from sb3_wp.zoo.errors import ConfigError

#: Seeds each trial trains, its value the mean of their final evaluations.
DEFAULT_TRIAL_SEEDS = 2

#: The share of its final gain ARS's mean curve must have made for a trial budget to count as past its start.
ARS_GAIN_SHARE = 0.5

#: Where a source checkout keeps ``sb3-wp compare``'s results (``compare_<env>.json``), ARS's runs among them.
COMPARE_RESULTS = Path("docs") / "figures"


def trial_seeds(base_seed: int, trial_number: int, n_seeds: int) -> list[int]:
    """
    :param base_seed: the study's ``--seed``
    :param trial_number: the Optuna trial's number
    :param n_seeds: seeds per trial
    :return: the trial's seeds, distinct within and across the trials of a study and the same on every rerun
    """
    start = base_seed + n_seeds * trial_number
    return list(range(start, start + n_seeds))


def steps_to_leave_start(steps: np.ndarray, returns: np.ndarray, gain_share: float = ARS_GAIN_SHARE) -> int | None:
    """
    The env steps a run needs before its learning curve has left its start: the first evaluation at which the
    mean over seeds has gained ``gain_share`` of what it gains by the last evaluation.

    :param steps: (n_seeds, n_evaluations) env steps of each evaluation; each evaluation's step is its latest
        seed's, so the budget is rounded up to where every seed has been evaluated
    :param returns: (n_seeds, n_evaluations) mean evaluation returns
    :param gain_share: share of the final gain, in (0, 1]
    :return: that evaluation's env steps, None where the mean curve ends no higher than it starts
    """
    steps, returns = np.asarray(steps), np.asarray(returns, dtype=float)
    if steps.ndim != 2 or steps.shape != returns.shape or steps.shape[1] < 2:
        raise ValueError(
            f"steps and returns must both be (n_seeds, n_evaluations >= 2), got {steps.shape} and {returns.shape}"
        )
    if not 0 < gain_share <= 1:
        raise ValueError(f"gain_share must be in (0, 1], got {gain_share}")
    mean = returns.mean(axis=0)
    gain = mean[-1] - mean[0]
    if not gain > 0:
        return None
    first = int(np.argmax(mean - mean[0] >= gain_share * gain))
    return int(steps[:, first].max())


def ars_curves(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """
    :param path: an ``sb3-wp compare`` result (JSON) with ``ars`` runs
    :return: their evaluation steps and returns, (n_seeds, n_evaluations) each
    """
    runs = [run for run in json.loads(Path(path).read_text())["runs"] if run["variant"] == "ars"]
    if not runs:
        raise ConfigError(f"{path} holds no ars runs")
    if len({len(run["steps"]) for run in runs}) > 1:
        raise ConfigError(f"{path}: the ars runs were evaluated at different numbers of points")
    return np.array([run["steps"] for run in runs]), np.array([run["returns"] for run in runs])


def ars_trial_budget(env_id: str, results: str | Path | None = None) -> int | None:
    """
    A trial budget in env steps at which ARS's own learning curve on the task has left its start
    (:func:`steps_to_leave_start` of its runs in ``sb3-wp compare``'s result for the env).

    :param env_id: environment id
    :param results: folder of ``compare_<env>.json`` files (None: the source checkout's :data:`COMPARE_RESULTS`)
    :return: the budget, None where there are no ARS runs for the env (outside a source checkout, none) or ARS's
        curve there never rises
    """
    if results is None:
        checkout = source_checkout()
        if checkout is None:
            return None
        results = checkout / COMPARE_RESULTS
    path = Path(results) / f"compare_{EnvironmentName(env_id)}.json"
    if not path.is_file():
        return None
    try:
        steps, returns = ars_curves(path)
    except ConfigError:
        return None
    return steps_to_leave_start(steps, returns)
