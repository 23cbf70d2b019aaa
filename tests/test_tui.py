"""The live view rendered into a recording Console; the operator key parser."""

from __future__ import annotations

import math
import re

from rich.console import Console

from imavctl.tui.live import KeyParser, SwarmView


def _status(i: int, **changes) -> dict:
    st = {
        "drone_id": i,
        "time_s": 12.0,
        "flight_mode": "flying",
        "supervisor_state": "flying",
        "task_label": "goto (1.8, 1.5)",
        "task_index": 3,
        "task_count": 6,
        "lap_index": 0,
        "x": 1.0 * i,
        "y": 2.5,
        "z": 1.5,
        "yaw_rad": math.pi / 2,
        "localization_sigma_m": 0.08,
        "battery_pct": 91.0,
        "link_ok": True,
        "neighbours": [
            {"id": j, "online": True, "age_s": 0.05, "in_system": True} for j in (1, 2, 3) if j != i
        ],
        "planner_status": "planned",
        "waiting": False,
        "conflicts": 0,
        "replans": 1,
        "mission_completed": False,
        "finished": False,
        "launched": True,
        "poses_received": 100 * i,
        "events": [[11.5, f"drone {i} reached waypoint"]],
    }
    st.update(changes)
    return st


def test_live_view_shows_three_drones():
    statuses = {
        1: _status(1),
        2: _status(2, waiting=True, planner_status="waiting", conflicts=2),
        3: _status(3, flight_mode="landed", battery_pct=None, localization_sigma_m=None),
    }
    statuses[1]["neighbours"][1] = {"id": 3, "online": False, "age_s": 6.2, "in_system": True}
    ages = {1: 0.1, 2: 0.2, 3: 7.5}
    console = Console(record=True, width=250, color_system=None)
    console.print(SwarmView(statuses, ages, 3, mission_time_s=12.0, limit_s=60.0))
    text = console.export_text()
    rows = [line for line in text.splitlines() if re.match(r"^│\s*[123]\s*│", line)]
    assert [row.split("│")[2].strip() for row in rows] == ["flying", "flying", "landed"], text
    assert "4/6 goto (1.8, 1.5)" in text  # task index is 0-based in the status
    assert "3.00 2.50 1.50 90°" in text  # drone 3's pose, yaw in degrees
    assert "OFFLINE 7.5s" in text and "online 0.1s" in text
    assert "3:OFF 6.2s" in text
    assert "WAITING c2/r1" in text
    assert "t 12.0/60 s · 3 drones · airborne 2 · offline 1" in text
    assert "poses received 600" in text
    assert "l<n>⏎ land drone n" in text


def test_plain_lines_match_the_view():
    lines = SwarmView({1: _status(1)}, {1: 0.3}, 2, 5.0, None).lines()
    assert len(lines) == 3
    assert lines[0].startswith("drone=1 | mode=flying")
    assert "battery" not in lines[0] and "batt=91%" in lines[0]
    assert lines[1].startswith("drone=2 | mode=-") and "no status" in lines[1]
    assert lines[2].startswith("t 5.0 s · 2 drones")


def test_not_launched_agent_says_so():
    lines = SwarmView({2: _status(2, launched=False, launch_s=15.0)}, {2: 0.1}, 2).lines()
    assert "waiting launch @15s" in lines[1]


def test_key_parser_addresses_drones_1_to_99():
    parser = KeyParser()

    def feed(keys: str) -> list:
        return [parser.feed(c) for c in keys]

    assert feed("l2\r") == [None, None, ("land", 2)]
    assert feed("l12\r")[-1] == ("land", 12)  # not drone 1
    assert feed("e99 ")[-1] == ("emergency", 99)
    assert parser.feed("L") == ("land", None)
    assert feed("l1") == [None, None] and parser.pending.startswith("land drone 1")
    assert feed("3\x7f\x7f4\n")[-1] == ("land", 4)  # backspace edits the number
    assert feed("lx") == [None, None] and parser.feedback == "cancelled"
    assert feed("l0\r") == [None, None, None] and "no drone 0" in parser.feedback
    assert feed("l123") == [None] * 4 and "1-99" in parser.feedback
    assert feed("l\x1b") == [None, None] and parser.pending == ""  # Esc
    assert feed("l\r") == [None, None] and "none typed" in parser.feedback
    assert parser.feed("q") is None


def _render(view, width: int, height: int) -> list[str]:
    console = Console(record=True, width=width, height=height, color_system=None)
    console.print(view)
    return console.export_text().splitlines()


def test_the_view_is_usable_at_80x24():
    statuses = {
        i: _status(i, events=[[11.0, f"task {i} goto done at 11.0 s with a long tail of text"]])
        for i in range(1, 4)
    }
    view = SwarmView(
        statuses,
        {1: 0.1, 2: 0.2, 3: 0.3},
        3,
        12.0,
        400.0,
        title="imavctl run · short · 3 drones · tcp/127.0.0.1:43211",
        message="sent land to drone 2",
    )
    lines = _render(view, 80, 24)
    assert len(lines) <= 24 and max(len(line) for line in lines) <= 80
    text = "\n".join(lines)
    assert "t 12.0/400 s · 3 drones · air 3" in text  # the swarm line
    assert "l<n>⏎ land n" in text and "L land all" in text  # the key help
    assert "sent land to drone 2" in text  # the key feedback
    rows = [line for line in lines if re.match(r"^\s*[123] ", line)]
    assert len(rows) == 3 and all("flying" in row and "4/6" in row for row in rows), text


def test_many_drones_at_80x24_keep_the_swarm_line_and_keys_visible():
    statuses = {i: _status(i) for i in range(1, 41)}
    lines = _render(SwarmView(statuses, dict.fromkeys(statuses, 0.1), 40, 1.0), 80, 24)
    text = "\n".join(lines)
    assert len(lines) <= 24 and "40 drones" in text and "L land all" in text
    assert "more drones" in text


def test_the_drones_own_report_wins_over_a_stale_agent_status():
    """An emergency stop leaves the estimate at 1.49 m, a silent agent's status says flying: the
    drone's navdata (merged by the launcher) shows the truth."""
    stopped = _status(1, flight_mode="emergency", z=1.49)
    landed_by_watchdog = _status(2, flight_mode="flying", drone_mode="landed", drone_altitude_m=0.0)
    lines = SwarmView({1: stopped, 2: landed_by_watchdog}, {1: 0.1, 2: 30.0}, 2).lines()
    assert "mode=emergency" in lines[0] and "1.00 2.50 0.00 90°" in lines[0]
    assert "mode=landed" in lines[1] and "2.00 2.50 0.00 90°" in lines[1]
    assert "airborne 0" in lines[2]


def test_no_drone_link_lost_before_the_clock_has_run():
    at_start = _status(1, link_ok=False, time_s=0.0)
    later = _status(1, link_ok=False, time_s=30.0)
    assert "drone link lost" not in SwarmView({1: at_start}, {1: 0.1}, 1).lines()[0]
    assert "drone link lost" in SwarmView({1: later}, {1: 0.1}, 1).lines()[0]
