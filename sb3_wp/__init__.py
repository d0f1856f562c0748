"""sb3_wp: weight-perturbation policy gradient and its signal-to-noise-ratio analysis for Stable-Baselines3."""

from importlib.metadata import PackageNotFoundError, version

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.envs import register_envs

try:
    __version__ = version("sb3_wp")
except PackageNotFoundError:
    __version__ = "0.0.0"

register_envs()

__all__ = ["WeightPerturbation", "__version__"]
