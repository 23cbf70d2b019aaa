"""The live view rendered into a recording Console; the operator key parser."""

from __future__ import annotations

import math
import re

from rich.console import Console

from imavctl.tui.live import KeyParser, status_lines, swarm_view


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
    console.print(swarm_view(statuses, ages, 3, mission_time_s=12.0, limit_s=60.0))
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
    assert "l<n> land drone n" in text


def test_plain_lines_match_the_view():
    lines = status_lines({1: _status(1)}, {1: 0.3}, 2, 5.0, None)
    assert len(lines) == 3
    assert lines[0].startswith("drone=1 | mode=flying")
    assert "battery" not in lines[0] and "batt=91%" in lines[0]
    assert lines[1].startswith("drone=2 | mode=-") and "no status" in lines[1]
    assert lines[2].startswith("t 5.0 s · 2 drones")


def test_not_launched_agent_says_so():
    lines = status_lines({2: _status(2, launched=False, launch_s=15.0)}, {2: 0.1}, 2)
    assert "waiting launch @15s" in lines[1]


def test_key_parser():
    parser = KeyParser()
    assert [parser.feed(c) for c in "l2"] == [None, ("land", 2)]
    assert parser.feed("L") == ("land", None)
    assert [parser.feed(c) for c in "e3"] == [None, ("emergency", 3)]
    assert [parser.feed(c) for c in "lx"] == [None, None]  # not a digit: dropped
    assert [parser.feed(c) for c in "l0"] == [None, None]  # drones are 1-based
    assert parser.feed("q") is None
