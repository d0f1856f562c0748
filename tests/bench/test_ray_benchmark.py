"""benchmarks.ray's fits, model constants and page: against closed forms on synthetic points, no Ray started."""

import json
import math

import numpy as np
import pytest

import benchmarks.common as common
import benchmarks.ray as ray_benchmark


def row(text: str, label: str) -> list[str]:
    """:return: the cells of the first table row that starts with ``label``"""
    line = next(line for line in text.splitlines() if line.startswith(f"| {label}"))
    return [cell.strip() for cell in line.strip("|").split("|")]


def closed_form_line(x: list[float], y: list[float]) -> tuple[float, float]:
    """The least-squares line by its normal equations: slope cov(x, y) / var(x), through the means."""
    x_mean, y_mean = sum(x) / len(x), sum(y) / len(y)
    slope = sum((a - x_mean) * (b - y_mean) for a, b in zip(x, y)) / sum((a - x_mean) ** 2 for a in x)
    return slope, y_mean - slope * x_mean


#: The driver's calls and the groups' members at W = 1, 2, 4, 8, 16: groups of ceil(sqrt(W)) workers.
GROUPS = {1: (1, [0]), 2: (1, [1]), 4: (2, [1, 1]), 8: (3, [2, 2, 1]), 16: (4, [3, 3, 3, 3])}
#: A relay's time: RELAY_FIXED + members · PER_MEMBER.
RELAY_FIXED, PER_MEMBER = 1e-4, 2e-4


def sweep_points(per_call: float, driver: float, per_candidate: float, noise: list[float]) -> list[dict]:
    """
    Points of a sweep at W = 1, 2, 4, 8, 16 (K = 1000) and K = 100, 300 (W = 16), the driver's time linear in its
    calls and in K, each relay's in its members.
    """
    points = [(workers, 1000) for workers in (1, 2, 4, 8, 16)] + [(16, 100), (16, 300)]
    rows = []
    for (workers, candidates), wobble in zip(points, noise):
        calls, members = GROUPS[workers]
        seconds = driver + calls * per_call + (candidates - 1000) * per_candidate + wobble
        rows.append(
            {
                "workers": workers,
                "candidates": candidates,
                "driver_calls": calls,
                # The wall time holds 0.25 s of other workers' turns on the cores besides the driver's CPU time.
                "update_s": seconds + 0.75,
                "workers_slowest_s": 0.5,
                "driver_wall_s": seconds + 0.25,
                "driver_s": seconds,
                "driver_per_update_s": [seconds, seconds],
                "relays": [{"members": count, "seconds": RELAY_FIXED + count * PER_MEMBER} for count in members],
            }
        )
    return rows


def sweep(points: list[dict], population: int = 1000) -> dict:
    return {
        "conditions": {"date": "2026-01-02T03:04:05+00:00", "load_before": [0.1, 0.1, 0.1]},
        "n_params": 10356,
        "updates_per_point": 2,
        "population": population,
        "points": points,
        "fit": ray_benchmark.driver_fit(points, population),
    }


def test_the_line_fit_is_the_least_squares_line():
    x, y = [1.0, 2.0, 4.0, 8.0, 16.0], [0.3, 0.1, 0.7, 0.2, 0.9]
    assert ray_benchmark.fit_line(x, y) == pytest.approx(closed_form_line(x, y), rel=1e-12)
    assert ray_benchmark.fit_line([1, 3], [5.0, 11.0]) == pytest.approx((3.0, 2.0), rel=1e-12)


