"""Learning curves of ``sb3-wp train`` runs, read from their monitor files or ``evaluations.npz``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from huggingface_sb3 import EnvironmentName

from sb3_wp.zoo.errors import ConfigError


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
