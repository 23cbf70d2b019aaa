import math

import pytest

from imavctl.agent.supervisor import BatteryState, Supervisor, SupervisorConfig, SupervisorState
from imavctl.messages import FlightMode, ModeCommand, PoseShare
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE, LinkLossFailsafe


def _pose(drone_id, t, x=0.0, in_system=True, z=1.5):
    return PoseShare(drone_id, t, 1, x, 0.0, z, 0.0, in_system)


def test_take_off_move_hover_land_sequence():
    sup = Supervisor(1)
    sup.request("take_off")
    out = sup.step(0.0, FlightMode.LANDED, True, 100.0)
    assert out.mode_commands == (ModeCommand.TAKE_OFF,) and not out.request_done
    assert sup.in_system
    out = sup.step(1.0, FlightMode.TAKING_OFF, True, 100.0)
    assert out.mode_commands == () and not out.request_done
    out = sup.step(3.1, FlightMode.HOVERING, True, 100.0)
    assert out.request_done and sup.state == SupervisorState.ON_BOARD_HOVERING
    sup.request("move")
    out = sup.step(3.2, FlightMode.HOVERING, True, 100.0)
    assert (
        out.mode_commands == (ModeCommand.MOVE,) and out.start_controller and out.controller_active
    )
    sup.request("hover")
    out = sup.step(5.0, FlightMode.FLYING, True, 100.0)
    assert out.mode_commands == (ModeCommand.HOVER,) and not out.controller_active
    sup.request("land")
    out = sup.step(6.0, FlightMode.HOVERING, True, 100.0)
    assert out.mode_commands == (ModeCommand.LAND,)
    out = sup.step(8.0, FlightMode.LANDING, True, 100.0)
    assert not out.request_done
    out = sup.step(9.5, FlightMode.LANDED, True, 100.0)
    assert out.request_done and sup.state == SupervisorState.LANDED and not sup.in_system


def test_link_loss_hovers_and_recovery_resumes_control():
    sup = Supervisor(1)
    sup.state = SupervisorState.OFF_BOARD_CONTROL
    out = sup.step(10.0, FlightMode.FLYING, False, 90.0)
    assert out.mode_commands == (ModeCommand.HOVER,) and not out.controller_active
    out = sup.step(11.0, FlightMode.HOVERING, False, 90.0)
    assert out.mode_commands == ()
    out = sup.step(12.0, FlightMode.HOVERING, True, 90.0)
    assert (
        out.mode_commands == (ModeCommand.MOVE,) and out.start_controller and out.controller_active
    )


def test_neighbour_goes_offline_after_timeout_and_stays_an_obstacle_for_a_longer_grace_time():
    sup = Supervisor(1, SupervisorConfig(neighbour_timeout_s=5.0, offline_grace_s=40.0))
    sup.receive(0.0, [_pose(2, 0.0)])
    sup.receive(1.0, [_pose(2, 1.0, x=2.0)])
    assert [n.online for n in sup.neighbours(5.9)] == [True]
    late = sup.neighbours(6.05)
    assert len(late) == 1 and not late[0].online and late[0].x == 2.0
    assert sup.offline_detections[0].delay_s == pytest.approx(5.05)
    assert len(sup.neighbours(45.9)) == 1  # the mission's grace is longer than the failsafe
    assert sup.neighbours(46.1) == []
    assert sup.neighbour_poses_received == 2


@pytest.mark.parametrize("altitude_m", [0.5, 1.5, 3.0])
def test_a_silent_neighbour_stays_an_obstacle_until_the_failsafe_has_landed_it(altitude_m):
    """A short grace never hides a drone the platform's failsafe may still be flying."""
    failsafe = LinkLossFailsafe(hover_after_s=2.0, land_after_s=20.0, descent_mps=0.5)
    sup = Supervisor(
        1,
        SupervisorConfig(
            neighbour_timeout_s=5.0, offline_grace_s=1.0, failsafe=failsafe, failsafe_margin_s=0.0
        ),
    )
    sup.receive(10.0, [_pose(2, 10.0, x=2.0, z=altitude_m)])
    on_ground_s = 10.0 + 2.0 + 20.0 + altitude_m / 0.5
    assert [n.drone_id for n in sup.neighbours(on_ground_s - 0.05)] == [2]
    assert sup.neighbours(on_ground_s + 0.05) == []
    # where it came down is still occupied for landing choices
    assert sup.occupied_xy(on_ground_s + 100.0) == [(2.0, 0.0)]


def test_the_default_grace_follows_the_platform_failsafe():
    sup = Supervisor(1)
    assert sup.keep_as_obstacle_s(1.5) == pytest.approx(
        LINK_LOSS_FAILSAFE.on_ground_after_s(1.5) + sup.config.failsafe_margin_s
    )
    assert sup.keep_as_obstacle_s(1.5) > sup.config.neighbour_timeout_s + sup.config.offline_grace_s


def test_the_failsafe_descent_is_the_simulated_drones_landing_speed():
    from imavctl.sim.config import SimConfig

    assert SimConfig().landing_speed_mps == LINK_LOSS_FAILSAFE.descent_mps


def test_own_messages_and_landed_neighbours_are_not_obstacles():
    sup = Supervisor(1)
    sup.receive(0.0, [_pose(1, 0.0), _pose(3, 0.0, in_system=False)])
    assert sup.neighbours(0.1) == []
    assert [r["id"] for r in sup.neighbour_table(0.1)] == [3]


