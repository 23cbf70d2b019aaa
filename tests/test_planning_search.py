"""Planner search: paths keep the inflation clearance from obstacles and drones, and are
near-shortest (against the textbook grid planner, tests/oracles/grid_planner.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from oracles.grid_planner import GridPlanner

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements, plan_ground_truth
from imavctl.planning.costs import DroneDisc, static_costs
from imavctl.planning.search import plan_path

# Our paths trade length for clearance (potential weight 4, sharpness 8 /m): measured 1.13 worst
# over random pairs, about 1.22 for legs that turn around a wall end through the big window (the
# corridor is taken at its centre, not hugging the inflated corner). Stated bound:
LENGTH_FACTOR = 1.3


@pytest.fixture(scope="module")
def reference(imav_arena):
    return GridPlanner(imav_arena)


def _free_point(reference, rng_x, rng_y, margin=0.15):
    c = reference.obs.clearance(np.array([[rng_x, rng_y]]))[0]
    return c > reference.infl + margin


def assert_clear(obs, points, limit_m, step_m=0.01):
    for a, b in itertools.pairwise(points):
        c, where, name = obs.segment_clearance(a, b, step_m)
        assert c > limit_m, (
            f"segment {a}->{b} comes {c:.3f} m from {name} at {where} (limit {limit_m:.3f})"
        )


coords = st.tuples(st.floats(-1.4, 9.4), st.floats(-4.4, 14.4))


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(start=coords, goal=coords)
def test_paths_stay_out_of_inflated_obstacles_and_are_near_shortest(
    imav_arena, reference, start, goal
):
    assume(_free_point(reference, *start) and _free_point(reference, *goal))
    result = plan_ground_truth(imav_arena, start, goal)
    assert result.ok, result
    assert result.points[0] == start and result.points[-1] == goal
    assert_clear(reference.obs, result.points, reference.infl)
    ref = reference.length(start, goal)
    assert math.isfinite(ref)
    # grid endpoints are snapped by <= 0.07 m each
    assert result.length_m <= LENGTH_FACTOR * ref + 0.15, (result.length_m, ref)
    assert result.length_m >= math.dist(start, goal) - 1e-9


@pytest.fixture(scope="module")
def gt(imav_arena):
    config = PlannerConfig()
    roadmap = get_roadmap(imav_arena, config.roadmap)
    static = static_costs(
        roadmap,
        ground_truth_elements(imav_arena),
        config.potential_weight,
        config.potential_sharpness_per_m,
    )
    return config, roadmap, static


def _plan(gt, start, goal, drones=()):
    config, roadmap, static = gt
    return plan_path(
        roadmap,
        static,
        start,
        goal,
        list(drones),
        weight=config.potential_weight,
        sharpness_per_m=config.potential_sharpness_per_m,
        k_connect=config.k_connect,
    )


# other drones near the straight line start -> goal: (fraction along it, offset across it in m)
drone_spots = st.lists(st.tuples(st.floats(0.1, 0.9), st.floats(-2.5, 2.5)), min_size=1, max_size=4)


def _along(a, b, fraction, offset_m):
    (ax, ay), (bx, by) = a, b
    length = math.dist(a, b) or 1.0
    nx, ny = -(by - ay) / length, (bx - ax) / length
    return ax + fraction * (bx - ax) + offset_m * nx, ay + fraction * (by - ay) + offset_m * ny


def _segment_distance(p, a, b) -> float:
    """Exact distance from point p to segment a-b."""
    a, b, p = np.asarray(a), np.asarray(b), np.asarray(p)
    d = b - a
    t = 0.0 if not d.any() else float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
    return float(np.hypot(*(a + t * d - p)))


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(start=coords, goal=coords, spots=drone_spots)
def test_paths_keep_the_inflation_clearance_and_out_of_drone_keepouts(
    gt, reference, start, goal, spots
):
    """Every segment of a planned path: farther than the inflation from every obstacle (sampled
    every cm) and farther than its keep-out from every other drone (exact distance)."""
    assume(_free_point(reference, *start) and _free_point(reference, *goal))
    keepout = 1.5
    drones = [
        DroneDisc(k + 2, x, y, keepout)
        for k, (x, y) in enumerate(_along(start, goal, f, off) for f, off in spots)
        if math.dist((x, y), start) > keepout + 0.1 and math.dist((x, y), goal) > keepout + 0.1
    ]
    result = _plan(gt, start, goal, drones)
    assume(result.ok)
    assert_clear(reference.obs, result.points, reference.infl)
    for q in drones:
        for a, b in itertools.pairwise(result.points):
            assert _segment_distance((q.x, q.y), a, b) > q.keepout_m, (q, a, b)


def test_big_window_leg_crosses_the_wall_in_the_big_window(gt, imav_arena):
    r = _plan(gt, (6.35, -2.0), (6.35, 2.0))
    assert r.ok
    crossings = [
        (a, b) for a, b in zip(r.points, r.points[1:]) if (a[1] - 0.125) * (b[1] - 0.125) < 0
    ]
    assert len(crossings) == 1
    (ax, ay), (bx, by) = crossings[0]
    x = ax + (0.125 - ay) / (by - ay) * (bx - ax)
    assert 0.95 + 0.5 < x < 2.59 - 0.5  # inside the big window minus the inflation
    assert_clear(obstacles_from_arena(imav_arena), r.points, 0.5)


def test_path_keeps_out_of_other_drones_keepout(gt):
    # a drone sitting on the straight line between two lap corners
    drone = DroneDisc(2, 4.0, 10.3, 1.5)
    r = _plan(gt, (8.3, 10.3), (-0.3, 10.3), [drone])
    assert r.ok
    pts = np.array(r.points)
    for a, b in itertools.pairwise(pts):
        t = np.linspace(0, 1, 200)[:, None]
        seg = a * (1 - t) + b * t
        assert np.hypot(seg[:, 0] - 4.0, seg[:, 1] - 10.3).min() > 1.5
    assert r.length_m > 8.6 + 0.3  # it had to go around


def test_start_inside_a_drone_keepout_moves_away_not_closer(gt):
    drone = DroneDisc(2, 4.0, 5.0, 1.5)
    start = (4.0, 4.0)  # 1.0 m from the drone, inside its 1.5 m keep-out
    r = _plan(gt, start, (4.0, 1.5), [drone])
    assert r.ok
    pts = np.array(r.points)
    t = np.linspace(0, 1, 100)[:, None]
    for a, b in itertools.pairwise(pts):
        seg = a * (1 - t) + b * t
        assert np.hypot(seg[:, 0] - 4.0, seg[:, 1] - 5.0).min() >= 1.0 - 0.08


def test_goal_inside_keepout_is_reported_occupied(gt):
    r = _plan(gt, (8.3, 10.3), (4.0, 10.3), [DroneDisc(3, 4.5, 10.3, 1.5)])
    assert not r.ok and r.reason == "goal_occupied" and r.blocking == "drone 3"


def test_goal_in_obstacle_is_blocked_with_its_name(gt):
    r = _plan(gt, (8.3, 10.3), (3.4, 8.1))
    assert not r.ok and r.reason == "goal_blocked" and r.blocking == "C5"


def test_shortcut_never_costlier_than_the_chain(gt):
    r = _plan(gt, (6.8, -3.5), (5.3, 14.0))
    assert r.ok
    raw = sum(math.dist(a, b) for a, b in zip(r.raw_points, r.raw_points[1:]))
    assert r.length_m <= raw + 1e-9
    assert len(r.points) < len(r.raw_points)


def test_alt_heuristic_keeps_astar_optimal(imav_arena):
    """Same optimal cost with and without the landmark heuristic (it only prunes)."""
    from imavctl.planning.roadmap import RoadmapConfig, build_roadmap

    config = PlannerConfig()
    plain = build_roadmap(imav_arena, RoadmapConfig(landmarks=0))
    alt = build_roadmap(imav_arena, RoadmapConfig(landmarks=8))
    assert np.array_equal(plain.edges, alt.edges)
    w, k = config.potential_weight, config.potential_sharpness_per_m
    sp = static_costs(plain, ground_truth_elements(imav_arena), w, k)
    sa = static_costs(alt, ground_truth_elements(imav_arena), w, k)
    rng = np.random.default_rng(11)
    fewer = 0
    for _ in range(25):
        s, g = (
            (rng.uniform(-1.4, 9.4), rng.uniform(-4.4, 14.4)),
            (rng.uniform(-1.4, 9.4), rng.uniform(-4.4, 14.4)),
        )
        drones = [DroneDisc(2, rng.uniform(0, 8), rng.uniform(0, 12), 1.5)]
        a = plan_path(plain, sp, s, g, drones, weight=w, sharpness_per_m=k, simplify=False)
        b = plan_path(alt, sa, s, g, drones, weight=w, sharpness_per_m=k, simplify=False)
        assert a.ok == b.ok and a.reason == b.reason
        if a.ok:
            assert b.cost == pytest.approx(a.cost, rel=1e-9, abs=1e-9)
            assert b.expanded <= a.expanded
            fewer += b.expanded < a.expanded
    assert fewer >= 5


def test_a_repeated_search_is_answered_as_a_fresh_one(gt):
    """plan_path and route_lengths keep their recent answers on the static costs: asked again
    with the same inputs (in any order, among others) they answer what a search answers; an
    input of another type (a list start) or value (a drone moved by 1e-9 m) is searched."""
    from imavctl.planning.routes import _route_lengths, route_lengths
    from imavctl.planning.search import _plan_path

    config, roadmap, static = gt
    kw = {"weight": config.potential_weight, "sharpness_per_m": config.potential_sharpness_per_m}
    starts = [(8.3, 10.3), (0.5, -1.0), [8.3, 10.3]]
    drone_sets = [[], [DroneDisc(2, 4.0, 10.3, 1.5)], [DroneDisc(2, 4.0 + 1e-9, 10.3, 1.5)]]
    rng = np.random.default_rng(3)
    for _ in range(40):
        start = starts[rng.integers(len(starts))]
        drones = drone_sets[rng.integers(len(drone_sets))]
        got = plan_path(roadmap, static, start, (-0.3, 10.3), drones, **kw, k_connect=10)
        want = _plan_path(roadmap, static, start, (-0.3, 10.3), drones, *kw.values(), 10, True)
        assert got == want and type(got.points[0]) is type(start)
        route = route_lengths(roadmap, static, tuple(start), drones, config.k_connect)
        assert not route.flags.writeable
        assert np.array_equal(route, _route_lengths(roadmap, static, start, drones, 10))
    assert len(static.answers) > 0
