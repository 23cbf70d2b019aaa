"""MAVLink as a platform: connection URLs, PX4 / ArduPilot mode numbers, frames, the vehicle model.

Shared by the driver (``imavctl.platform.mavlink_driver``) and the vehicle emulator
(``imavctl.emulate.mavlink``), so both ends agree on every number by construction and the tests
check the numbers themselves against the specifications' values. [ref §7.N] is a section of
docs/reference.md.

Frames (docs/frames.md, the MAVLink section): ours are a world frame with z up (we take x as east,
y as north: ENU) and FLU bodies with yaw counter-clockwise; MAVLink's local frame is NED and its
bodies FRD with yaw clockwise from north [ref §7.2]. Every conversion between them is a function
here, and nowhere else.

pymavlink picks its wire protocol from the ``MAVLINK20`` environment variable when a dialect is
loaded; MAVLink 2 is needed for extension fields (the covariance of VISION_POSITION_ESTIMATE), so
:func:`connect` sets it before the first connection.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from imavctl.errors import ImavError
from imavctl.geometry import wrap_angle
from imavctl.platform.camera import CameraModel

DEFAULT_PORT = 14550
"""UDP port of an emulated vehicle (and of the usual telemetry-radio / mavlink-router set-up)."""
GCS_SYSTEM_ID = 255
"""Our system id: ArduPilot counts only heartbeats from SYSID_MYGCS (255 by default) [ref §7.3]."""
COMPANION_COMPONENT_ID = 191
"""MAV_COMP_ID_ONBOARD_COMPUTER: the component our messages come from."""

# ---- message and enum numbers (MAVLink common.xml; checked in tests against pymavlink) --------
MAV_TYPE_GCS = 6
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
FORCE_DISARM_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that disarms even in flight (the kill) [ref §7.1]."""
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_LANDED_STATE_UNDEFINED = 0
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4
ESTIMATOR_ATTITUDE = 1
ESTIMATOR_VELOCITY_HORIZ = 2
ESTIMATOR_VELOCITY_VERT = 4
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_POS_VERT_ABS = 32
ESTIMATOR_POS_VERT_AGL = 64
LOCAL_POSITION_FLAGS = ESTIMATOR_ATTITUDE | ESTIMATOR_VELOCITY_HORIZ | ESTIMATOR_POS_HORIZ_REL
"""Estimator flags (PX4 ESTIMATOR_STATUS, ArduPilot EKF_STATUS_REPORT: the same low bits) of an
estimate that can fly velocity set-points and hold a position."""
MSG_ESTIMATOR_STATUS = 230
MSG_EKF_STATUS_REPORT = 193
MAV_SENSOR_ROTATION_PITCH_270 = 25
"""DISTANCE_SENSOR orientation of a downward range finder."""

VELOCITY_YAW_RATE_MASK = 1479
"""SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz and yaw_rate; ignore position (1|2|4),
acceleration (64|128|256) and yaw (1024) [ref §7.1]."""
TYPE_MASK_IGNORE_VELOCITY = 8 | 16 | 32
TYPE_MASK_IGNORE_YAW_RATE = 2048

# PX4: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h) [ref §7.1]
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_LAND = 6

