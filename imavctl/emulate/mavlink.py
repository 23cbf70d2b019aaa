"""MavlinkEmulator: one simulated PX4 or ArduPilot multicopter speaking MAVLink 2 on a real UDP socket.

It listens on ``address``:``port`` (pymavlink ``udpin``) and talks to whoever sent to it last, as a
telemetry bridge on a companion computer does. It is system 1, component 1, and sends HEARTBEAT
(type QUADROTOR, autopilot PX4 or ARDUPILOTMEGA, base_mode with the armed flag and custom mode,
1 Hz), ATTITUDE and LOCAL_POSITION_NED (30 Hz), DISTANCE_SENSOR and OPTICAL_FLOW_RAD (10 Hz),
EXTENDED_SYS_STATE (5 Hz), SYS_STATUS, BATTERY_STATUS and its estimator's flags (PX4
ESTIMATOR_STATUS, ArduPilot EKF_STATUS_REPORT: a local position; 1 Hz); it answers COMMAND_LONG with
COMMAND_ACK. Rates are fixed (MAV_CMD_SET_MESSAGE_INTERVAL is acknowledged, not obeyed).

With ``video_port`` it also plays the companion computer's camera: the front camera rendered
(``sim.camera_render``) and served as H.264 in MPEG-TS on TCP (PyAV, libx264), which the driver's
``CompanionCamera`` reads with OpenCV as it would a network camera.

It flies the project's simulated physics for one drone (``sim.World``, the AR Drone's identified
model with a 20 deg tilt limit) in a physics thread on a monotonic clock, under an autopilot of its
own: a velocity loop (PI on the estimated velocity, heading frame, -> the model's tilt commands;
climb and yaw rate straight to the model's own loops) and a position hold (P -> velocity) on its
local position estimate. The estimate integrates its (noisy) velocity and is pulled to every
VISION_POSITION_ESTIMATE that arrives (counted; its NED/FRD pose turned back into our frame), so
external vision is used, as an EKF fusing it would.

Autopilot behaviour, per flavour (``autopilot="px4"`` or ``"ardupilot"``) [ref §7.1], [ref §7.3]:

- modes: PX4 OFFBOARD (accepted only while a set-point stream has run for more than 1 s), HOLD
  (AUTO_LOITER), LAND (AUTO_LAND, also MAV_CMD_NAV_LAND), TAKEOFF; ArduPilot GUIDED, LOITER,
  LAND, BRAKE;
- arming: refused (DENIED) without a GCS heartbeat, below ``low_battery_pct``, in LAND, or (PX4) in
  OFFBOARD without a set-point stream; MAV_CMD_COMPONENT_ARM_DISARM with param2 21196 disarms in
  flight (motors off: the model falls); an ordinary disarm only on the ground; it disarms itself
  once landed;
- take-off: PX4 in OFFBOARD when a climb set-point arrives while armed on the ground (or
  MAV_CMD_NAV_TAKEOFF to 1 m); ArduPilot MAV_CMD_NAV_TAKEOFF in GUIDED, armed, to param 7 metres;
- set-points: SET_POSITION_TARGET_LOCAL_NED with velocity (frames LOCAL_NED, BODY_NED,
  BODY_OFFSET_NED; a type_mask that ignores velocity is refused) in OFFBOARD / GUIDED only;
- failsafes: no set-point for ``setpoint_loss_s`` (PX4 COM_OF_LOSS_T 1 s; ArduPilot GUID_TIMEOUT
  3 s) -> hold where it is (PX4: mode HOLD; ArduPilot: stays GUIDED, stopped), and after
  ``hold_then_land_s`` of that hold -> LAND; no GCS heartbeat for ``gcs_loss_s`` while airborne ->
  LAND (ArduPilot FS_GCS_ENABLE 5; PX4 NAV_DLL_ACT); battery below ``low_battery_pct`` -> LAND.

What the emulator proves, and what it does not: flying the real MavlinkDriver (pymavlink on both
ends) against it shows that the driver's messages are well-formed MAVLink 2 with the fields,
frames, masks and command numbers the specifications give, that its sequences (set-point stream
before OFFBOARD, arm, take-off, land, kill) follow the documented order, that the velocity signs
and the NED/FRD conversions agree (a forward set-point moves the drone forward in our world), that
vision estimates go out at the rate asked, and that the agent copes with the failsafes. It does not
prove a real autopilot's behaviour: its pre-arm checks, EKF fusion and innovation gates, mode
switching delays and refusals, its own control loops and their tuning, the real failsafe actions
and their parameter interplay, time synchronisation, or telemetry rates; those need SITL and then
a flight (docs/real-flight.md).
"""

