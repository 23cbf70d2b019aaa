"""TrajectoryPlanner: the paper's replan rules, the empty-trajectory convention, waiting, map updates."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from imavctl import messages as m
from imavctl.agent.path_check import remaining_path
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.arena.geometry import obstacles_from_arena, wall_rectangles
from imavctl.planning import PlannerConfig

Z = 1.5
A, B = (8.3, 10.3, Z), (-0.3, 10.3, Z)  # two lap corners, straight free line between them


def pose(x, y):
    return (x, y, Z, 0.0, 0.0, 0.0)


def nb(drone_id, x, y, online=True):
    return m.Neighbour(drone_id, x, y, Z, 0.0, online)


def detector_view(arena, open_windows, poles="known"):
    """Obstacles as the obstacle detector reports them: poles + wall pieces with the found openings."""
    walls = []
    for wall in arena.walls:
        for name, (cx, cy, hl, ht, ux, uy) in wall_rectangles(wall, open_windows):
            walls.append(
                m.WallPiece(
                    name, (cx - hl * ux, cy - hl * uy), (cx + hl * ux, cy + hl * uy), 2 * ht
                )
            )
    chosen = [
        p
        for p in arena.poles
        if poles == "all" or p.known or (isinstance(poles, set) and p.name in poles)
    ]
    return m.Obstacles(
        0.0,
        tuple(m.PoleObstacle(p.name, p.center, p.radius_m, p.known) for p in chosen),
        tuple(walls),
    )


@pytest.fixture
def planner(imav_arena):
    return TrajectoryPlanner(imav_arena)


def test_first_plan_then_silence_waypoints_carry_goal_z(planner):
    t = planner.step(0.0, pose(*A[:2]), B, None, [])
    assert t.status == "planned" and planner.last_status == "planned"
    assert t.waypoints[0][:2] == A[:2] and t.waypoints[-1] == B
    assert all(w[2] == Z for w in t.waypoints)
    assert len(t.waypoints) == 2  # straight line, simplified
    for k in range(5):  # nothing changes: nothing new
        assert planner.step(0.05 * (k + 1), pose(8.0 - 0.2 * k, 10.3), B, None, []) is None
    assert planner.plans == 1 and planner.replans == 0


def test_goal_change_publishes_empty_then_the_new_path(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    t1 = planner.step(0.05, pose(*A[:2]), (4.0, 13.0, 1.2), None, [])
    assert t1.waypoints == () and t1.status == "replanning"
    t2 = planner.step(0.10, pose(*A[:2]), (4.0, 13.0, 1.2), None, [])
    assert t2.status == "planned" and t2.waypoints[-1] == (4.0, 13.0, 1.2)
    assert all(w[2] == 1.2 for w in t2.waypoints)


def test_goal_change_without_the_empty_convention_replans_at_once(imav_arena):
    planner = TrajectoryPlanner(imav_arena, PlannerConfig(empty_before_replan=False))
    planner.step(0.0, pose(*A[:2]), B, None, [])
    t = planner.step(0.05, pose(*A[:2]), (4.0, 13.0, Z), None, [])
    assert t.status == "planned" and t.waypoints[-1] == (4.0, 13.0, Z)


def test_off_path_trigger_at_0_6_m(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    assert planner.step(0.05, pose(5.0, 10.3 + 0.55), B, None, []) is None  # 0.55 m off: keep
    t = planner.step(0.10, pose(5.0, 10.3 + 0.65), B, None, [])  # 0.65 m off: replan
    assert t.status == "replanning" and planner.last_trigger == "off_path"
    t = planner.step(0.15, pose(5.0, 10.95), B, None, [])
    assert t.status == "planned" and t.waypoints[0][:2] == (5.0, 10.95)
    assert planner.replans == 1 and planner.conflicts == 0


def test_drone_entering_the_remaining_path_triggers_and_counts_a_conflict(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    # a drone 4.0 m ahead, 1.7 m beside the path: outside its 1.5 m keep-out -> nothing
    assert planner.step(0.05, pose(*A[:2]), B, None, [nb(2, 4.3, 12.0)]) is None
    # it moves to 1.2 m from the path: its keep-out now covers the path
    t = planner.step(0.10, pose(*A[:2]), B, None, [nb(2, 4.3, 11.5)])
    assert t.status == "replanning" and planner.last_trigger == "drone" and planner.conflicts == 1
    t = planner.step(0.15, pose(*A[:2]), B, None, [nb(2, 4.3, 11.5)])
    assert t.status == "planned"
    pts = np.array([w[:2] for w in t.waypoints])
    s = np.linspace(0, 1, 100)[:, None]
    for a, b in itertools.pairwise(pts):
        seg = a * (1 - s) + b * s
        assert np.hypot(seg[:, 0] - 4.3, seg[:, 1] - 11.5).min() > 1.5


def test_drone_behind_us_on_the_flown_part_does_not_trigger(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    # we are at x = 4.0; a drone at x = 6.5 sits on the part already flown
    assert planner.step(0.05, pose(4.0, 10.3), B, None, [nb(2, 6.5, 10.3)]) is None


def test_neighbours_beyond_the_radius_are_ignored(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    # on the path but 5.3 m away (radius 5.0 m): ignored entirely
    assert planner.step(0.05, pose(*A[:2]), B, None, [nb(2, 3.0, 10.3)]) is None
    # the same drone at 4.8 m: considered
    assert planner.step(0.10, pose(*A[:2]), B, None, [nb(2, 3.5, 10.3)]).status == "replanning"


def test_a_reported_offline_neighbour_is_still_avoided(planner):
    # the Supervisor keeps a silent drone (online False) during its grace time: still an obstacle
    planner.step(0.0, pose(*A[:2]), B, None, [])
    t = planner.step(0.05, pose(*A[:2]), B, None, [nb(3, 6.0, 10.3, online=False)])
    assert t.status == "replanning" and planner.last_trigger == "drone"


def test_neighbour_radius_is_configurable_paper_2_5_m(imav_arena):
    planner = TrajectoryPlanner(imav_arena, PlannerConfig(neighbour_radius_m=2.5))
    planner.step(0.0, pose(*A[:2]), B, None, [])
    assert planner.step(0.05, pose(*A[:2]), B, None, [nb(2, 5.5, 10.3)]) is None  # 2.8 m away
    assert (
        planner.step(0.10, pose(*A[:2]), B, None, [nb(2, 6.0, 10.3)]).status == "replanning"
    )  # 2.3 m


def test_goal_occupied_waits_then_plans_when_free(planner):
    # a drone 0.7 m from our goal but 8.6 m from us: beyond the radius, ignored
    t = planner.step(0.0, pose(*A[:2]), B, None, [nb(2, -0.3, 11.0)])
    assert t.status == "planned"
    t = planner.step(0.05, pose(3.0, 10.3), B, None, [nb(2, -0.3, 11.0)])  # now 3.4 m away: seen
    assert t.status == "replanning" and planner.last_trigger == "drone" and planner.conflicts == 1
    t = planner.step(0.10, pose(3.0, 10.3), B, None, [nb(2, -0.3, 11.0)])
    assert t.waypoints == () and t.status == "waiting" and planner.conflicts == 2
    assert (
        planner.step(0.15, pose(3.0, 10.3), B, None, [nb(2, -0.3, 11.0)]) is None
    )  # still waiting
    t = planner.step(0.20, pose(3.0, 10.3), B, None, [nb(2, -0.3, 12.5)])  # 2.2 m: free
    assert t.status == "planned" and t.waypoints[-1] == B


def test_no_feasible_path_gives_an_empty_trajectory_once(planner):
    # the goal beyond the window wall: both windows unknown a priori, so the wall is closed
    t = planner.step(0.0, pose(6.8, -3.5), (-0.3, 1.7, Z), None, [])
    assert t.waypoints == () and t.status == "no_path"
    assert planner.step(0.05, pose(6.8, -3.5), (-0.3, 1.7, Z), None, []) is None


def test_unknown_window_closed_until_reported_then_path_through_it(imav_arena, planner):
    view = detector_view(imav_arena, set())
    assert planner.step(0.0, pose(1.2, -3.0), (-0.3, 1.7, Z), view, []).status == "no_path"
    view = detector_view(imav_arena, {"small_window"})  # too narrow: still none
    assert planner.step(0.05, pose(1.2, -3.0), (-0.3, 1.7, Z), view, []) is None
    view = detector_view(imav_arena, {"small_window", "big_window"})
    t = planner.step(0.10, pose(1.2, -3.0), (-0.3, 1.7, Z), view, [])
    assert t.status == "planned"
    obs = obstacles_from_arena(imav_arena)
    pts = [w[:2] for w in t.waypoints]
    crossing = [(a, b) for a, b in itertools.pairwise(pts) if (a[1] - 0.125) * (b[1] - 0.125) <= 0]
    x = [a[0] + (0.125 - a[1]) / (b[1] - a[1]) * (b[0] - a[0]) for a, b in crossing if b[1] != a[1]]
    assert x and all(1.45 < v < 2.09 for v in x)
    for a, b in itertools.pairwise(pts):
        assert obs.segment_clearance(a, b, 0.01)[0] > 0.5


def test_newly_mapped_pole_on_the_path_triggers_a_replan(imav_arena, planner):
    start, goal = (4.8, 2.0), (4.8, 6.5)  # straight through unknown pole C8 (4.8, 4.1)
    t = planner.step(0.0, pose(*start), (*goal, Z), None, [])
    assert t.status == "planned" and len(t.waypoints) == 2
    # a view without C8 changes nothing
    assert (
        planner.step(0.05, pose(*start), (*goal, Z), detector_view(imav_arena, set()), []) is None
    )
    t = planner.step(0.10, pose(*start), (*goal, Z), detector_view(imav_arena, set(), {"C8"}), [])
    assert t.status == "replanning" and planner.last_trigger == "map"
    t = planner.step(0.15, pose(*start), (*goal, Z), detector_view(imav_arena, set(), {"C8"}), [])
    pts = [w[:2] for w in t.waypoints]
    assert (
        min(
            obstacles_from_arena(imav_arena).segment_clearance(a, b, 0.01)[0]
            for a, b in itertools.pairwise(pts)
        )
        > 0.5
    )


def test_start_inside_another_drones_keepout_does_not_deadlock(planner):
    # another drone 1.0 m away (keep-out 1.5 m); our goal is on the far side from it
    t = planner.step(0.0, pose(4.0, 6.0), (4.0, 2.0, Z), None, [nb(2, 4.0, 7.0)])
    assert t.status == "planned"
    # moving away along the path does not retrigger
    assert planner.step(0.05, pose(4.0, 5.8), (4.0, 2.0, Z), None, [nb(2, 4.0, 7.0)]) is None


def test_goal_none_publishes_idle_once(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    t = planner.step(0.05, pose(*A[:2]), None, None, [])
    assert t.waypoints == () and t.status == "idle"
    assert planner.step(0.10, pose(*A[:2]), None, None, []) is None


def test_remaining_path_projection():
    d, rest = remaining_path([(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)], (3.0, 0.5))
    assert (
        d == pytest.approx(0.5)
        and rest[0] == pytest.approx((3.0, 0.0))
        and rest[1:] == [(4.0, 0.0), (4.0, 4.0)]
    )
    d, rest = remaining_path([(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)], (4.5, 2.0))
    assert d == pytest.approx(0.5) and rest == [pytest.approx((4.0, 2.0)), (4.0, 4.0)]


def test_reset_forgets_the_path_and_plans_again_without_an_empty_first(planner):
    planner.step(0.0, pose(*A[:2]), B, None, [])
    planner.reset()
    t = planner.step(0.05, pose(7.0, 10.3), B, None, [])
    assert t.status == "planned" and t.waypoints[0][:2] == (7.0, 10.3) and planner.plans == 2


def test_contested_goal_the_nearer_drone_has_the_right_of_way(imav_arena):
    # Both drones head for B; drone 7 is 1.2 m from it (inside the 1.5 m keep-out, not on it).
    near = TrajectoryPlanner(imav_arena, drone_id=3)  # we are 1.1 m from B: we go first
    t = near.step(0.0, pose(-0.3, 9.2), B, None, [nb(7, 0.9, 10.3)])
    assert t.status == "planned" and t.waypoints[-1] == B
    far = TrajectoryPlanner(imav_arena, drone_id=7)  # the other drone, seeing us: it waits
    t = far.step(0.0, pose(0.9, 10.3), B, None, [nb(3, -0.3, 9.2)])
    assert t.status == "waiting" and t.waypoints == ()


def test_contested_goal_ties_go_to_the_lower_id_and_occupied_goals_always_wait(imav_arena):
    low = TrajectoryPlanner(imav_arena, drone_id=2)
    high = TrajectoryPlanner(imav_arena, drone_id=5)
    # symmetric: both 1.2 m from B
    assert low.step(0.0, pose(-0.3, 9.1), B, None, [nb(5, 0.9, 10.3)]).status == "planned"
    assert high.step(0.0, pose(0.9, 10.3), B, None, [nb(2, -0.3, 9.1)]).status == "waiting"
    # a drone 0.8 m from B is ON it (< 2 x 0.5 m inflation): even a nearer drone waits
    fresh = TrajectoryPlanner(imav_arena, drone_id=1)
    assert fresh.step(0.0, pose(-0.3, 9.8), B, None, [nb(9, 0.5, 10.3)]).status == "waiting"


def test_right_of_way_path_keeps_clear_of_the_waiting_drone(imav_arena):
    near = TrajectoryPlanner(imav_arena, drone_id=1)
    other = (0.9, 10.3)
    t = near.step(0.0, pose(-0.3, 9.2), B, None, [nb(2, *other)])
    pts = [w[:2] for w in t.waypoints]
    closest = min(
        math.hypot(other[0] - (a[0] + s * (b[0] - a[0])), other[1] - (a[1] + s * (b[1] - a[1])))
        for a, b in itertools.pairwise(pts)
        for s in np.linspace(0, 1, 50)
    )
    assert closest >= near.goal_occupied_m - 1e-6


def test_a_stale_neighbour_keep_out_grows_with_the_age_of_its_last_pose(planner):
    """A drone whose poses stopped (its agent silent or frozen) hovers on its firmware, which
    holds a speed, not a place: its keep-out grows by the drift it may have made, up to a cap."""
    config = planner.config
    heard = m.Neighbour(2, 1.0, 1.0, Z, 10.0, True)
    (fresh,) = planner.nearby_drones((0.0, 0.0), [heard], 10.0 + config.stale_neighbour_after_s)
    assert fresh.keepout_m == planner.keepout_m
    (late,) = planner.nearby_drones(
        (0.0, 0.0), [heard], 10.0 + config.stale_neighbour_after_s + 4.0
    )
    assert late.keepout_m == pytest.approx(
        planner.keepout_m + 4.0 * config.stale_neighbour_drift_mps
    )
    (old,) = planner.nearby_drones((0.0, 0.0), [heard], 1000.0)
    assert old.keepout_m == pytest.approx(planner.keepout_m + config.stale_neighbour_margin_max_m)
    (undated,) = planner.nearby_drones((0.0, 0.0), [heard])  # no clock given: as before
    assert undated.keepout_m == planner.keepout_m


def _nearest_on(points, c):
    """The point of the polyline ``points`` nearest to ``c`` (sampled every cm)."""
    best = None
    for (ax, ay), (bx, by) in itertools.pairwise(points):
        for t in np.linspace(0.0, 1.0, 1 + int(math.dist((ax, ay), (bx, by)) / 0.01)):
            p = (ax + t * (bx - ax), ay + t * (by - ay))
            if best is None or math.dist(p, c) < math.dist(best, c):
                best = p
    return best


def test_drifting_into_a_static_obstacles_buffer_replans_from_there(imav_arena, planner):
    # a path past the known pole P3 (1.2, 8.8; r 0.2); the drone drifts towards it, well inside
    # the off-path tolerance: 5 cm into the inflation buffer it replans ("buffer")
    goal = (2.0, 10.5, Z)
    t = planner.step(0.0, pose(2.0, 7.0), goal, None, [])
    c, r = (1.2, 8.8), 0.2
    p = _nearest_on([w[:2] for w in t.waypoints], c)
    u = ((c[0] - p[0]) / math.dist(p, c), (c[1] - p[1]) / math.dist(p, c))

    def at(clearance_m):  # the point towards P3 from the path with this clearance from it
        s = math.dist(p, c) - r - clearance_m
        return pose(p[0] + s * u[0], p[1] + s * u[1])

    inflation = planner.inflation_m
    assert planner.step(0.05, at(inflation - 0.03), goal, None, []) is None
    t = planner.step(0.10, at(inflation - 0.07), goal, None, [])
    assert t.status == "replanning" and planner.last_trigger == "buffer"
    t = planner.step(0.15, at(inflation - 0.07), goal, None, [])
    assert t.status == "planned" and planner.replans == 1
    # the new path begins inside the buffer: it replans only once 5 cm deeper than that
    assert planner.step(0.20, at(inflation - 0.10), goal, None, []) is None
    assert planner.step(0.25, at(inflation - 0.13), goal, None, []).status == "replanning"


def test_a_window_is_closed_at_an_altitude_it_cannot_be_passed_at():
    """The warehouse's high window is open from 1.6 m to 3.2 m (1.96-2.84 m less the drone's
    vertical clearance): at 2.4 m the planner goes through it, at 1.2 m it finds no way through
    the mezzanine wall (before, it planned through it at any altitude: a yield spot behind it)."""
    from pathlib import Path

    from imavctl.arena import load_arena

    arena = load_arena(Path(__file__).resolve().parents[1] / "arenas" / "warehouse.toml")
    p = TrajectoryPlanner(arena)
    front, back = (3.0, 8.8), (3.0, 11.5)
    start = (front[0], front[1], 2.4, 0.0, 0.0, 0.0)
    t = p.step(0.0, start, (*back, 2.4), None, [])
    assert t.status == "planned" and len(t.waypoints) == 2  # straight through the window
    p.reset()
    t = p.step(1.0, (front[0], front[1], 1.2, 0.0, 0.0, 0.0), (*back, 1.2), None, [])
    assert t.status == "no_path", t  # the wall spans the arena: no other way
    p.reset()
    assert p.step(2.0, start, (*back, 2.4), None, []).status == "planned"  # open again
