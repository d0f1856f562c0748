"""``sb3-wp demo``: WP learns the cart-pole swing-up, with TensorBoard logs, a learning curve and a GIF."""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_wp.experiments.swingup import SWINGUP_CONFIG, LearningCurveCallback, record_gif, train_swingup
from sb3_wp.plotting import plot_scalars, read_scalars

HANGING_RETURN = -39.48


def main(argv: list[str] | None = None) -> int:
    """
    Train WP with a barycentric policy on ``sb3_wp/CartPoleSwingUp-v0`` from the zero policy (the 17
    sub-envs stepped as one batch by ``mujoco.rollout`` on ``--n-threads`` C threads), then
    evaluate it, plot its learning curve and render a GIF of one episode.

    :param argv: command-line arguments (``--out``, ``--timesteps``, ``--seed``, ``--n-threads``)
    :return: exit code
    """
    parser = argparse.ArgumentParser(prog="sb3-wp demo", description=main.__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    parser.add_argument(
        "--timesteps", type=int, default=SWINGUP_CONFIG["n_timesteps"], help="training budget in env steps"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--n-threads", type=int, default=None, help="C threads stepping the sub-envs (default: all cores)"
    )
    args = parser.parse_args(argv)
    if args.timesteps < 1:
        parser.error(f"--timesteps must be >= 1, got {args.timesteps}")
    if args.n_threads is not None and args.n_threads < 0:
        parser.error(f"--n-threads must be >= 0, got {args.n_threads}")

    curve = LearningCurveCallback(eval_freq=50_000)
    result = train_swingup(
        seed=args.seed,
        timesteps=args.timesteps,
        config={**SWINGUP_CONFIG, "n_threads": args.n_threads},
        callback=curve,
        tensorboard_log=str(args.out / "tb"),
        progress_bar=True,
    )
    model = result.model
    run_dir = Path(model.logger.dir)
    model.save(args.out / "model.zip")
    steps, returns = read_scalars(run_dir, "train/baseline")
    figure = plot_scalars(
        {"return of the current weights w": (steps, returns)},
        args.out / "learning_curve.png",
        xlabel="env steps",
        ylabel="episode return (−∫ cost dt)",
        title="WP, barycentric policy, cart-pole swing-up",
    )
    print(
        f"final policy: return {result.mean_return:.2f} (hanging still: {HANGING_RETURN}), "
        f"swung up and balanced: {'yes' if result.success_rate > 0 else 'no'}, after {result.timesteps} env steps"
    )
    print(f"TensorBoard run: {run_dir}  (tensorboard --logdir {args.out / 'tb'})")
    print(f"learning curve:  {figure}")
    print(f"model:           {args.out / 'model.zip'}")
    try:
        print(f"animation:       {record_gif(model, args.out / 'swingup.gif')}")
    except RuntimeError as error:
        print(f"animation:       skipped, {error}")
    return 0
