"""MavlinkDriver: a PX4 or ArduPilot multicopter behind the Driver protocol, through pymavlink.

pymavlink (the MAVLink project's own Python implementation) parses and packs every message; this
module is the sequence around it. MAVSDK-Python was not chosen: it drives the vehicle through a
separate ``mavsdk_server`` binary (a download per platform), and its action/offboard plugins hide
the ArduPilot GUIDED semantics this driver needs to state itself.

Link: ``url`` (``udp://``, ``udpout://``, ``tcp://``, ``serial://``; ``imavctl.platform.mavlink``)
opened on construction. We are a GCS (system 255, component 191, HEARTBEAT type GCS at 1 Hz from
a thread of our own): ArduPilot counts only SYSID_MYGCS's heartbeats and PX4 those of a GCS
[ref §7.1], [ref §7.3]. The first vehicle HEARTBEAT tells the autopilot (PX4 or ArduPilot);
``link_ok()`` is the age of the vehicle's last heartbeat (``heartbeat_timeout_s``: three missed).

Control (``ControlLevel.VELOCITY``): the agent's ``VelocityCommand`` (heading-frame FLU) goes out as
SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED (velocity turned by the vehicle's heading: PX4
and ArduPilot both) with type_mask 1479 (velocity and yaw rate), from a streamer thread every
``SETPOINT_PERIOD_S`` (20 Hz; PX4 needs more than 2 Hz) [ref §7.1]. The streamer runs only while
the agent is alive (it polled ``navdata()`` within ``AGENT_TIMEOUT_S``) and ``setpoints_enabled``: a
stuck agent stops the stream, and the autopilot's own offboard-loss failsafe (PX4
COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT) takes over: the driver never fakes it.

- take-off: PX4 streams zero set-points for 1 s (PX4 wants the stream before OFFBOARD), switches to
  OFFBOARD, arms and climbs at ``takeoff_climb_mps`` to ``takeoff_height_m`` on its own distance
  sensor; ArduPilot: GUIDED, arm, MAV_CMD_NAV_TAKEOFF with the height in param 7 [ref §7.3];
- land: PX4 MAV_CMD_NAV_LAND (AUTO_LAND), ArduPilot mode LAND; both disarm on the ground;
- emergency: MAV_CMD_COMPONENT_ARM_DISARM param1 0, param2 21196 (disarm in flight: the kill);
- hover: zero set-points (the autopilot holds); move: the agent's set-points.

External vision: ``send_vision`` sends the agent's pose as VISION_POSITION_ESTIMATE in NED/FRD with
its covariance (21-element upper triangle) [ref §7.2]; the agent calls it at its odometry rate
(30 Hz) once localized. Telemetry -> Navdata (docs/frames.md): ATTITUDE (FRD in NED -> our
roll/pitch/yaw), LOCAL_POSITION_NED velocity turned into the heading frame (forward, left),
DISTANCE_SENSOR (downward) as the altitude (LOCAL_POSITION_NED's -z when it is stale),
BATTERY_STATUS / SYS_STATUS charge, EXTENDED_SYS_STATE landed state; OPTICAL_FLOW_RAD is counted
(the vehicle's flow already feeds its own velocity). A Navdata is made on each
LOCAL_POSITION_NED. Camera: an optional companion camera (``imavctl.platform.mavlink_camera``).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import astuple
from typing import Any

import numpy as np

from imavctl.errors import ImavError
from imavctl.messages import (
    AIRBORNE_MODES,
    CameraFrame,
    DroneCommand,
    FlightMode,
    ModeCommand,
    Navdata,
    Pose6,
    VelocityCommand,
)
from imavctl.platform import mavlink as mav
from imavctl.platform.driver import ControlLevel
from imavctl.platform.mavlink_sequences import MavlinkSequences
from imavctl.platform.mavlink_vehicle import TELEMETRY_REQUEST_HZ, VehicleState

SETPOINT_PERIOD_S = 1.0 / 20.0
"""The set-point stream's period (s): 20 Hz, well above the 2 Hz below which PX4 leaves offboard."""
AGENT_TIMEOUT_S = 1.0
"""The stream stops when the agent has not polled ``navdata()`` for this long (s)."""
_JOIN_S = 2.0
_RECV_POLL_S = 0.2
_ALTITUDE_STALE_S = 0.5


class MavlinkLinkError(ImavError):
    """No vehicle answered, or it is not an autopilot this driver flies."""


