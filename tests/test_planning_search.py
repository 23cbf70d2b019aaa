"""Planner search: paths never enter inflated obstacles, and are near-shortest (grid reference)."""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements, plan_ground_truth
from imavctl.planning.costs import DroneDisc, static_costs
from imavctl.planning.search import plan_path

GRID_M = 0.1
# Our paths trade length for clearance (potential weight 4, sharpness 8 /m): measured 1.13 worst
# over random pairs, about 1.22 for legs that turn around a wall end through the big window (the
# corridor is taken at its centre, not hugging the inflated corner). Stated bound:
LENGTH_FACTOR = 1.3

_MOVES = [
    (1, 0),
    (0, 1),
    (-1, 0),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
    (2, 1),
    (1, 2),
    (-1, 2),
    (-2, 1),
    (-2, -1),
    (-1, -2),
    (1, -2),
    (2, -1),
]


class GridReference:
    """Fine-grid (0.1 m) shortest path in the inflated free space, 16-connected (<= 2.7 % long)."""

    def __init__(self, arena):
        self.obs = obstacles_from_arena(arena)
        self.infl = arena.drone.inflation_radius_m
        b = arena.bounds
        self.x0, self.y0 = b.x_min, b.y_min
        self.nx = round((b.x_max - b.x_min) / GRID_M) + 1
        self.ny = round((b.y_max - b.y_min) / GRID_M) + 1
        gx, gy = np.meshgrid(
            self.x0 + GRID_M * np.arange(self.nx),
            self.y0 + GRID_M * np.arange(self.ny),
            indexing="ij",
        )
        clear = self.obs.clearance(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(
            self.nx, self.ny
        )
        self.free = clear > self.infl
        self.clear = clear

    def cell(self, xy):
        return round((xy[0] - self.x0) / GRID_M), round((xy[1] - self.y0) / GRID_M)

    def length(self, start, goal) -> float:
        s, g = self.cell(start), self.cell(goal)
        free, nx, ny = self.free, self.nx, self.ny
        dist = {s: 0.0}
        heap = [(0.0, s)]
        steps = [(dx, dy, GRID_M * math.hypot(dx, dy)) for dx, dy in _MOVES]
        while heap:
            d, (i, j) = heapq.heappop(heap)
            if (i, j) == g:
                return d
            if d > dist[(i, j)]:
                continue
            for dx, dy, c in steps:
                a, b = i + dx, j + dy
                if 0 <= a < nx and 0 <= b < ny and free[a, b]:
                    sx, sy = (dx > 0) - (dx < 0), (dy > 0) - (dy < 0)
                    if abs(dx) == 2 and not (free[i + sx, j] and free[i + sx, j + dy]):
                        continue
                    if abs(dy) == 2 and not (free[i, j + sy] and free[i + dx, j + sy]):
                        continue
                    nd = d + c
                    if nd < dist.get((a, b), math.inf):
                        dist[(a, b)] = nd
                        heapq.heappush(heap, (nd, (a, b)))
        return math.inf


@pytest.fixture(scope="module")
def reference(imav_arena):
    return GridReference(imav_arena)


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
