"""Reading scalars back from TensorBoard event files and plotting learning curves with matplotlib."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def read_scalars(run_dir: str | Path, tag: str) -> tuple[np.ndarray, np.ndarray]:
    """
    Read one scalar series from the TensorBoard event files of a run.

    :param run_dir: folder holding the ``events.out.tfevents.*`` files (e.g. ``model.logger.dir``)
    :param tag: scalar tag, e.g. ``"rollout/ep_rew_mean"``
    :return: steps and values, as arrays
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    accumulator = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    accumulator.Reload()
    if tag not in accumulator.Tags()["scalars"]:
        raise ValueError(f"tag {tag!r} not in {run_dir}; available: {sorted(accumulator.Tags()['scalars'])}")
    events = accumulator.Scalars(tag)
    return np.array([event.step for event in events]), np.array([event.value for event in events])


def plot_scalars(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    xlabel: str,
    ylabel: str,
    title: str,
    log_y: bool = False,
) -> Path:
    """
    Plot named ``(x, y)`` curves into a PNG.

    :param curves: label -> (x, y)
    :param path: output file
    :param xlabel: x-axis label
    :param ylabel: y-axis label
    :param title: figure title
    :param log_y: logarithmic y axis
    :return: the path written
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(figsize=(6, 4))
    for label, (x, y) in curves.items():
        axes.plot(x, y, label=label)
    axes.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if log_y:
        axes.set_yscale("log")
    axes.grid(alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
