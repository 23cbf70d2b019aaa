"""Mission scheduler: completion rules with scripted poses and flight modes [ref §4.1]."""

from __future__ import annotations

import math

import pytest

from imavctl.agent.mission_scheduler import (
    LANDING_FLARE_M,
    LANDING_FLARE_TIMEOUT_S,
    LANDING_RADIUS_M,
    MissionScheduler,
    choose_landing_spot,
)
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.messages import FlightMode

F = FlightMode
Z = 1.5


def graph(*tasks, tolerance=None):
    settings = {"altitude_m": Z}
    if tolerance:
        settings["tolerance"] = tolerance
    return TaskGraph.model_validate(
        {"mission": "t", "arena": "a", "settings": settings, "tasks": list(tasks)}
    )


def goto(tid, x, y, z=Z, look=None, label=""):
    return {
        "kind": "goto",
        "id": tid,
        "target": (x, y, z),
        "look_at": look or {"kind": "keep"},
        "label": label,
    }


def pose(x, y, z=Z, yaw=0.0):
    return (x, y, z, yaw, 0.0, 0.0)


class Clock:
    """Steps a scheduler at 10 Hz and remembers every event."""

    def __init__(self, scheduler):
        self.s = scheduler
        self.t = 0.0
        self.events: list[str] = []

    def step(self, p, mode=F.FLYING, yaw_ref=None, neighbours=None, dt=0.1):
        out = self.s.step(self.t, p, mode, yaw_ref, neighbours)
        self.events.extend(out.events)
        self.t = round(self.t + dt, 9)
        return out


def test_take_off_done_exactly_when_hovering_and_land_when_landed():
    c = Clock(MissionScheduler(graph({"kind": "take_off", "id": 1}, {"kind": "land", "id": 2})))
    assert c.step(pose(0, 0, 0), F.LANDED).request == "take_off"
    for _ in range(29):
        out = c.step(pose(0, 0, 0.5), F.TAKING_OFF)
        assert out.request == "take_off" and out.task_id == 1
    out = c.step(pose(0, 0, 0.7), F.HOVERING)
    assert (
        out.task_id == 2
        and out.request == "land"
        and out.events[0] == "task 1 take_off done at 3.0 s"
    )
    assert c.step(pose(0, 0, 0.3), F.LANDING).finished is False
    out = c.step(pose(0, 0, 0.0), F.LANDED)
    assert out.finished and out.request is None and "task 2 land done at 3.2 s" in out.events


def test_goto_needs_every_axis_and_the_yaw_within_tolerance():
    look = {"kind": "point", "point": (1.2, 3.2)}
    c = Clock(MissionScheduler(graph(goto(1, 2.0, 2.0, look=look), goto(2, 5.0, 5.0))))
    out = c.step(pose(0, 0))
    assert (
        out.request == "move"
        and out.goal.point == (2.0, 2.0, Z)
        and out.goal.look_at_point == (1.2, 3.2)
    )
    yaw_ref = math.radians(90.0)
    # each axis just outside 0.4 m fails; the yaw 20.5 deg off fails; all inside completes
    for p in (
        pose(2.41, 2.0),
        pose(2.0, 1.59),
        pose(2.0, 2.0, Z + 0.41),
        pose(2.0, 2.0, yaw=math.radians(69.5)),
    ):
        assert c.step(p, yaw_ref=yaw_ref).task_id == 1
    out = c.step(pose(2.39, 1.61, Z - 0.39, yaw=math.radians(70.5)), yaw_ref=yaw_ref)
    assert (
        out.task_id == 2
        and out.goal.point == (5.0, 5.0, Z)
        and "task 1 goto done at 0.5 s" in out.events
    )
    # the yaw check wraps: reference 179 deg, yaw -179 deg is 2 deg off
    out = c.step(pose(5.0, 5.0, yaw=math.radians(-179.0)), yaw_ref=math.radians(179.0))
    assert out.finished


