"""Yaw commander: look at a point each cycle, fixed direction, keep the last reference."""

from __future__ import annotations

import math

import pytest

from imavctl.agent.yaw_commander import HOLD_VIEW_AFTER_S, YawCommander
from imavctl.messages import MissionGoal


def pose(x, y, yaw=0.0):
    return (x, y, 1.5, yaw, 0.0, 0.0)


def test_nothing_commanded_yet_returns_none():
    assert YawCommander().step(0.0, pose(0, 0, 1.0), None) is None
    assert YawCommander().step(0.0, pose(0, 0), MissionGoal(1, "goto", (1.0, 1.0, 1.5))) is None


def test_look_at_point_is_recomputed_from_the_current_pose_each_cycle():
    yc = YawCommander()
    goal = MissionGoal(
        3, "goto", (-0.3, 1.7, 1.5), look_at_point=(1.2, 3.2)
    )  # IMAV Set A: look at P2
    assert yc.step(0.0, pose(1.2, -3.0), goal) == pytest.approx(
        math.pi / 2, abs=1e-12
    )  # straight ahead +y
    assert yc.step(0.1, pose(-0.3, 1.7), goal) == pytest.approx(
        math.pi / 4, abs=1e-12
    )  # (1.5, 1.5) away
    assert yc.step(0.2, pose(4.2, 3.2), goal) == pytest.approx(math.pi, abs=1e-12)  # behind: -x
    assert yc.step(0.3, pose(1.2, 6.2), goal) == pytest.approx(-math.pi / 2, abs=1e-12)


def test_fixed_direction_passes_through_wrapped_and_point_wins_over_yaw():
    yc = YawCommander()
    assert yc.step(
        0.0, pose(0, 0), MissionGoal(1, "goto", None, look_at_yaw_rad=math.radians(90))
    ) == pytest.approx(math.pi / 2)
    assert yc.step(
        0.1, pose(0, 0), MissionGoal(1, "goto", None, look_at_yaw_rad=math.radians(270))
    ) == pytest.approx(-math.pi / 2)
    both = MissionGoal(2, "goto", None, look_at_point=(0.0, -2.0), look_at_yaw_rad=0.5)
    assert yc.step(0.2, pose(0, 0), both) == pytest.approx(-math.pi / 2)


def test_keep_holds_the_yaw_from_when_the_look_at_was_cleared():
    yc = YawCommander()
    look = MissionGoal(4, "goto", (0.0, 0.0, 1.5), look_at_point=(7.04, 3.20))
    last = yc.step(0.0, pose(8.54, 1.70), look)
    assert last == pytest.approx(math.atan2(1.5, -1.5))  # 135 deg
    # a hover task (no look-at) and a keep-yaw goto: the reference stays, even as the drone moves and turns
    assert yc.step(0.1, pose(5.0, 5.0, 2.0), MissionGoal(5, "hover", None)) == last
    assert yc.step(0.2, pose(1.0, 9.0, -1.0), MissionGoal(6, "goto", (1.0, 9.0, 1.5))) == last
    assert yc.step(0.3, pose(1.0, 9.0, -1.0), None) == last


def test_at_the_look_at_point_the_previous_reference_is_kept():
    yc = YawCommander()
    goal = MissionGoal(1, "goto", None, look_at_point=(2.0, 0.0))
    assert yc.step(0.0, pose(0.0, 0.0), goal) == pytest.approx(0.0)
    assert yc.step(0.1, pose(1.95, 0.02), goal) == pytest.approx(0.0)  # 0.05 m away: keep
    assert yc.step(0.2, pose(2.0, 1.0), goal) == pytest.approx(-math.pi / 2)


def test_a_holding_drone_turns_its_camera_to_the_known_markers():
    """Waiting in the warehouse corridor facing north (the mission's yaw), no marker is in view;
    holding, the commander turns to the heading that sees the most known markers (the same
    visibility model says so), and back to the mission's yaw once the drone moves on."""
    from pathlib import Path

    import numpy as np

    from imavctl.arena import load_arena
    from imavctl.planning.visibility import MarkerVisibility
    from imavctl.platform.camera import CameraModel

    arena = load_arena(Path(__file__).resolve().parents[1] / "arenas" / "warehouse.toml")
    vis = MarkerVisibility(arena, CameraModel())
    yc = YawCommander(vis)
    known = np.array([mk.known for mk in arena.markers])
    here = (8.5, 6.5, 1.2, math.pi / 2, 0.0, 0.0)  # east of rack1, the bay's mouth ahead
    north = MissionGoal(5, "goto", (11.5, 6.2, 1.2), look_at_yaw_rad=math.pi / 2)
    ahead = int((vis.visible(here)[0] & known).sum())
    assert yc.step(0.0, here, north, hold=True) == pytest.approx(math.pi / 2)  # not yet
    yaw = yc.step(HOLD_VIEW_AFTER_S, here, north, hold=True)
    assert yaw is not None and yc.holding_view
    seen = int((vis.visible((*here[:3], yaw, 0.0, 0.0))[0] & known).sum())
    assert seen > ahead and seen >= 1
    assert yc.step(HOLD_VIEW_AFTER_S + 0.1, here, north, hold=True) == yaw  # kept: sees as much
    # moving on: the mission's
    assert yc.step(HOLD_VIEW_AFTER_S + 0.2, here, north) == pytest.approx(math.pi / 2)


def test_a_flapping_hold_does_not_swing_the_camera():
    """A planner flapping between waiting and planned (0.7 s holds, 0.2 s moves: the IMAV
    mission's 7 drones, seed 2) keeps the mission's yaw; only a hold of HOLD_VIEW_AFTER_S without
    a break turns the camera, and a break restarts the count."""
    from pathlib import Path

    from imavctl.arena import load_arena
    from imavctl.planning.visibility import MarkerVisibility
    from imavctl.platform.camera import CameraModel

    arena = load_arena(Path(__file__).resolve().parents[1] / "arenas" / "warehouse.toml")
    yc = YawCommander(MarkerVisibility(arena, CameraModel()))
    here = (8.5, 6.5, 1.2, math.pi / 2, 0.0, 0.0)
    north = MissionGoal(5, "goto", (11.5, 6.2, 1.2), look_at_yaw_rad=math.pi / 2)
    t, refs = 0.0, []
    for _ in range(5):
        for _ in range(7):
            refs.append(yc.step(t, here, north, hold=True))
            t = round(t + 0.1, 9)
        for _ in range(2):
            refs.append(yc.step(t, here, north, hold=False))
            t = round(t + 0.1, 9)
    assert refs == pytest.approx([math.pi / 2] * len(refs)) and not yc.holding_view
    start = t
    while t < start + HOLD_VIEW_AFTER_S - 0.05:
        assert yc.step(t, here, north, hold=True) == pytest.approx(math.pi / 2)
        t = round(t + 0.1, 9)
    assert yc.step(start + HOLD_VIEW_AFTER_S, here, north, hold=True) != pytest.approx(math.pi / 2)
    assert yc.holding_view


def test_holding_where_no_marker_is_in_view_keeps_the_missions_yaw():
    """No visibility model, or no known marker in view from any heading: the mission's yaw."""
    goal = MissionGoal(5, "goto", (1.0, 1.0, 1.2), look_at_yaw_rad=0.5)
    assert YawCommander().step(0.0, pose(0, 0), goal, hold=True) == pytest.approx(0.5)
