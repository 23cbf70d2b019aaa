"""Compiled planner kernels against their numpy/Python references (same numbers, same paths)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imavctl.arena.geometry import known_windows
from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements
from imavctl.planning.costs import (
    DroneDisc,
    drone_array,
    drone_cost_list,
    elements_from_arena,
    evaluate_segments,
    evaluate_segments_reference,
    static_costs,
)
from imavctl.planning.search import (
    astar,
    edge_cost_with_drones,
    heuristic,
    plan_path,
    plan_path_reference,
)

CONFIG = PlannerConfig()
W, K = CONFIG.potential_weight, CONFIG.potential_sharpness_per_m


@pytest.fixture(scope="module")
def roadmap(imav_arena):
    return get_roadmap(imav_arena, CONFIG.roadmap)


@pytest.fixture(scope="module", params=["ground_truth", "a_priori"])
def static(request, imav_arena, roadmap):
    """Both element sets the planner sees: the real arena, and an agent's a-priori map."""
    if request.param == "ground_truth":
        elements = ground_truth_elements(imav_arena)
    else:
        elements = elements_from_arena(
            imav_arena, include_unknown_poles=False, open_windows=known_windows(imav_arena)
        )
    return static_costs(roadmap, elements, W, K)


def test_csr_adjacency_is_the_adjacency_list(roadmap):
    for u, pairs in enumerate(roadmap.adjacency):
        a, b = roadmap.adj_start[u], roadmap.adj_start[u + 1]
        assert list(zip(roadmap.adj_node[a:b].tolist(), roadmap.adj_edge[a:b].tolist())) == pairs


