"""TelloEmulator: one simulated Tello that speaks the Tello SDK on real UDP sockets.

It listens for SDK text commands on ``address``:8889 and answers each at the sender's address and
port: ``ok`` to ``command`` (SDK mode), then a state datagram at ~10 Hz to the sender's host on the
state port (8890, or the one ``port <state> <video>`` set), fields in the SDK 2.0 order, ``\\r\\n``
at the end; ``rc a b c d`` is silent; ``takeoff`` and ``land`` answer ``ok`` when done; errors are
text (``error ...``; ``unknown command: ...``). It flies the project's simulated physics for one
drone (``sim.World`` with the Tello vehicle model of ``platform.tello``) in a 200 Hz thread on a
monotonic clock, and behaves like the firmware: rc holds for 0.5 s then the drone hovers; no
command for ``auto_land_after_s`` (15 s, as the SDK says) lands it; below the low-battery level it
lands and refuses ``takeoff``; ``emergency`` cuts the motors. After ``streamon`` its front camera
is rendered (``sim.camera_render``), encoded to raw H.264 with PyAV (libx264) and sent in
1460-byte datagrams (a shorter one ends a frame) to the sender's host on the video port.

What the emulator proves, and what it does not: flying the real TelloDriver (djitellopy
underneath) against it shows the driver speaks the SDK's text protocol as the SDK documents it
(SDK mode first, reply matching, rc framing and range, take-off/land replies that arrive late,
state parsing by key, the ``port`` command, H.264 in 1460-byte datagrams decoded by PyAV), that
several drones at their own addresses and ports do not mix, and that the agent's detector finds
markers in decoded frames. It does not prove the real drone's behaviour where the SDK text is
silent or we guessed: the signs and units of the state fields (we assume front-right-down, dm/s,
degrees), the rc scale (what rc 100 tilts or climbs), the identified dynamics (the Tello model is
our estimate), the real state rate, video latency, image quality and lens distortion, WiFi loss
and jitter, the firmware's exact replies, timings and low-battery level, or how its optical-flow
hover drifts. Those need a flight with a real Tello (docs/real-flight.md).
"""

from __future__ import annotations

import contextlib
import math
import socket
import time

import numpy as np

from imavctl.arena.model import Arena, Pad
from imavctl.emulate.base import PHYSICS_HZ, EmulatedDrone, PhysicsClock
from imavctl.emulate.video import H264Encoder, stream_video
from imavctl.geometry import world_to_body_xy, wrap_angle
from imavctl.messages import AIRBORNE_MODES, DroneCommand, FlightMode, ModeCommand
from imavctl.platform.camera import CameraModel
from imavctl.platform.link import receive_datagrams
from imavctl.platform.tello import (
    SDK_COMMAND_PORT,
    SDK_STATE_PORT,
    SDK_VIDEO_PORT,
    TELLO_CAMERA,
    TELLO_FLIGHT_TIME_MIN,
    TELLO_LIMITS,
    TELLO_LINK_LOSS,
    TELLO_LOW_BATTERY_PCT,
    TELLO_STATE_HZ,
    TELLO_TAKEOFF_HEIGHT_M,
    TELLO_VEHICLE,
    TELLO_VIDEO_LAG_S,
    VIDEO_DATAGRAM_BYTES,
)
from imavctl.sim.camera_render import CameraRenderer
from imavctl.sim.config import SensorNoise, SimConfig


def state_string(
    pitch_deg: float,
    roll_deg: float,
    yaw_deg: float,
    v_frd_dmps: tuple[float, float, float],
    tof_cm: float,
    h_cm: float,
    battery_pct: float,
    baro_m: float,
    motor_time_s: float,
    a_frd_mg: tuple[float, float, float],
) -> bytes:
    """One state datagram in the SDK 2.0 key order (integers, baro and ag* with 2 decimals)."""
    vgx, vgy, vgz = (round(v) for v in v_frd_dmps)
    agx, agy, agz = a_frd_mg
    return (
        f"pitch:{round(pitch_deg)};roll:{round(roll_deg)};yaw:{round(yaw_deg)};"
        f"vgx:{vgx};vgy:{vgy};vgz:{vgz};templ:60;temph:63;tof:{round(tof_cm)};h:{round(h_cm)};"
        f"bat:{math.floor(battery_pct)};baro:{baro_m:.2f};time:{int(motor_time_s)};"
        f"agx:{agx:.2f};agy:{agy:.2f};agz:{agz:.2f};\r\n"
    ).encode("ascii")


