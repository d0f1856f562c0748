"""WP's closed loop on the batch env against the physics it runs: HalfCheetah-v5, threads, and where the time goes.

*HalfCheetah-v5* is WP with a linear policy (8 antithetic pairs, observation normalisation, ``fitness_shaping="std"``)
on 16 sub-envs, training for the same env steps three ways: on the batch env
(:func:`~sb3_wp.envs.make_batch_vec_env`, the calling thread), on SB3's ``DummyVecEnv`` of gymnasium's env, and as
bare ``mujoco.batch.Batch.step`` calls replaying, control step by control step, the start states and controls that
the batch env's training run asked for: its physics, with WP, the policy and the task taken away. *2 / 1 threads*
replays the same physics on a 2-thread ``Batch`` and on the calling thread.

*Where the time goes* splits one more training run of each task (the cart-pole's packaged entry on its 17 sub-envs
and the HalfCheetah run above) by the functions it spends it in, each call's time less that of the timed calls
inside it: MuJoCo's ``Batch.step`` / ``Batch.rollout`` (the physics), the task's array code (``BatchTask``), the
policy's batched forward, the batch env's own Python (``RolloutVecEnv.step_resetting``, which its ``step_wait``
calls, and ``reset``: reading the physics, episode ends, sub-env resets), the episode bookkeeping of SB3's
``VecMonitor`` (its ``step_wait`` and ``reset``, or, where the candidate evaluator drives the batch directly, the
evaluator's own bookkeeping for it) and the rest (the candidate evaluator's loop, the callbacks' hook, the update).
The timers add about a microsecond per call to the run they split, which is why that run is not one of the timed
ones.

*make demo before and after* (``--demo-before REF``) is the wall time of ``sb3-wp demo`` (training, evaluation, plot
and GIF) run from this checkout and from a ``git worktree`` of commit ``REF``, each on its own code, interleaved.

Runs are interleaved; medians of the repeats; a target is met where every repeat meets it.

    python -m benchmarks.batch [--repeats 5] [--steps 32000] [--cartpole-steps 34000] [--demo-before REF]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from typing import Any
from unittest import mock

import mujoco
import mujoco.batch
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecMonitor

from benchmarks.common import (
    ROOT,
    Target,
    add_from_results,
    conditions_text,
    end_conditions,
    interleaved,
    median,
    publish,
    start_conditions,
)
from experiments.swingup import SWINGUP_CONFIG, make_model
from sb3_wp import WeightPerturbation
from sb3_wp.cli import int_at_least
from sb3_wp.envs import RolloutVecEnv, make_batch_vec_env
from sb3_wp.evaluation.vec_env import DirectBatch

HALFCHEETAH = "HalfCheetah-v5"
N_HALFCHEETAHS = 16
#: A linear policy as the locomotion entries train it; 16 candidates, one per sub-env.
HALFCHEETAH_WP = dict(
    n_perturbations=8,
    antithetic=True,
    normalize_observations=True,
    fitness_shaping="std",
    baseline="value",
    learning_rate=0.02,
    noise_kwargs={"sigma": 0.03},
    seed=0,
)

TARGETS = {
    "halfcheetah_wp_over_physics": Target(0.85),
    "halfcheetah_batch_over_dummy": Target(1.3),
    "halfcheetah_physics_2_over_1_threads": Target(1.6),
}

CATEGORIES = ("physics", "task", "policy", "batch env", "VecMonitor", "rest")


def halfcheetah_model(vec_env: str) -> WeightPerturbation:
    """:return: WP on 16 HalfCheetahs, on the batch env (calling thread) or on ``DummyVecEnv`` of gymnasium's env"""
    if vec_env == "batch":
        env = make_batch_vec_env(HALFCHEETAH, N_HALFCHEETAHS, seed=0, n_threads=1)
    else:
        env = make_vec_env(HALFCHEETAH, n_envs=N_HALFCHEETAHS, seed=0)
    return WeightPerturbation("LinearPolicy", env, **HALFCHEETAH_WP)


