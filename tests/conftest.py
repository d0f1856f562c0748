import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import sb3_wp  # noqa: F401  (registers the envs)

# A verdict must not depend on the machine's load: no per-example deadline, no health check on generation speed.
settings.register_profile("sb3_wp", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("sb3_wp")


@pytest.fixture
def steps_taken():
    """
    :return: a function of a VecEnv made by SB3's ``make_vec_env``: the env steps its sub-envs really took, as their
        SB3 ``Monitor`` counted them, independently of the project's own counter
    """

    def count(venv) -> int:
        return int(sum(venv.get_attr("total_steps")))

    return count


#: A deterministic env whose episode length depends on the policy: what the evaluators' queue is tested on.
DRIFT_ENV = "tests/Drift-v0"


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


@pytest.fixture(scope="session", autouse=True)
def test_envs():
    """Register the tests' own envs with gymnasium: :data:`DRIFT_ENV`."""
    gym.register(DRIFT_ENV, entry_point=DriftEnv, disable_env_checker=True)
    yield
    gym.registry.pop(DRIFT_ENV)


# An OpenGL backend is chosen when the process starts (MUJOCO_GL), so rendering runs in a subprocess per backend.
RENDER_BACKENDS = ("egl", "osmesa")
_BACKEND_PROBE = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8).render()"
_RENDER_SCRIPT = """
import importlib, sys
import gymnasium as gym, mujoco, numpy as np, sb3_wp
env_id, module, out = sys.argv[1:4]
env = gym.make(env_id, render_mode="rgb_array", width=96, height=64).unwrapped
env.reset(seed=0)
before = env.render().copy()
for _ in range(10):
    env.step(env.action_space.high)
after = env.render().copy()
# Reference: a bare mujoco.Renderer of the same state seen from the env's documented default camera.
camera = mujoco.MjvCamera()
mujoco.mjv_defaultFreeCamera(env.model, camera)
for key, value in importlib.import_module(module).DEFAULT_CAMERA_CONFIG.items():
    if key == "lookat":
        camera.lookat[:] = value
    else:
        setattr(camera, key, value)
renderer = mujoco.Renderer(env.model, 64, 96)
renderer.update_scene(env.data, camera=camera)
np.savez(out, before=before, after=after, reference=renderer.render())
"""


def run_python(backend: str, *args: str) -> subprocess.CompletedProcess:
    """:return: ``python ARGS`` run to its end in a fresh interpreter with MuJoCo's OpenGL backend set"""
    return subprocess.run(
        [sys.executable, *args],
        env={**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend},
        capture_output=True,
        text=True,
    )


def rendering_backend() -> str:
    """:return: an OpenGL backend MuJoCo renders with here; skips the test (with each backend's error) if none"""
    errors = []
    for backend in [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else RENDER_BACKENDS:
        probe = run_python(backend, "-c", _BACKEND_PROBE)
        if probe.returncode == 0:
            return backend
        errors.append(f"{backend}: {(probe.stderr.strip().splitlines() or [probe.returncode])[-1]}")
    pytest.skip(f"no OpenGL backend renders here ({'; '.join(map(str, errors))})")


def _check_rgb_array(env_id: str, module: str, tmp_path) -> None:
    """Frames of ``env_id`` in ``rgb_array`` mode are the scene: not blank, moving with the state, and equal to a
    bare MuJoCo render from the documented camera. Fails (not skips) when a backend exists and the env's render fails.
    """
    out = tmp_path / "frames.npz"
    result = run_python(rendering_backend(), "-c", _RENDER_SCRIPT, env_id, module, str(out))
    assert result.returncode == 0, result.stderr
    frames = np.load(out)
    before, after = frames["before"], frames["after"]
    assert before.shape == (64, 96, 3) and before.dtype == np.uint8
    assert before.std() > 5.0, "blank frame"
    assert (before != after).any(axis=-1).sum() > 20, "the frame does not follow the state"
    np.testing.assert_array_equal(after, frames["reference"])


@pytest.fixture
def check_rgb_array():
    """:return: :func:`_check_rgb_array`, the check of an env's ``rgb_array`` frames"""
    return _check_rgb_array


@pytest.fixture
def run_render_script():
    """:return: a function running a rendering script, which prints "ok" at its end, in a fresh interpreter under a
    backend that renders"""

    def run(script: str) -> None:
        result = run_python(rendering_backend(), "-c", script)
        assert result.returncode == 0 and result.stdout.strip().endswith("ok"), result.stderr

    return run
