"""Compiler and checks: the IMAV 2013 mission compiles to the original waypoints; each check fires."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from imavctl.dsl.checks import PointChecker, check_leg
from imavctl.dsl.compiler import compile_mission, did_you_mean, find_arena_file, load_mission
from imavctl.dsl.summary import summarize
from imavctl.dsl.taskgraph import HoverTask, LandTask, LapsTask, TaskGraph
from imavctl.errors import ImavError, UsageError

ROOT = Path(__file__).resolve().parents[1]
HEAD = 'mission "t" in arena "imav2013"\n'

# [ref §3.7] (Set A): laps waypoint -> pole looked at
ORIGINAL_LAPS = [
    ((-0.3, 1.7), "P2"),
    ((-0.3, 6.0), "P2"),
    ((-0.3, 10.3), "P3"),
    ((4.0, 10.3), "P3"),
    ((8.3, 10.3), "P4"),
    ((8.3, 6.0), "P4"),
    ((8.3, 1.7), "P1"),
    ((4.0, 1.7), "P1"),
    ((-0.3, 1.7), "P2"),
]


def codes(text: str, arena) -> list[str]:
    return [d.code for d in compile_mission(text, arena=arena).diagnostics]


def test_imav2013_mission_is_the_original(imav_arena):
    graph, arena = load_mission(ROOT / "missions" / "imav2013.imav")
    assert arena.name == "imav2013" and graph.arena == "imav2013"
    s = graph.settings
    assert (s.altitude_m, s.tolerance.x_m, s.tolerance.z_m, s.tolerance.yaw_deg) == (
        1.5,
        0.4,
        0.4,
        20.0,
    )
    assert (s.neighbour_timeout_s, s.offline_grace_s) == (5.0, 20.0)
    kinds = [t.kind for t in graph.tasks]
    assert kinds == ["take_off", "hover", "goto", "goto", "goto", "laps", "goto", "land"]
    assert isinstance(graph.tasks[1], HoverTask) and graph.tasks[1].duration_s == 1.0
    climb = graph.tasks[2]
    assert climb.keep_xy and climb.target[2] == 1.5 and climb.look_at.yaw_deg == 90.0
    front = graph.tasks[3]
    assert (
        front.target == (1.2, -3.0, 1.5)
        and front.point_name == "window_front"
        and front.look_at.yaw_deg == 90.0
    )
    cross = graph.tasks[4]
    assert (
        cross.target == (-0.3, 1.7, 1.5)
        and cross.look_at.pole == "P2"
        and cross.look_at.point == (1.2, 3.2)
    )
    laps = graph.tasks[5]
    assert isinstance(laps, LapsTask) and laps.budget_s == 300.0
    assert [(t.target[:2], t.look_at.pole) for t in laps.body] == ORIGINAL_LAPS
    assert all(t.target[2] == 1.5 and t.look_at.pole_known for t in laps.body)
    assert graph.tasks[6].target == (8.3, 13.3, 1.5) and graph.tasks[6].look_at.pole == "P4"
    land = graph.tasks[7]
    assert isinstance(land, LandTask) and land.in_zone and land.spots[0] == (5.3, 14.0)
    assert land.look_at.kind == "direction" and land.look_at.yaw_deg == -90.0
    assert land.hover_before_s == 0.5  # the original hovered 0.5 s over the landing point
    # spans point back at the source: the laps task starts on the `laps for 5 min:` line
    src = (ROOT / "missions" / "imav2013.imav").read_text().split("\n")
    assert src[laps.span.line - 1].startswith("laps for 5 min:")
    # the graph round-trips through JSON (what the scheduler reads)
    assert TaskGraph.model_validate_json(graph.model_dump_json()) == graph


def test_summary_numbers(imav_arena):
    graph, arena = load_mission(ROOT / "missions" / "imav2013.imav")
    summary = summarize(graph, arena)
    assert summary.lap_length_m == pytest.approx(4 * 8.6, abs=1e-9)  # rectangle 8.6 x 8.6 m
    lap_s = 34.4 / 0.5
    assert summary.laps == math.ceil(300 / lap_s) == 5
    assert summary.waypoints == 13 and summary.tasks == 8
    # pad (6.8,-3.5) -> climb 0.8 -> (1.2,-3) -> (-0.3,1.7) -> one lap -> (8.3,13.3) -> (5.3,14)
    legs = 0.8 + math.dist((6.8, -3.5), (1.2, -3.0)) + math.dist((1.2, -3.0), (-0.3, 1.7)) + 34.4
    legs += math.dist((-0.3, 1.7), (8.3, 13.3)) + math.dist((8.3, 13.3), (5.3, 14.0))
    assert summary.path_length_m == pytest.approx(legs, abs=0.01)
    flown = legs - 34.4 + 5 * 34.4
    expected = (
        3.0 + 1.0 + flown / 0.5 + 0.5 + 1.5 / 0.5
    )  # take-off, hover, legs, hover over the spot, landing
    assert summary.estimated_duration_s == pytest.approx(expected, abs=0.1)


def test_short_examples_are_valid():
    for rel in ("examples/short.imav", "examples/lab_short.imav"):
        result = compile_mission(ROOT / rel)
        assert result.valid, [d.message for d in result.diagnostics]
    lab = compile_mission(ROOT / "examples" / "lab_short.imav")
    assert lab.arena.name == "lab-small" and lab.arena_file.name == "lab_small.toml"
    short = summarize(*load_mission(ROOT / "examples" / "short.imav"))
    assert 60 <= short.estimated_duration_s <= 180 and short.laps_budget_s == 40.0


def test_check_leg_windows(imav_arena):
    # through the big window (x 0.95-2.59): fine; through the small one (x 5.90-6.80): too narrow
    assert check_leg(imav_arena, (1.8, -1.5), (1.8, 1.7), altitude_m=1.5) is None
    small = check_leg(imav_arena, (6.35, -1.5), (6.35, 1.7), altitude_m=1.5)
    assert small.code == "E303" and small.window == "small_window" and "big_window" in small.hint
    assert small.crossing_xy == pytest.approx((6.35, 0.125), abs=1e-9)
    # crossing the solid wall: accepted, the planner routes through the big window...
    assert check_leg(imav_arena, (1.2, -3.0), (-0.3, 1.7), altitude_m=1.5) is None
    # ...but only at a height the window allows (z 0.90-2.10)
    high = check_leg(imav_arena, (1.2, -3.0), (-0.3, 1.7), altitude_m=2.3)
    assert high.code == "E304" and high.window == "big_window"
    assert check_leg(imav_arena, (1.8, -1.5), (1.8, 1.7), altitude_m=0.85).code == "E304"
    # legs that stay on one side never cross a wall
    assert check_leg(imav_arena, (-0.3, 1.7), (8.3, 13.3), altitude_m=5.0) is None


def test_check_leg_without_a_fitting_window(lab_arena):
    narrow = lab_arena.model_copy(
        update={"drone": lab_arena.drone.model_copy(update={"size_m": 1.0, "safety_margin_m": 0.2})}
    )  # needs > 1.4 m, the door is 1.2 m
    problem = check_leg(narrow, (1.0, 1.0), (1.0, 3.0))
    assert problem.code == "E303" and problem.window is None and problem.wall == "divider"
    assert check_leg(lab_arena, (1.0, 1.0), (1.0, 3.0), altitude_m=1.2) is None
    assert check_leg(narrow, (5.0, 1.0), (5.0, 3.0)) is None  # beside the wall's end


def test_point_checker_numbers(imav_arena):
    checker = PointChecker(imav_arena)
    assert checker.check((-0.3, 1.7)) is None
    near = checker.check((1.2, 3.75))  # 0.55 from P2's centre, 0.35 from its surface
    assert near.code == "E302" and near.obstacle == "P2" and "0.35 m from pole P2" in near.message
    assert "0.15 m further" in near.hint
    assert checker.check((1.2, 3.91)) is None  # 0.51 m from the surface
    assert checker.check((3.0, 0.3)).code == "E302"  # against the wall (surface at y 0.25)
    assert checker.check((9.7, 5.0)).obstacle == "arena boundary"
    assert checker.check((10.1, 5.0)).code == "E301"


def test_inflation_comes_from_the_arena(lab_arena):
    # lab drone inflation 0.15 + 0.15 = 0.30 m: 0.4 m from pole A's surface is fine there
    checker = PointChecker(lab_arena)
    assert checker.check((1.5, 3.8 - 0.15 - 0.4)) is None
    assert checker.check((1.5, 3.8 - 0.15 - 0.25)).code == "E302"


def test_first_leg_starts_at_the_first_pad(imav_arena):
    # pad1 is (6.8, -3.5): flying straight "up" from it crosses the wall in the small window
    text = HEAD + "take-off\ngoto (6.8, 1.7)\nland\n"
    result = compile_mission(text, arena=imav_arena)
    assert [d.code for d in result.diagnostics] == ["E303"]
    assert "(6.8, -3.5)" in result.diagnostics[0].message


def test_laps_closing_leg_is_checked(imav_arena):
    text = (
        HEAD
        + "take-off\ngoto (1.8, 1.7)\nlaps for 1 min:\n    (6.35, 1.7)\n    (6.35, -1.5)\nland\n"
    )
    result = compile_mission(text, arena=imav_arena)
    msgs = [d.message for d in result.diagnostics]
    assert [d.code for d in result.diagnostics] == ["E303", "E303"]
    assert any("the end of the lap" in m for m in msgs)


def test_names_resolve_in_order_and_suggest(imav_arena):
    text = (
        HEAD
        + "point a = (1, 2, 1.4)\ntake-off\ngoto window_front facing 90 deg\n"
        + "goto a looking at window_front\ngoto window_front\nland\n"
    )  # (in front of the big window first: the drones must see it to fly through it, E307)
    result = compile_mission(text, arena=imav_arena)
    assert result.valid, [d.message for d in result.diagnostics]
    goto = result.graph.tasks[2]
    assert goto.target == (1.0, 2.0, 1.4) and goto.look_at.point == (1.2, -3.0)
    assert did_you_mean("p3", ["P3", "P4"]) == "'P3'"
    assert did_you_mean("windw_front", ["window_front", "final_landing"]) == "'window_front'"
    assert did_you_mean("zzz", ["P1"]) is None
    bad = compile_mission(HEAD + "take-off\ngoto windw_front\ngoto P2\nland\n", arena=imav_arena)
    assert [d.code for d in bad.diagnostics] == ["E104", "E106"]
    assert bad.diagnostics[0].hint == "did you mean 'window_front'?"


def test_order_checks(imav_arena):
    assert codes(HEAD + "land\n", imav_arena) == ["E402"]
    assert codes(HEAD + "take-off\nland\ntake-off\nland\n", imav_arena) == ["E404", "E404"]
    assert codes(HEAD + "take-off\ntake-off\nland\n", imav_arena) == ["E401"]
    assert codes(HEAD, imav_arena) == ["E402"]
    assert codes('take-off\nmission "t" in arena "imav2013"\nland\n', imav_arena) == ["E102"]


def test_land_after_hover_must_be_a_positive_time(imav_arena):
    graph = compile_mission(HEAD + "take-off\nland after hover 2 s\n", arena=imav_arena).graph
    assert graph.tasks[-1].hover_before_s == 2.0 and not graph.tasks[-1].in_zone
    result = compile_mission(HEAD + "take-off\nland after hover 0 s\n", arena=imav_arena)
    assert [d.code for d in result.diagnostics] == ["E202"]
    assert "hover time before landing" in result.diagnostics[0].message
    assert (result.diagnostics[0].span.line, result.diagnostics[0].span.col) == (3, 18)


def test_header_arena_must_match_the_given_arena(lab_arena):
    result = compile_mission(HEAD + "take-off\nland\n", arena=lab_arena)
    assert [d.code for d in result.diagnostics] == ["E103"]
    assert "lab-small" in result.diagnostics[0].hint


def test_setting_warnings_keep_the_mission_valid(imav_arena):
    text = HEAD + "altitude 1.2\ntake-off\naltitude 1.4 m\nland\n"
    result = compile_mission(text, arena=imav_arena)
    assert [d.code for d in result.diagnostics] == ["W502", "W503"]
    assert result.valid and result.graph.settings.altitude_m == 1.4


def test_yaw_is_wrapped(imav_arena):
    result = compile_mission(
        HEAD + "take-off\ngoto (4, -2) facing 270 deg\nland facing -540\n", arena=imav_arena
    )
    assert result.graph is not None, [d.message for d in result.diagnostics]
    assert result.graph.tasks[1].look_at.yaw_deg == -90.0
    assert result.graph.tasks[2].look_at.yaw_deg == 180.0


def test_unknown_arena_still_checks_the_rest(tmp_path):
    mission = tmp_path / "m.imav"
    mission.write_text('mission "x" in arena "nowhere"\ngoto (1, 2)\nhover 0\n')
    result = compile_mission(mission)
    assert [d.code for d in result.diagnostics] == ["E103", "E402", "E403", "E202"]
    assert result.arena is None and result.graph is None


def test_arena_lookup(tmp_path):
    assert (
        find_arena_file("imav2013", ROOT / "missions" / "imav2013.imav")
        == ROOT / "arenas" / "imav2013.toml"
    )
    assert (
        find_arena_file("lab-small", ROOT / "examples" / "x.imav")
        == ROOT / "examples" / "lab_small.toml"
    )
    assert find_arena_file("../arenas/imav2013", ROOT / "missions" / "x.imav") is None


def test_load_mission_raises_at_the_first_error():
    with pytest.raises(ImavError) as info:
        load_mission(ROOT / "examples" / "broken" / "inside_pole.imav")
    err = info.value
    assert (err.where.line, err.where.col) == (5, 6) and "[E302]" in err.message and err.hint
    with pytest.raises(UsageError):
        load_mission(ROOT / "missions" / "does_not_exist.imav")


def test_binary_file_is_a_located_finding(tmp_path):
    path = tmp_path / "junk.imav"
    path.write_bytes(b"take-off\n\xff\xfe\x00junk")
    result = compile_mission(path)
    assert [(d.code, d.span.line, d.span.col) for d in result.diagnostics] == [("E003", 2, 1)]
    path.write_bytes(b"take-off\nla\x00nd\n")
    assert [(d.code, d.span.line, d.span.col) for d in compile_mission(path).diagnostics] == [
        ("E003", 2, 3)
    ]


def test_the_language_reference_example_is_valid(imav_arena):
    import re

    readme = (ROOT / "imavctl" / "dsl" / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```\n(.*?)```", readme, re.S).group(1)
    result = compile_mission(block, arena=imav_arena)
    assert result.valid and result.diagnostics == []
    kinds = [t.kind for t in result.graph.tasks]
    assert kinds == ["take_off", "hover", "sleep", "goto", "goto", "goto", "goto", "laps", "land"]
    assert (
        result.graph.settings.cruise_speed_mps == 0.5
        and result.graph.settings.offline_grace_s == 20.0
    )


def test_every_leg_is_checked_first_legs_from_every_pad(imav_arena, monkeypatch):
    from imavctl.dsl import legs
    from imavctl.dsl.checks import LegProblem

    seen = []

    def every_leg_blocked(arena, start_xy, end_xy, altitude_m=None, **_):
        seen.append((start_xy, end_xy, altitude_m))
        return LegProblem("E303", "blocked", "hint", "w", None, start_xy)

    monkeypatch.setattr(legs, "check_leg_reachable", every_leg_blocked)
    text = HEAD + "take-off\ngoto (-0.3, 1.7)\ngoto (-0.3, 6.0)\nland\n"
    result = compile_mission(text, arena=imav_arena)
    assert [d.code for d in result.diagnostics] == ["E303", "E303"]
    # the first leg from every drone's pad (pad 1 first), then the rest from the previous point
    first = [((p.x, p.y), (-0.3, 1.7), 1.5) for p in imav_arena.pads]
    assert seen == [*first, ((-0.3, 1.7), (-0.3, 6.0), 1.5)]
