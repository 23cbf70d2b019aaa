"""The real TelloDriver (djitellopy underneath) against the Tello emulator on loopback.

Each emulator binds its own loopback address (127.0.0.x:8889, the SDK's port, which djitellopy
always addresses); the driver's sockets take ports the OS picks (state_port=0, video_port=0, sent
to the drone with ``port``), so no two tests or drones share a port. Deadlines only catch hangs:
every wait is on a condition. The auto-land test shortens the firmware's 15 s no-command timer to
``AUTO_LAND_S`` (TelloEmulator's ``auto_land_after_s``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

import pytest

from imavctl.agent.agent import Agent
from imavctl.agent.agent_config import AgentConfig
from imavctl.agent.marker_detector import MarkerDetector
from imavctl.agent.pose_estimator import OdometryConfig, PoseEstimator
from imavctl.arena.model import Pad
from imavctl.dsl.compiler import compile_mission
from imavctl.emulate.tello import TelloEmulator, state_string
from imavctl.jit import warm_up
from imavctl.messages import DroneCommand, FlightMode, ModeCommand, PoseShare
from imavctl.platform.camera import CameraModel
from imavctl.platform.tello import TELLO_LIMITS, TELLO_VEHICLE
from imavctl.platform.tello_driver import (
    TelloDriver,
    navdata_from_state,
    rc_from_command,
)

pytestmark = [pytest.mark.process, pytest.mark.slow]

HANG_S = 60.0  # a deadline that only catches hangs
AUTO_LAND_S = 2.0
# Pad 1 of the IMAV arena, facing the small window's markers (ids 5-8) 3.5 m ahead.
PAD = Pad(name="tello-test", x=6.8, y=-3.5, yaw_deg=90.0)
SMALL_CAMERA = CameraModel()  # 640 x 360: cheaper to render and encode than the Tello's 960 x 720


def wait_for(condition: Callable[[], bool], what: str, timeout_s: float = HANG_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"hang: {what} not within {timeout_s} s")
        time.sleep(0.02)


@pytest.fixture
def fly(imav_arena) -> Iterator[Callable[..., tuple[TelloEmulator, TelloDriver]]]:
    """Start an emulator at an address and a driver connected to it; both closed afterwards."""
    opened: list[TelloEmulator | TelloDriver] = []

    def start(address: str, video: bool = False, **emu_kwargs) -> tuple[TelloEmulator, TelloDriver]:
        emulator = TelloEmulator(
            imav_arena, PAD, address, camera=SMALL_CAMERA, video_fps=10.0, **emu_kwargs
        )
        opened.append(emulator)
        driver = TelloDriver(address, state_port=0, video_port=0, video=video)
        opened.append(driver)
        return emulator, driver

    yield start
    for thing in reversed(opened):
        thing.close()


def take_off(emulator: TelloEmulator, driver: TelloDriver) -> None:
    driver.send_mode(ModeCommand.TAKE_OFF)
    wait_for(lambda: driver.flight_mode is FlightMode.HOVERING, "take-off reply")
    assert emulator.flight_mode is FlightMode.HOVERING
    assert emulator.truth_pose()[2] > 0.5


def body_displacement(p0, p1) -> tuple[float, float, float]:
    """(forward, left, up) of p1 - p0 in p0's yaw frame (m)."""
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    c, s = math.cos(p0[3]), math.sin(p0[3])
    return c * dx + s * dy, -s * dx + c * dy, p1[2] - p0[2]


# ---------------------------------------------------------------------- pure mappings
def test_rc_mapping_signs_and_range():
    assert rc_from_command(DroneCommand(roll_cmd=0.5)) == (50, 0, 0, 0)
    assert rc_from_command(DroneCommand(pitch_cmd=-0.25)) == (0, -25, 0, 0)
    assert rc_from_command(DroneCommand(climb_rate_cmd=2.0)) == (0, 0, 100, 0)
    # ours: yaw_rate_cmd > 0 counter-clockwise; rc d > 0 clockwise
    assert rc_from_command(DroneCommand(yaw_rate_cmd=0.4)) == (0, 0, 0, -40)


