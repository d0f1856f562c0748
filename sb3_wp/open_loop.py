"""The open-loop fast path's former import path; it lives in :mod:`sb3_wp.evaluation.open_loop`."""

from sb3_wp.evaluation.open_loop import CLOCK_METHOD, SIMULATE_METHOD, OpenLoopEvaluator, supports_open_loop

__all__ = ["CLOCK_METHOD", "SIMULATE_METHOD", "OpenLoopEvaluator", "supports_open_loop"]
