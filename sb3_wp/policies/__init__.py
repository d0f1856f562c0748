"""Deterministic torch policies with flat parameter vectors and a batched forward over candidates."""

from sb3_wp.policies.base import PerturbablePolicy
from sb3_wp.policies.linear import LinearPolicy
from sb3_wp.policies.mlp import MlpPolicy

__all__ = ["LinearPolicy", "MlpPolicy", "PerturbablePolicy"]
