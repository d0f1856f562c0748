"""``python -m experiments.defaults``: WeightPerturbation's defaults against sb3-contrib ARS's, on a new task.

What a user meets first on a task of their own: ``ARS("LinearPolicy", env)`` with sb3-contrib's defaults, against
weight perturbation with the paper's unshaped Eq. 1 (its former defaults, written out) and with the candidate
defaults, at the same env steps. Each run is scored by ``evaluate_policy`` (deterministic episodes on
a separate gymnasium env) after training. ARS trains on the one env SB3 builds from the id (ARS runs its
candidates one after another); weight perturbation on ``make_batch_vec_env(env_id, n_envs=8)``, whose sub-envs
are bitwise gymnasium's env. Every finished run is written to the JSON at once, and ``--resume`` keeps it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from sb3_contrib import ARS
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.cli import ArgumentParser, int_at_least
from sb3_wp.envs import make_batch_vec_env

ENVS = ("Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5")
#: sub-envs of weight perturbation's batch env
N_ENVS = 8
#: offset of the evaluation env's seed from the run's
EVAL_SEED_OFFSET = 10_000

#: The paper's unshaped Eq. 1: every knob WeightPerturbation's defaults once left to it, written out.
PAPER_EQ1 = {
    **PAPER_UPDATE,
    "learning_rate": 1.0,
    "noise": "gaussian",
    "noise_kwargs": {"sigma": 0.1},
    "n_perturbations": 8,
}

#: Candidate defaults: antithetic pairs with ARS's scale-free step (returns over their standard deviation),
#: running observation statistics, ARS's noise scale; ``lr`` sets the step, 0.8 being ARS's own for these
#: pairs (:func:`~sb3_wp.zoo.wp_hyperparams_from_ars` of its defaults, up to ``ddof``).
CANDIDATE = {
    "noise": "gaussian",
    "noise_kwargs": {"sigma": 0.05},
    "n_perturbations": 8,
    "baseline": "none",
    "antithetic": True,
    "fitness_shaping": "std",
    "normalize_observations": True,
}

#: variant name -> WeightPerturbation's keyword arguments (None: sb3-contrib ARS with its defaults)
VARIANTS: dict[str, dict[str, Any] | None] = {
    "ars-defaults": None,
    "wp-paper-eq1": PAPER_EQ1,
    "wp-lr0.4": {**CANDIDATE, "learning_rate": 0.4},
    "wp-lr0.8": {**CANDIDATE, "learning_rate": 0.8},
    # ARS's own update with its raw observations: what the observation normalisation adds or costs.
    "wp-lr0.8-raw": {**CANDIDATE, "learning_rate": 0.8, "normalize_observations": False},
}

#: The candidate WeightPerturbation's signature took as its defaults.
CHOSEN = "wp-lr0.8"


def train_and_score(env_id: str, variant: str, seed: int, timesteps: int, eval_episodes: int) -> dict[str, Any]:
    """
    :param env_id: gymnasium env id
    :param variant: a key of :data:`VARIANTS`
    :param seed: seed of the model and of its training env
    :param timesteps: env steps of training
    :param eval_episodes: deterministic evaluation episodes after training
    :return: the run: its settings, the evaluation's returns and mean, env steps taken, wall-clock seconds
    """
    kwargs = VARIANTS[variant]
    start = time.perf_counter()
    if kwargs is None:
        model = ARS("LinearPolicy", env_id, seed=seed)
        training_env = "ARS: one gymnasium env (DummyVecEnv), candidates one after another"
    else:
        env = make_batch_vec_env(env_id, n_envs=N_ENVS, seed=seed)
        model = WeightPerturbation("LinearPolicy", env, seed=seed, **kwargs)
        training_env = f"make_batch_vec_env(n_envs={N_ENVS}), bitwise gymnasium's trajectories"
    model.learn(timesteps)
    wall_clock = time.perf_counter() - start
    eval_env = make_vec_env(env_id, n_envs=1, seed=seed + EVAL_SEED_OFFSET)
    returns, _ = evaluate_policy(
        model, eval_env, n_eval_episodes=eval_episodes, deterministic=True, return_episode_rewards=True
    )
    return {
        "env_id": env_id,
        "variant": variant,
        "seed": seed,
        "timesteps": timesteps,
        "num_timesteps": int(model.num_timesteps),
        "hyperparams": "sb3-contrib ARS defaults" if kwargs is None else kwargs,
        "training_env": training_env,
        "eval_returns": [float(value) for value in returns],
        "final_return": float(np.mean(returns)),
        "wall_clock_s": wall_clock,
    }


def summary_table(runs: list[dict[str, Any]]) -> str:
    """:return: a Markdown table, one row per env, one column per variant: the mean final return, then each seed's"""
    variants = [name for name in VARIANTS if any(run["variant"] == name for run in runs)]
    envs = [env_id for env_id in ENVS if any(run["env_id"] == env_id for run in runs)]
    lines = ["| env | " + " | ".join(variants) + " |", "|---" * (len(variants) + 1) + "|"]
    for env_id in envs:
        cells = []
        for variant in variants:
            finals = [run["final_return"] for run in runs if run["env_id"] == env_id and run["variant"] == variant]
            per_seed = ", ".join(f"{value:.0f}" for value in finals)
            cells.append(f"{np.mean(finals):.0f} ({per_seed})" if finals else "not run")
        lines.append(f"| {env_id} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_study(
    envs: Sequence[str],
    variants: Sequence[str],
    seeds: Sequence[int],
    timesteps: int,
    eval_episodes: int,
    out: Path,
    resume: bool,
) -> list[dict[str, Any]]:
    """
    Train and score every (env, variant, seed), writing ``defaults.json`` and ``defaults.md`` to ``out`` after
    every run, so that a study cut short keeps what ran.

    :return: the runs
    """
    out.mkdir(parents=True, exist_ok=True)
    path = out / "defaults.json"
    runs: list[dict[str, Any]] = json.loads(path.read_text())["runs"] if resume and path.exists() else []
    th.set_num_threads(1)
    # Seed by seed over the envs: a study cut short has every env at its first seeds.
    for seed in seeds:
        for env_id in envs:
            for variant in variants:
                key = (env_id, variant, seed, timesteps)
                if any((run["env_id"], run["variant"], run["seed"], run["timesteps"]) == key for run in runs):
                    continue
                runs.append(train_and_score(env_id, variant, seed, timesteps, eval_episodes))
                path.write_text(json.dumps({"eval_episodes": eval_episodes, "runs": runs}, indent=1) + "\n")
                (out / "defaults.md").write_text(summary_table(runs))
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m experiments.defaults", description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--seeds", type=int_at_least(1), default=2, help="seeds 0..N-1")
    parser.add_argument("--timesteps", type=int_at_least(1), default=300_000)
    parser.add_argument("--eval-episodes", type=int_at_least(1), default=5)
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    parser.add_argument("--resume", action="store_true", help="keep the runs already in OUT/defaults.json")
    args = parser.parse_args(argv)
    runs = run_study(
        args.envs, args.variants, range(args.seeds), args.timesteps, args.eval_episodes, args.out, args.resume
    )
    print(summary_table(runs), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
