"""An emulated AR.Drone 2.0: the drone's wire protocol on real sockets, flying the simulator.

``ArdroneEmulator`` listens where a real drone does (UDP 5556 AT commands, UDP 5554 navdata,
TCP 5555 video; every port a parameter, 0 = let the OS choose) and behaves like the firmware as
far as docs/reference.md (the AR Drone 2.0 section) documents it:

- **Navdata**: a datagram to the navdata port starts (or resumes) the stream to its sender.
  Bootstrap packets (header + checksum, state bit 11) until ``general:navdata_demo`` is set TRUE,
  then demo packets (tag 0) at ``NAVDATA_HZ`` (15 Hz, the demo rate), sequence numbers rising,
  checksum valid. CONFIG sets the command-ack bit (6) until ``CTRL 5``.
- **AT commands**: datagrams parsed by :mod:`imavctl.platform.ardrone_protocol`; a command whose
  sequence number is not above the last is ignored, and seq 1 resets the counter. REF's take-off
  bit takes off on its rising edge (LANDED -> taking off -> hovering) and lands when it clears;
  the emergency bit's rising edge cuts the motors (or, in emergency on the floor, resets it).
  PCMD with the progressive flag flies the command (FLYING); flag 0 hovers. FTRIM is accepted on
  the ground.
- **Firmware failsafes** (the simulated firmware's choices where the reference is silent):
  no AT command for more than 50 ms (checked: the watchdog time of the developer guide) -> the
  drone's own hover and the communication-watchdog bit (30) until COMWDG; no AT command for 2 s
  (checked: the link-loss time) -> the com-lost bit (13), navdata stops until the client sends the
  wake-up datagram again, the drone hovers, and after ``failsafe_land_after_s`` more (20 s by
  default, ``LinkLossFailsafe.land_after_s``: **unverified**, the real firmware's timing is not
  documented) it lands. Battery under ``LOW_BATTERY_PCT`` (20 %, **unverified**) -> VBAT_LOW
  (bit 15) and a landing. Emergency -> motors cut (the simulator's free fall).
- **Physics**: the project's simulator (``World``, one drone on the chosen pad), stepped at its
  physics rate (200 Hz) by the emulator's own thread on the monotonic clock.
- **Fault hooks**: ``set_link(False)`` (a WiFi loss both ways: nothing in, nothing out) and
  ``set_battery_pct``.
- **Video**: the front camera rendered by ``sim.camera_render`` (640 x 360), encoded to H.264
  by PyAV (libx264, baseline profile, ultrafast, zerolatency, one IDR a second so a late client
  starts soon) and sent to each TCP client as PaVE frames at ``video_fps``
  (emulate/ardrone_video.py).

What the AR Drone emulator proves: the driver speaks the protocol as documented (AT syntax and
sequence numbers, the navdata bootstrap and checksum, PaVE framing, H.264 decoding from the
first IDR), the signs and units of commands and navdata end to end (a forward command moves the
drone forward in the simulator), and the driver's and the agent's reaction to a silent uplink,
a stale downlink and malformed packets. What it does not prove: the real firmware's timing and
control (its take-off, hover and landing behaviour, how fast it reacts, what it does after a link
loss and at low battery are the simulator's and this module's choices), WiFi behaviour (loss,
jitter, reordering, bandwidth; loopback delivers everything at once), the real encoder's stream
(Parrot's H.264 slices, 640 x 368 encoding, frame timing and latency), the navdata options other
than demo, and the real camera's optics (frames are rendered rectified, without lens blur). Nor
does it check the byte layouts themselves: the emulator decodes with the driver's own codec
(``platform/ardrone_protocol.py``, ``ardrone_pave.py``: one definition of each layout, timing and
bit), so a layout wrong in the codec would be wrong on both ends alike; the protocol's tests
check the codec against layouts written out by hand from the SDK (tests/test_ardrone_protocol.py).
"""

from __future__ import annotations

import contextlib
import math
import socket
import time
from dataclasses import dataclass

import numpy as np