def test_the_driver_fit_takes_the_slopes_against_calls_members_and_candidates():
    # Exactly linear points: the fit gives back the constants they were made of.
    fit = ray_benchmark.driver_fit(sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7), 1000)
    assert fit["per_call_s"] == pytest.approx(4e-3, rel=1e-9)
    assert fit["driver_s"] == pytest.approx(0.02, rel=1e-9)
    assert fit["per_member_s"] == pytest.approx(PER_MEMBER, rel=1e-9)
    assert fit["relay_fixed_s"] == pytest.approx(RELAY_FIXED, rel=1e-9)
    assert fit["per_candidate_s"] == pytest.approx(1e-5, rel=1e-9)
    # At W = 16 the driver makes 4 calls, 0.02 + 4 · 4e-3 at K = 1000, less 1e-5 per candidate below it.
    assert fit["fixed_s"] == pytest.approx(0.02 + 4 * 4e-3 - 1000 * 1e-5, rel=1e-9)
    # Noisy points: each slope is the closed-form least-squares one of its own points only.
    noise = [1e-3, -2e-3, 0.5e-3, 3e-3, -1e-3, 2e-3, -0.5e-3]
    points = sweep_points(4e-3, 0.02, 1e-5, noise)
    points[5]["relays"][0]["seconds"] = 1.0  # at K = 100: not a point of the relays' line
    points[4]["relays"][0]["seconds"] += 3e-4
    fit = ray_benchmark.driver_fit(points, 1000)
    against_calls = closed_form_line([p["driver_calls"] for p in points[:5]], [p["driver_s"] for p in points[:5]])
    relays = [relay for p in points[:5] for relay in p["relays"]]
    against_members = closed_form_line([r["members"] for r in relays], [r["seconds"] for r in relays])
    at_most = [points[4], points[5], points[6]]
    against_candidates = closed_form_line([p["candidates"] for p in at_most], [p["driver_s"] for p in at_most])
    assert (fit["per_call_s"], fit["driver_s"]) == pytest.approx(against_calls, rel=1e-9)
    assert (fit["per_member_s"], fit["relay_fixed_s"]) == pytest.approx(against_members, rel=1e-9)
    assert (fit["per_candidate_s"], fit["fixed_s"]) == pytest.approx(against_candidates, rel=1e-9)


def test_a_line_with_one_abscissa_is_not_fitted():
    points = sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7)
    assert ray_benchmark.driver_fit([points[4], points[5]], 1000).keys() == {"per_candidate_s", "fixed_s"}
    assert ray_benchmark.driver_fit(points[:5], 1000).keys() == {
        "per_call_s",
        "driver_s",
        "per_member_s",
        "relay_fixed_s",
    }
    # W = 1 and 2: one driver call each, but relays of 0 and 1 members.
    assert ray_benchmark.driver_fit(points[:2], 1000).keys() == {"per_member_s", "relay_fixed_s"}
    assert ray_benchmark.driver_fit([points[0]], 1000) == {}


def test_the_driver_target_is_met_only_where_every_update_at_the_fewest_actors_meets_it():
    result = sweep(sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7))
    result["points"][0]["driver_per_update_s"] = [0.020, 0.030]
    result["points"][1]["driver_per_update_s"] = [0.5, 0.5]  # 2 actors: not the row the target reads
    assert row(ray_benchmark.driver_markdown(result), "driver per update")[1:] == ["24.0 ms", "≤ 30 ms", "met"]
    # A median (25.5 ms) within the bound, one update beyond it: MISSED.
    result["points"][0]["driver_per_update_s"] = [0.020, 0.031]
    assert row(ray_benchmark.driver_markdown(result), "driver per update")[-1] == "MISSED"
    small = sweep(sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7)[5:], population=300)
    assert row(ray_benchmark.driver_markdown(small), "driver per update")[-1] == "not measured"


def test_the_driver_page_shows_the_command_the_points_and_the_fit():
    text = ray_benchmark.driver_markdown(sweep(sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7)))
    assert (
        "`python -m benchmarks.ray --driver-scaling --workers-list 1,2,4,8,16 --candidates-list 100,300,1000 " in text
    )
    # 0.02 + 4 calls · 4e-3 - 900 · 1e-5 = 27 ms of driver; 4 relays of 3 members, 0.1 + 3 · 0.2 ms each.
    assert row(text, "16 | 100 |") == [
        "16",
        "100",
        "4",
        "777.0",
        "500.0",
        "277.0",
        "27.0",
        "3: 0.70, 3: 0.70, 3: 0.70, 3: 0.70",
    ]
    assert "`driver = 20.00 ms + calls · 4.000 ms`" in text
    assert "`relay = 0.100 ms + members · 0.200 ms`" in text
    assert "(per candidate 10.00 µs)" in text


