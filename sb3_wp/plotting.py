"""Reading scalars back from TensorBoard event files and plotting learning curves with matplotlib."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure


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


@dataclass(frozen=True)
class Curve:
    """
    One curve of a panel.

    :param label: legend entry
    :param x: abscissae
    :param y: values
    :param stderr: if given, a ±1 standard-error band around ``y``
    :param linestyle: matplotlib line style (e.g. ``"--"`` for a theory curve)
    """

    label: str
    x: np.ndarray
    y: np.ndarray
    stderr: np.ndarray | None = None
    linestyle: str = "-"


@dataclass(frozen=True)
class Shading:
    """
    Stretches of the x axis shaded across a panel, with one legend entry.

    :param label: legend entry
    :param intervals: ``(start, end)`` of every stretch
    """

    label: str
    intervals: Sequence[tuple[float, float]]


@dataclass(frozen=True)
class Panel:
    """
    One set of axes of a figure.

    :param curves: what it shows
    :param ylabel: y-axis label
    :param yscale: ``"linear"`` or ``"log"``
    :param ylim: the y axis' ``(bottom, top)``, None to fit the curves; whatever lies beyond is cut at the edge
    :param shading: stretches of the x axis to shade, or None
    """

    curves: Sequence[Curve]
    ylabel: str
    yscale: str = "linear"
    ylim: tuple[float, float] | None = None
    shading: Shading | None = None


def plot_panels(panels: Sequence[Panel], path: str | Path, xlabel: str, title: str) -> Figure:
    """
    Plot panels stacked over a shared x axis into a PNG.

    :param panels: the panels, top to bottom
    :param path: output file
    :param xlabel: x-axis label (of the bottom panel)
    :param title: figure title
    :return: the figure written (closed: inspect it, do not draw on it)
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axes_list = plt.subplots(len(panels), 1, figsize=(9, 1 + 3 * len(panels)), sharex=True, squeeze=False)
    for axes, panel in zip(axes_list[:, 0], panels, strict=True):
        for curve in panel.curves:
            (line,) = axes.plot(curve.x, curve.y, curve.linestyle, label=curve.label)
            if curve.stderr is not None:
                axes.fill_between(
                    curve.x,
                    curve.y - curve.stderr,
                    curve.y + curve.stderr,
                    color=line.get_color(),
                    alpha=0.2,
                    label=f"{curve.label} ± 1 s.e.",
                )
        if panel.shading is not None:
            for index, (start, end) in enumerate(panel.shading.intervals):
                axes.axvspan(start, end, color="0.85", zorder=0, label=panel.shading.label if index == 0 else None)
        axes.set_yscale(panel.yscale)
        if panel.ylim is not None:
            axes.set_ylim(*panel.ylim)
        axes.set_ylabel(panel.ylabel)
        axes.grid(alpha=0.3)
        # Beside the axes, so that the legend never hides a curve.
        axes.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1))
    axes_list[0, 0].set_title(title)
    axes_list[-1, 0].set_xlabel(xlabel)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return figure


def plot_scalars(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    xlabel: str,
    ylabel: str,
    title: str,
    log_y: bool = False,
) -> Path:
    """
    Plot named ``(x, y)`` curves on one set of axes into a PNG.

    :param curves: label -> (x, y)
    :param path: output file
    :param xlabel: x-axis label
    :param ylabel: y-axis label
    :param title: figure title
    :param log_y: logarithmic y axis
    :return: the path written
    """
    panel = Panel([Curve(label, x, y) for label, (x, y) in curves.items()], ylabel, "log" if log_y else "linear")
    plot_panels([panel], path, xlabel, title)
    return Path(path)
