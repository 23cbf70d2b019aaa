"""The MAVLink numbers, frames and URLs both ends share, and the emulator seen by a raw pymavlink
client (no driver): what the autopilot refuses.

The numbers are checked against pymavlink's generated dialect (the XML definitions); the frame
conversions by round trips and by hand-worked cases; the emulator on 127.0.0.39 (no other test's
address), an OS-chosen port, with hang-only deadlines.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from imavctl.arena.model import Pad
from imavctl.geometry import wrap_angle
from imavctl.platform import mavlink as mav

HANG_S = 30.0
angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-50.0, 50.0, allow_nan=False)


def _dialect():
    from pymavlink.dialects.v20 import ardupilotmega  # generated from the XML definitions

    return ardupilotmega


def test_numbers_match_the_mavlink_definitions():
    m = _dialect()
    assert mav.MAV_AUTOPILOT_PX4 == m.MAV_AUTOPILOT_PX4
    assert mav.MAV_AUTOPILOT_ARDUPILOTMEGA == m.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert mav.MAV_TYPE_GCS == m.MAV_TYPE_GCS and mav.MAV_TYPE_QUADROTOR == m.MAV_TYPE_QUADROTOR
    assert mav.MAV_FRAME_BODY_NED == m.MAV_FRAME_BODY_NED
    assert mav.MAV_FRAME_LOCAL_NED == m.MAV_FRAME_LOCAL_NED
    assert mav.MAV_CMD_COMPONENT_ARM_DISARM == m.MAV_CMD_COMPONENT_ARM_DISARM
    assert mav.MAV_CMD_DO_SET_MODE == m.MAV_CMD_DO_SET_MODE
    assert mav.MAV_CMD_NAV_TAKEOFF == m.MAV_CMD_NAV_TAKEOFF
    assert mav.MAV_CMD_NAV_LAND == m.MAV_CMD_NAV_LAND
    assert mav.MAV_CMD_SET_MESSAGE_INTERVAL == m.MAV_CMD_SET_MESSAGE_INTERVAL
    assert mav.MAV_SENSOR_ROTATION_PITCH_270 == m.MAV_SENSOR_ROTATION_PITCH_270
    assert mav.MAV_LANDED_STATE_IN_AIR == m.MAV_LANDED_STATE_IN_AIR
    assert mav.MAV_MODE_FLAG_SAFETY_ARMED == m.MAV_MODE_FLAG_SAFETY_ARMED
    assert mav.COPTER_GUIDED == m.COPTER_MODE_GUIDED and mav.COPTER_LAND == m.COPTER_MODE_LAND
    # velocity + yaw rate: every position, acceleration and yaw bit set, no velocity bit
    ignore = (
        m.POSITION_TARGET_TYPEMASK_X_IGNORE
        | m.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | m.POSITION_TARGET_TYPEMASK_Z_IGNORE
        | m.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | m.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | m.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    )
    assert mav.VELOCITY_YAW_RATE_MASK == ignore == 1479
    assert not mav.VELOCITY_YAW_RATE_MASK & mav.TYPE_MASK_IGNORE_VELOCITY
    assert not mav.VELOCITY_YAW_RATE_MASK & mav.TYPE_MASK_IGNORE_YAW_RATE


def test_px4_custom_modes():
    assert mav.PX4_OFFBOARD == 0x00060000
    assert mav.PX4_HOLD == 0x03040000 and mav.PX4_LAND == 0x06040000
    assert mav.px4_mode_parts(mav.PX4_LAND) == (mav.PX4_MAIN_AUTO, mav.PX4_SUB_AUTO_LAND)
    assert mav.set_mode_params(mav.PX4, mav.PX4_HOLD) == (1.0, 4.0, 3.0)
    assert mav.set_mode_params(mav.ARDUPILOT, mav.COPTER_GUIDED) == (1.0, 4.0, 0.0)
    assert mav.mode_name(mav.PX4, mav.PX4_OFFBOARD) == "OFFBOARD"
    assert mav.mode_name(mav.ARDUPILOT, mav.COPTER_LAND) == "LAND"


@pytest.mark.parametrize(
    ("url", "device"),
    [
        ("udp://:14540", ("udpin:0.0.0.0:14540", None)),
        ("udpin://127.0.0.1:14550", ("udpin:127.0.0.1:14550", None)),
        ("udpout://192.168.4.1:14550", ("udpout:192.168.4.1:14550", None)),
        ("tcp://127.0.0.1:5760", ("tcp:127.0.0.1:5760", None)),
        ("serial:///dev/ttyAMA0:921600", ("/dev/ttyAMA0", 921600)),
        ("serial:///dev/ttyACM0", ("/dev/ttyACM0", 57600)),
    ],
)
def test_urls(url, device):
    assert mav.pymavlink_device(url) == device


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("udp://host", "no port"),
        ("udpout://:14550", "needs the vehicle's host"),
        ("http://x:1", "unknown scheme"),
        ("serial:///dev/ttyS0:fast", "not a number"),
    ],
)
def test_bad_urls(url, message):
    with pytest.raises(mav.MavlinkUrlError, match=message):
        mav.pymavlink_device(url)


def test_frames_by_hand():
    # facing north (our yaw pi/2, y is north): NED yaw 0; facing east (our 0): NED yaw pi/2
    assert mav.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)
    assert mav.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert mav.enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    # nose down in ours (pitch > 0) is nose down in FRD (pitch < 0); right side down: both > 0
    assert mav.attitude_flu_to_frd(0.1, 0.2, math.pi / 2) == pytest.approx((0.1, -0.2, 0.0))
    # a vehicle heading east moving east goes forward; moving north it goes to its left
    assert mav.ned_velocity_to_body_flu(0.0, 1.0, math.pi / 2) == pytest.approx((1.0, 0.0))
    assert mav.ned_velocity_to_body_flu(1.0, 0.0, math.pi / 2) == pytest.approx((0.0, 1.0))
    # set-points: forward/left/up/counter-clockwise -> forward/right/down/clockwise
    assert mav.heading_flu_to_body_ned(1.0, 2.0, 3.0, 0.5) == (1.0, -2.0, -3.0, -0.5)


@given(coords, coords, coords, angles, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_pose_round_trip(x, y, z, yaw, pitch, roll):
    n, e, d, r, p, psi = mav.pose_to_ned((x, y, z, yaw, pitch, roll))
    assert mav.ned_to_enu(n, e, d) == pytest.approx((x, y, z))
    back_roll, back_pitch, back_yaw = mav.attitude_frd_to_flu(r, p, psi)
    assert wrap_angle(back_yaw - yaw) == pytest.approx(0.0, abs=1e-9)
    assert (back_pitch, back_roll) == pytest.approx((pitch, roll))


@given(st.lists(st.floats(-1.0, 1.0), min_size=36, max_size=36))
def test_covariance_is_the_ned_upper_triangle(values):
    a = np.array(values).reshape(6, 6)
    cov = a @ a.T  # symmetric positive semi-definite
    urt = mav.covariance_to_ned_urt(cov)
    assert len(urt) == 21
    ned = np.zeros((6, 6))
    ned[np.triu_indices(6)] = urt
    ned = ned + np.triu(ned, 1).T
    # NED order (n, e, d, roll, pitch, yaw) from ours (x, y, z, yaw, pitch, roll)
    index = [1, 0, 2, 5, 4, 3]
    sign = np.array([1.0, 1.0, -1.0, 1.0, -1.0, -1.0])
    expected = cov[np.ix_(index, index)] * np.outer(sign, sign)
    assert ned == pytest.approx(expected)
    assert urt[0] == pytest.approx(cov[1, 1]) and urt[6] == pytest.approx(cov[0, 0])


def test_unknown_covariance_is_nan_first():
    urt = mav.covariance_to_ned_urt(np.full((6, 6), np.nan))
    assert math.isnan(urt[0]) and len(urt) == 21


# ---- the emulator seen by a raw client -----------------------------------------------------
@pytest.fixture
def vehicle(imav_arena):
    from imavctl.emulate.mavlink import MavlinkEmulator

    emulator = MavlinkEmulator(
        imav_arena, Pad(name="raw", x=6.8, y=-3.5, yaw_deg=90.0), "127.0.0.39", port=0
    )
    client = mav.connect(
        f"udpout:127.0.0.39:{emulator.port}", source_system=255, source_component=191
    )
    yield emulator, client
    client.close()
    emulator.close()


def _command(client, command: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    deadline = time.monotonic() + HANG_S
    while time.monotonic() < deadline:
        client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        client.mav.command_long_send(1, 1, command, 0, *p)
        ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == command:
            return int(ack.result)
    raise AssertionError("hang: no COMMAND_ACK")


@pytest.mark.process
def test_px4_refuses_offboard_and_arming_without_a_setpoint_stream(vehicle):
    emulator, client = vehicle
    offboard = mav.set_mode_params(mav.PX4, mav.PX4_OFFBOARD)
    assert _command(client, mav.MAV_CMD_DO_SET_MODE, *offboard) == mav.MAV_RESULT_DENIED
    assert _command(client, mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_DENIED  # on the ground
    assert _command(client, 12345) == mav.MAV_RESULT_UNSUPPORTED
    # a set-point stream for more than a second: now OFFBOARD is accepted, and arming
    start = time.monotonic()
    while time.monotonic() - start < 1.3:
        client.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_BODY_NED, mav.VELOCITY_YAW_RATE_MASK, 0, 0, 0, 0, 0, 0,
            0, 0, 0, 0, 0,
        )  # fmt: skip
        time.sleep(0.05)
    assert _command(client, mav.MAV_CMD_DO_SET_MODE, *offboard) == mav.MAV_RESULT_ACCEPTED
    assert _command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    assert emulator.armed and emulator.mode_name == "OFFBOARD"
    # an ordinary disarm on the ground is fine; a set-point that ignores velocity is refused
    assert _command(client, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == mav.MAV_RESULT_ACCEPTED
    refused = emulator.setpoints_refused
    client.mav.set_position_target_local_ned_send(
        0, 1, 1, mav.MAV_FRAME_BODY_NED, 3576, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    deadline = time.monotonic() + HANG_S
    while emulator.setpoints_refused == refused:
        assert time.monotonic() < deadline, "hang: the position set-point was not seen"
        time.sleep(0.02)


@pytest.mark.process
def test_the_companion_camera_streams_decodable_h264_frames(imav_arena):
    """A client of the video port gets MPEG-TS that PyAV decodes to frames of the camera's size."""
    import socket

    import av

    from imavctl.emulate.mavlink import MavlinkEmulator

    emulator = MavlinkEmulator(
        imav_arena,
        Pad(name="cam", x=6.8, y=-3.5, yaw_deg=90.0),
        "127.0.0.40",
        port=0,
        video_port=0,
        video_fps=20.0,
    )
    try:
        assert emulator.video_port is not None
        with socket.create_connection(("127.0.0.40", emulator.video_port), timeout=HANG_S) as sock:
            container = av.open(sock.makefile("rb"), format="mpegts")
            frame = next(container.decode(video=0))
            assert (frame.width, frame.height) == (
                emulator.camera.width_px,
                emulator.camera.height_px,
            )
            container.close()
        assert emulator.frames_sent >= 1
    finally:
        emulator.close()