def test_goto_never_completes_on_its_first_cycle_with_a_stale_yaw_reference():
    # a "turn only" task: same point, new look-at; the first cycle still sees the old yaw reference
    c = Clock(
        MissionScheduler(
            graph(goto(1, 0, 0), goto(2, 0, 0, look={"kind": "direction", "yaw_deg": 90.0}))
        )
    )
    out = c.step(pose(0, 0), yaw_ref=0.0)  # task 1 not done on its first cycle
    assert out.task_id == 1
    out = c.step(pose(0, 0), yaw_ref=0.0)  # done -> task 2 starts
    assert out.task_id == 2 and out.goal.look_at_yaw_rad == pytest.approx(math.pi / 2)
    assert c.step(pose(0, 0), yaw_ref=math.pi / 2).task_id == 2  # facing 0, reference 90: not done
    assert c.step(pose(0, 0, yaw=1.4), yaw_ref=math.pi / 2).finished  # 9.8 deg off


def test_hover_counts_only_while_the_drone_hovers_and_sleep_from_its_start():
    c = Clock(
        MissionScheduler(
            graph(
                {"kind": "hover", "id": 1, "duration_s": 1.0},
                {"kind": "sleep", "id": 2, "duration_s": 0.5},
                goto(3, 0, 0),
            )
        )
    )
    assert c.step(pose(0, 0), F.FLYING).request == "hover"  # t 0.0: first cycle
    c.step(pose(0, 0), F.FLYING)  # t 0.1: still flying, no time counted
    outs = [c.step(pose(0, 0), F.HOVERING) for _ in range(10)]  # t 0.2 .. 1.1: 0.1 s each
    assert all(o.task_id == 1 for o in outs[:9]) and outs[9].task_id == 2
    assert "task 1 hover done at 1.1 s" in outs[9].events
    assert outs[9].request == "sleep" and outs[9].goal.point is None
    outs = [c.step(pose(0, 0), F.FLYING) for _ in range(5)]  # sleep started at 1.1 s
    assert [o.task_id for o in outs] == [2, 2, 2, 2, 3]
    assert "task 2 sleep done at 1.6 s" in outs[4].events


BODY = [goto(11, 0, 0), goto(12, 4, 0), goto(13, 4, 4)]


def fly_body_once(c, poses=((0, 0), (4, 0), (4, 4))):
    """Two cycles at each waypoint: the arrival cycle completes the goto."""
    outs = []
    for x, y in poses:
        outs.append(c.step(pose(x, y)))
    return outs


def test_laps_loop_until_the_budget_is_spent_then_finish_the_lap():
    laps = {"kind": "laps", "id": 10, "budget_s": 1.0, "body": BODY, "label": "vueltas"}
    c = Clock(MissionScheduler(graph(laps, goto(20, 8, 8))))
    first = c.step(pose(9, 9))  # t 0.0, not at the first waypoint
    assert (
        first.task_id == 11
        and first.lap_index == 0
        and first.laps_remaining_s == pytest.approx(1.0)
    )
    fly_body_once(c)  # t 0.1..0.3: lap 1 done at 0.3 s
    assert "lap 1 done at 0.3 s (0.3 of 1 s)" in c.events
    out = c.step(pose(9, 9))  # t 0.4: lap 2 in progress
    assert out.task_id == 11 and out.lap_index == 1 and out.laps_remaining_s == pytest.approx(0.6)
    fly_body_once(c)  # t 0.5..0.7: lap 2 done
    for _ in range(5):  # t 0.8..1.2 waiting far away
        out = c.step(pose(9, 9))
    assert out.task_id == 11 and out.laps_remaining_s == 0.0  # budget spent, lap 3 in progress
    outs = fly_body_once(c)  # t 1.3..1.5: lap 3 finished
    assert outs[0].task_id == 12 and outs[1].task_id == 13
    assert outs[2].task_id == 20 and "lap 3 done at 1.5 s (1.5 of 1 s)" in outs[2].events
    assert c.events.count("task 13 goto done at 1.5 s") == 1
    assert sum(e.startswith("lap ") for e in c.events) == 3