xy = st.tuples(st.floats(-2.5, 10.5), st.floats(-5.5, 15.5))


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    starts=st.lists(xy, min_size=1, max_size=12),
    ends=st.lists(xy, min_size=1, max_size=12),
    one_start=st.booleans(),
    drones=st.lists(st.tuples(xy, st.floats(0.0, 2.0)), max_size=5),
    step=st.sampled_from([0.05, 0.1, 0.2]),
)
def test_segments_kernel_matches_reference(static, starts, ends, one_start, drones, step):
    s = np.array(starts[:1] if one_start else (starts * len(ends))[: len(ends)])
    e = np.array(ends)
    discs = [DroneDisc(k + 2, x, y, r) for k, ((x, y), r) in enumerate(drones)]
    ref = evaluate_segments_reference(s, e, static.obstacles, 0.5, discs, W, K, step)
    new = evaluate_segments(s, e, static.obstacles, 0.5, discs, W, K, step)
    np.testing.assert_allclose(new.cost, ref.cost, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(new.min_static, ref.min_static, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(new.min_drone, ref.min_drone, rtol=1e-12, atol=1e-12)


def test_edge_costs_with_drones_match_drone_cost_list(roadmap, static):
    """Every edge, several drone layouts: the on-the-fly cost equals the re-costed list."""
    rng = np.random.default_rng(5)
    touched = 0
    for _ in range(6):
        drones = [
            DroneDisc(k + 2, rng.uniform(-1, 9), rng.uniform(-4, 14), rng.uniform(0.2, 1.6))
            for k in range(rng.integers(1, 6))
        ]
        ref = np.array(drone_cost_list(roadmap, static, drones, W, K))
        qs = drone_array(drones)
        new = np.array(
            [
                edge_cost_with_drones(e, static.cost, roadmap.edge_geom, qs, W, K)
                for e in range(roadmap.n_edges)
            ]
        )
        assert np.array_equal(np.isinf(new), np.isinf(ref))
        finite = np.isfinite(ref)
        np.testing.assert_allclose(new[finite], ref[finite], rtol=1e-12, atol=1e-12)
        touched += int(np.sum(ref[finite] != static.cost[finite]))
    assert touched > 100  # the drones did change many costs


def test_plan_path_matches_reference_on_random_queries(imav_arena, roadmap, static):
    """Same outcome, same optimal cost (1e-9), the same nodes and A* expansions in practice."""
    rng = np.random.default_rng(2013)
    identical = planned = 0
    for trial in range(150):
        s = (float(rng.uniform(-2, 10)), float(rng.uniform(-5, 15)))
        g = (float(rng.uniform(-2, 10)), float(rng.uniform(-5, 15)))
        if trial % 3 == 0:  # short legs, the common case in flight
            g = (s[0] + float(rng.normal(0, 2)), s[1] + float(rng.normal(0, 2)))
        drones = [
            DroneDisc(
                k + 2, s[0] + float(rng.uniform(-5, 5)), s[1] + float(rng.uniform(-5, 5)), 1.5
            )
            for k in range(rng.integers(0, 7))
        ]
        a = plan_path_reference(roadmap, static, s, g, drones, weight=W, sharpness_per_m=K)
        b = plan_path(roadmap, static, s, g, drones, weight=W, sharpness_per_m=K)
        assert (a.ok, a.reason, a.blocking, a.where) == (b.ok, b.reason, b.blocking, b.where)
        if a.ok:
            planned += 1
            assert b.cost == pytest.approx(a.cost, rel=1e-9, abs=1e-9)
            identical += (
                a.raw_points == b.raw_points and a.points == b.points and a.expanded == b.expanded
            )
    assert planned >= 50
    assert identical >= planned - 2  # ties within the last bits may pick another equal-cost path


def test_astar_kernel_expands_like_the_reference(roadmap, static):
    """The heap order (f, g, node) is heapq's: the same nodes are expanded, the same chain found."""
    from imavctl.planning.search import astar_kernel

    rng = np.random.default_rng(3)
    n = roadmap.n_nodes
    for _ in range(20):
        a, b = rng.integers(0, n, 2)
        goal = tuple(roadmap.nodes[b])
        start = tuple(roadmap.nodes[a])
        start_edges = [(int(a), 0.0)]
        goal_edges = {int(b): 0.0}
        drones = [DroneDisc(2, float(rng.uniform(0, 8)), float(rng.uniform(-3, 13)), 1.5)]
        cost = drone_cost_list(roadmap, static, drones, W, K)
        h = [*heuristic(roadmap, goal, goal_edges).tolist(), math.dist(start, goal), 0.0]
        chain, gvals, expanded = astar(roadmap.adjacency, cost, h, start_edges, goal_edges)
        kchain, kg, kexpanded = astar_kernel(
            roadmap.adj_start,
            roadmap.adj_node,
            static.adjacency_cost(roadmap),
            roadmap.adj_geom,
            roadmap.nodes,
            roadmap.node_landmarks,
            drone_array(drones),
            W,
            K,
            np.array(start),
            np.array(goal),
            np.array([a], dtype=np.int64),
            np.zeros(1),
            np.array([b], dtype=np.int64),
            np.zeros(1),
        )
        assert kchain.tolist() == chain and kexpanded == expanded
        np.testing.assert_allclose(kg, gvals, rtol=1e-12)


def test_column_kernel_matches_reference(imav_arena, roadmap):
    """Each obstacle kind (bounds, circle, rectangle): the same integral (1e-12) and minimum."""
    from imavctl.planning.costs import column_reference, column_values

    for element in [None, *ground_truth_elements(imav_arena)]:
        ref_integral, ref_min = column_reference(roadmap, element, K)
        integral, minimum = column_values(roadmap, element, K)
        np.testing.assert_allclose(integral, ref_integral, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(minimum, ref_min, rtol=1e-12, atol=1e-15)


def test_static_costs_match_numpy_assembly(imav_arena, roadmap):
    """Costs and blocking element per edge, as the numpy assembly of the reference columns."""
    from imavctl.planning.costs import column_reference

    elements = ground_truth_elements(imav_arena)
    static = static_costs(roadmap, elements, W, K)
    total = np.zeros(roadmap.n_edges)
    blocking = np.full(roadmap.n_edges, -1, dtype=np.int64)
    integral, minimum = column_reference(roadmap, None, K)
    total += integral
    blocking[minimum <= roadmap.margin_m] = -2
    for k, element in enumerate(elements):
        integral, minimum = column_reference(roadmap, element, K)
        total += integral
        blocking[(minimum <= roadmap.margin_m) & (blocking == -1)] = k
    cost = roadmap.lengths + W * total
    cost[blocking != -1] = np.inf
    assert np.array_equal(static.blocking, blocking)
    assert len(set(blocking.tolist())) >= 5  # several obstacles do block edges
    np.testing.assert_allclose(static.cost, cost, rtol=1e-12)


def test_shortcut_kernel_matches_reference(roadmap, static):
    """Same kept points as the reference on raw A* chains with drones beside them."""
    from imavctl.planning.search import shortcut, shortcut_reference

    rng = np.random.default_rng(8)
    infl, margin, step = roadmap.inflation_m, roadmap.margin_m, roadmap.config.sample_step_m
    checked = 0
    for _ in range(60):
        s = (float(rng.uniform(-1, 9)), float(rng.uniform(-4, 14)))
        g = (float(rng.uniform(-1, 9)), float(rng.uniform(-4, 14)))
        drones = [
            DroneDisc(k + 2, float(rng.uniform(-1, 9)), float(rng.uniform(-4, 14)), 1.5)
            for k in range(rng.integers(0, 4))
        ]
        r = plan_path_reference(
            roadmap, static, s, g, drones, weight=W, sharpness_per_m=K, simplify=False
        )
        if not r.ok or len(r.raw_points) < 4:
            continue
        pts = list(r.raw_points)
        gvals = np.cumsum(
            [0.0] + [math.dist(a, b) * 1.05 for a, b in itertools.pairwise(pts)]
        )  # a chain cost >= length
        for start_limit in (margin, margin / 2):
            ref = shortcut_reference(
                pts, gvals, static.obstacles, infl, drones, W, K, step, margin, start_limit
            )
            new = shortcut(
                pts,
                gvals,
                static.obstacles,
                infl,
                drone_array(drones),
                W,
                K,
                step,
                margin,
                start_limit,
            )
            assert new == ref
            checked += 1
    assert checked >= 20
