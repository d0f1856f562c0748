"""``sb3-wp demo``: WP learns the cart-pole swing-up, with its SNR measured live, TensorBoard logs, a plot and a GIF."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sb3_wp import snr
from sb3_wp.callbacks import SNRCallback
from sb3_wp.experiments.swingup import (
    SWINGUP_CONFIG,
    LearningCurveCallback,
    SwingUpResult,
    record_gif,
    train_swingup,
)
from sb3_wp.plotting import Curve, Panel, Shading, plot_panels, read_scalars

if TYPE_CHECKING:
    from matplotlib.figure import Figure

HANGING_RETURN = -39.48

#: Seed 1 is one of the 5 seeds of 10 in which this configuration balances on v1 within 1 M steps
#: (docs/RESULTS.md, "Cart-pole swing-up without the end stops (v1)"); seed 0 swings up too late to hold it.
DEMO_SEED = 1

#: The version whose end stops end the episode: the learned swing-up must stay on the track by itself.
ENV_ID = "sb3_wp/CartPoleSwingUp-v1"


def learning_curve_figure(run_dir: str | Path, path: str | Path) -> Figure:
    """
    The demo's picture from its TensorBoard run: the return of the current weights, and below it the
    SNR of the updates (measured, with its standard-error band, beside the closed form) against env steps,
    on a linear axis scaled to the theory and to the windows the run resolves; the windows whose band
    reaches zero (:func:`resolved_windows`) are shaded, their band running off the axis where it is wide.

    :param run_dir: the TensorBoard run (``model.logger.dir``)
    :param path: the PNG to write
    :return: the figure written
    """
    steps, returns = read_scalars(run_dir, "train/baseline")
    hanging = Curve("hanging still", steps[[0, -1]], [HANGING_RETURN] * 2, linestyle=":")
    return_panel = Panel([Curve("return of the current weights w", steps, returns), hanging], "episode return")
    snr_steps, measured = read_scalars(run_dir, "snr/measured")
    # A window of one update has no standard error (nothing is logged for it): leave a gap in the band.
    stderr_at = dict(zip(*read_scalars(run_dir, "snr/measured_stderr"), strict=True))
    stderr = np.array([stderr_at.get(step, np.nan) for step in snr_steps])
    theory_steps, theory = read_scalars(run_dir, "snr/theory")
    _, n_params = read_scalars(run_dir, "snr/n_params")
    # Eq. 14 as the noise grows: whatever the number of perturbations averaged, the SNR falls to 1/(N − 1).
    random_walk = snr.random_walk_snr(int(n_params[-1]))
    resolved = resolved_windows(measured, stderr)
    top = 1.5 * max(float(theory.max()), random_walk, *(measured + stderr)[resolved])
    snr_panel = Panel(
        [
            Curve("measured (update as applied)", snr_steps, measured, stderr=stderr),
            Curve("theory: linear, noise-free (upper bound)", theory_steps, theory, linestyle="--"),
            Curve("random walk 1/(N − 1): noise-dominated", snr_steps[[0, -1]], [random_walk] * 2, linestyle=":"),
        ],
        "SNR  E|Δw∥|² / E|Δw⊥|²",
        ylim=(-top / 2, top),
        shading=Shading(
            f"band reaches 0: not resolved ({np.count_nonzero(~resolved)} of {len(resolved)} windows)",
            _stretches(snr_steps, ~resolved),
        ),
    )
    return plot_panels(
        [return_panel, snr_panel], path, xlabel="env steps", title="WP, barycentric policy, cart-pole swing-up"
    )


def resolved_windows(measured: np.ndarray, stderr: np.ndarray) -> np.ndarray:
    """
    :param measured: the SNR estimate of every window
    :param stderr: its standard error (NaN where it has none)
    :return: whether each window resolves the SNR: its ±1 standard-error band lies above zero
    """
    with np.errstate(invalid="ignore"):
        return np.asarray(measured) - np.asarray(stderr) > 0


def _stretches(steps: np.ndarray, selected: np.ndarray) -> list[tuple[float, float]]:
    """The x stretches of the selected points, each reaching halfway to its neighbours, neighbours merged."""
    if len(steps) == 1:
        return [(float(steps[0]) - 0.5, float(steps[0]) + 0.5)] if selected[0] else []
    edges = np.concatenate(
        [[1.5 * steps[0] - 0.5 * steps[1]], (steps[1:] + steps[:-1]) / 2, [1.5 * steps[-1] - 0.5 * steps[-2]]]
    )
    stretches: list[tuple[float, float]] = []
    for index in np.flatnonzero(selected):
        start, end = float(edges[index]), float(edges[index + 1])
        if stretches and stretches[-1][1] == start:
            stretches[-1] = (stretches[-1][0], end)
        else:
            stretches.append((start, end))
    return stretches


def snr_summary(callback: SNRCallback) -> str:
    """
    The last logged SNR window beside its theory, as the demo prints it.

    :param callback: the callback that measured the run
    :return: one line per SNR (update as applied, single perturbation)
    """
    if not callback.history:
        return "SNR of the updates: no update was scored"
    last = callback.history[-1]
    header = f"SNR of the updates (last {int(last['snr/window'])} updates, {callback.source} gradient estimate):"

    def line(kind: str, suffix: str) -> str:
        measured, stderr = last[f"snr/measured{suffix}"], last.get(f"snr/measured{suffix}_stderr", float("nan"))
        return f"  {kind:<20} measured {measured:.4f} ± {stderr:.4f}, theory {last[f'snr/theory{suffix}']:.4f}"

    return "\n".join([header, line("as applied:", ""), line("single perturbation:", "_single")])


def train_demo(
    out: Path,
    timesteps: int,
    seed: int = DEMO_SEED,
    measure_snr: bool = True,
    progress_bar: bool = True,
    n_threads: int | None = None,
) -> tuple[SwingUpResult, SNRCallback | None]:
    """
    The demo's training run: WP on the swing-up with its learning-curve evaluations and, by default, the
    SNR callback, logging to ``out / "tb"``.

    :param out: output folder
    :param timesteps: training budget in env steps
    :param seed: seed of the run
    :param measure_snr: train with :class:`~sb3_wp.callbacks.SNRCallback` (the demo does; off to time it)
    :param progress_bar: show SB3's progress bar
    :param n_threads: C threads stepping the sub-envs (None: the calling thread)
    :return: the training result and the SNR callback (None without it)
    """
    snr_callback = SNRCallback() if measure_snr else None
    callbacks = [LearningCurveCallback(eval_freq=50_000, env_id=ENV_ID)] + ([snr_callback] if snr_callback else [])
    result = train_swingup(
        seed=seed,
        timesteps=timesteps,
        config={**SWINGUP_CONFIG, "n_threads": n_threads},
        callback=callbacks,
        tensorboard_log=str(out / "tb"),
        progress_bar=progress_bar,
        env_id=ENV_ID,
    )
    return result, snr_callback


def main(argv: list[str] | None = None) -> int:
    """
    Train WP with a barycentric policy on ``sb3_wp/CartPoleSwingUp-v1`` from the zero policy (the 17
    sub-envs stepped as one ``mujoco.batch.Batch`` on ``--n-threads`` C threads), measuring the SNR
    of its updates as it goes, then evaluate it, plot its learning curve and SNR and render a GIF of one
    episode.

    :param argv: command-line arguments (``--out``, ``--timesteps``, ``--seed``, ``--n-threads``)
    :return: exit code
    """
    parser = argparse.ArgumentParser(prog="sb3-wp demo", description=main.__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    parser.add_argument(
        "--timesteps", type=int, default=SWINGUP_CONFIG["n_timesteps"], help="training budget in env steps"
    )
    parser.add_argument("--seed", type=int, default=DEMO_SEED, help="seed of the run")
    parser.add_argument(
        "--n-threads", type=int, default=None, help="C threads stepping the sub-envs (default: the calling thread)"
    )
    args = parser.parse_args(argv)
    if args.timesteps < 1:
        parser.error(f"--timesteps must be >= 1, got {args.timesteps}")
    if args.n_threads is not None and args.n_threads < 0:
        parser.error(f"--n-threads must be >= 0, got {args.n_threads}")

    result, snr_callback = train_demo(args.out, args.timesteps, args.seed, n_threads=args.n_threads)
    model = result.model
    run_dir = Path(model.logger.dir)
    model.save(args.out / "model.zip")
    figure_path = args.out / "learning_curve.png"
    learning_curve_figure(run_dir, figure_path)
    print(
        f"final policy: return {result.mean_return:.2f} (hanging still: {HANGING_RETURN}), "
        f"swung up and balanced: {'yes' if result.success_rate > 0 else 'no'}, "
        f"touched an end stop: {'yes' if result.stop_rate > 0 else 'no'}, after {result.timesteps} env steps"
    )
    assert snr_callback is not None
    print(snr_summary(snr_callback))
    print(f"TensorBoard run: {run_dir}  (tensorboard --logdir {args.out / 'tb'})")
    print(f"learning curve:  {figure_path}")
    print(f"model:           {args.out / 'model.zip'}")
    try:
        print(f"animation:       {record_gif(model, args.out / 'swingup.gif', env_id=ENV_ID)}")
    except RuntimeError as error:
        print(f"animation:       skipped, {error}")
    return 0
