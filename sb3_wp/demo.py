"""``sb3-wp demo``: WP learns the cart-pole swing-up, with its SNR measured live, TensorBoard logs, a plot and a GIF."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp import snr
from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.callbacks import SNRCallback
from sb3_wp.envs import make_batch_vec_env
from sb3_wp.plotting import Curve, Panel, Shading, plot_panels, read_scalars
from sb3_wp.zoo import packaged_entry

if TYPE_CHECKING:
    from matplotlib.figure import Figure

HANGING_RETURN = -39.48

#: Seed 1 is one of the 5 seeds of 10 in which this configuration balances on v1 within 1 M steps
#: (docs/RESULTS.md, "Cart-pole swing-up without the end stops (v1)"); seed 0 swings up too late to hold it.
DEMO_SEED = 1

#: The version whose end stops end the episode: the learned swing-up must stay on the track by itself.
ENV_ID = "sb3_wp/CartPoleSwingUp-v1"

#: The demo's configuration: the env's entry of the packaged ``wp.yml`` (v0's, the best one found), zoo-style keys.
DEMO_CONFIG: dict[str, Any] = packaged_entry("wp", ENV_ID)

#: The keys of a zoo entry that make its env, not its model.
ENV_KEYS = ("n_envs", "n_timesteps", "vec_env", "n_threads")

#: The first version of the swing-up, the default env of the evaluation helpers below.
SWINGUP_V0 = "sb3_wp/CartPoleSwingUp-v0"


@dataclass(frozen=True)
class SwingUpResult:
    """
    Outcome of one training run.

    :param model: the trained model
    :param mean_return: mean return of the final policy over the evaluation episodes
    :param success_rate: fraction of evaluation episodes that ended with the pole balanced upright
    :param stop_rate: fraction of evaluation episodes in which the cart touched an end stop
    :param timesteps: env steps used for training
    """

    model: WeightPerturbation
    mean_return: float
    success_rate: float
    stop_rate: float
    timesteps: int


def evaluate_swingup(
    model: BaseAlgorithm, n_episodes: int = 1, env: VecEnv | None = None, env_id: str = SWINGUP_V0
) -> tuple[float, float, float]:
    """
    Mean return, success rate and end-stop contact of the model's current weights on a fresh swing-up env.

    The env starts hanging at rest without noise, so one episode of a deterministic policy is the exact return.

    :param model: a model trained on the swing-up (WP, or PPO on the same observations)
    :param n_episodes: evaluation episodes
    :param env: the evaluation env (default: a fresh one of ``env_id``; PPO needs the :func:`angle_as_cos_sin`
        wrapper), with one sub-env
    :param env_id: the swing-up's version, for the default env
    :return: mean return, fraction of episodes ending with ``info["is_success"]``, and fraction of episodes
        with ``info["touching_stop"]`` at some step
    """
    successes: list[bool] = []
    touched_stop: list[bool] = []
    touching = False

    def record(step_locals: dict[str, Any], _globals: dict[str, Any]) -> None:
        nonlocal touching
        touching = touching or bool(step_locals["info"]["touching_stop"])
        if step_locals["done"]:
            successes.append(bool(step_locals["info"].get("is_success", False)))
            touched_stop.append(touching)
            touching = False

    env = make_vec_env(env_id, n_envs=1) if env is None else env
    returns, _ = evaluate_policy(model, env, n_eval_episodes=n_episodes, return_episode_rewards=True, callback=record)
    return float(np.mean(returns)), float(np.mean(successes)), float(np.mean(touched_stop))


class LearningCurveCallback(BaseCallback):
    """
    Records the return and success of the current policy every ``eval_freq`` env steps, on its own env.

    The evaluation episodes are not training steps: they do not count in ``num_timesteps``.

    :param eval_freq: env steps between evaluations (checked at the end of each rollout / update)
    :param n_episodes: evaluation episodes each time
    :param wrapper_class: wrapper of the evaluation env, as the training env has it (e.g. :func:`angle_as_cos_sin`)
    :param env_id: the swing-up's version
    """

    def __init__(
        self,
        eval_freq: int,
        n_episodes: int = 1,
        wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
        env_id: str = SWINGUP_V0,
    ) -> None:
        super().__init__()
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.wrapper_class = wrapper_class
        self.env_id = env_id
        self.timesteps: list[int] = []
        self.returns: list[float] = []
        self.success_rates: list[float] = []
        self.stop_rates: list[float] = []
        self._eval_env: VecEnv | None = None
        self._next_eval = 0

    def _on_training_start(self) -> None:
        self._eval_env = make_vec_env(self.env_id, n_envs=1, wrapper_class=self.wrapper_class)
        self._evaluate()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self.num_timesteps >= self._next_eval:
            self._evaluate()

    def _on_training_end(self) -> None:
        if not self.timesteps or self.timesteps[-1] != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        mean_return, success_rate, stop_rate = evaluate_swingup(self.model, self.n_episodes, self._eval_env)
        self.timesteps.append(self.num_timesteps)
        self.returns.append(mean_return)
        self.success_rates.append(success_rate)
        self.stop_rates.append(stop_rate)
        self.logger.record("eval/mean_reward", mean_return)
        self.logger.record("eval/success_rate", success_rate)
        self.logger.record("eval/touched_stop_rate", stop_rate)
        self._next_eval = self.num_timesteps + self.eval_freq


def record_gif(
    model: BaseAlgorithm,
    path: str | Path,
    width: int = 320,
    height: int = 240,
    frame_every: int = 2,
    env_id: str = SWINGUP_V0,
) -> Path:
    """
    Render one episode of the model's deterministic policy into an animated GIF.

    Off-screen rendering needs an OpenGL backend: with no display, MuJoCo uses the one named by
    ``MUJOCO_GL`` (``egl`` on a GPU or Mesa-EGL machine, ``osmesa`` in software); unset, ``egl`` is tried.

    :param model: a WP model on the swing-up (its policy reads the raw observation)
    :param path: output ``.gif`` file
    :param width: frame width in pixels
    :param height: frame height in pixels
    :param frame_every: keep every this many control steps (2: 25 frames per second of simulated time)
    :param env_id: the swing-up's version
    :return: the path written
    :raises RuntimeError: if no OpenGL backend can render here
    """
    from PIL import Image

    if "MUJOCO_GL" not in os.environ and "DISPLAY" not in os.environ:
        # gymnasium would try GLFW first, which cannot work without a display.
        os.environ["MUJOCO_GL"] = "egl"
    env = gym.make(env_id, render_mode="rgb_array", width=width, height=height)
    try:
        obs, _ = env.reset(seed=0)
        frames = [env.render()]
        for step in range(1, env.spec.max_episode_steps + 1):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if step % frame_every == 0:
                frames.append(env.render())
            if terminated or truncated:
                break
    except Exception as error:
        raise RuntimeError(
            f"rendering failed ({type(error).__name__}: {error}); set MUJOCO_GL=egl or MUJOCO_GL=osmesa "
            f"(MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r} now)"
        ) from error
    finally:
        env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(frame) for frame in frames]
    duration_ms = round(1000 * frame_every * env.unwrapped.dt)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
    return path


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
    # The entry's n_envs sub-envs stepped as one batch (its vec_env) on the demo's threads; its other keys, the model.
    env = make_batch_vec_env(ENV_ID, DEMO_CONFIG["n_envs"], seed=seed, n_threads=n_threads)
    hyperparameters = {key: value for key, value in DEMO_CONFIG.items() if key not in ENV_KEYS}
    model = WeightPerturbation(env=env, seed=seed, tensorboard_log=str(out / "tb"), verbose=0, **hyperparameters)
    model.learn(timesteps, callback=callbacks, progress_bar=progress_bar)
    return SwingUpResult(model, *evaluate_swingup(model, env_id=ENV_ID), model.num_timesteps), snr_callback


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
        "--timesteps", type=int, default=DEMO_CONFIG["n_timesteps"], help="training budget in env steps"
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