def test_the_driver_page_names_the_point_farthest_from_the_line():
    # 3 ms above the line at W = 8 (3 calls), its two updates 1 ms apart; the others fit by least squares.
    points = sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7)
    points[3]["driver_s"] += 3e-3
    points[3]["driver_per_update_s"] = [points[3]["driver_s"] - 1e-3, points[3]["driver_s"]]
    result = sweep(points)
    on_line = result["fit"]["driver_s"] + 3 * result["fit"]["per_call_s"]
    assert (
        f"up to {1e3 * (points[3]['driver_s'] - on_line):.1f} ms off the driver's line (W = 8: "
        f"{1e3 * points[3]['driver_s']:.1f} ms measured, {1e3 * on_line:.1f} ms on the line, its updates within "
        "1.0 ms of each other)" in ray_benchmark.driver_markdown(result)
    )


def curves() -> dict[str, dict[str, float]]:
    return {
        "cart-pole (288 parameters)": {"driver": 0.014, "per_call": 0.004, "per_member": 0.004, "episode": 0.026},
        "MLP on HalfCheetah-v5 (10356 parameters)": {
            "driver": 0.35,
            "per_call": 0.004,
            "per_member": 0.004,
            "episode": 0.48,
        },
    }


def test_the_model_takes_per_call_per_member_and_the_mlp_driver_from_the_fit():
    models = curves()
    source = ray_benchmark.fitted_constants(models, sweep(sweep_points(1e-4, 0.02, 1e-5, [0.0] * 7)))
    assert "ray_driver.json" in source
    assert [parts["per_call"] for parts in models.values()] == pytest.approx([1e-4, 1e-4], rel=1e-9)
    assert [parts["per_member"] for parts in models.values()] == pytest.approx([PER_MEMBER] * 2, rel=1e-9)
    assert models["MLP on HalfCheetah-v5 (10356 parameters)"]["driver"] == pytest.approx(0.02, rel=1e-9)
    assert models["cart-pole (288 parameters)"]["driver"] == 0.014  # its own policy's, timed in the main run
    # A fit at another K leaves driver(K = 1000) measured; a negative intercept counts as no driver time.
    models = curves()
    ray_benchmark.fitted_constants(models, sweep(sweep_points(1e-4, 0.02, 1e-5, [0.0] * 7), population=300))
    assert models["MLP on HalfCheetah-v5 (10356 parameters)"]["driver"] == 0.35
    models = curves()
    ray_benchmark.fitted_constants(models, sweep(sweep_points(1e-4, -0.01, 1e-5, [0.0] * 7)))
    assert models["MLP on HalfCheetah-v5 (10356 parameters)"]["driver"] == 0.0
    # Without a fit the constants stay as measured in the main run.
    models = curves()
    assert "no `--driver-scaling` fit" in ray_benchmark.fitted_constants(models, None)
    assert models == curves()


def test_the_model_is_amdahls_law_of_its_parts():
    workers = np.array([1, 2, 7, 1000])
    speedup = ray_benchmark.amdahl(0.02, 1e-4, 3e-4, 0.5, workers)

    def seconds(count: int) -> float:
        # The driver calls the relays of groups of ceil(sqrt(W)) workers; the first relay calls the rest of its group.
        group = math.ceil(math.sqrt(count))
        return 0.02 + math.ceil(count / group) * 1e-4 + (group - 1) * 3e-4 + math.ceil(1000 / count) * 0.5

    assert speedup == pytest.approx([seconds(1) / seconds(int(count)) for count in workers], rel=1e-12)


