"""The yield spots' route lengths (compiled, imavctl/planning/routes.py) against their definition:
a textbook Dijkstra (tests/oracles/graph_search.py) on a graph built edge by edge from the
roadmap, the drone's links and the keep-out discs; ``clear_of`` against every distance; the
polyline distances against a textbook point-to-segment distance (tests/oracles/polyline.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracles import polyline as oracle
from oracles.graph_search import distances

from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements
from imavctl.planning.costs import DroneDisc, static_costs
from imavctl.planning.routes import (
    clear_of,
    far_from_paths,
    polyline_distance,
    route_lengths,
    smallest_k,
)
from imavctl.planning.search import clamp_drones

CONFIG = PlannerConfig()
KEEPOUT_M = 1.0


@pytest.fixture(scope="module")
def roadmap(imav_arena):
    return get_roadmap(imav_arena, CONFIG.roadmap)


@pytest.fixture(scope="module")
def static(imav_arena, roadmap):
    elements = ground_truth_elements(imav_arena)
    return static_costs(
        roadmap, elements, CONFIG.potential_weight, CONFIG.potential_sharpness_per_m
    )


def point_segment_m(p, a, b) -> float:
    """Distance from point p to segment ab (textbook projection, clamped to the segment)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    den = dx * dx + dy * dy
    t = 0.0 if den == 0.0 else min(1.0, max(0.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / den))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def oracle_routes(roadmap, static, xy, drones, k_connect) -> np.ndarray:
    """The route lengths by their definition: the edges static costs leave open and that keep out
    of every (clamped) disc, the start linked to its k nearest nodes by a segment that keeps the
    static clearance (sampled every sample step) and the discs; Dijkstra to exhaustion."""
    nodes = [tuple(map(float, p)) for p in roadmap.nodes]
    discs = clamp_drones(xy, drones, roadmap.margin_m)

    def free(a, b) -> bool:
        return all(point_segment_m((q.x, q.y), a, b) > q.keepout_m for q in discs)

    graph: dict = {u: [] for u in range(len(nodes))}
    for e, (i, j) in enumerate(roadmap.edges.tolist()):
        if math.isfinite(static.cost[e]) and free(nodes[i], nodes[j]):
            length = float(roadmap.lengths[e])
            graph[i].append((j, length))
            graph[j].append((i, length))
    nearest = sorted(range(len(nodes)), key=lambda v: math.dist(xy, nodes[v]))[:k_connect]
    graph["start"] = []
    step = roadmap.config.sample_step_m
    for v in nearest:
        length = math.dist(xy, nodes[v])
        count = max(2, math.ceil(length / step) + 1)
        samples = [
            (xy[0] + t * (nodes[v][0] - xy[0]), xy[1] + t * (nodes[v][1] - xy[1]))
            for t in np.linspace(0.0, 1.0, count)
        ]
        clear = static.obstacles.clearance(np.array(samples)).min()
        if clear >= roadmap.inflation_m - roadmap.margin_m and free(xy, nodes[v]):
            graph["start"].append((v, length))
    dist = distances(graph, "start")
    return np.array([dist.get(v, math.inf) for v in range(len(nodes))])


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    x=st.floats(-1.5, 9.5),
    y=st.floats(-4.5, 14.5),
    others=st.lists(st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5)), max_size=6),
)
def test_route_lengths_are_the_shortest_routes_around_the_drones(roadmap, static, x, y, others):
    drones = [DroneDisc(k + 2, x + dx, y + dy, KEEPOUT_M) for k, (dx, dy) in enumerate(others)]
    got = route_lengths(roadmap, static, (x, y), drones, CONFIG.k_connect)
    want = oracle_routes(roadmap, static, (x, y), drones, CONFIG.k_connect)
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-12)


def test_a_drone_ringed_by_others_reaches_only_the_nodes_inside_the_ring(roadmap, static):
    """Eight overlapping keep-outs round the start (none clamped: the start is outside each)."""
    xy = (7.0, 4.0)
    ring = [
        DroneDisc(k, xy[0] + 1.6 * math.cos(a), xy[1] + 1.6 * math.sin(a), KEEPOUT_M)
        for k, a in enumerate(np.linspace(0.0, 2 * math.pi, 8, endpoint=False))
    ]
    assert np.isfinite(route_lengths(roadmap, static, xy, [], CONFIG.k_connect)).sum() > 100
    reached = np.isfinite(route_lengths(roadmap, static, xy, ring, CONFIG.k_connect))
    inside = np.hypot(*(roadmap.nodes - xy).T) < 1.6 - KEEPOUT_M
    assert reached.any() and not reached[~inside].any()


@settings(deadline=None)  # the first example loads (or compiles) the kernel
@given(
    points=st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=30),
    discs=st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.0, 4.0)), max_size=10),
)
def test_clear_of_is_every_distance_at_least_the_radius(points, discs):
    got = clear_of(np.array(points, dtype=float), np.array(discs, dtype=float).reshape(-1, 3))
    want = [all(math.hypot(p[0] - x, p[1] - y) >= r for x, y, r in discs) for p in points]
    assert got.tolist() == want


coordinate = st.floats(-5, 5).map(lambda v: round(v, 1))  # rounded: repeated vertices, ties
point = st.tuples(coordinate, coordinate)
polyline = st.lists(point, min_size=1, max_size=6)


@settings(deadline=None)  # the first example loads (or compiles) the kernel
@given(points=st.lists(point, min_size=1, max_size=20), path=polyline)
def test_polyline_distance_is_the_textbook_distance_to_the_nearest_segment(points, path):
    got = polyline_distance(np.array(points, dtype=float), np.array(path, dtype=float))
    want = [oracle.polyline_distance(p, path) for p in points]
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


@settings(deadline=None)
@given(
    points=st.lists(point, min_size=1, max_size=20),
    paths=st.lists(polyline, max_size=4),
    need_m=st.floats(0.0, 4.0),
    masked=st.lists(st.booleans(), min_size=20, max_size=20),
)
def test_far_from_paths_keeps_the_masked_points_at_least_need_from_every_path(
    points, paths, need_m, masked
):
    mask = np.array(masked[: len(points)])
    starts = np.cumsum([0] + [len(p) for p in paths], dtype=np.int64)
    vertices = np.array([v for p in paths for v in p], dtype=float).reshape(-1, 2)
    got = far_from_paths(np.array(points, dtype=float), mask, vertices, starts, need_m)
    for k, p in enumerate(points):
        d = [oracle.polyline_distance(p, path) for path in paths]
        if any(abs(x - need_m) < 1e-9 for x in d):
            continue  # a tie: either side is right
        assert got[k] == (mask[k] and all(x >= need_m for x in d))


@settings(deadline=None)
@given(
    values=st.lists(st.floats(0.0, 5.0).map(lambda v: round(v, 1)), min_size=1, max_size=30),
    count=st.integers(1, 12),
)
def test_smallest_k_is_the_sorted_order_or_says_it_is_not_the_only_one(values, count):
    got, distinct = smallest_k(np.array(values), count)
    head = sorted(values)[: count + 1]
    assert distinct == (len(set(head)) == len(head))
    if distinct:
        assert got.tolist() == sorted(range(len(values)), key=values.__getitem__)[:count]