from imavctl.arena.model import Arena
from imavctl.emulate.ardrone_video import PaveVideo
from imavctl.emulate.base import EmulatedDrone, PhysicsClock, accept_clients
from imavctl.messages import FlightMode, ModeCommand, Pose6
from imavctl.platform import ardrone_protocol as proto
from imavctl.platform.ardrone import ARDRONE_VIDEO_LAG_S, LINK_LOSS_FAILSAFE
from imavctl.platform.ardrone_protocol import ControlState, State
from imavctl.platform.link import receive_datagrams

NAVDATA_HZ = 15.0
"""Demo navdata rate (Hz): the drone sends about 15 Hz in demo mode."""
LOW_BATTERY_PCT = 20.0
"""Below this battery charge (%) VBAT_LOW is set and the drone lands."""

_CONTROL_STATE = {
    FlightMode.LANDED: ControlState.LANDED,
    FlightMode.TAKING_OFF: ControlState.TAKING_OFF,
    FlightMode.HOVERING: ControlState.HOVERING,
    FlightMode.FLYING: ControlState.FLYING,
    FlightMode.LANDING: ControlState.LANDING,
    FlightMode.EMERGENCY: ControlState.DEFAULT,
}
_AIRBORNE = (FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING)


@dataclass
class EmulatorCounters:
    """What the emulator received and sent (for tests and ``imavctl emulate``'s status)."""

    at_datagrams: int = 0
    at_commands: int = 0
    at_rejected: int = 0
    """Lines the codec refused."""
    at_stale: int = 0
    """Commands ignored for an old sequence number."""


