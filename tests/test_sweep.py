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
