"""Forced landings (operator, land-all, Ctrl-C, battery) never set a drone down on an obstacle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.agent.mission_scheduler import LANDING_FLARE_M, MissionScheduler
from imavctl.agent.safe_landing import SafeLanding
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.dsl.taskgraph import LandTask, LookAt, TakeOffTask, TaskGraph
from imavctl.messages import FlightMode, Obstacles, PoleObstacle


@pytest.fixture(scope="module")
def planner(imav_arena):
    return TrajectoryPlanner(imav_arena)


@pytest.fixture(scope="module")
def landing(imav_arena, planner):
    return SafeLanding(
        imav_arena, planner.roadmap.nodes, planner.inflation_m, planner.keepout_m, 0.57
    )


def _window_centre(arena, name="big_window"):
    wall, window = next((w, win) for w, win in arena.windows if win.name == name)
    return wall.point_at((window.from_m + window.to_m) / 2)


def test_inside_a_window_opening_is_no_place_to_land(imav_arena, landing, planner):
    for name in ("big_window", "small_window"):
        xy = _window_centre(imav_arena, name)
        assert not landing.is_safe(xy)
        spot = landing.spot_for(xy)
        assert spot is not None and landing.is_safe(spot)
        clearance = landing.clearance_m(np.array([spot]))[0]
        assert clearance >= planner.inflation_m + 0.57 - 1e-9
        assert math.dist(spot, xy) < 2.5  # the nearest, not any


def test_next_to_a_pole_or_a_drone_is_no_place_to_land(imav_arena, landing, planner):
    pole = imav_arena.poles[0]
    near_pole = (pole.center[0] + pole.radius_m + 0.1, pole.center[1])
    assert not landing.is_safe(near_pole)
    open_floor = landing.spot_for(near_pole)
    assert open_floor is not None and landing.is_safe(open_floor)
    other = [open_floor]
    assert not landing.is_safe(open_floor, other)  # another drone is there
    spot = landing.spot_for(open_floor, other)
    assert spot is not None and math.dist(spot, open_floor) >= planner.keepout_m


def test_a_diverted_spot_is_dropped_once_a_pole_is_mapped_on_it(imav_arena, planner):
    """short_blind_leg.imav, 3 drones, seed 2: drone 3's place at (3.51, 2.90) is taken (drones 1
    and 2 landed at (3.80, 2.20) and (2.67, 3.29)). The roadmap node chosen is 0.16 m from unknown
    pole C8's centre (it landed on it before: its camera never saw C8); once C8 is mapped (the
    approach faces its way: the next test) the spot is not clear any more and the next choice
    keeps the footprint from C8."""
    others, here = [(3.80, 2.20), (2.67, 3.29)], (3.51, 2.90)
    view: list[Obstacles | None] = [None]
    fresh = SafeLanding(
        imav_arena,
        planner.roadmap.nodes,
        planner.inflation_m,
        planner.keepout_m,
        0.57,
        lambda: view[0],
    )
    c8 = next(p for p in imav_arena.poles if p.name == "C8")
    spot = fresh.spot_for(here, others)
    assert spot is not None and math.dist(spot, c8.center) < c8.radius_m + planner.inflation_m
    assert fresh.still_clear(spot)
    view[0] = Obstacles(0.0, (PoleObstacle("C8", c8.center, c8.radius_m, False, 1),), ())
    assert not fresh.still_clear(spot)
    again = fresh.spot_for(here, others)
    assert again is not None and fresh.still_clear(again)
    assert math.dist(again, c8.center) >= c8.radius_m + planner.inflation_m + 0.57 - 1e-9


def test_on_open_floor_the_drone_lands_in_place(imav_arena, landing):
    pad = imav_arena.pad_for(0)
    assert landing.is_safe((pad.x, pad.y)) and landing.spot_for((pad.x, pad.y)) is None


def _graph():
    return TaskGraph(mission="t", arena="imav2013", tasks=[TakeOffTask(id=1), LandTask(id=2)])


def test_an_operator_landing_in_a_window_goes_to_the_safe_spot_first(imav_arena, landing):
    scheduler = MissionScheduler(_graph(), landing)
    x, y = _window_centre(imav_arena)
    pose = (x, y, 1.5, 0.0, 0.0, 0.0)
    scheduler.step(0.0, pose, FlightMode.HOVERING, None)
    scheduler.abort_to_land()
    out = scheduler.step(0.1, pose, FlightMode.FLYING, None)
    spot = landing.spot_for((x, y))
    assert out.request == "move" and out.goal is not None
    assert out.goal.point == pytest.approx((*spot, 1.5))
    assert any("no place to land" in e for e in out.events)
    out = scheduler.step(0.2, pose, FlightMode.FLYING, None)
    assert out.request == "move"  # not there yet: no landing
    there = (*spot, 1.5, 0.0, 0.0, 0.0)
    out = scheduler.step(5.0, there, FlightMode.FLYING, None)
    assert out.request == "move"  # over it: down to the flare height under control first
    flare = (*spot, LANDING_FLARE_M, 0.0, 0.0, 0.0)
    out = scheduler.step(5.1, flare, FlightMode.FLYING, None)
    assert out.request == "land"
    out = scheduler.step(9.0, (*spot, 0.0, 0.0, 0.0, 0.0), FlightMode.LANDED, None)
    assert out.finished and any(e.startswith("abort: land now done") for e in out.events)
    assert not any("task -1" in e for e in out.events)


def test_an_operator_landing_on_open_floor_lands_at_once(imav_arena, landing):
    scheduler = MissionScheduler(_graph(), landing)
    pad = imav_arena.pad_for(0)
    pose = (pad.x, pad.y, 1.5, 0.0, 0.0, 0.0)
    scheduler.step(0.0, pose, FlightMode.HOVERING, None)
    scheduler.abort_to_land()
    assert scheduler.step(0.1, pose, FlightMode.FLYING, None).request == "land"


@pytest.mark.slow
def test_an_operator_landing_in_the_big_window_lands_clear_of_the_wall(imav_arena):
    """The issue's case end to end in the simulator: `l1` while drone 1 is in the big window's
    opening. Before, it landed in place, on the wall under the opening (a collision)."""
    from pathlib import Path

    from imavctl.analysis.metrics import SwarmMetrics
    from imavctl.planning.reachability import window_at
    from tests.sim_agent import one_sim_agent

    root = Path(__file__).resolve().parents[1]
    world, agent, network, arena = one_sim_agent(root / "examples" / "short.imav")
    metrics = SwarmMetrics(arena, 1, sample_period_s=0.05)
    dt, tick, ordered_at = 1.0 / 200.0, 0, None
    while world.time_s < 120.0:
        world.step(dt)
        tick += 1
        now = world.time_s
        network.now_s = now
        if now + 1e-9 >= agent.next_due_s:
            agent.step(now)
        truth = world.truth_array()
        if tick % 10 == 0:
            airborne = np.array([world.flight_mode(0) != FlightMode.LANDED])
            metrics.sample(now, truth, airborne, [None], [None])
        inside = window_at(arena, (float(truth[0, 0]), float(truth[0, 1])), 0.0)
        if ordered_at is None and inside is not None and inside[1].name == "big_window":
            agent.operator("land")  # what `l1⏎` sends
            ordered_at = now
        if ordered_at is not None and agent.finished:
            break
    assert ordered_at is not None, "the drone never reached the big window"
    assert agent.finished and world.flight_mode(0) == FlightMode.LANDED
    assert metrics.per_drone(0)["obstacle_collisions"] == 0, metrics.collision_events
    assert metrics.per_drone(0)["min_obstacle_clearance_m"] > 0.0
    final = world.truth_array()[0]
    assert window_at(arena, (float(final[0]), float(final[1])), 0.3) is None
    assert any("no place to land" in text for _, text in agent.events)


def test_an_operator_land_said_again_is_obeyed_once():
    """The launcher repeats Ctrl-C's land every second until all are down: the agent takes the
    first, the repeats change nothing (no new abort, no new event)."""
    from pathlib import Path

    from tests.sim_agent import one_sim_agent

    root = Path(__file__).resolve().parents[1]
    agent = one_sim_agent(root / "examples" / "short.imav").agent
    agent.operator("land")
    forced = agent.scheduler._forced
    agent.operator("land")
    agent.operator("land")
    assert forced == "abort: land now" and agent.scheduler._forced == forced
    assert [text for _, text in agent.events].count("operator: land") == 1


def test_a_diverted_plain_land_faces_its_way_and_chooses_again_when_a_pole_is_mapped(
    imav_arena, planner
):
    """The scheduler's side of the case above: the plain land diverted to the node by C8 turns to
    face it first, then flies
    facing the spot (the camera sees the way, not the mission's yaw), and once C8 is mapped
    it is given a new spot (an event says so) clear of C8, facing that one."""
    view: list[Obstacles | None] = [None]
    fresh = SafeLanding(
        imav_arena,
        planner.roadmap.nodes,
        planner.inflation_m,
        planner.keepout_m,
        0.57,
        lambda: view[0],
    )
    graph = TaskGraph(
        mission="t",
        arena="imav2013",
        tasks=[LandTask(id=1, look_at=LookAt(kind="direction", yaw_deg=180.0))],
    )
    scheduler = MissionScheduler(graph, fresh)
    others, here = [(3.80, 2.20), (2.67, 3.29)], (3.51, 2.90)
    pose = (*here, 1.5, math.pi, 0.0, 0.0)
    out = scheduler.step(0.0, pose, FlightMode.FLYING, math.pi, others)
    assert any("is taken or unsafe" in e for e in out.events)
    # it turns where it is to face the spot first ("move" to where it is, no landing)
    assert out.request == "move" and out.goal.point[:2] == pytest.approx(here)
    bearing = out.goal.look_at_yaw_rad
    assert out.goal.look_at_point is None and bearing is not None
    out = scheduler.step(0.1, pose, FlightMode.FLYING, bearing, others)
    assert out.request == "move" and out.goal.point[:2] == pytest.approx(here)
    pose = (*here, 1.5, bearing, 0.0, 0.0)  # turned: it goes
    out = scheduler.step(0.2, pose, FlightMode.FLYING, bearing, others)
    spot = out.goal.point[:2]
    assert bearing == pytest.approx(math.atan2(spot[1] - here[1], spot[0] - here[0]))
    assert out.request == "move" and math.dist(spot, here) > 1.0
    c8 = next(p for p in imav_arena.poles if p.name == "C8")
    view[0] = Obstacles(0.1, (PoleObstacle("C8", c8.center, c8.radius_m, False, 1),), ())
    nearer = (here[0] + 0.5 * (spot[0] - here[0]), here[1] + 0.5 * (spot[1] - here[1]))
    pose = (*nearer, 1.5, bearing, 0.0, 0.0)
    out = scheduler.step(0.3, pose, FlightMode.FLYING, bearing, others)
    assert any(f"and ({spot[0]:.2f}, {spot[1]:.2f}) are taken" in e for e in out.events)
    yaw = out.goal.look_at_yaw_rad
    pose = (*nearer, 1.5, yaw, 0.0, 0.0)
    out = scheduler.step(0.4, pose, FlightMode.FLYING, yaw, others)
    again = out.goal.point[:2]
    assert again != spot and fresh.still_clear(again)
    assert yaw == pytest.approx(math.atan2(again[1] - nearer[1], again[0] - nearer[0]))
