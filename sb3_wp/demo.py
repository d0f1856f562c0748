"""``sb3-wp demo``: train weight perturbation on the quadratic bowl, log to TensorBoard and plot the learning curve."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.plotting import plot_scalars, read_scalars

N_PARAMS = 10
DEMO_CONFIG = dict(learning_rate=10.0, noise="gaussian", noise_kwargs=dict(sigma=0.1), n_perturbations=8)


def main(argv: list[str] | None = None) -> int:
    """
    Train WP on ``sb3_wp/QuadraticBowl-v0`` (N = 10, from ``w = 1``) and write a learning-curve PNG.

    :param argv: command-line arguments (``--out``, ``--timesteps``, ``--seed``)
    :return: exit code
    """
    parser = argparse.ArgumentParser(prog="sb3-wp demo", description=main.__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    parser.add_argument("--timesteps", type=int, default=4_000, help="training budget in env steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=4, seed=args.seed, env_kwargs=dict(n_params=N_PARAMS))
    model = WeightPerturbation("LinearPolicy", env, seed=args.seed, tensorboard_log=str(args.out / "tb"), **DEMO_CONFIG)
    model.policy.load_from_vector(np.ones(N_PARAMS))
    bowl = env.envs[0].unwrapped
    start_cost = bowl.cost(model.policy.parameters_to_vector())
    model.learn(args.timesteps, progress_bar=True)
    final_cost = bowl.cost(model.policy.parameters_to_vector())

    run_dir = Path(model.logger.dir)
    model.save(args.out / "model.zip")
    steps, values = read_scalars(run_dir, "train/baseline")
    figure = plot_scalars(
        {"WP (Gaussian, σ = 0.1)": (steps, -values)},
        args.out / "learning_curve.png",
        xlabel="env steps",
        ylabel="cost J(w) = wᵀw",
        title=f"Weight perturbation on the quadratic bowl, N = {N_PARAMS}",
        log_y=True,
    )
    print(f"cost J(w): {start_cost:.3f} at w = 1 -> {final_cost:.5f} after {model.num_timesteps} env steps")
    print(f"TensorBoard run: {run_dir}  (tensorboard --logdir {args.out / 'tb'})")
    print(f"learning curve:  {figure}")
    print(f"model:           {args.out / 'model.zip'}")
    return 0
