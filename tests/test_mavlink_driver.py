"""The real MavlinkDriver against the MAVLink vehicle emulator, pymavlink on both ends, on loopback.

Each emulator binds its own loopback address (127.0.0.30-38, used by no other test) on an
OS-chosen UDP port; the driver sends to it (``udpout://``). Deadlines only catch hangs: every wait
is on a condition. Each flight runs for both autopilot flavours.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from imavctl.agent.supervisor import Supervisor
from imavctl.arena.model import Pad
from imavctl.emulate.mavlink import MavlinkEmulator
from imavctl.messages import FlightMode, ModeCommand, PoseShare, VelocityCommand
from imavctl.platform import mavlink as mav
from imavctl.platform.mavlink_driver import MavlinkDriver, MavlinkLinkError

pytestmark = [pytest.mark.process, pytest.mark.slow]

HANG_S = 60.0
PAD = Pad(name="mavlink-test", x=6.8, y=-3.5, yaw_deg=90.0)  # facing +y: north in NED


def wait_for(condition: Callable[[], bool], what: str, poll: Callable[[], object] = lambda: None):
    deadline = time.monotonic() + HANG_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"hang: {what} not within {HANG_S} s")
        poll()
        time.sleep(0.02)


@pytest.fixture
def fly(imav_arena) -> Iterator[Callable[..., tuple[MavlinkEmulator, MavlinkDriver]]]:
    opened: list = []

    def start(address: str, autopilot: str, **emu_kwargs) -> tuple[MavlinkEmulator, MavlinkDriver]:
        emulator = MavlinkEmulator(
            imav_arena, PAD, address, port=0, autopilot=autopilot, **emu_kwargs
        )
        opened.append(emulator)
        driver = MavlinkDriver(f"udpout://{address}:{emulator.port}", heartbeat_timeout_s=1.5)
        opened.append(driver)
        return emulator, driver

    yield start
    for item in reversed(opened):
        item.close()


def take_off(emulator: MavlinkEmulator, driver: MavlinkDriver) -> None:
    driver.send_mode(ModeCommand.TAKE_OFF)
    assert driver.flight_mode is FlightMode.TAKING_OFF
    wait_for(lambda: driver.flight_mode is FlightMode.HOVERING, "take-off", driver.navdata)
    assert emulator.armed and emulator.mode_name in ("OFFBOARD", "GUIDED")
    assert emulator.truth_pose()[2] == pytest.approx(driver.vehicle.takeoff_height_m, abs=0.15)


@pytest.mark.parametrize(
    ("address", "autopilot"), [("127.0.0.30", "px4"), ("127.0.0.31", "ardupilot")]
)
def test_heartbeat_both_ways_and_telemetry(fly, address: str, autopilot: str):
    emulator, driver = fly(address, autopilot)
    assert driver.autopilot == autopilot and driver.link_ok()
    wait_for(lambda: math.isfinite(emulator._last_gcs_s), "the vehicle hearing our heartbeat")
    navdata = None

    def poll() -> None:
        nonlocal navdata
        navdata = driver.navdata() or navdata

    wait_for(
        lambda: (
            navdata is not None
            and math.isfinite(navdata.battery_pct)
            and driver.state.sensors_present != 0
        ),
        "telemetry with the battery",
        poll,
    )
    assert navdata is not None and navdata.mode is FlightMode.LANDED
    # on its pad, level, facing +y: our yaw pi/2 (ATTITUDE's NED yaw 0, north)
    assert navdata.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)
    assert abs(navdata.roll_rad) < 0.05 and abs(navdata.pitch_rad) < 0.05
    assert navdata.battery_pct == pytest.approx(100.0, abs=1.0)
    state = driver.prearm_state()
    assert state["autopilot"] == autopilot and not state["armed"] and state["sensors_healthy"]
    wait_for(lambda: driver.counters.optical_flow_received > 0, "OPTICAL_FLOW_RAD", driver.navdata)
    # every telemetry rate was asked (MAV_CMD_SET_MESSAGE_INTERVAL acknowledged)
    assert driver.counters.command_acks.get(f"{mav.MAV_CMD_SET_MESSAGE_INTERVAL}:0", 0) == 8
    wait_for(lambda: driver.state.estimator_ok is not None, "the estimator's flags", driver.navdata)
    assert driver.prearm_state()["estimator_ok"]


@pytest.mark.parametrize(
    ("address", "autopilot"), [("127.0.0.32", "px4"), ("127.0.0.33", "ardupilot")]
)
def test_fly_a_velocity_then_stop_the_setpoints(fly, address: str, autopilot: str):
    """Take-off, forward and left set-points move the drone the right way in NED; then the agent
    stops (its set-points and its shared poses end together): the autopilot holds (PX4 leaves
    OFFBOARD for HOLD) and lands on its own, and another drone's Supervisor, which last heard this
    one in the air, keeps it among the neighbours its planner avoids at every moment it is still
    off the ground.

    What this tests of the obstacle: the emulated autopilot's timeline (set-point loss, hold, land,
    descent) against the real Supervisor's keep-as-obstacle rule, on one clock. Not here: the
    planner's avoidance itself (tests/test_deconfliction.py, the swarm property tests).
    """
    emulator, driver = fly(address, autopilot, hold_then_land_s=2.0)
    take_off(emulator, driver)
    driver.send_mode(ModeCommand.MOVE)
    driver.send_velocity(VelocityCommand(forward_mps=0.5))
    x0, y0 = emulator.truth_pose()[:2]
    wait_for(lambda: emulator.truth_pose()[1] > y0 + 0.5, "moving forward (north)", driver.navdata)
    x1 = emulator.truth_pose()[0]
    assert abs(x1 - x0) < 0.2  # forward at yaw 90 deg is +y world, north in NED; not east
    latest = []
    wait_for(
        lambda: bool(latest) and latest[-1].vx_body_mps > 0.3,
        "the navdata's forward speed",
        lambda: latest.extend(filter(None, [driver.navdata()])),
    )
    driver.send_velocity(VelocityCommand(left_mps=0.5))  # left at yaw 90 deg: -x world (west)
    wait_for(lambda: emulator.truth_pose()[0] < x1 - 0.5, "moving left (west)", driver.navdata)
    assert emulator.setpoints_received > 0 and emulator.setpoints_refused == 0

    other = Supervisor(2)
    t0 = time.monotonic()
    x, y, z = emulator.truth_pose()[:3]
    other.receive(0.0, [PoseShare(1, 0.0, 1, x, y, z, 0.0, in_system=True)])
    driver.setpoints_enabled = False  # the agent is gone: nothing more from it
    checked = []

    def watch() -> None:
        driver.navdata()
        now = time.monotonic() - t0
        if emulator.truth_pose()[2] > 0.0:
            assert [n.drone_id for n in other.neighbours(now)] == [1], f"dropped at {now:.1f} s"
            checked.append(now)

    wait_for(lambda: emulator.failsafe == "setpoint loss", "the set-point loss failsafe", watch)
    hold = emulator.truth_pose()[:3]
    if autopilot == "px4":
        assert emulator.mode_name == "HOLD"
        wait_for(lambda: driver.flight_mode is FlightMode.HOVERING, "driver: hovering", watch)
    wait_for(lambda: emulator.mode_name == "LAND", "the failsafe landing", watch)
    drift = math.dist(hold[:2], emulator.truth_pose()[:2])
    assert drift < 0.3  # it held where it was
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "landed", watch)
    assert len(checked) > 20 and max(checked) > emulator.setpoint_loss_s + 2.0
    assert not emulator.armed and emulator.truth_pose()[2] == 0.0
    assert driver.link_ok()  # the link stayed up: only the set-points stopped
    assert [text for _, text in emulator.failsafe_events] == [
        "setpoint loss: hold",
        "setpoint loss: land",
    ]


def test_land_then_kill(fly):
    """The land command (PX4: MAV_CMD_NAV_LAND), then the kill during the descent: the force
    disarm (param2 21196) stops the motors in the air."""
    emulator, driver = fly("127.0.0.34", "px4")
    take_off(emulator, driver)
    driver.send_mode(ModeCommand.LAND)
    wait_for(lambda: emulator.mode_name == "LAND", "AUTO_LAND", driver.navdata)
    assert driver.flight_mode is FlightMode.LANDING and emulator.truth_pose()[2] > 0.5
    driver.send_mode(ModeCommand.EMERGENCY)
    wait_for(lambda: not emulator.armed, "the kill", driver.navdata)
    assert emulator.flight_mode is FlightMode.EMERGENCY  # motors off in the air
    wait_for(lambda: emulator.truth_pose()[2] <= 0.0, "the fall", driver.navdata)
    assert driver.flight_mode is FlightMode.EMERGENCY
    driver.send_mode(ModeCommand.RESET)
    assert driver.flight_mode is FlightMode.LANDED


def test_vision_estimates_arrive_intact(fly):
    """Every VISION_POSITION_ESTIMATE reaches the vehicle, which turns it back into our frame."""
    emulator, driver = fly("127.0.0.35", "px4")
    pose = emulator.truth_pose()
    n = 40
    for _ in range(n):
        driver.send_vision(0.0, pose, np.diag([0.01, 0.02, 0.03, 0.001, 0.002, 0.003]))
    wait_for(lambda: emulator.vision_received == n, "every vision estimate")
    assert driver.counters.vision_sent == n
    assert emulator.last_vision_error_m < 1e-5  # float32 on the wire


def test_link_loss_leaves_the_autopilot_in_charge(fly):
    """The radio drops both ways: the driver says the link is down, and the vehicle's own GCS-loss
    failsafe lands it (the driver fakes nothing)."""
    emulator, driver = fly("127.0.0.36", "ardupilot", gcs_loss_s=1.5)
    take_off(emulator, driver)
    emulator.set_link(False)
    wait_for(lambda: not driver.link_ok(), "the driver seeing the link down", driver.navdata)
    wait_for(lambda: emulator.failsafe == "gcs loss", "the GCS-loss failsafe")
    wait_for(lambda: emulator.truth_pose()[2] == 0.0 and not emulator.armed, "landed")
    emulator.set_link(True)
    wait_for(driver.link_ok, "the link back", driver.navdata)
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "driver: landed", driver.navdata)


def test_no_vehicle_is_a_clear_error():
    with pytest.raises(MavlinkLinkError, match="no autopilot heartbeat"):
        MavlinkDriver("udpout://127.0.0.38:9", connect_timeout_s=0.5)


def test_preflight_reads_the_autopilot_state(imav_arena):
    """The checklist's autopilot row from the driver's pre-arm state (SYS_STATUS, heartbeat)."""
    from imavctl.platform.fleet import FleetDrone
    from imavctl.runtime.preflight import check_drone

    with MavlinkEmulator(imav_arena, PAD, "127.0.0.37", port=0, autopilot="ardupilot") as emulator:
        drone = FleetDrone(id=1, platform="mavlink", address="127.0.0.37", pad=1)
        result = check_drone(
            drone,
            imav_arena,
            opener=lambda _: MavlinkDriver(f"udpout://127.0.0.37:{emulator.port}"),
            window_s=1.5,
        )
    checks = {c.name: c for c in result.checks}
    assert checks["link"].ok and checks["navdata rate"].ok and checks["battery"].ok
    assert checks["autopilot"].ok, checks["autopilot"]
    assert checks["autopilot"].measured == (
        "ardupilot in STABILIZE, disarmed, sensors healthy, local position"
    )
    assert not checks["frames decoded"].ok  # no camera in this entry
