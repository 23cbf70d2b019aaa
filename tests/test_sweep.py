import json

import pytest

from imavctl.analysis.sweep import parse_range, summarize
from imavctl.errors import UsageError


def _run(n, seed, waiting_s, completed=None, collisions=0, flight=400.0):
    return {
        "drones": n,
        "seed": seed,
        "completed": n if completed is None else completed,
        "all_completed": True,
        "makespan_s": 500.0 + n,
        "flight_time_s": flight * n,
        "waiting_s": waiting_s * n,
        "conflicts": 2 * n,
        "min_separation_m": 3.0 - 0.3 * n,
        "collisions": collisions,
        "timed_out": False,
        "sim_time_s": 500.0,
        "wall_time_s": 50.0,
    }


def test_parse_range_forms_and_errors():
    assert parse_range("2..7") == [2, 3, 4, 5, 6, 7]
    assert parse_range("3") == [3] and parse_range("2,4,6") == [2, 4, 6]
    for bad in ("7..2", "a..b", "0..3", "2,x"):
        with pytest.raises(UsageError):
            parse_range(bad)


def test_summary_numbers_and_the_recommendation_with_its_reason():
    runs = [
        _run(n, s, waiting_s=w)
        for n, w in ((2, 0.0), (3, 4.0), (4, 10.0), (5, 40.0))
        for s in (1, 2)
    ]
    rows, rec = summarize(runs, max_waiting_fraction=0.05)
    by_n = {r["drones"]: r for r in rows}
    assert by_n[4]["waiting_fraction"] == pytest.approx(10.0 / 400.0)
    assert by_n[3]["conflicts_per_drone_minute"] == pytest.approx(
        (2 * 3 * 2) / (2 * 400.0 * 3 / 60.0)
    )
    assert by_n[5]["min_separation_m"] == pytest.approx(1.5)
    assert rec["drones"] == 4 and "with 5: waiting 10.0 %" in rec["reason"]


def test_a_collision_or_an_incomplete_mission_disqualifies_a_size():
    runs = [_run(2, 1, 0.0), _run(3, 1, 0.0, collisions=1), _run(4, 1, 0.0, completed=3)]
    rows, rec = summarize(runs, 0.05)
    assert rec["drones"] == 2 and "1 collisions" in rec["reason"]
    assert {r["drones"]: r["completion_rate"] for r in rows}[4] == pytest.approx(0.75)


def test_the_largest_size_tried_is_said_so_and_the_rule_is_stated(tmp_path):
    from imavctl.analysis.sweep import write_outputs

    runs = [_run(n, s, waiting_s=1.0) for n in (2, 3) for s in (1, 2)]
    rows, rec = summarize(runs, max_waiting_fraction=0.05)
    assert rec["drones"] == 3 and rec["largest_tried"]
    assert "largest size tried" in rec["reason"]
    assert rec["rule"].endswith("waiting at most 5 % of their flight time")
    paths = write_outputs(tmp_path, runs, rows, rec)
    png = tmp_path / "sweep.png"
    assert png in paths and png.stat().st_size > 10_000


def test_the_run_row_of_a_report():
    from imavctl.analysis.sweep import run_row

    report = {
        "per_drone": [
            {"mission_completed": True, "flight_time_s": 100.0, "time_waiting_s": 2.0},
            {"mission_completed": False, "flight_time_s": 50.0, "conflicts": 3},
        ],
        "all_missions_completed": False,
        "makespan_s": 120.0,
        "min_separation_m": 1.2,
        "collisions": 0,
        "timed_out": False,
        "sim_time_s": 130.0,
        "wall_time_s": 10.0,
    }
    row = run_row(2, 7, report)
    assert (row["completed"], row["flight_time_s"], row["waiting_s"], row["conflicts"]) == (
        1,
        150.0,
        2.0,
        3,
    )
    assert row["drones"] == 2 and row["seed"] == 7 and row["all_completed"] is False


def test_combinations_are_summarized_apart_and_the_best_one_is_recommended():
    runs = [
        {"offline grace": g} | _run(n, s, waiting_s=w)
        for g, waits in (("5", ((2, 0.0), (3, 40.0))), ("20", ((2, 0.0), (3, 4.0))))
        for n, w in waits
        for s in (1, 2, 3)
    ]
    rows, rec = summarize(runs, 0.05, ["offline grace"])
    assert [(r["offline grace"], r["drones"]) for r in rows] == [
        ("5", 2),
        ("5", 3),
        ("20", 2),
        ("20", 3),
    ]
    assert rec["drones"] == 3 and rec["params"] == {"offline grace": "20"}
    assert rec["reason"].startswith("with offline grace=20: 3 drones")
    assert "across parameter values" in rec["rule"]
    by = {c["params"]["offline grace"]: c["drones"] for c in rec["per_combination"]}
    assert by == {"5": 2, "20": 3}


def test_spread_and_failed_runs_in_the_aggregate(tmp_path):
    from imavctl.analysis.sweep import failed_row, write_outputs

    runs = [_run(2, s, 0.0) | {"makespan_s": m} for s, m in ((1, 100.0), (2, 200.0), (3, 400.0))]
    runs += [failed_row(3, 1, {}, "k", "ImavError: boom"), _run(3, 2, 0.0)]
    rows, rec = summarize(runs, 0.05)
    two, three = rows
    assert (two["makespan_q1_s"], two["median_makespan_s"], two["makespan_q3_s"]) == (
        150.0,
        200.0,
        300.0,
    )
    assert (three["runs"], three["failed"]) == (2, 1)
    assert rec["drones"] == 2 and "1 failed runs" in rec["reason"]
    paths = write_outputs(tmp_path, runs, rows, rec)
    text = (tmp_path / "sweep_runs.csv").read_text().splitlines()
    assert len(text) == 1 + len(runs) and "ImavError: boom" in text[4]
    assert json.loads((tmp_path / "sweep_runs.json").read_text())["runs"] == runs
    assert tmp_path / "sweep.png" in paths


def test_a_plot_per_parameter(tmp_path):
    from imavctl.analysis.sweep import write_outputs

    names = ["offline grace", "planner.k_connect"]
    runs = [
        {"offline grace": g, "planner.k_connect": k} | _run(n, 1, waiting_s=1.0)
        for g in ("5", "20")
        for k in ("5", "10")
        for n in (1, 2)
    ]
    rows, rec = summarize(runs, 0.05, names)
    paths = write_outputs(tmp_path, runs, rows, rec, names)
    for name in ("sweep_offline_grace.png", "sweep_planner_k_connect.png"):
        assert tmp_path / name in paths and (tmp_path / name).stat().st_size > 10_000
