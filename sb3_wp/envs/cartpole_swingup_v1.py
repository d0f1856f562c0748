r"""Cart-pole swing-up in which the track's end stops end the episode: v0's physics and cost, v1's episode end."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import utils

from sb3_wp.envs.cartpole_swingup_v0 import CartPoleSwingUpEnv
from sb3_wp.envs.mujoco_batch import PhysicsStep, TaskStep

#: Control steps of the registered episode (4 s at 50 Hz), which the charge for the time left assumes.
EPISODE_STEPS = 200


def stop_charge(
    touched: np.ndarray | bool, steps_left: np.ndarray | int, angle_cost_weight: float, dt: float
) -> np.ndarray:
    r"""
    The cost charged when the cart touches a stop: that of hanging still for the time left, ``w_θ π² Δt`` per step.

    A function of arrays, like :func:`~sb3_wp.envs.cartpole_swingup_v0.touching_stop`: it applies to one env or to
    a batch of envs (one entry each) alike.

    :param touched: whether the cart touched a stop during the control step (the episode then terminates)
    :param steps_left: control steps left in the episode after this one (>= 0), broadcastable to ``touched``
    :param angle_cost_weight: ``w_θ``
    :param dt: control step ``Δt`` (s)
    :return: the charge, ``w_θ π² Δt · steps_left`` where touched and 0 elsewhere
    """
    return np.where(touched, angle_cost_weight * np.pi**2 * dt * np.asarray(steps_left, dtype=float), 0.0)


class CartPoleSwingUpV1Env(CartPoleSwingUpEnv):
    r"""
    ## Description

    The cart-pole swing-up of ``sb3_wp/CartPoleSwingUp-v0`` (:class:`CartPoleSwingUpEnv`: same MuJoCo model,
    dynamics, action, observation, cost and starting state), except that the track's end stops are not
    part of the task: a real cart that reaches the end of its track crashes. A swing-up that
    drives the cart into a stop and uses the impact to flip the pole scores, in v0, like one that
    never leaves the middle of the track; in v1 touching a stop ends the episode.

    ## Action Space, Observation Space, Starting State

    As in v0.

    ## Rewards

    As in v0, ``r = -(w_θ φ² + w_x x² + w_u u²) Δt`` per control step. On the control step at which
    the cart touches a stop, the reward also carries the cost of hanging still for the time left,

    .. math::

        r_\text{stop} = -w_\theta\, \pi^2\, \Delta t\, (T - t)

    with ``T`` = `episode_steps` the episode's length in control steps and ``t`` the steps taken
    (this one included). A touch therefore scores as if the pole had fallen and hung for the rest of
    the episode: it is never worth it for a policy that can hold the pole up, and an episode cut
    short is scored on v0's scale (``-4π² ≈ -39.5`` for hanging still). ``info["cost_stop"]`` is that
    charge (0 on other steps), beside v0's three cost terms.

    ## Episode End

    * Termination: the cart touches an end stop (``|x| >= 2 m`` at any physics step of the control
      step; ``info["touching_stop"]``).
    * Truncation: after `episode_steps` control steps (gymnasium's ``TimeLimit``, 200 steps = 4 s for
      the registered env), and on an unstable simulation, as in v0.

    ## Arguments

    v0's arguments, and:

    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | `episode_steps` | int | 200 | the episode's length ``T``, which the charge for the time left assumes |

    The registered env's ``TimeLimit`` is 200 steps too; to change the horizon, change both:
    ``gymnasium.make("sb3_wp/CartPoleSwingUp-v1", max_episode_steps=T, episode_steps=T)``.

    ## Version History

    * v1: touching an end stop terminates the episode and charges the hanging cost for the time left;
      ``info`` gains ``cost_stop``. Everything else as v0.
    * v0: initial version; the stops hold the cart on the track, and ``info["touching_stop"]`` reports
      when they do.
    """

    def __init__(self, episode_steps: int = EPISODE_STEPS, **kwargs: Any) -> None:
        if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
            raise ValueError(f"episode_steps must be an integer >= 1, got {episode_steps!r}")
        self.episode_steps = int(episode_steps)
        self._steps_taken = 0
        super().__init__(**kwargs)
        # Pickling rebuilds the env from these: v1's signature, not the one v0 recorded.
        utils.EzPickle.__init__(self, episode_steps=episode_steps, **kwargs)

    def stop_rule(self, rewards: Any, touched: Any, steps_taken: Any) -> tuple[Any, Any]:
        """
        v1's episode end, elementwise (on one env's floats or on arrays over sub-envs): where the cart touched
        a stop, the reward also pays :func:`stop_charge` for the steps left.

        :param rewards: v0's rewards for the step
        :param touched: whether the cart touched a stop during the step (it then terminates)
        :param steps_taken: control steps taken in the episode, this one included
        :return: the rewards and the charges
        """
        charges = stop_charge(touched, np.maximum(self.episode_steps - steps_taken, 0), self.angle_cost_weight, self.dt)
        return rewards - charges, charges

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = super().step(action)
        self._steps_taken += 1
        reward, charge = self.stop_rule(reward, info["touching_stop"], self._steps_taken)
        info["cost_stop"] = float(charge)
        return observation, float(reward), terminated or info["touching_stop"], truncated, info

    def reset_model(self) -> np.ndarray:
        self._steps_taken = 0
        return super().reset_model()

    # The task, for B sub-envs at once: v0's, plus the stops' termination and charge.

    def initial_task_state(self) -> np.ndarray:
        """:return: v0's state (control steps upright in a row) and the control steps taken, both 0"""
        return np.zeros(2, dtype=np.int64)

    def batch_task_step(self, step: PhysicsStep, task_state: np.ndarray) -> TaskStep:
        """v0's step, ended with the charge for the time left where the cart touched a stop."""
        v0_step = super().batch_task_step(step, task_state[:, 0])
        steps_taken = task_state[:, 1] + 1
        touched = v0_step.infos["touching_stop"]
        rewards, charges = self.stop_rule(v0_step.rewards, touched, steps_taken)
        return TaskStep(
            rewards=rewards,
            terminated=v0_step.terminated | touched,
            truncated=v0_step.truncated,
            infos={**v0_step.infos, "cost_stop": charges},
            task_state=np.stack([v0_step.task_state, steps_taken], axis=1),
        )


__all__ = ["EPISODE_STEPS", "CartPoleSwingUpV1Env", "stop_charge"]
