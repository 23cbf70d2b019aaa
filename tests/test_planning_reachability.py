"""check_leg: what `imavctl validate` asks the planner (ground-truth arena, inflated drone)."""

from __future__ import annotations

import itertools
import math

from imavctl.arena.model import Arena
from imavctl.planning.reachability import check_leg


def _without_window(arena, name):
    walls = []
    for wall in arena.walls:
        walls.append(
            wall.model_copy(update={"windows": [w for w in wall.windows if w.name != name]})
        )
    markers = [mk for mk in arena.markers if mk.on != name]
    return Arena.model_validate(
        arena.model_copy(update={"walls": walls, "markers": markers}).model_dump()
    )


def _widen(arena, name, to_m):
    walls = []
    for wall in arena.walls:
        ws = [w.model_copy(update={"to_m": to_m}) if w.name == name else w for w in wall.windows]
        walls.append(wall.model_copy(update={"windows": ws}))
    return Arena.model_validate(arena.model_copy(update={"walls": walls}).model_dump())


def test_leg_across_the_wall_goes_through_the_big_window(imav_arena):
    r = check_leg(imav_arena, (6.35, -2.0), (6.35, 2.0))
    assert r.reachable and r.blocking is None
    assert r.windows == ("big_window",)
    # longer than the 4 m straight line: it detours through the big window (x 0.95-2.59)
    assert 8.0 < r.length_m < 12.0
    crossing = [
        (a, b) for a, b in zip(r.waypoints, r.waypoints[1:]) if (a[1] - 0.125) * (b[1] - 0.125) <= 0
    ]
    assert crossing
    (ax, ay), (bx, by) = crossing[0]
    x = ax + (0.125 - ay) / (by - ay) * (bx - ax) if by != ay else ax
    assert 0.95 < x < 2.59


def test_point_in_the_small_window_is_impassable_and_named(imav_arena):
    r = check_leg(imav_arena, (6.35, -2.0), (6.35, 0.125))
    assert not r.reachable and r.blocking == "small_window" and r.where == (6.35, 0.125)
    assert "0.90 m" in r.detail and "1.00 m" in r.detail


def test_point_in_the_big_window_is_passable(imav_arena):
    r = check_leg(imav_arena, (1.77, -2.0), (1.77, 0.125))
    assert r.reachable and math.isclose(r.length_m, 2.125, abs_tol=1e-6)
    assert len(r.waypoints) == 2


def test_only_the_small_window_left_means_no_way_through_it_names_it(imav_arena):
    arena = _without_window(imav_arena, "big_window")
    r = check_leg(arena, (6.35, -2.0), (6.35, 2.0))
    assert not r.reachable and r.blocking == "small_window"
    assert r.where is not None and 5.9 <= r.where[0] <= 6.8 and abs(r.where[1] - 0.125) < 0.2


def test_a_small_window_widened_to_1_2_m_becomes_passable(imav_arena):
    arena = _widen(_without_window(imav_arena, "big_window"), "small_window", 7.10)
    r = check_leg(arena, (6.35, -2.0), (6.35, 2.0))
    assert r.reachable and r.length_m < 4.6


def test_end_point_at_a_pole_names_the_pole(imav_arena):
    r = check_leg(imav_arena, (4.0, 10.3), (3.4, 8.1))
    assert not r.reachable and r.blocking == "C5" and r.where == (3.4, 8.1)
    r = check_leg(imav_arena, (1.2, 3.2), (4.0, 4.0))
    assert not r.reachable and r.blocking == "P2"


def test_the_imav_set_a_mission_legs_are_all_reachable(imav_arena):
    legs = [
        (6.8, -3.5),
        (1.2, -3.0),
        (-0.3, 1.7),
        (-0.3, 6.0),
        (-0.3, 10.3),
        (4.0, 10.3),
        (8.3, 10.3),
        (8.3, 6.0),
        (8.3, 1.7),
        (4.0, 1.7),
        (-0.3, 1.7),
        (8.3, 13.3),
        (5.3, 14.0),
    ]
    for a, b in itertools.pairwise(legs):
        r = check_leg(imav_arena, a, b)
        assert r.reachable, (a, b, r)
        assert r.length_m >= math.dist(a, b) - 1e-9