def test_laps_budget_excludes_suspended_time_and_suspension_freezes_requests():
    laps = {"kind": "laps", "id": 10, "budget_s": 1.0, "body": BODY}
    s = MissionScheduler(graph(laps, goto(20, 8, 8)))
    c = Clock(s)
    c.step(pose(9, 9))  # t 0.0
    c.step(pose(9, 9))  # t 0.1
    s.suspend(0.2)
    for _ in range(30):  # t 0.2..3.1 suspended
        out = c.step(pose(0, 0))
        assert (
            out.request is None and out.suspended and out.task_id == 11
        )  # at the waypoint, but frozen
    s.resume(3.2)
    c.t = 3.2
    out = c.step(pose(9, 9))  # t 3.2: active 0.0..0.2 only; 0.2..3.2 suspended
    assert out.laps_remaining_s == pytest.approx(0.8, abs=1e-9) and out.request == "move"
    assert "mission suspended at 0.2 s" in c.events and "mission resumed at 3.2 s" in c.events


def test_land_in_zone_picks_the_nearest_free_spot_then_lands():
    land = {
        "kind": "land",
        "id": 5,
        "in_zone": True,
        "spots": [(1.0, 12.8), (3.0, 12.8), (5.0, 12.8)],
    }
    c = Clock(MissionScheduler(graph(land)))
    neighbours = [(4.6, 12.2)]  # 0.72 m from (5.0, 12.8): taken
    out = c.step(pose(5.5, 10.0), neighbours=neighbours)
    assert (
        out.request == "move"
        and out.goal.point == (3.0, 12.8, Z)
        and out.land_spot_xy == (3.0, 12.8)
    )
    # another drone arrives over (3.0, 12.8): re-chosen
    out = c.step(pose(4.0, 11.0), neighbours=[(4.6, 12.2), (3.2, 12.5)])
    assert out.goal.point == (1.0, 12.8, Z)
    out = c.step(pose(1.1, 12.7), neighbours=[(4.6, 12.2), (3.2, 12.5)])  # over it: the flare
    assert out.request == "move" and out.task_id == 5
    out = c.step(pose(1.1, 12.7), neighbours=[(3.2, 12.5)])  # the spot stays chosen from now on
    assert out.request == "move" and out.goal.point == (1.0, 12.8, LANDING_FLARE_M)
    out = c.step(pose(1.05, 12.75, LANDING_FLARE_M))  # within LANDING_RADIUS_M: land
    assert out.request == "land" and out.task_id == 5
    out = c.step(pose(1.05, 12.75, 0.3), F.LANDING)
    assert out.request == "land" and out.goal.point is None and not out.finished
    assert c.step(pose(1.1, 12.7, 0.0), F.LANDED).finished


def test_land_in_zone_after_hover_hovers_over_the_spot_for_its_time_then_lands():
    land = {"kind": "land", "id": 5, "in_zone": True, "spots": [(1.0, 12.8)], "hover_before_s": 0.5}
    c = Clock(MissionScheduler(graph(land)))
    assert c.step(pose(3.0, 10.0)).request == "move"
    assert c.step(pose(1.1, 12.7)).request == "move"  # over the spot: the flare first
    out = c.step(pose(1.0, 12.8, LANDING_FLARE_M))  # down and on the spot: hover
    assert out.request == "hover" and not out.finished
    assert c.step(pose(1.1, 12.7), F.FLYING).request == "hover"  # still braking: no hover time yet
    requests = [c.step(pose(1.1, 12.7), F.HOVERING).request for _ in range(6)]
    # the 5th hovering step at 10 Hz completes 0.5 s of the drone's own hover: landing from then on
    assert requests == ["hover"] * 4 + ["land", "land"]
    assert "hovered 0.5 s: landing" in c.events
    assert c.step(pose(1.1, 12.7, 0.0), F.LANDED).finished


def test_plain_land_after_hover_hovers_where_it_is():
    c = Clock(MissionScheduler(graph({"kind": "land", "id": 1, "hover_before_s": 0.2})))
    assert c.step(pose(2.0, 2.0)).request == "hover"
    requests = [c.step(pose(2.0, 2.0), F.HOVERING).request for _ in range(3)]
    assert requests == ["hover", "land", "land"]