def test_state_string_maps_to_flu_navdata():
    from djitellopy import Tello

    text = state_string(
        pitch_deg=-5.0,  # nose down (front-right-down: pitch > 0 is nose up)
        roll_deg=3.0,  # right side down
        yaw_deg=30.0,  # clockwise
        v_frd_dmps=(12.0, -4.0, 0.0),  # forward 1.2 m/s, left 0.4 m/s
        tof_cm=85.0,
        h_cm=80.0,
        battery_pct=77.6,
        baro_m=101.5,
        motor_time_s=12.0,
        a_frd_mg=(0.0, 0.0, -1000.0),
    )
    assert text.endswith(b";\r\n")
    keys = [field.split(":")[0] for field in text.decode().strip().split(";") if field]
    assert keys[:6] == ["pitch", "roll", "yaw", "vgx", "vgy", "vgz"]
    nav = navdata_from_state(Tello.parse_state(text.decode()), 1.0, FlightMode.FLYING)
    assert nav.pitch_rad == pytest.approx(math.radians(5.0))
    assert nav.roll_rad == pytest.approx(math.radians(3.0))
    assert nav.yaw_rad == pytest.approx(math.radians(-30.0))
    assert (nav.vx_body_mps, nav.vy_body_mps) == pytest.approx((1.2, 0.4))
    assert nav.altitude_m == pytest.approx(0.85)
    assert nav.battery_pct == 77.0


# ---------------------------------------------------------------------- against the emulator
def test_connect_take_off_rc_moves_the_right_way_and_land(fly):
    emulator, driver = fly("127.0.0.4")
    assert driver.link_ok()
    assert emulator.sdk_mode and emulator.state_port == driver.state_port
    take_off(emulator, driver)
    driver.send_mode(ModeCommand.MOVE)
    cases = [
        (DroneCommand(pitch_cmd=0.3), 0, +1),  # forward
        (DroneCommand(roll_cmd=0.3), 1, -1),  # right = -left
        (DroneCommand(climb_rate_cmd=0.5), 2, +1),  # up
    ]
    for command, axis, sign in cases:
        p0 = emulator.truth_pose()
        driver.send_command(command)
        wait_for(
            lambda p0=p0, axis=axis: abs(body_displacement(p0, emulator.truth_pose())[axis]) > 0.3,
            f"{command} to move the drone",
        )
        moved = body_displacement(p0, emulator.truth_pose())
        assert math.copysign(1.0, moved[axis]) == sign, (command, moved)
        driver.send_command(DroneCommand())
        driver.send_mode(ModeCommand.HOVER)
        wait_for(lambda: math.hypot(*emulator.world.truth_velocity(0)[:2]) < 0.1, "hover")
        driver.send_mode(ModeCommand.MOVE)
    yaw0 = emulator.truth_pose()[3]
    driver.send_command(DroneCommand(yaw_rate_cmd=0.5))  # counter-clockwise: yaw grows
    wait_for(
        lambda: abs(math.remainder(emulator.truth_pose()[3] - yaw0, math.tau)) > 0.3, "yaw turn"
    )
    assert math.remainder(emulator.truth_pose()[3] - yaw0, math.tau) > 0.0
    driver.send_command(DroneCommand())
    driver.send_mode(ModeCommand.LAND)
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "land reply")
    assert emulator.flight_mode is FlightMode.LANDED
    assert driver.counters.rc_sent > 0
    assert driver.counters.navdata_malformed == 0