#: Threads of the cart-pole runs, the physics and WP's alike: the env's default, the calling thread (the fastest
#: for this batch, benchmarks/envs.py).
CARTPOLE_THREADS = 0


def cartpole_model() -> WeightPerturbation:
    """:return: WP with the cart-pole's packaged entry on its batch env, on :data:`CARTPOLE_THREADS`"""
    return make_model(0, {**SWINGUP_CONFIG, "n_threads": CARTPOLE_THREADS})


def trained(make: Callable[[], WeightPerturbation], budget: int) -> WeightPerturbation:
    model = make()
    model.learn(budget)
    return model


def record_physics(make: Callable[[], WeightPerturbation], budget: int) -> tuple[np.ndarray, np.ndarray]:
    """
    The physics of one training run on a batch env: what each control step started from and applied.

    :return: start states, shape ``(n_vector_steps, n_envs, nstate)`` (``mjSTATE_INTEGRATION``), and controls,
        shape ``(n_vector_steps, n_envs, nu)``
    """
    states, controls = [], []
    advance = RolloutVecEnv._advance

    def recording_advance(venv: RolloutVecEnv, step_controls: np.ndarray):
        states.append(venv.batch.state.copy())
        controls.append(np.array(step_controls))
        return advance(venv, step_controls)

    with mock.patch.object(RolloutVecEnv, "_advance", recording_advance):
        trained(make, budget)
    return np.stack(states), np.stack(controls)


def replay_physics(
    model: mujoco.MjModel, frame_skip: int, n_threads: int, states: np.ndarray, controls: np.ndarray
) -> float:
    """:return: the seconds of bare ``Batch.step`` calls advancing a batch from each recorded state and control"""
    batch = mujoco.batch.Batch(model, states.shape[1], nthread=n_threads)
    batch_controls = batch.bind("ctrl")
    start = time.perf_counter()
    for step_states, step_controls in zip(states, controls):
        batch.state[:] = step_states
        batch_controls[:] = step_controls
        batch.step(nstep=frame_skip)
    return time.perf_counter() - start


def seconds(function: Callable[[], Any]) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


class Stopwatch:
    """Exclusive time per category: each timed call's time less that of the timed calls made inside it."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._inner = [0.0]

    def timed(self, category: str, function: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            self._inner.append(0.0)
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                self.seconds[category] += elapsed - self._inner.pop()
                self._inner[-1] += elapsed

        return call

    @contextmanager
    def watching(self, methods: dict[str, list[tuple[type, str]]]) -> Iterator[None]:
        """Within it, the methods of each category (class, name) are timed into it."""
        with ExitStack() as stack:
            for category, owners in methods.items():
                for owner, name in owners:
                    stack.enter_context(mock.patch.object(owner, name, self.timed(category, getattr(owner, name))))
            yield


def breakdown(make: Callable[[], WeightPerturbation], budget: int) -> dict[str, float]:
    """:return: the share of one training run's time in each of :data:`CATEGORIES`"""
    model = make()
    venv = model.env.venv
    stopwatch = Stopwatch()
    methods = {
        "physics": [(mujoco.batch.Batch, "step"), (mujoco.batch.Batch, "rollout")],
        "task": [(type(venv.task), name) for name in ("batch_controls", "batch_task_step", "batch_observations")],
        "policy": [(type(model.policy), "batched_actions")],
        "batch env": [(RolloutVecEnv, name) for name in ("step_wait", "step_resetting", "reset")],
        "VecMonitor": [(VecMonitor, "step_wait"), (VecMonitor, "reset"), (DirectBatch, "step")],
    }
    with stopwatch.watching(methods):
        total = seconds(lambda: model.learn(budget))
    shares = {category: stopwatch.seconds[category] / total for category in CATEGORIES[:-1]}
    shares["rest"] = 1.0 - sum(shares.values())
    return shares


