"""Gymnasium environments; importing :mod:`sb3_wp` registers them under the ``sb3_wp/`` namespace."""

from functools import partial

import gymnasium

from sb3_wp.envs.batch_vec_env import make_batch_vec_env
from sb3_wp.envs.cartpole_swingup_v0 import CartPoleSwingUpEnv
from sb3_wp.envs.cartpole_swingup_v1 import EPISODE_STEPS, CartPoleSwingUpV1Env
from sb3_wp.envs.flapping_plate_v0 import FlappingPlateEnv
from sb3_wp.envs.locomotion import LOCOMOTION_TASKS
from sb3_wp.envs.mujoco_batch import register_batch_task
from sb3_wp.envs.quadratic_bowl_v0 import QuadraticBowlEnv
from sb3_wp.envs.rollout_vec_env import RolloutVecEnv, RolloutVectorEnv

_ENVS = {
    "sb3_wp/QuadraticBowl-v0": dict(entry_point="sb3_wp.envs.quadratic_bowl_v0:QuadraticBowlEnv"),
    "sb3_wp/FlappingPlate-v0": dict(
        entry_point="sb3_wp.envs.flapping_plate_v0:FlappingPlateEnv",
        vector_entry_point=partial(RolloutVectorEnv, "sb3_wp/FlappingPlate-v0"),
    ),
    "sb3_wp/CartPoleSwingUp-v0": dict(
        entry_point="sb3_wp.envs.cartpole_swingup_v0:CartPoleSwingUpEnv",
        max_episode_steps=EPISODE_STEPS,
        # gym.make_vec(..., vectorization_mode="vector_entry_point"): all sub-envs in one mujoco.batch.Batch.
        vector_entry_point=partial(RolloutVectorEnv, "sb3_wp/CartPoleSwingUp-v0"),
    ),
    "sb3_wp/CartPoleSwingUp-v1": dict(
        entry_point="sb3_wp.envs.cartpole_swingup_v1:CartPoleSwingUpV1Env",
        max_episode_steps=EPISODE_STEPS,
        vector_entry_point=partial(RolloutVectorEnv, "sb3_wp/CartPoleSwingUp-v1"),
    ),
}


#: The older name of :func:`make_batch_vec_env`, from when the batch was stepped by ``mujoco.rollout``.
make_rollout_vec_env = make_batch_vec_env


def register_envs() -> None:
    """
    Register every env id with gymnasium, and the batch tasks of gymnasium's locomotion envs (idempotent: a second
    import changes nothing). Gymnasium's own registrations are left as they are.
    """
    for env_id, kwargs in _ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, **kwargs)
    for env_id, task in LOCOMOTION_TASKS.items():
        register_batch_task(env_id, task)


__all__ = [
    "CartPoleSwingUpEnv",
    "CartPoleSwingUpV1Env",
    "FlappingPlateEnv",
    "QuadraticBowlEnv",
    "RolloutVecEnv",
    "RolloutVectorEnv",
    "make_batch_vec_env",
    "make_rollout_vec_env",
    "register_envs",
]