def test_navdata_follows_the_emulated_attitude_and_speed(fly):
    emulator, driver = fly("127.0.0.5")
    take_off(emulator, driver)
    driver.send_mode(ModeCommand.MOVE)
    driver.send_command(DroneCommand(pitch_cmd=0.3))
    wait_for(lambda: emulator.world.truth_velocity(0)[1] > 0.5, "forward speed (yaw 90 = +y)")
    seen = []

    def fresh() -> bool:
        nav = driver.navdata()
        if nav is not None:
            seen.append(nav)
        return len(seen) >= 3

    wait_for(fresh, "navdata while flying forward")
    nav = seen[-1]
    assert nav.mode is FlightMode.FLYING
    assert nav.pitch_rad > 0.05  # nose down
    assert nav.vx_body_mps > 0.3  # forward
    assert abs(nav.vy_body_mps) < 0.3
    driver.send_command(DroneCommand())
    driver.send_mode(ModeCommand.LAND)
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "land reply")


def test_two_tellos_at_their_own_addresses(fly):
    emu_a, drv_a = fly("127.0.0.2")
    emu_b, drv_b = fly("127.0.0.3")
    assert drv_a.state_port != drv_b.state_port
    take_off(emu_a, drv_a)
    take_off(emu_b, drv_b)
    b0 = emu_b.truth_pose()
    a0 = emu_a.truth_pose()
    drv_a.send_mode(ModeCommand.MOVE)
    drv_a.send_command(DroneCommand(climb_rate_cmd=0.5))
    wait_for(lambda: emu_a.truth_pose()[2] - a0[2] > 0.3, "drone A to climb")
    assert abs(emu_b.truth_pose()[2] - b0[2]) < 0.1, "drone B must not follow A's commands"
    drv_a.send_command(DroneCommand())
    for drv in (drv_a, drv_b):
        drv.send_mode(ModeCommand.LAND)
    for emu, drv in ((emu_a, drv_a), (emu_b, drv_b)):
        wait_for(lambda d=drv: d.flight_mode is FlightMode.LANDED, "land reply")
        assert emu.flight_mode is FlightMode.LANDED
    assert drv_a.counters.navdata_foreign == drv_b.counters.navdata_foreign == 0


def test_video_frames_decode_and_the_detector_finds_the_markers(fly):
    emulator, driver = fly("127.0.0.6", video=True)
    take_off(emulator, driver)
    detector = MarkerDetector(SMALL_CAMERA, 0.253)
    found: set[int] = set()

    def markers_seen() -> bool:
        frame = driver.frame()
        if frame is not None:
            assert frame.image.shape == (SMALL_CAMERA.height_px, SMALL_CAMERA.width_px)
            found.update(
                o.marker_id for o in detector.detect(frame.image, frame.time_s).observations
            )
        return len(found) >= 2

    wait_for(markers_seen, "markers in decoded frames")
    assert found <= {5, 6, 7, 8}, found  # the small window's markers, straight ahead
    assert driver.counters.frames_decoded > 0
    driver.send_mode(ModeCommand.LAND)
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "land reply")


def test_silence_auto_lands_and_a_lost_state_stream_drops_the_link(fly):
    emulator, driver = fly("127.0.0.7", auto_land_after_s=AUTO_LAND_S)
    take_off(emulator, driver)
    driver.rc_enabled = False  # the ground station goes quiet
    wait_for(lambda: emulator.flight_mode is FlightMode.LANDED, "the firmware's auto-land")
    assert emulator.auto_landings == 1
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "the driver to see the landing")
    assert driver.link_ok()
    emulator.state_paused = True
    wait_for(lambda: not driver.link_ok(), "link_ok() False without state")
    assert driver.frame() is None
    emulator.state_paused = False
    wait_for(driver.link_ok, "link_ok() True again")


def test_emergency_cuts_the_motors_and_the_drone_can_take_off_again(fly):
    emulator, driver = fly("127.0.0.8")
    take_off(emulator, driver)
    driver.send_mode(ModeCommand.EMERGENCY)
    assert driver.flight_mode is FlightMode.EMERGENCY
    wait_for(lambda: emulator.flight_mode is FlightMode.LANDED, "the fall to the floor")
    driver.send_mode(ModeCommand.RESET)
    assert driver.flight_mode is FlightMode.LANDED
    take_off(emulator, driver)  # the emergency's ``ok`` is not taken for take-off's reply
    driver.send_mode(ModeCommand.LAND)
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "land reply")