def stored_result() -> dict:
    return json.loads((common.RESULTS / "ray.json").read_text())


def test_the_model_rows_judge_the_speed_up_at_1000_workers():
    result = stored_result()
    cartpole, mlp = (result["model"]["curves"][name] for name in curves())
    mlp["speedup_at"]["1000"], cartpole["speedup_at"]["1000"] = 500.0, 49.9
    text = ray_benchmark.markdown(result)
    assert row(text, "MLP on")[-2:] == ["≥ 500", "met"]
    assert row(text, "cart-pole (288")[-2:] == ["≥ 50", "MISSED"]


def test_the_study_row_is_met_only_where_every_round_meets_it():
    result = stored_result()
    result["study"] = {
        "repeats": 3,
        "runs": 4,
        "updates_per_run": 4,
        "seconds": {"1": [10.0, 10.0, 10.0], "2": [5.0, 5.2, 6.0]},
        "ratios": [2.0, 10 / 5.2, 10 / 6.0],
        "ratio_of_medians": 10 / 5.2,
    }
    text = ray_benchmark.markdown(result)
    assert row(text, "study, 2 workers ÷ 1") == ["study, 2 workers ÷ 1", "10.00", "5.20", "1.92", "≥ 1.8", "MISSED"]
    assert "--study-repeats 3 --study-runs 4 --study-updates 4`" in text
    result["study"]["ratios"] = [2.0, 10 / 5.2, 10 / 5.5]
    assert row(ray_benchmark.markdown(result), "study, 2 workers ÷ 1")[-1] == "met"
    del result["study"]
    assert "The seed-level study was not measured in this run." in ray_benchmark.markdown(result)


def test_the_two_worker_reading_is_the_model_of_the_runs_own_parts():
    one = {"update": 0.46, "workers_slowest": 0.442, "episode": 0.026}
    two = {"update": 0.31, "workers_slowest": 0.288, "episode": 0.032}
    task = {"ray_1": {"driver_split_s": one}, "ray_2": {"driver_split_s": two}, "ray_2_over_ray_1": 1.47}
    # 17 jobs of 26 ms on one worker; 9 on the slower of two, the driver's 18 ms alike: 0.46 / (0.018 + 9 · 0.026).
    predicted = 0.46 / (0.46 - 0.442 + 9 * 0.026)
    text = ray_benchmark.two_worker_reading(task)
    assert f"predicts {predicted:.2f}× against the measured 1.47×" in text
    assert "26.0 ms per episode for 17 jobs, 9 on the slower of 2 workers" in text
    assert "32.0 ms each against 26.0 ms on one worker (×1.23" in text
    assert "went from 18.0 to 22.0 ms" in text


def test_the_driver_section_is_rendered_by_the_ray_module():
    assert common.renderer("ray_driver") is ray_benchmark.driver_markdown
    assert common.renderer("ray") is ray_benchmark.markdown


def test_the_driver_section_names_its_command_until_a_result_is_stored(tmp_path):
    heading = next(heading for heading, names in common.SECTIONS.items() if names == ("ray_driver",))
    assert common.render_section(heading, tmp_path) == (
        "Not measured yet: `python -m benchmarks.ray --driver-scaling` stores `benchmarks/results/ray_driver.json` "
        "and renders this section from it."
    )
    # Stored beside the other results, it renders the section, and the page is its own rendering again.
    for path in common.RESULTS.glob("*.json"):
        (tmp_path / path.name).write_text(path.read_text())
    result = sweep(sweep_points(4e-3, 0.02, 1e-5, [0.0] * 7))
    (tmp_path / "ray_driver.json").write_text(json.dumps(result))
    assert common.render_section(heading, tmp_path) == ray_benchmark.driver_markdown(result)
    page = common.render_page(common.DOC.read_text(), tmp_path)
    assert ray_benchmark.driver_markdown(result) in page
    assert common.render_page(page, tmp_path) == page