class TelloEmulator(EmulatedDrone):
    """One emulated Tello on ``address`` (see the module docstring for what it speaks).

    Parameters
    ----------
    arena : Arena
        Where it flies (walls, markers and poles are what its camera sees).
    pad : Pad or int
        Where it stands at power-on (a Pad, or the index of one of ``arena.pads``).
    address : str
        Local IPv4 address its command socket binds (the SDK's port 8889); one per drone.
    seed : int
        Seed of the simulated drift and sensor noise.
    auto_land_after_s : float
        No command for this long (s) lands the drone (the SDK's 15 s; tests shorten it).
    camera : CameraModel
        Render size and intrinsics of the front camera (default: the Tello's 960 x 720).
    video_fps : float
        Frames rendered and sent per second after ``streamon``.
    battery_initial_pct : float
        Battery at power-on (%).
    low_battery_pct : float
        Below this, airborne: it lands; on the ground: ``takeoff`` is refused.
    """

    def __init__(
        self,
        arena: Arena,
        pad: Pad | int,
        address: str,
        *,
        seed: int = 0,
        auto_land_after_s: float = TELLO_LINK_LOSS.hover_after_s + TELLO_LINK_LOSS.land_after_s,
        camera: CameraModel = TELLO_CAMERA,
        video_fps: float = 15.0,
        battery_initial_pct: float = 100.0,
        low_battery_pct: float = TELLO_LOW_BATTERY_PCT,
    ):
        if not video_fps > 0.0:
            raise ValueError("video_fps must be > 0")
        # the simulator flies a Tello: its vehicle, limits, take-off and battery drain
        config = SimConfig(
            physics_hz=PHYSICS_HZ,
            navdata_hz=TELLO_STATE_HZ,
            takeoff_height_m=TELLO_TAKEOFF_HEIGHT_M,
            landing_speed_mps=TELLO_LINK_LOSS.descent_mps,
            battery_initial_pct=battery_initial_pct,
            vehicle=TELLO_VEHICLE,
            limits=TELLO_LIMITS,
            noise=SensorNoise(battery_drain_flying_pct_per_min=100.0 / TELLO_FLIGHT_TIME_MIN),
        )
        super().__init__(arena, pad, seed, config)
        self.auto_land_after_s = auto_land_after_s
        self.low_battery_pct = low_battery_pct
        self.camera = camera
        self.video_fps = video_fps
        self._renderer = CameraRenderer(self.arena, camera)
        self._rng = np.random.default_rng(seed)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((address, SDK_COMMAND_PORT))
        except OSError:
            self._sock.close()
            raise
        self._sock.settimeout(0.2)
        self.command_port: int = self._sock.getsockname()[1]
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out.bind((address, 0))  # state and video come from the drone's address
        self.sdk_mode = False
        self.host: str | None = None
        self.state_port = SDK_STATE_PORT
        self.video_port = SDK_VIDEO_PORT
        self.streaming = False
        self._last_command_s = time.monotonic()
        self._pending_takeoff: tuple[str, int] | None = None
        self._pending_land: tuple[str, int] | None = None
        self._motor_time_s = 0.0
        self._prev_velocity = (0.0, 0.0, 0.0)
        self._accel_world = (0.0, 0.0, 0.0)
        self.auto_landings = 0
        self.low_battery_landings = 0
        self.state_paused = False
        """Fault hook: True stops the state datagrams only (commands still arrive)."""
        self._start_loops(
            f"tello-emu-{address}",
            [
                ("commands", self._command_loop),
                ("physics", self._physics_loop),
                ("video", self._video_loop),
            ],
        )

    # ------------------------------------------------------------------ public
    def _close_sockets(self) -> None:
        self._sock.close()
        self._out.close()

    # ------------------------------------------------------------------ commands
    def _reply(self, text: str, to: tuple[str, int]) -> None:
        with contextlib.suppress(OSError):
            self._sock.sendto(text.encode("ascii"), to)

    def _command_loop(self) -> None:
        receive_datagrams(self._sock, self._stop, 1024, self._on_command)

    def _on_command(self, data: bytes, sender: tuple[str, int]) -> None:
        with self._lock:
            link = self._link_up
        if not link:
            return
        try:
            text = data.decode("ascii").strip()
        except UnicodeDecodeError:
            self._reply("error", sender)
            return
        reply = self._handle(text, sender)
        if reply is not None:
            self._reply(reply, sender)

    def _handle(self, text: str, sender: tuple[str, int]) -> str | None:
        """The reply to one command (None: no reply now; take-off/land answer when done)."""
        words = text.split()
        if not words:
            return "error"
        verb, args = words[0], words[1:]
        with self._lock:
            self._last_command_s = time.monotonic()
            if verb == "command":
                self.sdk_mode, self.host = True, sender[0]
                return "ok"
            if not self.sdk_mode:
                return None  # outside SDK mode the firmware does not answer text commands
            self.host = sender[0]
            world, mode = self.world, self.world.flight_mode(0)
            if verb == "rc":
                return self._rc(args)
            if verb == "takeoff":
                if mode is not FlightMode.LANDED:
                    return "error"
                if world.battery_pct(0) < self.low_battery_pct:
                    return "error battery low"
                world.mode(0, ModeCommand.TAKE_OFF)
                self._pending_takeoff = sender
                return None
            if verb == "land":
                if mode not in AIRBORNE_MODES:
                    return "error"
                world.mode(0, ModeCommand.LAND)
                self._pending_land = sender
                return None
            if verb == "emergency":
                world.mode(0, ModeCommand.EMERGENCY)
                return "ok"
            if verb == "port" and len(args) == 2:
                try:
                    state_port, video_port = int(args[0]), int(args[1])
                except ValueError:
                    return "error"
                if not (1025 <= state_port <= 65535 and 1025 <= video_port <= 65535):
                    return "error"
                self.state_port, self.video_port = state_port, video_port
                return "ok"
            if verb in ("streamon", "streamoff"):
                self.streaming = verb == "streamon"
                return "ok"
            if verb in ("keepalive", "stop"):
                if verb == "stop" and mode is FlightMode.FLYING:
                    world.mode(0, ModeCommand.HOVER)
                return "ok"
            if verb == "battery?":
                return str(math.floor(world.battery_pct(0)))
            if verb == "sdk?":
                return "30"
            if verb == "height?":
                return f"{round(world.truth_pose(0)[2] * 10)}dm"
            return f"unknown command: {verb}"

    def _rc(self, args: list[str]) -> str | None:
        """``rc a b c d``: silent; the values act only while airborne (called under the lock)."""
        try:
            a, b, c, d = (max(-100, min(100, int(v))) for v in args)
        except ValueError:
            return "error"  # also a wrong count: int() or the unpacking fails
        world = self.world
        world.command(
            0,
            DroneCommand(
                pitch_cmd=b / 100, roll_cmd=a / 100, yaw_rate_cmd=-d / 100, climb_rate_cmd=c / 100
            ),
        )
        moving = (a, b, c, d) != (0, 0, 0, 0)
        world.mode(0, ModeCommand.MOVE if moving else ModeCommand.HOVER)
        return None

    # ------------------------------------------------------------------ physics
    def _physics_loop(self) -> None:
        dt = 1.0 / PHYSICS_HZ
        state_period = 1.0 / TELLO_STATE_HZ
        # a stalled host: at most 1 s at once
        ticks = PhysicsClock(dt, time.monotonic(), int(PHYSICS_HZ))
        next_state_s = ticks.start_s
        while not self._stop.is_set():
            now = time.monotonic()
            due = ticks.due(now)
            if due > 0:
                with self._lock:
                    self.world.step(dt, due)
                    self._firmware(now, due * dt)
            if now >= next_state_s:
                next_state_s = max(next_state_s + state_period, now)
                self._send_state()
            self._stop.wait(dt)

    def _firmware(self, now_s: float, elapsed_s: float) -> None:
        """Replies when done, watchdog, low battery, motor time (called under the lock)."""
        world = self.world
        mode = world.flight_mode(0)
        if mode in AIRBORNE_MODES or mode is FlightMode.EMERGENCY:
            self._motor_time_s += elapsed_s
        if self._pending_takeoff is not None and mode is not FlightMode.TAKING_OFF:
            ok = mode in (FlightMode.HOVERING, FlightMode.FLYING)
            self._reply("ok" if ok else "error", self._pending_takeoff)
            self._pending_takeoff = None
            self._last_command_s = now_s  # our choice: the silence timer starts at the reply
        if self._pending_land is not None and mode is FlightMode.LANDED:
            self._reply("ok", self._pending_land)
            self._pending_land = None
        if mode is FlightMode.EMERGENCY and world.truth_pose(0)[2] <= 0.0:
            world.mode(0, ModeCommand.RESET)
        silent_s = now_s - self._last_command_s
        if mode in (FlightMode.HOVERING, FlightMode.FLYING):
            if silent_s >= self.auto_land_after_s:
                world.mode(0, ModeCommand.LAND)
                self.auto_landings += 1
            elif world.battery_pct(0) < self.low_battery_pct:
                world.mode(0, ModeCommand.LAND)
                self.low_battery_landings += 1
            elif mode is FlightMode.FLYING and silent_s >= TELLO_LINK_LOSS.hover_after_s:
                world.mode(0, ModeCommand.HOVER)
        v = world.truth_velocity(0)
        if elapsed_s > 0.0:
            self._accel_world = tuple(  # type: ignore[assignment]
                (v[k] - self._prev_velocity[k]) / elapsed_s for k in range(3)
            )
        self._prev_velocity = v

    def _send_state(self) -> None:
        with self._lock:
            if not self.sdk_mode or self.host is None or self.state_paused or not self._link_up:
                return
            world = self.world
            nav = world.navdata(0, world.time_s)
            _x, _y, z, yaw, _pitch, _roll = world.truth_pose(0)
            vz = world.truth_velocity(0)[2]
            ax, ay, az = self._accel_world
            a_forward, a_left = world_to_body_xy(ax, ay, yaw)
            g = world.config.vehicle.g_mps2
            mg = 1000.0 / g
            datagram = state_string(
                pitch_deg=-math.degrees(nav.pitch_rad),
                roll_deg=math.degrees(nav.roll_rad),
                yaw_deg=-math.degrees(wrap_angle(nav.yaw_rad)),
                v_frd_dmps=(10.0 * nav.vx_body_mps, -10.0 * nav.vy_body_mps, -10.0 * vz),
                tof_cm=max(10.0, 100.0 * nav.altitude_m),
                h_cm=100.0 * max(0.0, z),
                battery_pct=nav.battery_pct,
                baro_m=100.0 + z,
                motor_time_s=self._motor_time_s,
                a_frd_mg=(a_forward * mg, -a_left * mg, -(az + g) * mg),
            )
            to = (self.host, self.state_port)
        with contextlib.suppress(OSError):
            self._out.sendto(datagram, to)

    # ------------------------------------------------------------------ video
    def _video_loop(self) -> None:
        stream_video(
            self._stop,
            H264Encoder(self.video_fps),
            TELLO_VIDEO_LAG_S,  # each frame leaves the real drone's video lag behind its state
            time.monotonic,
            self._video_image,
            self._send_video,
        )

    def _video_image(self) -> tuple[np.ndarray, tuple[str, int]] | None:
        """The rendered front camera and where it goes, or None when no stream is on."""
        with self._lock:
            streaming, host, port = self.streaming and self._link_up, self.host, self.video_port
            pose = self.world.truth_pose(0)
            yaw_rate = self.world.truth_yaw_rate(0)
        if not streaming or host is None:
            return None
        return self._renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self._rng), (host, port)

    def _send_video(self, data: bytes, _key: bool, _captured_s: float, to: tuple[str, int]) -> None:
        size = VIDEO_DATAGRAM_BYTES
        with contextlib.suppress(OSError):
            for k in range(0, len(data), size):
                self._out.sendto(data[k : k + size], to)
            if len(data) % size == 0:
                self._out.sendto(b"", to)  # a full last datagram: an empty one ends the frame