def test_choose_landing_spot_with_numbers():
    spots = [(0.0, 0.0), (2.0, 0.0)]
    assert choose_landing_spot(spots, (0.1, 0.0), []) == (0.0, 0.0)
    assert choose_landing_spot(spots, (0.1, 0.0), [(0.99, 0.0)]) == (2.0, 0.0)  # 0.99 m: taken
    assert choose_landing_spot(spots, (0.1, 0.0), [(1.01, 0.0)]) == (0.0, 0.0)  # 1.01 m: free
    assert choose_landing_spot(spots, (1.9, 0.0), [(0.0, 0.5), (2.0, -0.5)]) == (
        2.0,
        0.0,
    )  # all taken: nearest
    assert choose_landing_spot([], (0.0, 0.0), []) is None


def test_abort_to_land_lands_now_and_land_after_current_task():
    laps = {"kind": "laps", "id": 10, "budget_s": 100.0, "body": BODY}
    s = MissionScheduler(graph(laps, goto(20, 8, 8)))
    c = Clock(s)
    c.step(pose(9, 9))
    s.land_after_current_task()
    assert c.step(pose(9, 9)).task_id == 11  # the current goto still runs
    out = c.step(pose(0, 0))  # goto 11 done -> land here
    assert out.task_id == -1 and out.request == "land" and out.aborted and out.goal.point is None
    assert c.step(pose(0, 0, 0.0), F.LANDED).finished

    s = MissionScheduler(graph(laps, goto(20, 8, 8)))
    c = Clock(s)
    c.step(pose(9, 9))
    s.abort_to_land()
    out = c.step(pose(9, 9))
    assert out.request == "land" and out.task_kind == "land" and out.task_label == "abort: land now"
    assert not c.step(pose(9, 9, 1.0), F.LANDING).finished
    out = c.step(pose(9, 9, 0.0), F.LANDED)
    assert out.finished and out.aborted


def test_compiled_imav_mission_runs_to_the_end_with_scripted_perfect_flight(root):
    from imavctl.dsl.compiler import load_mission

    task_graph, _ = load_mission(root / "missions" / "imav2013.imav")
    s = MissionScheduler(task_graph)
    t, mode, p, yaw_ref = 0.0, F.LANDED, pose(0, 0, 0.0), None
    kinds = []
    for _ in range(200000):
        out = s.step(t, p, mode, yaw_ref, [])
        if out.finished:
            break
        kinds.append(out.task_kind)
        goal = out.goal
        if out.request == "take_off":
            mode = F.HOVERING if mode == F.TAKING_OFF else F.TAKING_OFF
        elif out.request == "land":
            mode = F.LANDED if mode == F.LANDING else F.LANDING
        elif out.request == "hover":
            mode = F.HOVERING
        elif out.request == "move" and goal is not None and goal.point is not None:
            mode = F.FLYING
            if goal.look_at_point is not None:
                yaw_ref = math.atan2(
                    goal.look_at_point[1] - goal.point[1], goal.look_at_point[0] - goal.point[0]
                )
            elif goal.look_at_yaw_rad is not None:
                yaw_ref = goal.look_at_yaw_rad
            p = (*goal.point, yaw_ref or 0.0, 0.0, 0.0)  # teleported onto the goal
        t = round(t + 0.1, 9)
    assert out.finished and not out.aborted
    assert {"take_off", "goto", "land"} <= set(kinds)
    laps = [task for task in task_graph.tasks if task.kind == "laps"]
    assert laps, "the IMAV mission has a laps task"
    assert t >= laps[0].budget_s  # the laps budget was spent in flight


def test_land_in_zone_accepts_a_callable_for_the_neighbours():
    land = {
        "kind": "land",
        "id": 5,
        "in_zone": True,
        "spots": [(0.0, 0.0), (2.0, 0.0)],
        "altitude_m": 1.0,
    }
    s = MissionScheduler(graph(land))
    out = s.step(0.0, pose(0.2, 0.0), F.FLYING, None, lambda: [(0.1, 0.1)])
    assert out.goal.point == (2.0, 0.0, 1.0) and out.goal.kind == "land"


