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
- arming: refused (DENIED) without a GCS heartbeat, below ``LOW_BATTERY_PCT``, in LAND, or (PX4) in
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
  LAND (ArduPilot FS_GCS_ENABLE 5; PX4 NAV_DLL_ACT); battery below ``LOW_BATTERY_PCT`` -> LAND.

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
import select
import socket
import threading
import time
from typing import Any

from imavctl.arena.model import Arena, Pad
from imavctl.emulate.base import PHYSICS_HZ, PhysicsClock, accept_clients
from imavctl.emulate.mavlink_autopilot import EmulatedAutopilot
from imavctl.emulate.mavlink_video import stream_mpegts
from imavctl.geometry import world_to_body_xy
from imavctl.messages import FlightMode
from imavctl.platform import mavlink as mav
from imavctl.sim.camera_render import CameraRenderer

CONTROL_HZ = 100.0
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = 1
_CLIENT_TIMEOUT_S = 3.0  # a GCS silent this long gets no more telemetry (another one took over)
TELEMETRY_HZ = {
    "heartbeat": 1.0,
    "attitude": 30.0,
    "local_position": 30.0,
    "distance": 10.0,
    "flow": 10.0,
    "extended": 5.0,
    "status": 1.0,
    "estimator": 1.0,
}
"""Each telemetry stream's rate (Hz); MAV_CMD_SET_MESSAGE_INTERVAL does not change them."""


