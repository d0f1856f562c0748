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
class Panel:
    """
    One set of axes of a figure.

    :param curves: what it shows
    :param ylabel: y-axis label
    :param yscale: ``"linear"``, ``"log"``, ``"symlog"``, or None to choose from the values: ``"log"`` when
        all are positive and span more than a decade, ``"symlog"`` (linear within the smallest magnitude
        shown) when they also reach zero or below, ``"linear"`` otherwise
    """

    curves: Sequence[Curve]
    ylabel: str
    yscale: str | None = "linear"

    def _values(self, with_bands: bool) -> np.ndarray:
        parts = [np.asarray(curve.y, dtype=np.float64) for curve in self.curves]
        if with_bands:
            banded = [curve for curve in self.curves if curve.stderr is not None]
            parts += [curve.y + sign * curve.stderr for curve in banded for sign in (-1, 1)]
        values = np.concatenate(parts)
        return values[np.isfinite(values)]

    def scale(self) -> tuple[str, dict[str, float]]:
        """The y axis' scale and its matplotlib keyword arguments."""
        if self.yscale is not None:
            return self.yscale, {}
        values = self._values(with_bands=True)
        magnitudes = np.abs(self._values(with_bands=False))
        magnitudes = magnitudes[magnitudes > 0]
        if len(magnitudes) == 0 or np.abs(values).max() <= 10 * magnitudes.min():
            return "linear", {}
        if values.min() > 0:
            return "log", {}
        return "symlog", {"linthresh": float(magnitudes.min())}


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
    figure, axes_list = plt.subplots(len(panels), 1, figsize=(6, 1 + 3 * len(panels)), sharex=True, squeeze=False)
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
        scale, scale_kwargs = panel.scale()
        axes.set_yscale(scale, **scale_kwargs)
        axes.set_ylabel(panel.ylabel)
        axes.grid(alpha=0.3)
        axes.legend(fontsize="small")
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
