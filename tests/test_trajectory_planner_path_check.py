"""The planner's path check (distance off the path, keep-outs on the rest of it) against brute
force: the polyline sampled every millimetre."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.agent.path_check import path_check_kernel, remaining_path
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.planning.costs import DroneDisc, drone_array

xy = st.tuples(st.floats(-2.0, 10.0), st.floats(-5.0, 15.0))
SAMPLE_M = 1e-3


def dense(points) -> np.ndarray:
    """The polyline through ``points`` sampled at least every SAMPLE_M."""
    pts = [np.asarray(points[0], dtype=float)[None]]
    for a, b in itertools.pairwise(points):
        n = max(2, math.ceil(math.dist(a, b) / SAMPLE_M) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(np.asarray(a) * (1 - t) + np.asarray(b) * t)
    return np.concatenate(pts)


@pytest.fixture(scope="module")
def planner(imav_arena):
    return TrajectoryPlanner(imav_arena, drone_id=3)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    path=st.lists(xy, min_size=1, max_size=8),
    here=xy,
    drones=st.lists(st.tuples(xy, st.floats(0.0, 3.0)), max_size=4),
)
def test_path_check_against_brute_force(path, here, drones):
    """The distance off the path is the polyline's distance; the rest of the path (from ``here``
    to the closest point, then on) is covered iff some keep-out reaches it."""
    off, covered = path_check_kernel(
        np.array(path, dtype=float),
        here[0],
        here[1],
        drone_array([DroneDisc(1, x, y, r) for (x, y), r in drones]),
    )
    samples = dense(path)
    true_off = float(np.hypot(*(samples - here).T).min())
    assert true_off - SAMPLE_M <= off <= true_off + 1e-9  # samples: at most SAMPLE_M off
    d, rest = remaining_path(path, here)
    assert d == off
    assert math.dist(rest[0], here) == pytest.approx(off, abs=1e-9)
    assert tuple(rest[-1]) == tuple(path[-1])
    rest_samples = dense([here, *rest])
    gaps = [float(np.hypot(*(rest_samples - q).T).min()) - r for q, r in drones]
    if any(g < -SAMPLE_M for g in gaps):
        assert covered
    elif all(g > SAMPLE_M for g in gaps):
        assert not covered


def test_unchanged_obstacle_messages_keep_the_cost_set(imav_arena):
    """A resent or equal Obstacles message neither re-costs nor counts as a map change; a moved
    pole does."""
    from imavctl import messages

    planner = TrajectoryPlanner(imav_arena, drone_id=1)
    poles = tuple(
        messages.PoleObstacle(
            p.name, (float(p.center[0]), float(p.center[1])), float(p.radius_m), True
        )
        for p in imav_arena.poles
    )
    first = messages.Obstacles(time_s=1.0, poles=poles, walls=())
    planner._set_obstacles(first)
    static = planner._static
    planner._map_changed = False
    planner._set_obstacles(first)
    planner._set_obstacles(messages.Obstacles(time_s=2.0, poles=tuple(poles), walls=()))
    assert planner._static is static and not planner._map_changed
    p0 = poles[0]
    moved = (
        messages.PoleObstacle(p0.name, (p0.center_xy[0] + 0.3, p0.center_xy[1]), p0.radius_m, True),
        *poles[1:],
    )
    planner._set_obstacles(messages.Obstacles(time_s=3.0, poles=moved, walls=()))
    assert planner._static is not static and planner._map_changed
