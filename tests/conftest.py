import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import sb3_wp  # noqa: F401  (registers the envs)


class StepCounter(gym.Wrapper):
    """Counts the env steps really taken, independently of any library counter (read with ``get_attr``)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps_taken = 0

    def step(self, action):
        self.steps_taken += 1
        return super().step(action)


def steps_taken(venv) -> int:
    return int(sum(venv.get_attr("steps_taken")))


class DriftEnv(gym.Env):
    """Deterministic 1-D integrator whose episode length depends on the policy (ends when |x| > 2, or at 20 steps)."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.1, 0
        return self._obs(), {}

    def _obs(self):
        return np.array([self.x, self.t / 20], dtype=np.float32)

    def step(self, action):
        self.x += float(action[0]) * 0.5
        self.t += 1
        reward = -((self.x - 1.0) ** 2)
        return self._obs(), reward, abs(self.x) > 2, self.t >= 20, {}


def run_render_script(script: str) -> None:
    """
    Run a rendering script (which prints "ok" at its end) in a fresh interpreter under each OpenGL backend
    that may work here; skip if none can render, fail if one renders and the script's assertions fail.
    """
    backends = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl", "osmesa"]
    errors = []
    for backend in backends:
        result = subprocess.run(
            [sys.executable, "-c", script],
            env={**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend},
            capture_output=True,
            text=True,
            timeout=120,
        )
        if result.returncode == 0 and result.stdout.strip().endswith("ok"):
            return
        assert "AssertionError" not in result.stderr, result.stderr
        errors.append(f"{backend}: {result.stderr.strip().splitlines()[-1:] or result.returncode}")
    pytest.skip(f"no OpenGL backend renders here ({'; '.join(map(str, errors))})")