def test_climb_keeps_each_drones_own_xy_not_the_compile_time_pad():
    climb = goto(2, 6.8, -3.5, 1.5, look={"kind": "direction", "yaw_deg": 90.0})
    climb["keep_xy"] = True
    c = Clock(MissionScheduler(graph(climb, goto(3, 1.2, -3.0))))
    out = c.step(pose(3.2, -1.7, 0.7))  # drone on pad 8, far from pad 1 (6.8, -3.5)
    assert out.goal.point == (3.2, -1.7, 1.5)
    out = c.step(pose(3.25, -1.68, 1.0))  # drifts while climbing: the anchor stays put
    assert out.goal.point == (3.2, -1.7, 1.5)
    assert out.goal.look_at_yaw_rad == pytest.approx(math.pi / 2)


def test_land_keeps_its_look_at_during_the_approach_and_the_landing():
    land = {
        "kind": "land",
        "id": 5,
        "in_zone": True,
        "spots": [(5.3, 14.0)],
        "look_at": {"kind": "direction", "yaw_deg": -90.0},
    }
    c = Clock(MissionScheduler(graph(land)))
    out = c.step(pose(8.3, 13.3))
    assert out.goal.point == (5.3, 14.0, Z) and out.goal.look_at_yaw_rad == pytest.approx(
        -math.pi / 2
    )
    out = c.step(pose(5.3, 14.0, yaw=-math.pi / 2), yaw_ref=-math.pi / 2)
    out = c.step(pose(5.3, 14.0, yaw=-math.pi / 2), yaw_ref=-math.pi / 2)
    assert out.goal.point == (5.3, 14.0, LANDING_FLARE_M)
    assert out.goal.look_at_yaw_rad == pytest.approx(-math.pi / 2)
    out = c.step(pose(5.3, 14.0, LANDING_FLARE_M, -math.pi / 2), yaw_ref=-math.pi / 2)
    out = c.step(pose(5.3, 14.0, 0.2, -math.pi / 2), F.LANDING, yaw_ref=-math.pi / 2)
    assert out.goal.point is None and out.goal.look_at_yaw_rad == pytest.approx(-math.pi / 2)


def test_a_landing_on_a_spot_descends_over_it_under_control_before_the_drones_own_landing():
    """Over the spot at the goto tolerance (0.4 m per axis) the drone does not land yet: it
    descends to LANDING_FLARE_M under control and lands only within LANDING_RADIUS_M of the
    spot; the drone's own hover and landing from the cruise altitude drifted up to 1.1 m in
    drafts (the IMAV mission, 6 and 7 drones). A spot it cannot settle on within
    LANDING_FLARE_TIMEOUT_S is landed on at the mission's tolerance."""
    land = {"kind": "land", "id": 5, "in_zone": True, "spots": [(5.3, 14.0)]}
    c = Clock(MissionScheduler(graph(land)))
    assert c.step(pose(8.0, 13.0)).goal.point == (5.3, 14.0, Z)
    out = c.step(pose(5.65, 13.65))  # 0.35 m off on each axis: at the goto tolerance
    assert out.request == "move" and "down to" in c.events[-1]
    off = 0.15 + LANDING_RADIUS_M  # still 0.3 m off, down at the flare: not yet
    for _ in range(20):
        out = c.step(pose(5.3 + off, 14.0, LANDING_FLARE_M))
        assert out.request == "move" and out.goal.point == (5.3, 14.0, LANDING_FLARE_M)
    on = LANDING_RADIUS_M - 0.05
    assert c.step(pose(5.3 + on, 14.0, 1.0)).request == "move"  # on the spot but still high
    assert c.step(pose(5.3 + on, 14.0, LANDING_FLARE_M)).request == "land"
    assert c.step(pose(5.3 + on, 14.0, 0.2), F.LANDING).request == "land"
    assert c.step(pose(5.3 + on, 14.0, 0.0), F.LANDED).finished
    # the timeout: 0.3 m off is within the mission's tolerance
    c = Clock(MissionScheduler(graph(land)))
    c.step(pose(8.0, 13.0))
    c.step(pose(5.65, 13.65))
    requests = [
        c.step(pose(5.3 + off, 14.0, LANDING_FLARE_M)).request
        for _ in range(round(LANDING_FLARE_TIMEOUT_S / 0.1) + 2)
    ]
    assert requests[0] == "move" and requests[-1] == "land"