from __future__ import annotations

import contextlib
import io
import math
import select
import socket
import threading
import time
from fractions import Fraction
from typing import Any

import av
import numpy as np

from imavctl.arena.model import Arena, Pad
from imavctl.emulate.base import EmulatedDrone, PhysicsClock, accept_clients
from imavctl.geometry import wrap_angle
from imavctl.messages import AIRBORNE_MODES, DroneCommand, FlightMode, ModeCommand
from imavctl.platform import mavlink as mav
from imavctl.platform.ardrone import DriverLimits
from imavctl.platform.camera import CameraModel
from imavctl.platform.mavlink_camera import COMPANION_CAMERA
from imavctl.sim.camera_render import CameraRenderer
from imavctl.sim.config import SimConfig

PHYSICS_HZ = 200.0
CONTROL_HZ = 100.0
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = 1
MAVLINK_EMULATED_LIMITS = DriverLimits(
    euler_angle_max_rad=math.radians(20.0),  # chosen: a small PX4/ArduPilot quad tilts further
    control_vz_max_mps=1.0,
    control_yaw_radps=math.radians(100.0),
    altitude_max_m=10.0,
)
SETPOINT_LOSS_S = {mav.PX4: 1.0, mav.ARDUPILOT: 3.0}
"""Default set-point timeouts: PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT [ref §7.1], [ref §7.3]."""
_VISION_FRESH_S = 0.4  # older vision is not fused (PX4 stops fusion after 400 ms without data)
_VISION_GAIN = 0.5  # pull of one vision sample on the position estimate
_KV_P, _KV_I = 0.8, 0.6  # velocity loop (tilt cmd per m/s, per m)
_KP_POS, _KP_Z = 1.0, 1.2  # position hold (1/s)
_HOLD_SPEED_MPS = 0.6
_PRESTREAM_S = 1.0
_CLIENT_TIMEOUT_S = 3.0  # a GCS silent this long gets no more telemetry (another one took over)


class _SocketWriter(io.RawIOBase):
    """A connected TCP socket as the file PyAV's muxer writes to."""

    def __init__(self, sock: socket.socket):
        self._sock = sock

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        self._sock.sendall(data)
        return len(data)


def mavlink_sim_config(battery_initial_pct: float = 100.0) -> SimConfig:
    """The simulator's settings for one emulated MAVLink quad."""
    return SimConfig(
        physics_hz=PHYSICS_HZ,
        takeoff_height_m=0.5,  # the model's own lift-off; the autopilot climbs on from there
        takeoff_duration_s=1.5,
        landing_speed_mps=0.5,
        battery_initial_pct=battery_initial_pct,
        limits=MAVLINK_EMULATED_LIMITS,
    )