class ArdroneEmulator(EmulatedDrone):
    """One emulated AR.Drone 2.0 on real sockets (see the module docstring).

    Parameters
    ----------
    arena : Arena
        The arena the simulated drone flies in (and its camera sees).
    pad : int or str
        The arena pad the drone starts on: its index (0-based) or its name.
    host : str
        Address to listen on (e.g. "127.0.0.2": one loopback address per emulated drone).
    at_port, navdata_port, video_port : int
        Ports to listen on; 0 lets the OS choose (read the bound ones from the attributes of the
        same names).
    seed : int
        Seed of the simulator's noise (hover drift, sensors, pixel noise).
    video_fps : float
        Video frame rate (Hz); 0 disables the video server.
    failsafe_land_after_s : float
        Hovering after a link loss this long (s), the drone lands.
    """

    def __init__(
        self,
        arena: Arena,
        pad: int | str = 0,
        *,
        host: str = "127.0.0.1",
        at_port: int = proto.AT_PORT,
        navdata_port: int = proto.NAVDATA_PORT,
        video_port: int = proto.VIDEO_PORT,
        seed: int = 0,
        video_fps: float = 15.0,
        failsafe_land_after_s: float = LINK_LOSS_FAILSAFE.land_after_s,
    ):
        super().__init__(arena, pad, seed, None)
        self.video_fps = video_fps
        self.failsafe_land_after_s = failsafe_land_after_s
        self.counters = EmulatorCounters()
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
        # firmware state (under the lock)
        self._last_at_seq = 0
        self._last_at_s = -math.inf  # no command yet: the watchdog is not armed
        self._ref_takeoff = False
        self._ref_emergency = False
        self._demo = False
        self._ack = False
        self._watchdog = False
        self._com_lost = False
        self._com_lost_since_s = math.inf
        self._vbat_low = False
        self._client: tuple[str, int] | None = None
        self._nav_seq = 0

        self._at_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._nav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._video_listener: socket.socket | None = None
        try:
            self._at_sock.bind((host, at_port))
            self._nav_sock.bind((host, navdata_port))
            self._at_sock.settimeout(0.1)
            self._nav_sock.settimeout(0.1)
            if video_fps > 0:
                self._video_listener = socket.create_server((host, video_port))
                self._video_listener.settimeout(0.1)
        except OSError:
            self._close_sockets()
            raise
        self.at_port = self._at_sock.getsockname()[1]
        self.navdata_port = self._nav_sock.getsockname()[1]
        self.video_port = (
            self._video_listener.getsockname()[1] if self._video_listener is not None else 0
        )
        # each frame leaves the real drone's video lag behind its navdata [ref §8.5]
        self._video = PaveVideo(self.world.arena, video_fps, ARDRONE_VIDEO_LAG_S, self._rng)
        loops = [
            ("at", lambda: receive_datagrams(self._at_sock, self._stop, 65536, self._on_at)),
            (
                "navdata-rx",
                lambda: receive_datagrams(self._nav_sock, self._stop, 4096, self._on_wake),
            ),
            ("firmware", self._firmware_loop),
        ]
        if self._video_listener is not None:
            listener = self._video_listener
            loops += [
                ("accept", lambda: accept_clients(listener, self._stop, self._video.add_client)),
                ("video", lambda: self._video.loop(self._stop, self._capture)),
            ]
        self._start_loops("emu", loops)

    # ------------------------------------------------------------------ public
    def state_bits(self) -> int:
        """The state word the next navdata packet carries."""
        with self._lock:
            return self._state_word()

    def set_battery_pct(self, pct: float) -> None:
        """Fault hook: set the battery's charge (%)."""
        with self._lock:
            self.world.dynamics.battery_pct[0] = float(pct)

    # ------------------------------------------------------------------ internals
    def _close_sockets(self) -> None:
        for sock in (self._at_sock, self._nav_sock, self._video_listener):
            if sock is not None:
                sock.close()
        video = getattr(self, "_video", None)
        if video is not None:
            video.close()

    def _state_word(self) -> int:
        mode = self.world.flight_mode(0)
        bits = State(0)
        if mode in _AIRBORNE:
            bits |= State.FLYING
        if mode is FlightMode.EMERGENCY:
            bits |= State.EMERGENCY | State.CUTOUT
        if mode in (FlightMode.LANDED, FlightMode.EMERGENCY):
            bits |= State.MOTORS_DOWN
        bits |= State.NAVDATA_DEMO if self._demo else State.NAVDATA_BOOTSTRAP
        if self._ack:
            bits |= State.COMMAND_ACK
        if self._watchdog:
            bits |= State.COM_WATCHDOG
        if self._com_lost:
            bits |= State.COM_LOST
        if self._vbat_low:
            bits |= State.VBAT_LOW
        if self.video_fps > 0:
            bits |= State.VIDEO_ENABLED
        return int(bits)

    def _capture(self) -> tuple[Pose6, float] | None:
        """The camera's pose and yaw rate now; None while the link is down (no frame leaves)."""
        with self._lock:
            if not self._link_up:
                return None
            return self.world.truth_pose(0), self.world.truth_yaw_rate(0)

    def _on_at(self, data: bytes, _sender: tuple[str, int]) -> None:
        parsed = proto.parse_at_datagram(data)
        now = time.monotonic()
        with self._lock:
            if not self._link_up:
                return
            self.counters.at_datagrams += 1
            self.counters.at_rejected += len(parsed.rejected)
            for command in parsed.commands:
                if command.seq == 1:
                    self._last_at_seq = 0  # seq 1 resets the counter
                if command.seq <= self._last_at_seq:
                    self.counters.at_stale += 1
                    continue
                self._last_at_seq = command.seq
                self.counters.at_commands += 1
                try:
                    self._apply(command)
                except proto.ProtocolError:
                    self.counters.at_rejected += 1
            if parsed.commands:
                self._last_at_s = now
                if self._com_lost:
                    self._com_lost = False
                    self._com_lost_since_s = math.inf

    def _apply(self, command: proto.AtCommand) -> None:
        """One AT command's effect (lock held)."""
        name, args = command.name, command.args
        mode = self.world.flight_mode(0)
        if name == "REF":
            if not args or not isinstance(args[0], int):
                raise proto.ProtocolError("REF takes one integer")
            takeoff = bool(args[0] & proto.REF_TAKEOFF_BIT)
            emergency = bool(args[0] & proto.REF_EMERGENCY_BIT)
            if emergency and not self._ref_emergency:
                if mode is FlightMode.EMERGENCY:
                    self.world.mode(0, ModeCommand.RESET)
                else:
                    self.world.mode(0, ModeCommand.EMERGENCY)
            elif takeoff and not self._ref_takeoff and mode is FlightMode.LANDED:
                if not self._vbat_low:
                    self.world.mode(0, ModeCommand.TAKE_OFF)
            elif not takeoff and mode in _AIRBORNE:
                self.world.mode(0, ModeCommand.LAND)
            self._ref_takeoff, self._ref_emergency = takeoff, emergency
        elif name == "PCMD":
            drone_command = proto.command_from_pcmd(args)
            if drone_command is None or self._watchdog:
                if mode is FlightMode.FLYING:
                    self.world.mode(0, ModeCommand.HOVER)
            elif mode in _AIRBORNE:
                self.world.command(0, drone_command)
                self.world.mode(0, ModeCommand.MOVE)
        elif name == "COMWDG":
            self._watchdog = False
        elif name == "CONFIG":
            if len(args) >= 2 and args[0] == "general:navdata_demo":
                self._demo = str(args[1]).upper() == "TRUE"
            self._ack = True
        elif name == "CTRL" and args and args[0] == 5:
            self._ack = False
        # FTRIM, CONFIG_IDS, CALIB, LED, ANIM, ...: accepted, no effect on the simulation

    def _on_wake(self, _data: bytes, source: tuple[str, int]) -> None:
        with self._lock:
            if self._link_up:
                self._client = source

    def _firmware_loop(self) -> None:
        dt = self.world.config.physics_dt_s
        # starved for long: skip time rather than jump
        ticks = PhysicsClock(dt, time.monotonic(), round(0.25 / dt), skip=True)
        next_nav_s = ticks.start_s
        while not self._stop.is_set():
            now = time.monotonic()
            due = ticks.due(now)
            packet: bytes | None = None
            client = None
            with self._lock:
                if due > 0:
                    self.world.step(dt, due)
                self._firmware_timers(now)
                if now >= next_nav_s:
                    next_nav_s += 1.0 / NAVDATA_HZ
                    if next_nav_s < now:
                        next_nav_s = now + 1.0 / NAVDATA_HZ
                    client = self._client if self._link_up else None
                    if client is not None:
                        packet = self._navdata_packet()
            if packet is not None and client is not None:
                with contextlib.suppress(OSError):
                    self._nav_sock.sendto(packet, client)
            self._stop.wait(max(0.0, min(dt, next_nav_s - time.monotonic())))

    def _firmware_timers(self, now: float) -> None:
        """Watchdog, link loss and battery (lock held)."""
        mode = self.world.flight_mode(0)
        silent_s = now - self._last_at_s
        if silent_s > proto.WATCHDOG_S and math.isfinite(silent_s) and not self._watchdog:
            self._watchdog = True
            if mode is FlightMode.FLYING:
                self.world.mode(0, ModeCommand.HOVER)
        if silent_s > proto.COM_LOST_S and math.isfinite(silent_s) and not self._com_lost:
            self._com_lost = True
            self._com_lost_since_s = now
            self._client = None  # the drone stops talking until the client asks again
            if mode is FlightMode.FLYING:
                self.world.mode(0, ModeCommand.HOVER)
        failsafe_due = now - self._com_lost_since_s > self.failsafe_land_after_s
        if self._com_lost and failsafe_due and self.world.flight_mode(0) in _AIRBORNE:
            self.world.mode(0, ModeCommand.LAND)
        if self.world.battery_pct(0) < LOW_BATTERY_PCT:
            self._vbat_low = True
            if self.world.flight_mode(0) in _AIRBORNE:
                self.world.mode(0, ModeCommand.LAND)

    def _navdata_packet(self) -> bytes:
        """The next navdata datagram (lock held)."""
        self._nav_seq += 1
        demo = None
        if self._demo:
            world = self.world
            sample = world.navdata(0, world.time_s)
            demo = proto.demo_from_navdata(
                sample, _CONTROL_STATE[sample.mode], vz_up_mps=world.truth_velocity(0)[2]
            )
        return proto.encode_navdata(proto.NavdataPacket(self._state_word(), self._nav_seq, 0, demo))
