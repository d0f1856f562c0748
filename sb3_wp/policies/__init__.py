"""Deterministic torch policies with flat parameter vectors and a batched forward over candidates."""

from sb3_wp.policies.barycentric import BarycentricPolicy
from sb3_wp.policies.base import PerturbablePolicy
from sb3_wp.policies.linear import LinearPolicy
from sb3_wp.policies.mlp import MlpPolicy
from sb3_wp.policies.spline import SplinePolicy, smoothed_square_wave

__all__ = [
    "BarycentricPolicy",
    "LinearPolicy",
    "MlpPolicy",
    "PerturbablePolicy",
    "SplinePolicy",
    "smoothed_square_wave",
]
