"""
:func:`make_batch_vec_env`: the batched counterpart of SB3's ``make_vec_env`` for every MuJoCo env with a batch task.

Those are the project's ``sb3_wp/CartPoleSwingUp-v0``, ``sb3_wp/CartPoleSwingUp-v1`` and ``sb3_wp/FlappingPlate-v0``
(each its own :class:`~sb3_wp.envs.mujoco_batch.BatchTask`) and gymnasium's ``Swimmer-v5``, ``Hopper-v5``,
``HalfCheetah-v5``, ``Walker2d-v5`` and ``Ant-v5`` (:mod:`sb3_wp.envs.locomotion`). Any other env id is refused by
name before anything is built; so is a keyword argument a locomotion env does not take.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
from stable_baselines3.common.vec_env import VecMonitor

from sb3_wp.envs.locomotion import LOCOMOTION_TASKS
from sb3_wp.envs.mujoco_batch import BATCH_TASKS
from sb3_wp.envs.rollout_vec_env import RolloutVecEnv

#: The project's envs with a batch task (each env is its own).
PROJECT_BATCH_ENVS = ("sb3_wp/CartPoleSwingUp-v0", "sb3_wp/CartPoleSwingUp-v1", "sb3_wp/FlappingPlate-v0")

#: Name of the ``VecMonitor`` log file in ``monitor_dir`` (``batch.monitor.csv``).
MONITOR_FILE = "batch"


def make_batch_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    start_index: int = 0,
    monitor_dir: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    vec_env_kwargs: dict[str, Any] | None = None,
    monitor_kwargs: dict[str, Any] | None = None,
    n_threads: int | None = None,
) -> VecMonitor:
    """
    ``n_envs`` sub-envs of ``env_id`` stepped as one batch (:class:`~sb3_wp.envs.RolloutVecEnv`), under a
    ``VecMonitor``: what SB3's ``make_vec_env`` returns for the same arguments, with each sub-env's
    observations, rewards, episode ends and ``info`` bitwise those of ``DummyVecEnv`` over ``gym.make(env_id)``.

    As ``make_vec_env``: sub-env ``i`` is reset with ``seed + i`` at the first reset, the action space is seeded
    with ``seed + start_index``, and the sub-envs render as ``"rgb_array"`` unless ``env_kwargs`` says otherwise.
    ``make_vec_env``'s ``wrapper_class`` and ``vec_env_cls`` have no counterpart: the batch steps the registered
    env's task itself, and is its own vector env. Episode statistics come from one ``VecMonitor`` for all
    sub-envs (one log file, ``batch.monitor.csv``), not from a ``Monitor`` per sub-env.

    :param env_id: one of the project's MuJoCo envs or of gymnasium's locomotion envs with a batch task (module
        docstring)
    :param n_envs: number of sub-envs
    :param seed: seed of the first reset, or None
    :param start_index: index of the first sub-env, for the action space's seed (as ``make_vec_env``)
    :param monitor_dir: folder of the ``VecMonitor`` log file, or None for no file
    :param env_kwargs: keyword arguments of ``gym.make`` for every sub-env (a locomotion env's are checked by
        name and type before anything is built)
    :param vec_env_kwargs: keyword arguments of :class:`~sb3_wp.envs.RolloutVecEnv` (``max_episode_steps``)
    :param monitor_kwargs: keyword arguments of ``VecMonitor`` (e.g. ``info_keywords``)
    :param n_threads: threads of the batch (default: chosen from the model and ``n_envs``; see
        :class:`~sb3_wp.envs.RolloutVecEnv`)
    :return: the vector env, with Monitor-style ``info["episode"]`` at every episode end
    """
    if isinstance(start_index, bool) or not isinstance(start_index, int) or start_index < 0:
        raise ValueError(f"start_index must be an integer >= 0, got {start_index!r}")
    env_kwargs = {"render_mode": "rgb_array", **(env_kwargs or {})}
    check_batch_env(env_id, env_kwargs)
    venv = RolloutVecEnv(env_id, n_envs, n_threads=n_threads, env_kwargs=env_kwargs, **(vec_env_kwargs or {}))
    venv.seed(seed)
    if seed is not None:
        venv.action_space.seed(seed + start_index)
    filename = None
    if monitor_dir is not None:
        os.makedirs(monitor_dir, exist_ok=True)
        filename = os.path.join(monitor_dir, MONITOR_FILE)
    return VecMonitor(venv, filename=filename, **(monitor_kwargs or {}))


def check_batch_env(env_id: str, env_kwargs: dict[str, Any]) -> None:
    """
    Refuse a gymnasium env without a batch task, and a locomotion env's bad keyword arguments, before anything is
    built (other envs are checked by :class:`~sb3_wp.envs.RolloutVecEnv`: their task must be a ``BatchTask``).

    :param env_id: the env id
    :param env_kwargs: keyword arguments of ``gym.make``
    :raises ValueError: naming the env id or the argument
    """
    if env_id in LOCOMOTION_TASKS:
        LOCOMOTION_TASKS[env_id].env_parameters(env_kwargs)
        return
    spec = gym.registry.get(env_id) if isinstance(env_id, str) else None
    if spec is None:
        raise ValueError(f"env_id must be a registered env id, got {env_id!r}")
    gymnasium_env = isinstance(spec.entry_point, str) and spec.entry_point.startswith("gymnasium.")
    if gymnasium_env and env_id not in BATCH_TASKS:
        raise ValueError(
            f"env_id: no batch task reproduces gymnasium's {env_id!r}; make_batch_vec_env steps gymnasium's "
            f"{', '.join(LOCOMOTION_TASKS)} and the project's {', '.join(PROJECT_BATCH_ENVS)}"
        )