def test_low_battery_refuses_take_off(fly):
    emulator, driver = fly("127.0.0.9", battery_initial_pct=9.0, low_battery_pct=10.0)
    driver.send_mode(ModeCommand.TAKE_OFF)
    wait_for(lambda: driver.counters.mode_commands_failed == 1, "the refused take-off")
    assert driver.flight_mode is FlightMode.LANDED
    assert emulator.flight_mode is FlightMode.LANDED


def test_low_battery_in_flight_lands(fly):
    # 10.2 % at power-on; the 3 s take-off drains 100 % / 13 min x 3 s = 0.38 %: below 10 %
    emulator, driver = fly("127.0.0.10", battery_initial_pct=10.2, low_battery_pct=10.0)
    driver.send_mode(ModeCommand.TAKE_OFF)
    wait_for(lambda: emulator.low_battery_landings == 1, "the low-battery landing")
    wait_for(lambda: emulator.flight_mode is FlightMode.LANDED, "the drone on the floor")
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "the driver to see the landing")


E2E_MISSION = """
mission "tello-e2e" in arena "imav2013"
altitude 1.5 m

take-off
climb to 1.5 m facing 90 deg
goto (4.5, -3.2) facing 90 deg
land
"""


class _Alone:
    """The agent's bus for a drone flying alone."""

    def publish(self, message: PoseShare) -> None:
        pass

    def receive(self, now_s: float) -> list[PoseShare]:
        return []


def test_the_agent_flies_a_mission_through_the_tello_driver(imav_arena):
    """The real Agent (ArUco detector on the decoded video, the odometry EKF predicting with the
    Tello model), the driver and the emulator: take-off from pad 1, climb, goto, land."""
    warm_up()  # a kernel compiling inside the agent's step would stall it
    graph = compile_mission(E2E_MISSION, arena=imav_arena, file_name="e2e.imav").graph
    assert graph is not None
    pad = imav_arena.pad_for(0)
    emulator = TelloEmulator(imav_arena, 0, "127.0.0.11", camera=SMALL_CAMERA, video_fps=15.0)
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    driver = TelloDriver("127.0.0.11", state_port=0, video_port=0, clock=clock)
    try:
        agent = Agent(1, imav_arena, graph, driver, _Alone(), AgentConfig(), camera=SMALL_CAMERA)
        agent.pose_estimator = PoseEstimator(
            OdometryConfig(vehicle=TELLO_VEHICLE, limits=TELLO_LIMITS)
        )
        deadline = clock() + 600.0
        while not agent.finished:
            assert clock() < deadline, "hang: the mission did not end"
            now = clock()
            if now >= agent.next_due_s:
                agent.step(now)
            time.sleep(0.002)
        assert agent.mission_completed
        assert agent.estimate is not None and agent.estimate.markers_used > 0
        wait_for(lambda: emulator.flight_mode is FlightMode.LANDED, "on the floor")
        x, y, *_ = emulator.truth_pose()
        assert math.hypot(x - 4.5, y + 3.2) < 0.5, (x, y, pad)
        assert driver.counters.frames_decoded > 0 and driver.counters.navdata_malformed == 0
    finally:
        driver.close()
        emulator.close()


def test_a_pulled_link_drops_the_driver_link_and_the_firmware_lands(fly):
    emulator, driver = fly("127.0.0.12", auto_land_after_s=AUTO_LAND_S)
    take_off(emulator, driver)
    driver.send_mode(ModeCommand.MOVE)
    driver.send_command(DroneCommand(pitch_cmd=0.1))
    emulator.set_link(False)  # WiFi lost both ways: the driver's rc no longer arrives
    wait_for(lambda: not driver.link_ok(), "link_ok() False")
    wait_for(lambda: emulator.flight_mode is FlightMode.LANDED, "the firmware's landing")
    assert emulator.auto_landings == 1
    emulator.set_link(True)
    wait_for(driver.link_ok, "link_ok() True again")
    wait_for(lambda: driver.flight_mode is FlightMode.LANDED, "the driver to see the landing")
