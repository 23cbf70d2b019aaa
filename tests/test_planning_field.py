"""The compiled potential field (segments, per-edge columns, static costs) against the brute-force
integrand of tests/oracles/potential_field.py, at physical tolerances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracles.potential_field import inflated_distances, segment_cost

from imavctl.arena.geometry import ObstacleSet
from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements
from imavctl.planning.costs import (
    Element,
    column,
    column_values,
    obstacle_set,
    static_costs,
)
from imavctl.planning.field import (
    DRONE_REACH_M,
    FieldParams,
    evaluate_segments,
    potential_reach_m,
)
from imavctl.planning.roadmap import build_roadmap

CONFIG = PlannerConfig()
W, K = CONFIG.potential_weight, CONFIG.potential_sharpness_per_m
INFLATION_M = 0.5
# The trapezoid rule at 0.1 m against a 4001-point one: the integrand's second derivative is at
# most w k^2 / (6 sqrt 3) per obstacle (~25 /m^2 here), so the error is <= L h^2 / 12 * 25 ~ 2 % L;
# where the distance has a kink (a rectangle's corner, inside a wall) add w h^2 / 4
COST_TOLERANCE = 0.03


@pytest.fixture(scope="module")
def obstacles(imav_arena) -> ObstacleSet:
    roadmap = get_roadmap(imav_arena, CONFIG.roadmap)
    return obstacle_set(ground_truth_elements(imav_arena), roadmap.bounds)


xy = st.tuples(st.floats(-2.5, 10.5), st.floats(-5.5, 15.5))


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    a=xy,
    b=xy,
    drones=st.lists(st.tuples(xy, st.floats(0.2, 2.0)), max_size=4),
    step=st.sampled_from([0.05, 0.1, 0.2]),
)
def test_segment_cost_and_clearances_match_brute_force(obstacles, a, b, drones, step):
    discs = np.array([(x, y, r) for (x, y), r in drones]).reshape(-1, 3)
    ev = evaluate_segments(
        np.array([a]), np.array([b]), obstacles, discs, FieldParams(INFLATION_M, W, K, step)
    )
    length = math.dist(a, b)
    # without drones: the cost is the integral of the potential field
    cost_static = evaluate_segments(
        np.array([a]),
        np.array([b]),
        obstacles,
        np.zeros((0, 3)),
        FieldParams(INFLATION_M, W, K, step),
    ).cost[0]
    want_cost, want_clearance = segment_cost(obstacles, a, b, INFLATION_M, W, K)
    assert cost_static >= length - 1e-12
    tolerance = COST_TOLERANCE * length + W * step**2 / 4
    assert cost_static == pytest.approx(want_cost, abs=tolerance)
    # sampled minima: never below the true minimum, above it by at most half a step (1-Lipschitz)
    assert ev.min_static[0] >= want_clearance - 1e-3
    if want_clearance < potential_reach_m(K):  # farther obstacles are skipped
        assert ev.min_static[0] <= want_clearance + step / 2 + 1e-3
    if len(drones):
        t = np.linspace(0.0, 1.0, 4001)[:, None]
        pts = np.array(a) * (1 - t) + np.array(b) * t
        gap = np.hypot(pts[:, None, 0] - discs[:, 0], pts[:, None, 1] - discs[:, 1]) - discs[:, 2]
        true_gap = float(gap.min())
        assert ev.min_drone[0] >= true_gap - 1e-3
        if true_gap < DRONE_REACH_M:  # farther drones are skipped: they cannot matter
            assert ev.min_drone[0] <= true_gap + step / 2 + 1e-3
        assert ev.cost[0] >= cost_static - 1e-12  # drones only add
    else:
        assert math.isinf(ev.min_drone[0]) and ev.cost[0] == cost_static


def test_columns_match_brute_force_on_sampled_edges(imav_arena):
    """Per obstacle and edge: the potential integral and the minimum clearance."""
    roadmap = get_roadmap(imav_arena, CONFIG.roadmap)
    rng = np.random.default_rng(4)
    edges = rng.choice(roadmap.n_edges, 150, replace=False)
    for element in [None, *ground_truth_elements(imav_arena)[:12]]:
        # uncached: the oracle is given the element's exact geometry (column() caches by key)
        integral, minimum = column_values(roadmap, element, K)
        single = (
            ObstacleSet(bounds=roadmap.bounds) if element is None else obstacle_set([element], None)
        )
        for e in edges:
            a, b = roadmap.nodes[roadmap.edges[e]]
            cost, clearance = segment_cost(single, a, b, roadmap.inflation_m, 1.0, K)
            length = roadmap.lengths[e]
            assert integral[e] == pytest.approx(cost - length, abs=COST_TOLERANCE * length / W)
            step = roadmap.config.sample_step_m
            assert clearance - 1e-3 <= minimum[e] <= clearance + step / 2 + 1e-3


def test_every_finite_edge_keeps_the_inflation_clearance(imav_arena):
    """The static costs block every edge that comes within the inflation of an obstacle (checked
    every cm along each edge); most edges stay free."""
    roadmap = get_roadmap(imav_arena, CONFIG.roadmap)
    elements = ground_truth_elements(imav_arena)
    static = static_costs(roadmap, elements, W, K)
    obs = obstacle_set(elements, roadmap.bounds)
    free = np.nonzero(np.isfinite(static.cost))[0]
    assert 0.5 * roadmap.n_edges < len(free) < roadmap.n_edges
    t = np.linspace(0.0, 1.0, 161)[None, :, None]  # <= 1 cm apart on edges <= 1.6 m
    p0 = roadmap.nodes[roadmap.edges[free, 0]][:, None, :]
    p1 = roadmap.nodes[roadmap.edges[free, 1]][:, None, :]
    for chunk in np.array_split(np.arange(len(free)), 8):
        pts = (p0[chunk] * (1 - t) + p1[chunk] * t).reshape(-1, 2)
        assert inflated_distances(obs, pts, roadmap.inflation_m).min() > 0.0
    costs = static.cost[free]
    assert np.all(costs >= roadmap.lengths[free] - 1e-12)


def test_a_cached_column_is_the_same_whichever_geometry_of_its_key_came_first(imav_arena):
    """Columns are cached by geometry rounded to 1 cm (mapped obstacles jitter by millimetres).
    What a key stands for must not depend on history: a pole costed at its true centre (the
    validation's replay) and then estimated 3 mm away (the flight) gets the column a fresh
    process computes for the estimate; so do a wall and a slanted wall."""
    fresh_then_near, near_only = (
        build_roadmap(imav_arena, CONFIG.roadmap),
        build_roadmap(imav_arena, CONFIG.roadmap),
    )
    pairs = [
        (Element("C1", "circle", (4.5, 6.0, 0.1)), Element("C1", "circle", (4.503, 5.998, 0.1))),
        (
            Element("w", "rect", (3.0, 9.0, 2.0, 0.06, 0.6, 0.8)),
            Element("w", "rect", (3.004, 9.0, 2.002, 0.061, 0.6012, 0.7991)),
        ),
    ]
    for first, near in pairs:
        assert near.key == first.key and near.params == first.params
        column(fresh_then_near, first, K)
        cached = column(fresh_then_near, near, K)
        computed = column(near_only, near, K)
        for a, b in zip(cached, computed, strict=True):
            np.testing.assert_array_equal(a, b)
    # positions in whole centimetres are the geometry itself, unchanged by the rounding
    assert Element("P", "circle", (0.35, 4.5, 0.1)).params == (0.35, 4.5, 0.1)