def test_non_finite_pose_is_ignored():
    sup = Supervisor(1)
    sup.receive(0.0, [_pose(2, 0.0, x=float("nan"))])
    assert sup.neighbours(0.1) == [] and sup.neighbour_poses_received == 0
    for t, x, y, z in (
        (0.0, math.inf, 0.0, 1.0),
        (0.0, 0.0, 0.0, -math.inf),
        (0.0, math.inf, -math.inf, 1.0),
        (math.nan, 0.0, 0.0, 1.0),
    ):
        sup.receive(0.0, [PoseShare(2, t, 1, x, y, z, 0.0, True)])
    assert sup.neighbours(0.1) == [] and sup.neighbour_poses_received == 0
    # finite figures whose sum overflows are finite: the pose is taken
    sup.receive(0.0, [PoseShare(2, 0.0, 1, 1e308, 1e308, 1.0, 0.0, True)])
    assert [n.x for n in sup.neighbours(0.1)] == [1e308] and sup.neighbour_poses_received == 1


def test_battery_thresholds():
    sup = Supervisor(1)
    assert sup.step(0.0, FlightMode.LANDED, True, 30.0).battery == BatteryState.OK
    assert sup.step(1.0, FlightMode.LANDED, True, 24.0).battery == BatteryState.LOW
    out = sup.step(2.0, FlightMode.LANDED, True, 9.0)
    assert out.battery == BatteryState.CRITICAL and out.events


def test_emergency_reported_by_the_drone_takes_the_agent_out():
    sup = Supervisor(1)
    sup.state = SupervisorState.OFF_BOARD_CONTROL
    out = sup.step(1.0, FlightMode.EMERGENCY, True, 80.0)
    assert (
        sup.state == SupervisorState.EMERGENCY and not out.controller_active and not sup.in_system
    )


def test_a_drone_that_lands_on_its_own_takes_the_agent_to_landed():
    sup = Supervisor(1)
    sup.state, sup.in_system = SupervisorState.OFF_BOARD_CONTROL, True
    out = sup.step(1.0, FlightMode.LANDED, True, 0.0)
    assert sup.state == SupervisorState.LANDED and not sup.in_system and not out.controller_active
    assert any("landed on its own" in e for e in out.events)


def test_quiet_step_outputs_follow_every_field_they_carry():
    """Steps that command nothing share one output object per (controller active, request done,
    battery) value: each field still follows the supervisor through a whole flight."""
    from imavctl.agent.supervisor import SupervisorOutput

    sup = Supervisor(1)
    plan = [
        ("take_off", FlightMode.LANDED, 100.0),
        (None, FlightMode.TAKING_OFF, 100.0),
        (None, FlightMode.HOVERING, 100.0),
        ("move", FlightMode.HOVERING, 100.0),
        (None, FlightMode.FLYING, 30.0),
        (None, FlightMode.FLYING, 20.0),
        (None, FlightMode.FLYING, 20.0),
        ("hover", FlightMode.FLYING, 9.0),
        (None, FlightMode.HOVERING, 9.0),
        ("land", FlightMode.HOVERING, 9.0),
        (None, FlightMode.LANDING, 8.0),
        (None, FlightMode.LANDED, 8.0),
        (None, FlightMode.LANDED, 8.0),
    ]
    quiet = []
    for k, (request, mode, battery) in enumerate(plan):
        sup.request(request)
        for repeat in range(2):
            out = sup.step(float(k) + 0.5 * repeat, mode, True, battery)
            expected = SupervisorOutput(
                out.mode_commands,
                sup.state == SupervisorState.OFF_BOARD_CONTROL,
                out.start_controller,
                sup._request_done,
                sup.battery,
                out.events,
            )
            assert out == expected
            if not out.mode_commands and not out.events and not out.start_controller:
                quiet.append(out)
    assert {q.battery for q in quiet} == {BatteryState.OK, BatteryState.LOW, BatteryState.CRITICAL}
    assert {q.controller_active for q in quiet} == {True, False}
    assert {q.request_done for q in quiet} == {True, False}


def _lost_for_good(failsafe, until_s):
    """A flying drone whose link drops at 10 s and never returns; its states until ``until_s``."""
    sup = Supervisor(1, SupervisorConfig(failsafe=failsafe, failsafe_margin_s=0.0))
    sup.state, sup.in_system = SupervisorState.OFF_BOARD_CONTROL, True
    t = 10.0
    while t <= until_s:
        sup.step(t, FlightMode.HOVERING, False, 90.0)
        t += 0.5
    return sup


def test_a_link_lost_for_good_ends_the_flight_on_the_failsafe_time():
    sup = _lost_for_good(LinkLossFailsafe(hover_after_s=2.0, land_after_s=5.0), 30.0)
    assert sup.state == SupervisorState.LANDED and not sup.in_system
    assert "failsafe has landed it" in (sup.grounded or "")


def test_a_failsafe_not_known_to_land_keeps_the_drone_in_the_system():
    """A platform whose own link-loss action may hold forever (MAVLink: the vehicle's
    parameters decide): the drone never counts as landed, and a silent neighbour is never
    dropped, however long the silence."""
    sup = _lost_for_good(None, 600.0)
    assert sup.state == SupervisorState.LINK_LOST_HOVERING and sup.in_system
    assert sup.grounded is None
    watcher = Supervisor(1, SupervisorConfig(failsafe=None))
    watcher.receive(0.0, [_pose(2, 0.0, x=2.0)])
    assert watcher.keep_as_obstacle_s(1.5) == float("inf")
    assert [n.drone_id for n in watcher.neighbours(10_000.0)] == [2]


def test_each_platform_says_whether_its_failsafe_lands_it():
    from imavctl.platform.registry import PLATFORMS

    assert PLATFORMS["mavlink"].link_loss is None
    assert PLATFORMS["ardrone2"].link_loss == LINK_LOSS_FAILSAFE
    tello = PLATFORMS["tello"].link_loss
    assert tello is not None  # the SDK's 15 s without a command, then its descent
    assert tello.on_ground_after_s(0.0) == pytest.approx(15.0)
