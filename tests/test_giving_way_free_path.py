"""GiveWay.free_path (the drone-free path of a waiting neighbour, cached by its rounded pose and
goal) against the cache it is defined by: every answer is the array that cache holds, whatever
the order of the questions (one report asked again, an equal report, a nearby pose,
more poses than the cache keeps)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imavctl import messages as m
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.planning.search import plan_path


def _defined(planner, cache, q):
    """The free path by its definition: the rounded-key cache (cleared past 64 entries)."""
    way = planner.give_way
    key = (round(q.x, 1), round(q.y, 1), round(q.goal_x, 1), round(q.goal_y, 1))
    key += (id(way._static_costs()),)
    if key not in cache:
        if len(cache) > 64:
            cache.clear()
        cfg = planner.config
        r = plan_path(
            planner.roadmap,
            way._static_costs(),
            (q.x, q.y),
            (q.goal_x, q.goal_y),
            [],
            weight=cfg.potential_weight,
            sharpness_per_m=cfg.potential_sharpness_per_m,
            k_connect=cfg.k_connect,
            simplify=cfg.simplify,
        )
        points = list(r.points) if r.ok else [(q.x, q.y), (q.goal_x, q.goal_y)]
        cache[key] = np.array(points, dtype=np.float64).reshape(-1, 2)
    return cache[key]


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 3), st.integers(0, 90), st.sampled_from(["same", "equal", "near"])
        ),
        min_size=1,
        max_size=160,
    )
)
def test_free_path_answers_what_its_cache_holds(imav_arena, asks):
    planner = TrajectoryPlanner(imav_arena, drone_id=1)
    cache: dict = {}
    reports: dict[int, m.Neighbour] = {}
    for drone, spot, how in asks:
        x, y = 0.5 + 0.09 * spot, -1.0 + 0.13 * (spot % 7)
        old = reports.get(drone)
        if how == "same" and old is not None:
            q = old
        elif how == "equal" and old is not None:
            q = m.Neighbour(*(getattr(old, f) for f in old.__slots__))
        else:
            q = m.Neighbour(drone + 2, x, y, 1.5, 0.0, True, True, 4.0, 10.0)
        reports[drone] = q
        got = planner.give_way.free_path(q)
        assert np.array_equal(got, _defined(planner, cache, q))


def test_a_report_asked_again_after_the_cache_was_cleared_refills_it(imav_arena):
    """The same report asked before and after the cache was cleared: the second answer goes
    back into the cache, so a nearby pose with the same rounded key gets the first one's path."""
    planner = TrajectoryPlanner(imav_arena, drone_id=1)
    cache: dict = {}
    q = m.Neighbour(2, 0.52, -1.0, 1.5, 0.0, True, True, 4.0, 10.0)
    asks = [q] + [
        m.Neighbour(3, 0.5 + 0.1 * k, 0.5, 1.5, 0.0, True, True, 4.0, 10.0) for k in range(70)
    ]
    asks += [q, m.Neighbour(2, 0.48, -1.04, 1.5, 0.0, True, True, 4.0, 10.0)]
    for n in asks:
        assert np.array_equal(planner.give_way.free_path(n), _defined(planner, cache, n))