def demo_seconds(checkout: str, out: str) -> float:
    """:return: the wall time of ``sb3-wp demo`` run from ``checkout`` (whose own ``sb3_wp`` it imports)"""
    # ``-c`` puts the current directory first on the path, so the checkout's own package is the one imported.
    main = "import sys; from sb3_wp.cli import main; sys.exit(main(sys.argv[1:]))"
    command = [sys.executable, "-c", main, "demo", "--out", out]
    start = time.perf_counter()
    subprocess.run(command, cwd=checkout, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def resolve_commit(reference: str) -> str | None:
    """:return: the commit ``reference`` names in this checkout's git history, or None if it names none"""
    found = subprocess.run(
        ["git", "rev-parse", "--verify", "--quiet", f"{reference}^{{commit}}"], cwd=ROOT, capture_output=True, text=True
    )
    return found.stdout.strip() if found.returncode == 0 else None


def demo_before_after(commit: str, repeats: int) -> dict[str, Any]:
    """:return: ``sb3-wp demo``'s wall times at ``commit`` and here, interleaved"""
    with tempfile.TemporaryDirectory() as scratch:
        before = f"{scratch}/before"
        worktree = ["git", "worktree", "add", "--detach", before, commit]
        subprocess.run(worktree, cwd=ROOT, check=True, capture_output=True)
        try:
            runs = {
                "before": lambda: demo_seconds(before, f"{scratch}/out-before"),
                "after": lambda: demo_seconds(str(ROOT), f"{scratch}/out-after"),
            }
            seconds_of = interleaved(runs, repeats)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", before], cwd=ROOT, check=True)
    return {"before_commit": commit, "seconds": seconds_of}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int_at_least(1), default=5)
    parser.add_argument(
        "--steps",
        type=int_at_least(N_HALFCHEETAHS * 1000),
        default=32_000,
        help="HalfCheetah env steps per run (2 updates of 16 episodes of 1 000 steps)",
    )
    parser.add_argument(
        "--cartpole-steps", type=int_at_least(1), default=34_000, help="cart-pole env steps of the split run"
    )
    parser.add_argument(
        "--demo-before", default=None, metavar="REF", help="also time `sb3-wp demo` here and at commit REF"
    )
    parser.add_argument("--demo-repeats", type=int_at_least(1), default=2, help="repeats of each demo")
    add_from_results(parser)
    args = parser.parse_args(argv)
    # Checked before any work: the commit is needed only at the end of the run.
    before_commit = None if args.demo_before is None else resolve_commit(args.demo_before)
    if args.demo_before is not None and before_commit is None:
        history = "expected a commit of this checkout's git history"
        parser.error(f"argument --demo-before: {history}, got {args.demo_before!r}")
    if args.from_results:
        return publish("batch")
    conditions = start_conditions()

    def halfcheetah_batch() -> WeightPerturbation:
        return halfcheetah_model("batch")

    states, controls = record_physics(halfcheetah_batch, args.steps)
    physics_env = halfcheetah_batch().env.venv
    physics_model, frame_skip = physics_env.model, physics_env.frame_skip
    runs = {
        "wp_batch": lambda: seconds(lambda: trained(halfcheetah_batch, args.steps)),
        "wp_dummy": lambda: seconds(lambda: trained(lambda: halfcheetah_model("dummy"), args.steps)),
        "physics_1_thread": lambda: replay_physics(physics_model, frame_skip, 1, states, controls),
        "physics_2_threads": lambda: replay_physics(physics_model, frame_skip, 2, states, controls),
    }
    measured = interleaved(runs, args.repeats)
    result = {
        "env": HALFCHEETAH,
        "n_envs": N_HALFCHEETAHS,
        "wp": HALFCHEETAH_WP,
        "steps_per_run": args.steps,
        "cartpole_steps": args.cartpole_steps,
        "repeats": args.repeats,
        "seconds": measured,
        "ratios": per_repeat_ratios(measured),
        "breakdown": {
            "cart-pole (packaged entry, 17 sub-envs)": breakdown(cartpole_model, args.cartpole_steps),
            f"{HALFCHEETAH} (linear, {N_HALFCHEETAHS} sub-envs)": breakdown(halfcheetah_batch, args.steps),
        },
        "targets": {key: str(target) for key, target in TARGETS.items()},
    }
    if args.demo_before is not None:
        result["demo"] = demo_before_after(before_commit, args.demo_repeats)
    result["conditions"] = end_conditions(conditions)
    publish("batch", result)
    print(markdown(result))
    return result