class MavlinkEmulator(EmulatedDrone):
    """One emulated PX4 / ArduPilot multicopter on ``address``:``port`` (see the module doc).

    Parameters
    ----------
    arena : Arena
        Where it flies.
    pad : Pad or int
        Where it stands at power-on (a Pad, or the index of one of ``arena.pads``).
    address : str
        Local IPv4 address of its UDP socket; one per vehicle.
    port : int
        Its UDP port (0 = any).
    autopilot : str
        "px4" or "ardupilot": mode numbers, heartbeat, take-off and failsafe semantics.
    seed : int
        Seed of the simulated sensor noise.
    setpoint_loss_s : float, optional
        Set-point timeout (s); default PX4 1 s, ArduPilot 3 s.
    hold_then_land_s : float
        How long it holds after a set-point loss before it lands (s).
    gcs_loss_s : float
        No GCS heartbeat this long while airborne: it lands (s).
    battery_initial_pct, low_battery_pct : float
        Charge at power-on, and the level below which it refuses to arm and lands (%).
    video_port : int, optional
        Serve the companion camera on TCP ``address``:``video_port`` (0 = any) as H.264 in
        MPEG-TS (one client at a time); None: no camera.
    camera : CameraModel
        Render size and intrinsics of that camera.
    video_fps : float
        Frames rendered and sent per second.
    """

    def __init__(
        self,
        arena: Arena,
        pad: Pad | int,
        address: str,
        *,
        port: int = mav.DEFAULT_PORT,
        autopilot: str = mav.PX4,
        seed: int = 0,
        setpoint_loss_s: float | None = None,
        hold_then_land_s: float = 5.0,
        gcs_loss_s: float = 5.0,
        battery_initial_pct: float = 100.0,
        low_battery_pct: float = 15.0,
        video_port: int | None = None,
        camera: CameraModel = COMPANION_CAMERA,
        video_fps: float = 10.0,
    ):
        if not video_fps > 0.0:
            raise ValueError("video_fps must be > 0")
        if autopilot not in (mav.PX4, mav.ARDUPILOT):
            raise ValueError(f"autopilot must be 'px4' or 'ardupilot', not {autopilot!r}")
        super().__init__(arena, pad, seed, mavlink_sim_config(battery_initial_pct))
        self.address = address
        self.autopilot = autopilot
        self.setpoint_loss_s = (
            SETPOINT_LOSS_S[autopilot] if setpoint_loss_s is None else setpoint_loss_s
        )
        self.hold_then_land_s = hold_then_land_s
        self.gcs_loss_s = gcs_loss_s
        self.low_battery_pct = low_battery_pct
        self._rng = np.random.default_rng(seed)
        self._send_lock = threading.Lock()
        self._t0 = time.monotonic()
        # the autopilot's state
        self.armed = False
        self.custom_mode = mav.PX4_POSCTL if autopilot == mav.PX4 else mav.COPTER_STABILIZE
        self.failsafe: str | None = None
        """Why the autopilot took over ('setpoint loss', 'gcs loss', 'battery'), or None."""
        self._failsafe_since_s: float | None = None
        self._control = "idle"  # idle | velocity | hold | land | takeoff
        self._takeoff_target_m = 1.0
        self._hold_point = (0.0, 0.0, 0.0)
        self._setpoint = (0.0, 0.0, 0.0, 0.0)  # world vx, vy, vz (ENU), yaw rate ccw
        self._setpoint_s = -math.inf
        self._stream_start_s = -math.inf
        self._last_gcs_s = -math.inf
        self._integ = [0.0, 0.0]
        x, y, z, _yaw, _p, _r = self.world.truth_pose(0)
        self._est = [x, y, z]  # the local position estimate (world frame)
        self._est_velocity = (0.0, 0.0, 0.0)
        self._last_vision_s = -math.inf
        self.vision_received = 0
        self.vision_times_s: list[float] = []
        """Arrival times (monotonic, s) of the vision estimates (the last 2000)."""
        self.last_vision_error_m = math.nan
        """Distance of the last vision position to the true position (m)."""
        self.setpoints_received = 0
        self.setpoints_refused = 0
        self.commands_received: dict[int, int] = {}
        self.failsafe_events: list[tuple[float, str]] = []
        self.link_ok = True
        """Fault hook: False drops everything both ways (a radio out of range)."""
        self.conn = mav.connect(
            f"udpin:{address}:{port}",
            source_system=VEHICLE_SYSTEM_ID,
            source_component=VEHICLE_COMPONENT_ID,
            udp_timeout=_CLIENT_TIMEOUT_S,
        )
        self.port: int = self.conn.port.getsockname()[1]
        self.camera = camera
        self.video_period_s = 1.0 / video_fps
        self.frames_sent = 0
        self._video_sock: socket.socket | None = None
        self.video_port: int | None = None
        loops = [("reader", self._reader_loop), ("physics", self._physics_loop)]
        if video_port is not None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((address, video_port))
                sock.listen(1)
            except OSError:
                sock.close()
                self.conn.close()
                raise
            sock.settimeout(0.2)
            self._video_sock = sock
            self.video_port = sock.getsockname()[1]
            self._renderer = CameraRenderer(self.arena, camera)
            loops.append(("video", self._video_loop))
        self._start(f"mavlink-emu-{address}", loops)

    # ------------------------------------------------------------------ public
    @property
    def mode_name(self) -> str:
        with self._lock:
            return mav.mode_name(self.autopilot, self.custom_mode)

    def elapsed_s(self) -> float:
        """Monotonic seconds since the emulator started (the time base of vision_times_s)."""
        return time.monotonic() - self._t0

    def _close_sockets(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()
        if self._video_sock is not None:
            self._video_sock.close()

    # ------------------------------------------------------------------ sending
    def _send(self, name: str, *args: Any) -> None:
        if not self.link_ok:
            return
        with self._send_lock, contextlib.suppress(OSError):
            getattr(self.conn.mav, f"{name}_send")(*args)

    def _ack(self, command: int, result: int) -> None:
        self._send("command_ack", command, result, 0, 0, mav.GCS_SYSTEM_ID, 0)

    # ------------------------------------------------------------------ receiving
    def _reader_loop(self) -> None:
        # pymavlink's UDP server adds each sender to a set that every write iterates: the reads
        # run under the send lock (the wait for data outside it)
        sock = self.conn.port
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([sock], [], [], 0.2)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            messages = []
            with self._send_lock:
                for _ in range(100):
                    try:
                        msg = self.conn.recv_msg()
                    except Exception:  # garbage on the socket: pymavlink's own errors
                        continue
                    if msg is None:
                        break
                    messages.append(msg)
            if self.link_ok:
                for msg in messages:
                    self._on_message(msg)

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        now = time.monotonic() - self._t0
        result = None
        with self._lock:
            if kind == "HEARTBEAT":
                if msg.type == mav.MAV_TYPE_GCS:
                    self._last_gcs_s = now
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                self._on_setpoint(msg, now)
            elif kind == "VISION_POSITION_ESTIMATE":
                self._on_vision(msg, now)
            elif kind == "COMMAND_LONG" and msg.target_system in (0, VEHICLE_SYSTEM_ID):
                count = self.commands_received.get(msg.command, 0)
                self.commands_received[msg.command] = count + 1
                result = self._on_command(msg, now)
        if result is not None:
            self._ack(msg.command, result)

    def _on_setpoint(self, msg: Any, now: float) -> None:
        """A velocity set-point (under the lock)."""
        if msg.type_mask & mav.TYPE_MASK_IGNORE_VELOCITY or msg.coordinate_frame not in (
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_BODY_NED,
            mav.MAV_FRAME_BODY_OFFSET_NED,
        ):
            self.setpoints_refused += 1
            return
        if now - self._setpoint_s > self.setpoint_loss_s:
            self._stream_start_s = now
        self._setpoint_s = now
        self.setpoints_received += 1
        yaw_rate = 0.0 if msg.type_mask & mav.TYPE_MASK_IGNORE_YAW_RATE else float(msg.yaw_rate)
        if msg.coordinate_frame == mav.MAV_FRAME_LOCAL_NED:
            vx, vy, vz = mav.ned_to_enu(msg.vx, msg.vy, msg.vz)
        else:  # heading frame: forward, right, down, turned by the vehicle's heading
            forward, left, up, _ = mav.body_ned_to_heading_flu(msg.vx, msg.vy, msg.vz, 0.0)
            yaw = self.world.truth_pose(0)[3]
            c, s = math.cos(yaw), math.sin(yaw)
            vx, vy, vz = c * forward - s * left, s * forward + c * left, up
        self._setpoint = (vx, vy, vz, -yaw_rate)
        if not self._in_offboard() or not self.armed:
            return
        mode = self.world.flight_mode(0)
        if self.failsafe == "setpoint loss":
            return  # the failsafe holds: only a new mode command gives the set-points back
        if mode is FlightMode.LANDED and self.autopilot == mav.PX4 and vz > 0.1:
            self._take_off(1.0)  # PX4: a climb set-point in OFFBOARD lifts it off
        elif mode in (FlightMode.HOVERING, FlightMode.FLYING) and self._control in (
            "velocity",
            "hold",
            "takeoff",
        ):
            self._control = "velocity"

    def _on_vision(self, msg: Any, now: float) -> None:
        x, y, z, _yaw, _pitch, _roll = mav.ned_to_pose(
            msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw
        )
        if not all(math.isfinite(v) for v in (x, y, z)):
            return
        self.vision_received += 1
        self.vision_times_s.append(now)
        del self.vision_times_s[:-2000]
        self._last_vision_s = now
        tx, ty, tz = self.world.truth_pose(0)[:3]
        self.last_vision_error_m = math.dist((x, y, z), (tx, ty, tz))
        est = self._est
        est[0] += _VISION_GAIN * (x - est[0])
        est[1] += _VISION_GAIN * (y - est[1])

    def _in_offboard(self) -> bool:
        return self.custom_mode == mav.offboard_mode(self.autopilot)

    def _on_command(self, msg: Any, now: float) -> int:
        """The COMMAND_ACK result of one COMMAND_LONG (under the lock)."""
        cmd = msg.command
        mode = self.world.flight_mode(0)
        airborne = mode in AIRBORNE_MODES
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                return self._arm(now)
            if round(msg.param2) == mav.FORCE_DISARM_MAGIC:
                self.armed = False
                self._control = "idle"
                if airborne:
                    self.world.mode(0, ModeCommand.EMERGENCY)
                return mav.MAV_RESULT_ACCEPTED
            if airborne:
                return mav.MAV_RESULT_DENIED
            self.armed = False
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            return self._set_mode(msg, now, airborne)
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or airborne:
                return mav.MAV_RESULT_DENIED
            if self.autopilot == mav.ARDUPILOT:
                if self.custom_mode != mav.COPTER_GUIDED or not msg.param7 > 0.0:
                    return mav.MAV_RESULT_DENIED
                self._take_off(float(msg.param7))
            else:
                self.custom_mode = mav.PX4_TAKEOFF
                self._take_off(1.0)
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_LAND:
            if not airborne:
                return mav.MAV_RESULT_DENIED
            self._land(None)
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_UNSUPPORTED

    def _arm(self, now: float) -> int:
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if now - self._last_gcs_s > self.gcs_loss_s:
            return mav.MAV_RESULT_DENIED
        if self.world.battery_pct(0) < self.low_battery_pct:
            return mav.MAV_RESULT_DENIED
        if self.custom_mode == mav.land_mode(self.autopilot):
            return mav.MAV_RESULT_DENIED
        if self.world.flight_mode(0) is not FlightMode.LANDED:
            return mav.MAV_RESULT_DENIED
        if self.autopilot == mav.PX4 and self._in_offboard() and not self._streaming(now):
            return mav.MAV_RESULT_DENIED
        self.armed = True
        return mav.MAV_RESULT_ACCEPTED

    def _streaming(self, now: float) -> bool:
        return now - self._setpoint_s <= self.setpoint_loss_s

    def _set_mode(self, msg: Any, now: float, airborne: bool) -> int:
        if self.autopilot == mav.PX4:
            custom = mav.px4_custom_mode(round(msg.param2), round(msg.param3))
            known: tuple[int, ...] = (mav.PX4_OFFBOARD, mav.PX4_HOLD, mav.PX4_LAND, mav.PX4_POSCTL)
        else:
            custom = round(msg.param2)
            known = (
                mav.COPTER_GUIDED,
                mav.COPTER_LOITER,
                mav.COPTER_LAND,
                mav.COPTER_BRAKE,
                mav.COPTER_STABILIZE,
            )
        if custom not in known:
            return mav.MAV_RESULT_UNSUPPORTED
        # PX4 enters OFFBOARD only with a set-point stream running for more than a second
        if (
            custom == mav.PX4_OFFBOARD
            and self.autopilot == mav.PX4
            and (not self._streaming(now) or now - self._stream_start_s < _PRESTREAM_S)
        ):
            return mav.MAV_RESULT_DENIED
        self.custom_mode = custom
        self.failsafe = None
        self._failsafe_since_s = None
        if custom == mav.land_mode(self.autopilot):
            if airborne:
                self._land(None)
        elif airborne and self.world.flight_mode(0) is not FlightMode.TAKING_OFF:
            self._hold_here()
            if custom == mav.offboard_mode(self.autopilot) and self._streaming(now):
                self._control = "velocity"
        return mav.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ autopilot
    def _take_off(self, height_m: float) -> None:
        self._takeoff_target_m = height_m
        self._control = "takeoff"
        self.world.mode(0, ModeCommand.TAKE_OFF)

    def _land(self, reason: str | None) -> None:
        self.custom_mode = mav.land_mode(self.autopilot)
        self._control = "land"
        if reason is not None:
            self.failsafe = reason
            self.failsafe_events.append((time.monotonic() - self._t0, f"{reason}: land"))
        self.world.mode(0, ModeCommand.LAND)

    def _hold_here(self) -> None:
        self._hold_point = (self._est[0], self._est[1], self._est[2])
        self._control = "hold"

    def _physics_loop(self) -> None:
        dt = 1.0 / PHYSICS_HZ
        ticks_per_control = max(1, round(PHYSICS_HZ / CONTROL_HZ))
        # a stalled host: at most 1 s at once
        ticks = PhysicsClock(dt, time.monotonic(), int(PHYSICS_HZ))
        schedule = {
            "heartbeat": 1.0,
            "attitude": 30.0,
            "local_position": 30.0,
            "distance": 10.0,
            "flow": 10.0,
            "extended": 5.0,
            "status": 1.0,
            "estimator": 1.0,
        }
        next_send = dict.fromkeys(schedule, 0.0)
        while not self._stop.is_set():
            now_mono = time.monotonic()
            due = ticks.due(now_mono)
            if due > 0:
                with self._lock:
                    done = 0
                    while done < due:
                        n = min(ticks_per_control, due - done)
                        self._autopilot(now_mono - self._t0, n * dt)
                        self.world.step(dt, n)
                        self._estimate(n * dt)
                        done += n
            now = now_mono - self._t0
            for name, hz in schedule.items():
                if now >= next_send[name]:
                    next_send[name] = max(next_send[name] + 1.0 / hz, now)
                    self._telemetry(name, now)
            self._stop.wait(1.0 / CONTROL_HZ)

    def _estimate(self, elapsed_s: float) -> None:
        """Dead reckoning of the local position on the measured velocity (under the lock)."""
        vx, vy, vz = self.world.truth_velocity(0)
        noise = self._rng.normal(0.0, 0.02, 2)
        self._est_velocity = (vx + noise[0], vy + noise[1], vz)
        z = self.world.truth_pose(0)[2]
        self._est[0] += self._est_velocity[0] * elapsed_s
        self._est[1] += self._est_velocity[1] * elapsed_s
        self._est[2] = z  # the downward range finder

    def _autopilot(self, now: float, elapsed_s: float) -> None:
        """Failsafes, then the control loop of the current mode (under the lock)."""
        world = self.world
        mode = world.flight_mode(0)
        if mode is FlightMode.EMERGENCY and world.truth_pose(0)[2] <= 0.0:
            world.mode(0, ModeCommand.RESET)
            mode = world.flight_mode(0)
        if mode is FlightMode.LANDED:
            if self.armed and self._control == "land":
                self.armed = False  # disarms itself on the ground
                self._control = "idle"
            return
        if mode not in AIRBORNE_MODES:
            return
        if mode is FlightMode.TAKING_OFF:
            return  # the model's own lift-off
        if self._control == "takeoff":
            if world.truth_pose(0)[2] >= self._takeoff_target_m - 0.05:
                self._hold_point = (self._est[0], self._est[1], self._takeoff_target_m)
                self._control = "hold"
                if self.autopilot == mav.PX4 and self.custom_mode == mav.PX4_TAKEOFF:
                    self.custom_mode = mav.PX4_HOLD
            else:
                self._hold_point = (self._est[0], self._est[1], self._takeoff_target_m)
        if self._control != "land":
            self._failsafes(now)
        if self._control == "land":
            return
        if mode is FlightMode.HOVERING:
            world.mode(0, ModeCommand.MOVE)
        if self._control == "velocity":
            vx, vy, vz, yaw_rate = self._setpoint
        else:  # hold (and the climb of a take-off)
            hx, hy, hz = self._hold_point
            ex, ey = hx - self._est[0], hy - self._est[1]
            vx, vy = _KP_POS * ex, _KP_POS * ey
            speed = math.hypot(vx, vy)
            if speed > _HOLD_SPEED_MPS:
                vx, vy = vx * _HOLD_SPEED_MPS / speed, vy * _HOLD_SPEED_MPS / speed
            vz = max(-0.5, min(0.5, _KP_Z * (hz - self._est[2])))
            yaw_rate = 0.0
        world.command(0, self._velocity_loop(vx, vy, vz, yaw_rate, elapsed_s))

    def _failsafes(self, now: float) -> None:
        airborne_s = now
        if now - self._last_gcs_s > self.gcs_loss_s:
            self._land("gcs loss")
            return
        if self.world.battery_pct(0) < self.low_battery_pct:
            self._land("battery")
            return
        if self._control == "velocity" and now - self._setpoint_s > self.setpoint_loss_s:
            self._hold_here()
            self.failsafe = "setpoint loss"
            self._failsafe_since_s = airborne_s
            self.failsafe_events.append((now, "setpoint loss: hold"))
            if self.autopilot == mav.PX4:
                self.custom_mode = mav.PX4_HOLD  # leaves OFFBOARD (COM_OBL_RC_ACT: hold)
        if (
            self.failsafe == "setpoint loss"
            and self._failsafe_since_s is not None
            and now - self._failsafe_since_s >= self.hold_then_land_s
        ):
            self._land("setpoint loss")

    def _velocity_loop(
        self, vx: float, vy: float, vz: float, yaw_rate: float, dt: float
    ) -> DroneCommand:
        """PI velocity loop in the heading frame -> the model's normalized tilt; climb and yaw
        rate pass to the model's own loops (under the lock)."""
        limits = self.world.config.limits
        yaw = self.world.truth_pose(0)[3]
        c, s = math.cos(yaw), math.sin(yaw)
        evx, evy = vx - self._est_velocity[0], vy - self._est_velocity[1]
        e_fwd, e_left = c * evx + s * evy, -s * evx + c * evy
        integ = self._integ
        integ[0] = max(-1.0, min(1.0, integ[0] + e_fwd * dt))
        integ[1] = max(-1.0, min(1.0, integ[1] + e_left * dt))
        pitch = max(-1.0, min(1.0, _KV_P * e_fwd + _KV_I * integ[0]))
        left = max(-1.0, min(1.0, _KV_P * e_left + _KV_I * integ[1]))
        return DroneCommand(
            pitch_cmd=pitch,
            roll_cmd=-left,
            yaw_rate_cmd=max(-1.0, min(1.0, yaw_rate / limits.control_yaw_radps)),
            climb_rate_cmd=max(-1.0, min(1.0, vz / limits.control_vz_max_mps)),
        )

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self, name: str, now: float) -> None:
        boot_ms = int(now * 1000) & 0xFFFFFFFF
        with self._lock:
            world = self.world
            _x, _y, z, yaw, pitch, roll = world.truth_pose(0)
            mode = world.flight_mode(0)
            armed, custom = self.armed, self.custom_mode
            est, est_v = tuple(self._est), self._est_velocity
            battery = world.battery_pct(0)
            yaw_rate = world.truth_yaw_rate(0)
            yaw_noisy = yaw + float(self._rng.normal(0.0, 0.003))
        if name == "heartbeat":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            if armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            autopilot_id = (
                mav.MAV_AUTOPILOT_PX4
                if self.autopilot == mav.PX4
                else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
            )
            state = mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY
            self._send("heartbeat", mav.MAV_TYPE_QUADROTOR, autopilot_id, base, custom, state)
        elif name == "attitude":
            r, p, psi = mav.attitude_flu_to_frd(roll, pitch, yaw_noisy)
            self._send("attitude", boot_ms, r, p, psi, 0.0, 0.0, -yaw_rate)
        elif name == "local_position":
            n, e, d = mav.enu_to_ned(*est)
            vn, ve, vd = mav.enu_to_ned(*est_v)
            self._send("local_position_ned", boot_ms, n, e, d, vn, ve, vd)
        elif name == "distance":
            cm = max(5, round(100.0 * max(0.0, z)))
            self._send(
                "distance_sensor",
                boot_ms,
                5,
                800,
                cm,
                0,  # MAV_DISTANCE_SENSOR_LASER
                0,
                mav.MAV_SENSOR_ROTATION_PITCH_270,
                0,
            )
        elif name == "flow":
            c, s = math.cos(yaw), math.sin(yaw)
            forward, left = c * est_v[0] + s * est_v[1], -s * est_v[0] + c * est_v[1]
            h = max(0.05, z)
            dt_us = 100_000
            # integrated flow (rad) over 0.1 s: about -y for forward motion (right-hand, FRD)
            self._send(
                "optical_flow_rad",
                int(now * 1e6),
                0,
                dt_us,
                forward / h * 0.1,
                left / h * 0.1,
                0.0,
                0.0,
                0.0,
                0,
                255 if z > 0.05 else 0,
                0,
                h,
            )
        elif name == "extended":
            if mode is FlightMode.LANDED or not armed:
                landed = mav.MAV_LANDED_STATE_ON_GROUND
            elif mode is FlightMode.TAKING_OFF:
                landed = mav.MAV_LANDED_STATE_TAKEOFF
            elif mode is FlightMode.LANDING:
                landed = mav.MAV_LANDED_STATE_LANDING
            else:
                landed = mav.MAV_LANDED_STATE_IN_AIR
            self._send("extended_sys_state", 0, landed)
        elif name == "estimator":
            flags = mav.LOCAL_POSITION_FLAGS | mav.ESTIMATOR_VELOCITY_VERT
            flags |= mav.ESTIMATOR_POS_VERT_ABS | mav.ESTIMATOR_POS_VERT_AGL
            if self.autopilot == mav.PX4:
                self._send(
                    "estimator_status",
                    int(now * 1e6),
                    flags,
                    0.1,
                    0.1,
                    0.1,
                    0.0,
                    0.1,
                    0.0,
                    0.1,
                    0.1,
                )
            else:
                self._send("ekf_status_report", flags, 0.01, 0.01, 0.01, 0.0, 0.0)
        elif name == "status":
            sensors = 0x3F  # gyro, accel, mag, pressure, diff pressure, gps bits: all healthy
            millivolts = round(3 * (3.5 + 0.7 * battery / 100.0) * 1000)
            self._send(
                "sys_status",
                sensors,
                sensors,
                sensors,
                200,
                millivolts,
                500,
                round(battery),
                0,
                0,
                0,
                0,
                0,
                0,
            )
            cells = [round(millivolts / 3)] * 3 + [65535] * 7
            self._send("battery_status", 0, 0, 0, 2500, cells, 500, -1, -1, round(battery), 0, 0)

    # ------------------------------------------------------------------ video
    def _video_loop(self) -> None:
        """Accept one client at a time and stream the rendered camera to it until it leaves."""
        assert self._video_sock is not None
        accept_clients(self._video_sock, self._stop, self._serve_video)

    def _serve_video(self, client: socket.socket) -> None:
        with client:
            client.settimeout(2.0)
            with contextlib.suppress(OSError, av.error.FFmpegError, ValueError):
                self._stream_to(client)

    def _stream_to(self, client: socket.socket) -> None:
        cam = self.camera
        output = av.open(_SocketWriter(client), "w", format="mpegts")
        try:
            stream = output.add_stream("libx264", rate=round(1.0 / self.video_period_s))
            stream.width, stream.height, stream.pix_fmt = cam.width_px, cam.height_px, "yuv420p"
            stream.options = {"preset": "ultrafast", "tune": "zerolatency", "g": "10"}
            index = 0
            next_s = time.monotonic()
            while not self._stop.wait(max(0.0, next_s - time.monotonic())):
                next_s = max(next_s + self.video_period_s, time.monotonic())
                if not self.link_ok:
                    continue
                with self._lock:
                    pose = self.world.truth_pose(0)
                    yaw_rate = self.world.truth_yaw_rate(0)
                image = self._renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self._rng)
                frame = av.VideoFrame.from_ndarray(image, format="gray").reformat(format="yuv420p")
                frame.pts, frame.time_base = index, Fraction(1, stream.average_rate or 10)
                index += 1
                for packet in stream.encode(frame):
                    output.mux(packet)
                self.frames_sent += 1
        finally:
            with contextlib.suppress(Exception):
                output.close()

    # the heading, for tests that check a set-point's direction
    def yaw_rad(self) -> float:
        with self._lock:
            return wrap_angle(self.world.truth_pose(0)[3])
