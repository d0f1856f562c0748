"""The demo's training with and without its SNR callback: what measuring the SNR live costs.

Runs ``sb3_wp.demo.train_demo`` (the code path of ``make demo``: its config, its learning-curve
evaluations, TensorBoard logging) with ``measure_snr=False`` and ``True``, interleaved, and reports
the wall time of each and the median of the per-repeat ratios, beside the time spent inside the
callback's hooks over the run's time (robust to machine noise).

    python -m benchmarks.demo [--repeats 3] [--timesteps 1000000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.common import (
    Target,
    add_from_results,
    conditions_text,
    end_conditions,
    interleaved,
    median,
    publish,
    start_conditions,
)
from benchmarks.reshape import Stopwatch
from sb3_wp.callbacks import SNRCallback
from sb3_wp.cli import int_at_least
from sb3_wp.demo import train_demo

#: The share of the demo's training time spent inside the SNR callback's hooks
TARGET = Target(0.10, at_most=True)
HOOKS = ("on_step", "on_rollout_start", "on_rollout_end", "on_training_start", "on_training_end")


def demo_run(timesteps: int, measure_snr: bool) -> tuple[float, float]:
    """:return: (wall seconds of the training, seconds inside the SNR callback's hooks)"""
    stopwatch = Stopwatch()
    original_init = SNRCallback.__init__

    def timed_init(callback: SNRCallback, *args, **kwargs) -> None:
        original_init(callback, *args, **kwargs)
        for hook in HOOKS:
            stopwatch.wrap(callback, hook)

    SNRCallback.__init__ = timed_init
    try:
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            train_demo(Path(out), timesteps, measure_snr=measure_snr, progress_bar=False)
            wall = time.perf_counter() - start
    finally:
        SNRCallback.__init__ = original_init
    return wall, stopwatch.seconds


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int_at_least(1), default=3)
    parser.add_argument(
        "--timesteps", type=int_at_least(1), default=1_000_000, help="training budget of each run (the demo's)"
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        return publish("demo")
    conditions = start_conditions()

    start = time.perf_counter()
    runs = interleaved(
        {
            "without": lambda: demo_run(args.timesteps, measure_snr=False),
            "with": lambda: demo_run(args.timesteps, measure_snr=True),
        },
        args.repeats,
    )
    without = [run[0] for run in runs["without"]]
    with_snr = [run[0] for run in runs["with"]]
    inside = [inside / wall for wall, inside in runs["with"]]
    result = {
        "timesteps": args.timesteps,
        "repeats": args.repeats,
        "without_seconds": without,
        "with_seconds": with_snr,
        "median_wall_ratio": median([value / reference for value, reference in zip(with_snr, without)]),
        "inside_fractions": inside,
        "median_inside_fraction": median(inside),
        "target_overhead": TARGET.bound,
        "wall_seconds": time.perf_counter() - start,
        "conditions": end_conditions(conditions),
    }
    publish("demo", result)
    print(markdown(result))
    return result


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    without, with_snr = result["without_seconds"], result["with_seconds"]
    return f"""
`python -m benchmarks.demo --repeats {result["repeats"]} --timesteps {result["timesteps"]}` (interleaved repeats of
the demo's training, `sb3_wp.demo.train_demo`, evaluations and TensorBoard included).

{conditions_text(result)}

| demo training | median s | per-repeat s |
|---|---|---|
| without `SNRCallback` | {median(without):.1f} | {", ".join(f"{value:.1f}" for value in without)} |
| with `SNRCallback()` (as the demo) | {median(with_snr):.1f} | {", ".join(f"{value:.1f}" for value in with_snr)} |

| measure | value | target | |
|---|---|---|---|
| with ÷ without, median of the per-repeat ratios | {result["median_wall_ratio"]:.3f} | | |
| time inside the callback's hooks, share of the run | {result["median_inside_fraction"]:.2%} \
| ≤ {TARGET.bound:.0%} | {TARGET.status(result.get("inside_fractions"))} |
"""


if __name__ == "__main__":
    main()