def per_repeat_ratios(measured: dict[str, list[float]]) -> dict[str, list[float]]:
    """:return: the speed ratios of each repeat (a ratio of times, inverted: higher is faster)"""

    def faster(slow: str, fast: str) -> list[float]:
        return [s / f for s, f in zip(measured[slow], measured[fast], strict=True)]

    return {
        "halfcheetah_wp_over_physics": faster("physics_1_thread", "wp_batch"),
        "halfcheetah_batch_over_dummy": faster("wp_dummy", "wp_batch"),
        "halfcheetah_physics_2_over_1_threads": faster("physics_1_thread", "physics_2_threads"),
    }


def markdown(result: dict) -> str:
    """:return: the docs section of a stored result"""
    ratios, repeats = result["ratios"], result["repeats"]
    steps = result["steps_per_run"]
    rows = {
        "halfcheetah_wp_over_physics": "WP training on the batch env / its physics replayed (bare `Batch.step`)",
        "halfcheetah_batch_over_dummy": "WP training on the batch env / the same WP on `DummyVecEnv` (gymnasium)",
        "halfcheetah_physics_2_over_1_threads": "the physics replayed: 2-thread `Batch` / the calling thread",
    }
    ratio_rows = "\n".join(
        f"| {label} | {median(ratios[key]):.2f} | {min(ratios[key]):.2f}–{max(ratios[key]):.2f} "
        f"| {TARGETS[key]} | {TARGETS[key].status(ratios[key])} |"
        for key, label in rows.items()
    )
    rates = "\n".join(
        f"| {label} | {steps / median(result['seconds'][key]):,.0f} |"
        for key, label in (
            ("wp_batch", "WP, batch env, calling thread"),
            ("wp_dummy", "WP, `DummyVecEnv`"),
            ("physics_1_thread", "bare `Batch.step`, calling thread"),
            ("physics_2_threads", "bare `Batch.step`, 2 threads"),
        )
    )
    split_header = " | ".join(result["breakdown"])
    split_rows = "\n".join(
        f"| {category} | "
        + " | ".join(f"{100 * shares[category]:.0f} %" for shares in result["breakdown"].values())
        + " |"
        for category in CATEGORIES
    )
    demo = result.get("demo")
    command = f"python -m benchmarks.batch --repeats {repeats} --steps {steps}"
    command += f" --cartpole-steps {result['cartpole_steps']}"
    if demo:
        command += f" --demo-before {demo['before_commit'][:7]} --demo-repeats {len(demo['seconds']['after'])}"
    demo_text = (
        f"""
`sb3-wp demo` (training, evaluation, plot and GIF), wall time, median of {len(demo["seconds"]["after"])}: \
{median(demo["seconds"]["before"]):.0f} s at commit {demo["before_commit"][:7]}, \
{median(demo["seconds"]["after"]):.0f} s on this code (each run's seconds in `benchmarks/results/batch.json`).
"""
        if demo
        else ""
    )
    return f"""
`{command}`
({result["env"]}, WP with a linear policy on {result["n_envs"]} sub-envs, 16 candidates per update; median of
{repeats} interleaved repeats, the range beside it; a target is met where every repeat meets it).

{conditions_text(result)}

| run ({steps:,} env steps) | env steps/s (median) |
|---|---|
{rates}

| ratio (per repeat; higher is faster) | median | range | target | |
|---|---|---|---|---|
{ratio_rows}

Where a training run's time goes (one run each, split by the functions it spends it in; the physics is MuJoCo's own
C call, "batch env" the batch env's Python around it, "rest" the candidate evaluator's loop, the callbacks' hook
and the update):

| share of the run's time | {split_header} |
|---|{"---|" * len(result["breakdown"])}
{split_rows}
{demo_text}"""


if __name__ == "__main__":
    main()