class MavlinkDriver(MavlinkSequences):
    """One PX4 or ArduPilot multicopter at ``url`` (platform "mavlink", velocity set-points).

    Parameters
    ----------
    url : str
        Connection URL (``udpout://127.0.0.6:14550``, ``udp://:14540``, ``tcp://host:5760``,
        ``serial:///dev/ttyAMA0:921600``).
    camera : object, optional
        Frame source with ``frame()`` and ``close()`` (a ``CompanionCamera``); None: no frames.
    heartbeat_timeout_s : float
        ``link_ok()`` is False once the vehicle's last heartbeat is older than this (s).
    connect_timeout_s : float
        How long to wait for the vehicle's first heartbeat (s).
    expect_autopilot : str
        "px4", "ardupilot", or "auto" (any of the two).
    clock : callable
        Time source of the Navdata stamps and the link timeout (s).
    """

    platform = "mavlink"
    control_level = ControlLevel.VELOCITY

    def __init__(
        self,
        url: str,
        *,
        camera: Any = None,
        heartbeat_timeout_s: float = 3.0,
        connect_timeout_s: float = 10.0,
        expect_autopilot: str = "auto",
        clock: Callable[[], float] = time.monotonic,
    ):
        device, baud = mav.pymavlink_device(url)
        super().__init__(url, heartbeat_timeout_s, clock)
        self.clock = clock
        self.setpoints_enabled = True
        """Fault hook / test hook: False stops the set-point stream (the autopilot's failsafe)."""
        self._camera = camera
        self._send_lock = threading.Lock()
        self._first_heartbeat = threading.Event()
        self._t0 = time.monotonic()
        self._velocity = VelocityCommand()
        self._last_poll_mono = time.monotonic()
        self._yaw_ned = 0.0
        self._attitude = (0.0, 0.0, 0.0)
        self._range_m: float | None = None
        self._range_s = -math.inf
        try:
            self.conn = mav.connect(
                device,
                baud=baud,
                source_system=mav.GCS_SYSTEM_ID,
                source_component=mav.COMPANION_COMPONENT_ID,
            )
        except OSError as exc:
            raise MavlinkLinkError(f"MAVLink {url}: cannot open the link: {exc}") from exc
        try:
            self._start(self._reader_loop, "reader")
            self._start(self._heartbeat_loop, "heartbeat")
            if not self._first_heartbeat.wait(connect_timeout_s):
                raise MavlinkLinkError(
                    f"MAVLink {url}: no autopilot heartbeat within {connect_timeout_s} s",
                    hint="is the vehicle powered and the URL's direction right (udp:// listens, "
                    "udpout:// sends)?",
                )
            if not self.state.autopilot:
                raise MavlinkLinkError(
                    f"MAVLink {url}: the vehicle's autopilot is neither PX4 nor ArduPilot"
                )
            if expect_autopilot not in ("auto", self.state.autopilot):
                raise MavlinkLinkError(
                    f"MAVLink {url}: the vehicle runs {self.state.autopilot}, the fleet file "
                    f"expects {expect_autopilot}"
                )
            for msg_id, hz in TELEMETRY_REQUEST_HZ.items():
                self._command_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        except BaseException:
            self.close()
            raise
        self._start(self._setpoint_loop, "setpoints")
        self._start(self._mode_loop, "modes")

    # ------------------------------------------------------------------ Driver
    def navdata(self) -> Navdata | None:
        with self._lock:
            self._last_poll_mono = time.monotonic()
        return self._navdata.take()

    def frame(self) -> CameraFrame | None:
        camera = self._camera
        if camera is None or not self.link_ok():
            return None
        frame: CameraFrame | None = camera.frame()
        self.counters.decode_errors = int(getattr(camera, "decode_errors", 0))
        return frame

    def send_command(self, command: DroneCommand) -> None:
        """Attitude-level commands are not this platform's: refused (counted), never flown."""
        self.counters.commands_rejected += 1

    def send_velocity(self, command: VelocityCommand) -> None:
        if not all(math.isfinite(v) for v in astuple(command)):
            self.counters.commands_rejected += 1
            command = VelocityCommand()
        v = self.vehicle
        forward, left = command.forward_mps, command.left_mps
        speed = math.hypot(forward, left)
        if speed > v.max_speed_mps:
            forward, left = forward * v.max_speed_mps / speed, left * v.max_speed_mps / speed
        with self._lock:
            self._velocity = VelocityCommand(
                forward,
                left,
                max(-v.max_climb_mps, min(v.max_climb_mps, command.up_mps)),
                max(-v.max_yaw_rate_radps, min(v.max_yaw_rate_radps, command.yaw_rate_radps)),
            )

    def send_vision(self, time_s: float, pose: Pose6, covariance: np.ndarray) -> None:
        """VISION_POSITION_ESTIMATE of the agent's pose (NED/FRD, covariance) [ref §7.2]."""
        if not all(math.isfinite(float(v)) for v in pose):
            return
        n, e, d, roll, pitch, yaw = mav.pose_to_ned(pose)
        usec = int((time.monotonic() - self._t0) * 1e6)
        urt = mav.covariance_to_ned_urt(covariance)
        if self._send("vision_position_estimate", usec, n, e, d, roll, pitch, yaw, urt, 0):
            self.counters.vision_sent += 1

    def send_mode(self, command: ModeCommand) -> None:
        if command is ModeCommand.EMERGENCY:
            with self._lock:
                self._mode = FlightMode.EMERGENCY
                self._stream = False
            self._command_long(
                mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, float(mav.FORCE_DISARM_MAGIC), wait=False
            )
            return
        with self._lock:
            queued = self._change_mode_locked(command, can_reset=not self.state.armed)
        if queued:
            self._modes.put(command)

    def close(self) -> None:
        """Stop the threads (joined with timeouts) and close the link and the camera.

        A vehicle still airborne is sent the land command (not waited for)."""
        with self._lock:
            airborne = self._mode in AIRBORNE_MODES and self.state.armed
        if airborne and not self._stop.is_set() and hasattr(self, "conn"):
            with contextlib.suppress(Exception):
                self._send_land()
        self._join_threads(_JOIN_S)
        if self._camera is not None:
            with contextlib.suppress(Exception):
                self._camera.close()
        conn = getattr(self, "conn", None)
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()

    # ------------------------------------------------------------------ extra
    @property
    def autopilot(self) -> str:
        """ "px4" or "ardupilot" (from the vehicle's heartbeat)."""
        return self.state.autopilot

    def prearm_state(self) -> dict[str, Any]:
        """What the autopilot says before arming (``VehicleState.prearm``), for the pre-flight
        checklist."""
        with self._lock:
            return self.state.prearm()

    # ------------------------------------------------------------------ threads
    def _send(self, name: str, *args: Any) -> bool:
        """``conn.mav.<name>_send(*args)`` under the send lock; False if the socket refused."""
        with self._send_lock:
            try:
                getattr(self.conn.mav, f"{name}_send")(*args)
            except OSError:
                return False
        return True

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            self._send(
                "heartbeat", mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE
            )
            self._stop.wait(1.0)

    def _reader_loop(self) -> None:
        conn = self.conn
        while not self._stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=_RECV_POLL_S)
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(_RECV_POLL_S)
                continue
            except Exception:  # pymavlink raises its own errors on garbage
                self.counters.navdata_malformed += 1
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.counters.navdata_malformed += 1
                continue
            try:
                self._on_message(kind, msg)
            except (AttributeError, TypeError, ValueError):
                self.counters.navdata_malformed += 1

    def _on_message(self, kind: str, msg: Any) -> None:
        if kind == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS or msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
                return  # another ground station, or a component that is not an autopilot
            with self._lock:
                self.state.on_heartbeat(msg)
                self._last_rx_s = self.clock()  # the link's age: the vehicle's heartbeat
                self._update_mode_locked()
            self._first_heartbeat.set()
        elif kind == "ATTITUDE":
            with self._lock:
                self._attitude = mav.attitude_frd_to_flu(msg.roll, msg.pitch, msg.yaw)
                self._yaw_ned = float(msg.yaw)
        elif kind == "LOCAL_POSITION_NED":
            self._on_local_position(msg)
        elif kind == "DISTANCE_SENSOR":
            if msg.orientation == mav.MAV_SENSOR_ROTATION_PITCH_270:
                with self._lock:
                    self._range_m = msg.current_distance / 100.0
                    self._range_s = self.clock()
        elif kind in VehicleState.STATUS_MESSAGES:
            with self._lock:
                self.state.on_status(kind, msg)
                if kind == "EXTENDED_SYS_STATE":
                    self._update_mode_locked()
        elif kind == "OPTICAL_FLOW_RAD":
            self.counters.optical_flow_received += 1
        elif kind == "COMMAND_ACK":
            self._on_ack(int(msg.command), int(msg.result))

    def _on_local_position(self, msg: Any) -> None:
        now = self.clock()
        with self._lock:
            forward, left = mav.ned_velocity_to_body_flu(msg.vx, msg.vy, self._yaw_ned)
            rng = self._range_m
            fresh = rng is not None and now - self._range_s <= _ALTITUDE_STALE_S
            altitude = rng if fresh and rng is not None else max(0.0, -float(msg.z))
            if (
                self._mode is FlightMode.TAKING_OFF
                and self.state.autopilot == mav.ARDUPILOT
                and altitude >= 0.95 * self.vehicle.takeoff_height_m
            ):
                self._mode = FlightMode.FLYING if self._move else FlightMode.HOVERING
            roll, pitch, yaw = self._attitude
            battery = self.state.battery_pct
            self._navdata.put(
                Navdata(
                    time_s=now,
                    mode=self._mode,
                    roll_rad=roll,
                    pitch_rad=pitch,
                    yaw_rad=yaw,
                    altitude_m=float(altitude),
                    vx_body_mps=forward,
                    vy_body_mps=left,
                    battery_pct=battery,  # NaN until the vehicle reports it: the pre-flight check fails
                )
            )
        self.counters.navdata_packets += 1

    def _update_mode_locked(self) -> None:
        """What the autopilot did on its own: disarmed (landed, killed), landing, holding."""
        s = self.state
        mode = self._mode
        if mode is FlightMode.EMERGENCY:
            return
        if not s.armed:
            if mode in (FlightMode.HOVERING, FlightMode.FLYING, FlightMode.LANDING):
                self._mode = FlightMode.LANDED
                self._stream = False
            return
        if mode in (FlightMode.HOVERING, FlightMode.FLYING):
            if s.custom_mode == mav.land_mode(s.autopilot) or (
                s.landed_state == mav.MAV_LANDED_STATE_LANDING
            ):
                self._mode = FlightMode.LANDING  # the autopilot's failsafe (or the operator) lands
            elif s.custom_mode != mav.offboard_mode(s.autopilot) and mode is FlightMode.FLYING:
                self._mode = FlightMode.HOVERING  # it left offboard/GUIDED: it holds on its own

    def _setpoint_loop(self) -> None:
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            next_s += SETPOINT_PERIOD_S
            now = time.monotonic()
            if next_s < now:  # fell behind (a stalled host): do not burst
                next_s = now + SETPOINT_PERIOD_S
            with self._lock:
                alive = now - self._last_poll_mono <= AGENT_TIMEOUT_S
                mode = self._mode
                px4 = self.state.autopilot == mav.PX4
                streaming = self._stream and (
                    px4 or mode in (FlightMode.HOVERING, FlightMode.FLYING, FlightMode.LANDING)
                )
                if mode is FlightMode.FLYING and self._move:
                    cmd = self._velocity
                elif mode is FlightMode.TAKING_OFF:
                    cmd = VelocityCommand(up_mps=self._climb_mps)
                else:
                    cmd = VelocityCommand()
                target = (self.state.system_id, self.state.component_id)
            if not (streaming and alive and self.setpoints_enabled) or mode is FlightMode.LANDING:
                continue
            vx, vy, vz, yaw_rate = mav.heading_flu_to_body_ned(
                cmd.forward_mps, cmd.left_mps, cmd.up_mps, cmd.yaw_rate_radps
            )
            boot_ms = int((now - self._t0) * 1000) & 0xFFFFFFFF
            frame, mask, zero3 = mav.MAV_FRAME_BODY_NED, mav.VELOCITY_YAW_RATE_MASK, (0.0,) * 3
            # position (ignored), velocity, acceleration (ignored), yaw (ignored), yaw rate
            values = (*zero3, vx, vy, vz, *zero3, 0.0, yaw_rate)
            self._send("set_position_target_local_ned", boot_ms, *target, frame, mask, *values)


def open_mavlink_driver(
    address: str,
    ports: Mapping[str, int],
    clock: Callable[[], float] = time.monotonic,
    settings: Any = None,
) -> MavlinkDriver:
    """The driver of a fleet entry (``imavctl.platform.fleet``: its ``[mavlink]`` table, or the
    defaults from its address and ports): link URL, companion camera, expected autopilot."""
    from imavctl.platform.mavlink_camera import CompanionCamera

    url = getattr(settings, "url", None) or (
        f"udpout://{address}:{int(ports.get('mavlink', mav.DEFAULT_PORT))}"
    )
    video = getattr(settings, "video", None)
    if video is None and ports.get("video"):
        video = f"tcp://{address}:{int(ports['video'])}"
    camera = CompanionCamera(video, clock) if video is not None else None
    try:
        return MavlinkDriver(
            url,
            camera=camera,
            clock=clock,
            expect_autopilot=getattr(settings, "autopilot", "auto"),
        )
    except BaseException:
        if camera is not None:
            camera.close()
        raise
