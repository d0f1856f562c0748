"""Speed and scaling measurements; run them with ``sb3-wp bench NAME`` or ``python -m benchmarks.NAME``."""
