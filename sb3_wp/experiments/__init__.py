"""Experiments: the paper's figures (``sb3-wp reproduce``), importable and tested."""
