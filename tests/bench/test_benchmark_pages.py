"""docs/BENCHMARKS.md is rendered from the stored results: targets by every repeat, conditions as recorded."""

import datetime
import json

import benchmarks.common as common
import benchmarks.plate as plate
import benchmarks.ray as ray_benchmark
from benchmarks.common import DOC, Target, conditions_text, render_page


def plate_result(fast_path: list[float], load_before: list[float] | None) -> dict:
    """A plate result of three repeats: the raw rollout at 10 candidates/s, the step API at 1, the fast path given."""
    conditions = {
        "date": "2026-01-02T03:04:05+00:00",
        "machine": {"cpu": "Test CPU 9000", "cores": 2, "python": "3.11.7", "torch": "2.13.0+cpu", "mujoco": "4.0.1"},
        "load_after": [1.25, 1.0, 0.75],
    }
    if load_before is not None:
        conditions["load_before"] = load_before
    measured = {
        "step_api": [1.0, 1.0, 1.0],
        "fast_path": fast_path,
        "raw_rollout": [10.0, 10.0, 10.0],
        "raw_rollout_one_thread": [5.0, 5.0, 5.0],
    }
    return {
        "candidates": 16,
        "episode_steps": 600,
        "physics_steps_per_episode": 12000,
        "rollout_threads": 2,
        "repeats": 3,
        "candidates_per_second": measured,
        "median_candidates_per_second": {name: common.median(values) for name, values in measured.items()},
        "median_ratios": {name: common.median(v) for name, v in plate.per_repeat_ratios(measured).items()},
        "wall_seconds": 1.0,
        "conditions": conditions,
    }


def row(text: str, label: str) -> list[str]:
    """:return: the cells of the first table row that starts with ``label``"""
    line = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_a_target_row_is_met_only_where_every_repeat_meets_it():
    # fast path / raw rollout: 0.9, 0.95, 1.0 (all >= 0.8); fast path / step API: 9, 9.5, 10 (not all >= 10).
    text = plate.markdown(plate_result([9.0, 9.5, 10.0], [0.25, 0.5, 0.5]))
    assert row(text, "fast path / raw rollout") == ["fast path / raw rollout", "0.95", "≥ 0.8", "met"]
    assert row(text, "fast path / step API") == ["fast path / step API", "9.50", "≥ 10", "MISSED"]
    # A median that meets the target, with one repeat that does not: MISSED.
    text = plate.markdown(plate_result([7.0, 9.0, 9.5], [0.25, 0.5, 0.5]))
    assert row(text, "fast path / raw rollout")[1:] == ["0.90", "≥ 0.8", "MISSED"]


def test_the_conditions_prose_is_what_the_run_recorded():
    quiet = plate.markdown(plate_result([9.0, 9.5, 10.0], [0.25, 0.5, 0.5]))
    assert "2026-01-02 03:04:05 UTC; 2 cores, Test CPU 9000" in quiet
    assert "load 0.25 → 1.25 (1-minute average from /proc/loadavg, start → end of the run)" in quiet
    assert "not claims" not in quiet
    busy = plate.markdown(plate_result([9.0, 9.5, 10.0], [0.75, 0.5, 0.5]))
    assert "load 0.75 → 1.25" in busy
    assert "not quiet at the start (load 0.75 > 0.5): the speed numbers are not claims" in busy
    unknown = plate.markdown(plate_result([9.0, 9.5, 10.0], None))
    assert "load not recorded at the start, 1.25 at the end" in unknown
    assert "The load at the start was not recorded, so the speed numbers are not claims." in unknown
    assert conditions_text({}).startswith("Conditions not recorded")


def test_the_ray_table_marks_a_missed_target():
    result = json.loads((common.RESULTS / "ray.json").read_text())
    task = result["tasks"]["cart-pole"]
    task["ray_1"]["updates_per_s"] = [4.0, 4.0, 4.0]
    task["ray_2"]["updates_per_s"] = [8.0, 7.6, 4.0]  # 2, 1.9 and 1 times one worker: the last round misses 1.6
    task["local"]["updates_per_s"] = [4.0, 4.0, 4.0]
    cells = row(ray_benchmark.markdown(result), "cart-pole")
    assert cells[4:7] == [f"{task['ray_2_over_ray_1']:.2f}", "≥ 1.6", "MISSED"]
    assert cells[7:] == [f"{task['ray_1_over_local']:.2f}", "≥ 0.9", "met"]
    task["ray_2"]["updates_per_s"] = [8.0, 7.6, 6.8]  # 1.7 at worst: within 1.6
    assert row(ray_benchmark.markdown(result), "cart-pole")[6] == "met"


def test_a_target_without_per_repeat_values_is_not_judged():
    assert Target(0.1, at_most=True).status(None) == "not recorded per run"
    assert Target(0.1, at_most=True).status([0.1, 0.05]) == "met"
    assert Target(0.1).status([]) == "MISSED"


def test_conditions_are_read_from_the_machine_at_the_start_and_the_end():
    conditions = common.end_conditions(common.start_conditions())
    assert datetime.datetime.fromisoformat(conditions["date"]).tzinfo == datetime.timezone.utc
    for key in ("load_before", "load_after"):
        assert len(conditions[key]) == 3 and all(value >= 0 for value in conditions[key])
    assert conditions["machine"]["cores"] >= 1 and conditions["machine"]["cpu"]


def test_the_page_is_what_the_stored_results_render():
    # Run `python -m benchmarks.NAME --from-results` for the section that differs.
    assert render_page(DOC.read_text()) == DOC.read_text()