# ArduPilot Copter custom modes (ArduCopter/mode.h) [ref §7.3]
COPTER_STABILIZE = 0
COPTER_GUIDED = 4
COPTER_LOITER = 5
COPTER_LAND = 9
COPTER_BRAKE = 17


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main / sub mode."""
    return (main << 16) | (sub << 24)


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)
PX4_HOLD = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
PX4_LAND = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
PX4_TAKEOFF = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF)
PX4_POSCTL = px4_custom_mode(PX4_MAIN_POSCTL)


PX4 = "px4"
ARDUPILOT = "ardupilot"
AUTOPILOT_IDS = {MAV_AUTOPILOT_PX4: PX4, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}
"""HEARTBEAT.autopilot values of the autopilots this driver flies, and their names."""


def offboard_mode(autopilot: str) -> int:
    """custom_mode of the mode that follows our set-points: PX4 OFFBOARD, ArduPilot GUIDED."""
    return PX4_OFFBOARD if autopilot == PX4 else COPTER_GUIDED


def land_mode(autopilot: str) -> int:
    return PX4_LAND if autopilot == PX4 else COPTER_LAND


PX4_MODE_NAMES = {
    PX4_OFFBOARD: "OFFBOARD",
    PX4_HOLD: "HOLD",
    PX4_LAND: "LAND",
    PX4_TAKEOFF: "TAKEOFF",
    PX4_POSCTL: "POSCTL",
}
COPTER_MODE_NAMES = {
    COPTER_STABILIZE: "STABILIZE",
    COPTER_GUIDED: "GUIDED",
    COPTER_LOITER: "LOITER",
    COPTER_LAND: "LAND",
    COPTER_BRAKE: "BRAKE",
}
"""The custom modes we name (and the emulator flies), per autopilot."""


def mode_name(autopilot: str, custom_mode: int) -> str:
    """A short readable name of a custom mode, for logs and the pre-flight checklist."""
    if autopilot == PX4:
        main, sub = px4_mode_parts(custom_mode)
        return PX4_MODE_NAMES.get(custom_mode, f"main {main} sub {sub}")
    return COPTER_MODE_NAMES.get(custom_mode, f"mode {custom_mode}")


def set_mode_params(autopilot: str, custom_mode: int) -> tuple[float, float, float]:
    """param1..3 of MAV_CMD_DO_SET_MODE for a custom mode (PX4: main and sub apart)."""
    if autopilot == PX4:
        main, sub = px4_mode_parts(custom_mode)
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0


# ---- connection URLs -------------------------------------------------------------------------
class MavlinkUrlError(ImavError):
    """A connection URL the driver cannot use."""


def pymavlink_device(url: str) -> tuple[str, int | None]:
    """A MAVSDK-style connection URL as pymavlink's device string (and the serial baud rate).

    ``udp://[host]:port`` and ``udpin://host:port`` listen (the vehicle sends to us),
    ``udpout://host:port`` sends to a vehicle that listens, ``tcp://host:port`` connects,
    ``serial:///dev/ttyACM0:57600`` opens a serial port at a baud rate (default 57600).
    """
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == "serial":
        path = (parts.netloc + parts.path) or ""
        device, _, baud_text = path.rpartition(":") if ":" in path else (path, "", "")
        if not device:
            device, baud_text = path, ""
        try:
            baud = int(baud_text) if baud_text else 57600
        except ValueError:
            raise MavlinkUrlError(f"{url}: baud rate {baud_text!r} is not a number") from None
        if not device.startswith("/") and not device.upper().startswith("COM"):
            raise MavlinkUrlError(f"{url}: no serial device (serial:///dev/ttyX:baud)")
        return device, baud
    try:
        host, port = parts.hostname or "", parts.port
    except ValueError:
        raise MavlinkUrlError(f"{url}: the port is not a number") from None
    if port is None:
        raise MavlinkUrlError(f"{url}: no port (e.g. udpout://127.0.0.1:14550)")
    if scheme in ("udp", "udpin"):
        return f"udpin:{host or '0.0.0.0'}:{port}", None
    if scheme == "udpout":
        if not host:
            raise MavlinkUrlError(f"{url}: udpout needs the vehicle's host")
        return f"udpout:{host}:{port}", None
    if scheme == "tcp":
        if not host:
            raise MavlinkUrlError(f"{url}: tcp needs the vehicle's host")
        return f"tcp:{host}:{port}", None
    raise MavlinkUrlError(
        f"{url}: unknown scheme {parts.scheme!r}",
        hint="use udp://, udpin://, udpout://, tcp:// or serial://",
    )


def connect(
    device: str,
    *,
    baud: int | None = None,
    source_system: int,
    source_component: int,
    udp_timeout: float = 0.0,
):
    """A pymavlink connection speaking MAVLink 2 (the ardupilotmega dialect, a superset of
    common.xml); ``udp_timeout``: a UDP server stops writing to a client silent that long (s)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    kwargs: dict[str, Any] = {
        "source_system": source_system,
        "source_component": source_component,
        "dialect": "ardupilotmega",
        "autoreconnect": False,
    }
    if baud is not None:
        kwargs["baud"] = baud
    if udp_timeout > 0.0:
        kwargs["udp_timeout"] = udp_timeout
    return mavutil.mavlink_connection(device, **kwargs)


# ---- frames [ref §7.2] -----------------------------------------------------------------------
# Each swap between our frames and MAVLink's is its own inverse, so one function serves both
# directions (the second name is the same function).
def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A world (ENU, z up) vector in the local NED frame: (north, east, down) = (y, x, -z)."""
    return y, x, -z


ned_to_enu = enu_to_ned


def yaw_enu_to_ned(yaw_rad: float) -> float:
    """Yaw counter-clockwise from +x (east) as yaw clockwise from north: pi/2 - yaw."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


