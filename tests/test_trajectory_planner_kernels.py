"""The planner's compiled path check against its plain-Python reference."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imavctl.agent.trajectory_planner import TrajectoryPlanner, path_check_kernel, remaining_path
from imavctl.planning.costs import DroneDisc, drone_array

xy = st.tuples(st.floats(-2.0, 10.0), st.floats(-5.0, 15.0))


@pytest.fixture(scope="module")
def planner(imav_arena):
    return TrajectoryPlanner(imav_arena, drone_id=3)


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    path=st.lists(xy, min_size=1, max_size=8),
    here=xy,
    drones=st.lists(st.tuples(st.integers(1, 6), xy, st.floats(0.0, 3.0)), max_size=5),
)
def test_path_trigger_matches_reference(planner, path, here, drones):
    discs = [DroneDisc(i, x, y, r) for i, (x, y), r in drones]
    planner._path = list(path)
    assert planner._path_trigger(here, discs, False) == planner._path_trigger_reference(
        here, discs, False
    )


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    path=st.lists(xy, min_size=1, max_size=8),
    here=xy,
    drones=st.lists(st.tuples(xy, st.floats(0.0, 3.0)), max_size=4),
)
def test_path_check_kernel_distance_and_cover(path, here, drones):
    """Distance off the path as remaining_path; covered iff some keep-out reaches the rest."""
    import numpy as np

    from imavctl.agent.trajectory_planner import _point_segment

    off, covered = path_check_kernel(
        np.array(path, dtype=float),
        here[0],
        here[1],
        drone_array([DroneDisc(1, x, y, r) for (x, y), r in drones]),
    )
    ref_off, rest = remaining_path(path, here)
    assert off == pytest.approx(ref_off, rel=1e-12, abs=1e-12)
    pts = [here, *rest]
    ref_covered = any(
        _point_segment(x, y, *a, *b)[0] < r
        for (x, y), r in drones
        for a, b in itertools.pairwise(pts)
    )
    assert covered == ref_covered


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
