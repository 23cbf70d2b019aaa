"""Distinct landing spots for every form of `land`, and landed drones in the separation figures."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from imavctl.agent.mission_scheduler import MissionScheduler
from imavctl.agent.safe_landing import SafeLanding
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.analysis.metrics import SwarmMetrics
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.messages import FlightMode

F = FlightMode
Z = 1.5


@pytest.fixture(scope="module")
def planner(imav_arena):
    return TrajectoryPlanner(imav_arena)


def _scheduler(imav_arena, planner, land: dict) -> MissionScheduler:
    graph = TaskGraph.model_validate(
        {"mission": "t", "arena": "a", "settings": {"altitude_m": Z}, "tasks": [land]}
    )
    landing = SafeLanding(
        imav_arena, planner.roadmap.nodes, planner.inflation_m, planner.keepout_m, 0.57
    )
    return MissionScheduler(graph, landing)


def _fly_land(scheduler: MissionScheduler, start_xy, others) -> tuple[float, float]:
    """Script a perfect flight of the land task; the (x, y) where the drone touched down."""
    xy, z, t, yaw = start_xy, Z, 0.0, 0.0
    for _ in range(200):
        out = scheduler.step(t, (xy[0], xy[1], z, yaw, 0.0, 0.0), F.HOVERING, None, others)
        t += 0.1
        if out.request == "move":
            assert out.goal is not None and out.goal.point is not None
            xy, z = out.goal.point[:2], out.goal.point[2]  # arrives at once, facing its yaw
            yaw = out.goal.look_at_yaw_rad if out.goal.look_at_yaw_rad is not None else yaw
        elif out.request == "land":
            out = scheduler.step(t, (xy[0], xy[1], 0.0, 0.0, 0.0, 0.0), F.LANDED, None, others)
            assert out.finished
            return xy
    raise AssertionError("the land task never landed")


def test_three_plain_lands_at_one_point_land_apart(imav_arena, planner):
    """The bug: three drones ending with a plain `land` at one point landed 0.08 m apart."""
    point = (imav_arena.pad_for(0).x + 1.0, imav_arena.pad_for(0).y + 3.0)
    landed: list[tuple[float, float]] = []
    for _ in range(3):
        s = _scheduler(imav_arena, planner, {"kind": "land", "id": 1})
        landed.append(_fly_land(s, point, list(landed)))
    assert landed[0] == point  # free and safe: in place, as before
    for a, b in itertools.combinations(landed, 2):
        assert math.dist(a, b) >= planner.keepout_m - 1e-9
    assert all(math.dist(p, point) < 4.0 for p in landed)  # nearby, not anywhere


def test_land_in_zone_with_every_spot_taken_lands_clear_of_all(imav_arena, planner):
    spots = [tuple(s) for s in imav_arena.landing_zone.spots]
    land = {"kind": "land", "id": 1, "in_zone": True, "spots": spots, "altitude_m": Z}
    s = _scheduler(imav_arena, planner, land)
    xy = _fly_land(s, spots[0], list(spots))
    assert min(math.dist(xy, o) for o in spots) >= planner.keepout_m - 1e-9


def test_land_in_zone_with_a_free_spot_takes_it(imav_arena, planner):
    spots = [tuple(s) for s in imav_arena.landing_zone.spots]
    land = {"kind": "land", "id": 1, "in_zone": True, "spots": spots, "altitude_m": Z}
    s = _scheduler(imav_arena, planner, land)
    assert _fly_land(s, spots[0], list(spots[:-1])) == spots[-1]


def _truth(points) -> np.ndarray:
    t = np.zeros((len(points), 6))
    t[:, :3] = points
    return t


def test_a_landed_drone_counts_in_separation_and_collisions(imav_arena):
    m = SwarmMetrics(imav_arena, 3)
    none = [None, None, None]
    pad = imav_arena.pad_for(0)
    x, y = pad.x + 1.0, pad.y + 3.0
    # drone 3 stays on its pad 0.2 m from the others: never flown, left out
    ground = [(x, y, 0.0), (x + 5.0, y, 0.0), (x + 5.2, y, 0.0)]
    m.sample(0.0, _truth(ground), np.array([False, False, False]), none, none)
    assert m.min_separation_m == math.inf
    m.sample(0.05, _truth(ground), np.array([True, True, False]), none, none)  # 1, 2 take off
    m.sample(0.1, _truth(ground), np.array([False, True, False]), none, none)  # 1 has landed
    assert m.drone_drone_collisions == 0 and m.min_separation_m == pytest.approx(5.0)
    on_top = [(x, y, 0.0), (x + 0.05, y, 0.1), (x + 5.2, y, 0.0)]  # 2 lands on top of 1
    m.sample(0.15, _truth(on_top), np.array([False, True, False]), none, none)
    assert m.drone_drone_collisions == 1
    assert m.min_separation_m == pytest.approx(math.hypot(0.05, 0.1))
    m.sample(0.2, _truth(on_top), np.array([False, False, False]), none, none)  # both landed
    assert m.drone_drone_collisions == 1  # the same contact, counted once