yaw_ned_to_enu = yaw_enu_to_ned


def attitude_frd_to_flu(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float]:
    """ATTITUDE (FRD body in NED) as our (roll, pitch, yaw): roll unchanged (both: right side
    down), pitch negated (FRD: nose up; ours: nose down), yaw pi/2 - yaw."""
    return roll_rad, -pitch_rad, yaw_ned_to_enu(yaw_rad)


attitude_flu_to_frd = attitude_frd_to_flu


def ned_velocity_to_body_flu(
    vn_mps: float, ve_mps: float, yaw_ned_rad: float
) -> tuple[float, float]:
    """Horizontal NED velocity as (forward, left) in the heading frame of a vehicle at yaw_ned."""
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    forward = c * vn_mps + s * ve_mps
    right = -s * vn_mps + c * ve_mps
    return forward, -right


def heading_flu_to_body_ned(
    forward_mps: float, left_mps: float, up_mps: float, yaw_rate_ccw_radps: float
) -> tuple[float, float, float, float]:
    """A heading-frame FLU velocity set-point as MAV_FRAME_BODY_NED (vx forward, vy right, vz
    down, yaw_rate clockwise)."""
    return forward_mps, -left_mps, -up_mps, -yaw_rate_ccw_radps


body_ned_to_heading_flu = heading_flu_to_body_ned

# pose (x, y, z, yaw, pitch, roll) ENU/FLU -> (n, e, d, roll, pitch, yaw) NED/FRD: linear part
_POSE_TO_NED = np.zeros((6, 6))
_POSE_TO_NED[0, 1] = 1.0  # north = y
_POSE_TO_NED[1, 0] = 1.0  # east = x
_POSE_TO_NED[2, 2] = -1.0  # down = -z
_POSE_TO_NED[3, 5] = 1.0  # roll = roll
_POSE_TO_NED[4, 4] = -1.0  # pitch = -pitch
_POSE_TO_NED[5, 3] = -1.0  # yaw = pi/2 - yaw


def pose_to_ned(pose: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
    """Our pose (x, y, z, yaw, pitch, roll) as (north, east, down, roll, pitch, yaw) NED/FRD."""
    x, y, z, yaw, pitch, roll = (float(v) for v in pose[:6])
    return (*enu_to_ned(x, y, z), *attitude_flu_to_frd(roll, pitch, yaw))


def covariance_to_ned_urt(covariance: np.ndarray) -> list[float]:
    """Our 6x6 pose covariance (x, y, z, yaw, pitch, roll order) as MAVLink's 21-element upper
    right triangle, row-major, of the NED/FRD (x, y, z, roll, pitch, yaw) covariance [ref §7.2].
    A covariance that is not finite 6x6 gives NaN first (MAVLink: unknown)."""
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        return [math.nan] + [0.0] * 20
    ned = _POSE_TO_NED @ cov @ _POSE_TO_NED.T
    return [float(v) for v in ned[np.triu_indices(6)]]


@dataclass(frozen=True)
class MavlinkVehicle:
    """What the driver assumes of a MAVLink multicopter (ours, not the autopilot's parameters)."""

    takeoff_height_m: float = 1.0
    """Height of a take-off (the IMAV flights start at ~1 m)."""
    takeoff_climb_mps: float = 0.5
    """Climb rate of the PX4 take-off in offboard mode."""
    max_speed_mps: float = 1.5
    """Horizontal speed set-points are clipped to this (m/s)."""
    max_climb_mps: float = 1.0
    max_yaw_rate_radps: float = math.radians(90.0)


MAVLINK_VEHICLE = MavlinkVehicle()

COMPANION_CAMERA = CameraModel(
    # chosen: a 640 x 360 camera with the AR Drone's front-camera intrinsics and no distortion;
    # what the emulator renders (examples/cameras/mavlink-emulated.toml). A real camera: calibrate
    distortion=(0.0, 0.0, 0.0, 0.0, 0.0),
    mount_xyz_m=(0.1, 0.0, 0.05),
)
"""The front camera on a MAVLink drone's companion computer (``imavctl.platform.mavlink_camera``
reads it): its default model, mounting and (uncalibrated) intrinsics."""
