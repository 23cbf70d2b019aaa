"""Roadmap: deterministic per seed, cached, no edge through a solid wall, local re-costing."""

from __future__ import annotations

import math

import numpy as np

from imavctl.arena.geometry import known_windows, obstacles_from_arena
from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements
from imavctl.planning.costs import elements_from_arena, static_costs
from imavctl.planning.roadmap import RoadmapConfig, always_solid, build_roadmap


def test_deterministic_per_seed_and_seed_matters(imav_arena):
    a = build_roadmap(imav_arena, RoadmapConfig(seed=3))
    b = build_roadmap(imav_arena, RoadmapConfig(seed=3))
    c = build_roadmap(imav_arena, RoadmapConfig(seed=4))
    assert np.array_equal(a.nodes, b.nodes) and np.array_equal(a.edges, b.edges)
    assert not np.array_equal(a.nodes, c.nodes)
    # the documented density: about 1400 nodes, about 5.5 edges per node on the IMAV arena
    assert 1000 <= a.n_nodes <= 2000
    assert 4.0 <= a.n_edges / a.n_nodes <= 8.0


def test_cache_returns_the_same_object_per_arena_and_settings(imav_arena, lab_arena):
    r1 = get_roadmap(imav_arena)
    assert get_roadmap(imav_arena) is r1
    assert get_roadmap(imav_arena, RoadmapConfig(seed=9)) is not r1
    assert get_roadmap(lab_arena) is not r1


def test_no_edge_touches_always_solid_walls_or_bounds(imav_arena):
    """Edges crossing the solid part of a wall (inflated) are impossible: they are not in the graph."""
    roadmap = get_roadmap(imav_arena)
    solid = always_solid(imav_arena)
    p0 = roadmap.nodes[roadmap.edges[:, 0]]
    p1 = roadmap.nodes[roadmap.edges[:, 1]]
    t = np.linspace(0.0, 1.0, 81)[None, :, None]  # <= 2 cm apart on edges <= 1.6 m
    pts = (p0[:, None, :] * (1 - t) + p1[:, None, :] * t).reshape(-1, 2)
    assert roadmap.lengths.max() < 1.6
    assert solid.clearance(pts).min() > roadmap.inflation_m


def test_big_window_has_crossing_edges_small_window_none_open(imav_arena):
    config = PlannerConfig()
    roadmap = get_roadmap(imav_arena)
    gt = static_costs(
        roadmap,
        ground_truth_elements(imav_arena),
        config.potential_weight,
        config.potential_sharpness_per_m,
    )
    p0 = roadmap.nodes[roadmap.edges[:, 0]]
    p1 = roadmap.nodes[roadmap.edges[:, 1]]
    crosses = (p0[:, 1] - 0.125) * (p1[:, 1] - 0.125) < 0
    x = p0[:, 0] + (0.125 - p0[:, 1]) / np.where(crosses, p1[:, 1] - p0[:, 1], 1.0) * (
        p1[:, 0] - p0[:, 0]
    )
    open_crossing = crosses & np.isfinite(gt.cost)
    assert open_crossing.sum() >= 3
    assert np.all((x[open_crossing] > 0.95 + 0.5) & (x[open_crossing] < 2.59 - 0.5))


def test_window_closed_in_apriori_map_and_reporting_it_recosts_only_nearby_edges(imav_arena):
    config = PlannerConfig()
    roadmap = get_roadmap(imav_arena)
    w, k = config.potential_weight, config.potential_sharpness_per_m
    apriori = static_costs(
        roadmap,
        elements_from_arena(
            imav_arena, include_unknown_poles=False, open_windows=known_windows(imav_arena)
        ),
        w,
        k,
    )
    opened = static_costs(
        roadmap,
        elements_from_arena(imav_arena, include_unknown_poles=False, open_windows={"big_window"}),
        w,
        k,
    )
    p0 = roadmap.nodes[roadmap.edges[:, 0]]
    p1 = roadmap.nodes[roadmap.edges[:, 1]]
    crosses = (p0[:, 1] - 0.125) * (p1[:, 1] - 0.125) < 0
    assert not np.isfinite(apriori.cost[crosses]).any()  # wall closed a priori
    assert np.isfinite(opened.cost[crosses]).sum() >= 3  # open once reported
    changed = ~np.isclose(
        np.nan_to_num(apriori.cost, posinf=1e9),
        np.nan_to_num(opened.cost, posinf=1e9),
        rtol=1e-6,
        atol=1e-6,
    )
    mid = (p0 + p1) / 2
    # only edges within the potential's reach (1.15 m) + inflation + edge length of the opening change
    assert np.all(
        np.hypot(np.clip(mid[changed, 0], 0.95, 2.59) - mid[changed, 0], mid[changed, 1] - 0.125)
        < 0.5 + 1.2 + 0.6
    )
    assert 0 < changed.sum() < 0.2 * roadmap.n_edges


def test_lab_arena_builds_and_paths_go_around_or_through_the_door(lab_arena):
    roadmap = get_roadmap(lab_arena)
    assert roadmap.inflation_m == 0.3
    from imavctl.planning import plan_ground_truth

    r = plan_ground_truth(lab_arena, (1.0, 1.0), (1.0, 3.0))
    assert r.ok
    obs = obstacles_from_arena(lab_arena)
    for a, b in zip(r.points, r.points[1:]):
        assert obs.segment_clearance(a, b, 0.01)[0] > 0.3
    assert r.length_m < 2.0 * math.dist((1.0, 1.0), (1.0, 3.0))


def test_jittering_mapped_pole_reuses_columns_and_the_cache_stays_bounded(imav_arena):
    from imavctl.planning.costs import Element, column

    config = PlannerConfig()
    roadmap = build_roadmap(imav_arena)
    k = config.potential_sharpness_per_m
    base = column(roadmap, Element("C8", "circle", (4.8, 4.1, 0.2)), k)
    # 3 mm of estimate noise: same key, same cached column
    assert column(roadmap, Element("C8", "circle", (4.803, 4.098, 0.2)), k) is base
    for i in range(270):  # 270 different 2 cm steps: the oldest evicted, never more than 256
        column(roadmap, Element("C8", "circle", (4.8 + 0.02 * i, 4.1, 0.2)), k)
    assert len(roadmap.columns) == 256