class MavlinkEmulator(EmulatedAutopilot):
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
    battery_initial_pct : float
        Charge at power-on (%).
    video_port : int, optional
        Serve the companion camera on TCP ``address``:``video_port`` (0 = any) as H.264 in
        MPEG-TS (one client at a time); None: no camera.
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
        video_port: int | None = None,
        video_fps: float = 10.0,
    ):
        if not video_fps > 0.0:
            raise ValueError("video_fps must be > 0")
        super().__init__(
            arena,
            pad,
            autopilot=autopilot,
            seed=seed,
            setpoint_loss_s=setpoint_loss_s,
            hold_then_land_s=hold_then_land_s,
            gcs_loss_s=gcs_loss_s,
            battery_initial_pct=battery_initial_pct,
        )
        self._send_lock = threading.Lock()
        self.conn = mav.connect(
            f"udpin:{address}:{port}",
            source_system=VEHICLE_SYSTEM_ID,
            source_component=VEHICLE_COMPONENT_ID,
            udp_timeout=_CLIENT_TIMEOUT_S,
        )
        self.port: int = self.conn.port.getsockname()[1]
        self.camera = mav.COMPANION_CAMERA
        self.video_period_s = 1.0 / video_fps
        self.frames_sent = 0
        self._video_sock: socket.socket | None = None
        self.video_port: int | None = None
        loops = [("reader", self._reader_loop), ("physics", self._physics_loop)]
        if video_port is not None:
            try:  # create_server sets SO_REUSEADDR, and closes the socket if it fails
                sock = socket.create_server((address, video_port), backlog=1)
            except OSError:
                self.conn.close()
                raise
            sock.settimeout(0.2)
            self._video_sock = sock
            self.video_port = sock.getsockname()[1]
            self._renderer = CameraRenderer(self.arena, self.camera)
            # one client at a time, streamed the rendered camera until it leaves
            loops.append(("video", lambda: accept_clients(sock, self._stop, self._serve_video)))
        self._start_loops(f"mavlink-emu-{address}", loops)

    # ------------------------------------------------------------------ public
    @property
    def mode_name(self) -> str:
        with self._lock:
            return mav.mode_name(self.autopilot, self.custom_mode)

    def _close_sockets(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()
        if self._video_sock is not None:
            self._video_sock.close()

    # ------------------------------------------------------------------ sending
    def _send(self, name: str, *args: Any) -> None:
        if not self._link_up:
            return
        with self._send_lock, contextlib.suppress(OSError):
            getattr(self.conn.mav, f"{name}_send")(*args)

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
            if self._link_up:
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
                self._on_vision(msg)
            elif kind == "COMMAND_LONG" and msg.target_system in (0, VEHICLE_SYSTEM_ID):
                result = self._on_command(msg, now)
        if result is not None:
            self._send("command_ack", msg.command, result, 0, 0, mav.GCS_SYSTEM_ID, 0)

    def _physics_loop(self) -> None:
        dt = 1.0 / PHYSICS_HZ
        ticks_per_control = max(1, round(PHYSICS_HZ / CONTROL_HZ))
        # a stalled host: at most 1 s at once
        ticks = PhysicsClock(dt, time.monotonic(), int(PHYSICS_HZ))
        schedule = TELEMETRY_HZ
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
                    with self._lock:
                        messages = self._telemetry_messages(name, now)
                    for message, args in messages:  # sent outside the physics lock
                        self._send(message, *args)
            self._stop.wait(1.0 / CONTROL_HZ)

    # ------------------------------------------------------------------ telemetry
    def _telemetry_messages(self, name: str, now_s: float) -> list[tuple[str, tuple[Any, ...]]]:
        """Telemetry stream ``name``'s messages (``name`` a key of ``TELEMETRY_HZ``), time-stamped
        ``now_s`` (s since boot) [ref §7.1], [ref §7.3], as (pymavlink message name without
        ``_send``, its positional arguments), from the vehicle now: its truth, and its estimate
        of position and velocity (under the lock)."""
        world = self.world
        boot_ms = int(now_s * 1000) & 0xFFFFFFFF
        _x, _y, z, yaw, pitch, roll = world.truth_pose(0)
        est_v = self._est_velocity
        if name == "heartbeat":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            autopilot_id = (
                mav.MAV_AUTOPILOT_PX4
                if self.autopilot == mav.PX4
                else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
            )
            state = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
            return [
                ("heartbeat", (mav.MAV_TYPE_QUADROTOR, autopilot_id, base, self.custom_mode, state))
            ]
        if name == "attitude":
            measured_yaw = yaw + float(self._rng.normal(0.0, 0.003))  # the estimate's noise
            r, p, psi = mav.attitude_flu_to_frd(roll, pitch, measured_yaw)
            return [("attitude", (boot_ms, r, p, psi, 0.0, 0.0, -world.truth_yaw_rate(0)))]
        if name == "local_position":
            n, e, d = mav.enu_to_ned(*self._est)
            vn, ve, vd = mav.enu_to_ned(*est_v)
            return [("local_position_ned", (boot_ms, n, e, d, vn, ve, vd))]
        if name == "distance":
            cm = max(5, round(100.0 * max(0.0, z)))
            laser = 0  # MAV_DISTANCE_SENSOR_LASER
            return [
                (
                    "distance_sensor",
                    (boot_ms, 5, 800, cm, laser, 0, mav.MAV_SENSOR_ROTATION_PITCH_270, 0),
                )
            ]
        if name == "flow":
            forward, left = world_to_body_xy(est_v[0], est_v[1], yaw)
            h = max(0.05, z)
            dt_us = 100_000
            quality = 255 if z > 0.05 else 0
            # integrated flow (rad) over 0.1 s: about -y for forward motion (right-hand, FRD)
            flow = (forward / h * 0.1, left / h * 0.1, 0.0, 0.0, 0.0, 0, quality, 0, h)
            return [("optical_flow_rad", (int(now_s * 1e6), 0, dt_us, *flow))]
        if name == "extended":
            return [("extended_sys_state", (0, self._landed_state()))]
        if name == "estimator":
            flags = mav.LOCAL_POSITION_FLAGS | mav.ESTIMATOR_VELOCITY_VERT
            flags |= mav.ESTIMATOR_POS_VERT_ABS | mav.ESTIMATOR_POS_VERT_AGL
            if self.autopilot == mav.PX4:
                ratios = (0.1, 0.1, 0.1, 0.0, 0.1, 0.0, 0.1, 0.1)
                return [("estimator_status", (int(now_s * 1e6), flags, *ratios))]
            return [("ekf_status_report", (flags, 0.01, 0.01, 0.01, 0.0, 0.0))]
        if name == "status":
            sensors = 0x3F  # gyro, accel, mag, pressure, diff pressure, gps bits: all healthy
            battery = world.battery_pct(0)
            millivolts = round(3 * (3.5 + 0.7 * battery / 100.0) * 1000)
            health = (sensors, sensors, sensors, 200, millivolts, 500, round(battery))
            cells = [round(millivolts / 3)] * 3 + [65535] * 7
            return [
                ("sys_status", (*health, 0, 0, 0, 0, 0, 0)),
                ("battery_status", (0, 0, 0, 2500, cells, 500, -1, -1, round(battery), 0, 0)),
            ]
        raise ValueError(f"unknown telemetry stream {name!r}")

    def _landed_state(self) -> int:
        mode = self.world.flight_mode(0)
        if mode is FlightMode.LANDED or not self.armed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if mode is FlightMode.TAKING_OFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if mode is FlightMode.LANDING:
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    # ------------------------------------------------------------------ video
    def _serve_video(self, client: socket.socket) -> None:
        size = (self.camera.width_px, self.camera.height_px)
        stream_mpegts(client, size, self.video_period_s, self._stop, self._image, self._sent)

    def _image(self) -> Any:
        if not self._link_up:
            return None
        with self._lock:
            pose = self.world.truth_pose(0)
            yaw_rate = self.world.truth_yaw_rate(0)
        return self._renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self._rng)

    def _sent(self) -> None:
        self.frames_sent += 1
