"""TelloDriver: one Ryze/DJI Tello (EDU) behind the Driver protocol, through djitellopy.

djitellopy (the maintained Tello SDK library) sends the text commands and matches their replies
(``command``, ``takeoff``, ``land``, ``emergency``, ``port``, ``streamon``, ``rc``) and parses the
state string (``Tello.parse_state``). Two things it does not do are configured around it, not
rewritten:

- It binds its reply socket to local UDP 8889 and its state socket to 8890 once per process, for
  every drone. On one host that stops two processes (one agent per drone) from each flying a
  Tello, and stops an emulated Tello from owning 8889 on a loopback address. So before the first
  ``Tello`` is made we give djitellopy its reply socket ourselves, on an ephemeral port (the
  firmware replies to the sender's address and port), start its own reply thread on it, and mark
  its sockets as set up; its state socket is then never opened.
- Each driver receives its drone's state on its own socket (``state_port``; 8890 by default, 0 =
  let the OS pick) and video on another (``video_port``; 11111 by default, 0 = OS pick). When
  either is not the SDK default the driver sends ``port <state> <video>`` (SDK 3.0, Tello EDU) so
  several drones on one host do not share ports. The state thread parses with djitellopy's parser
  and also fills djitellopy's per-drone state, so its getters keep working; it stamps each
  datagram (``link_ok``), which djitellopy does not.

Commands: ``rc a b c d`` from a sender thread every ``RC_PERIOD_S`` (20 Hz; the firmware lands
after 15 s without any command, and rc is its only continuous command), only while the drone is
airborne. DroneCommand [-1, 1] -> rc -100..100: a = roll (right > 0), b = pitch (forward > 0),
c = climb (up > 0), d = yaw (clockwise > 0, so d = -100 yaw_rate_cmd: ours is counter-clockwise).
Take-off and landing block for their reply (up to djitellopy's 20 s / 7 s timeouts, 3 tries), so
they run in a worker thread; ``emergency`` is sent at once. The Tello's state string has no flight
mode: the driver keeps the mode from the commands it sent and their replies, and sees an
autonomous landing (15 s silence, low battery) as ``h`` at 0 cm for half a second.

State -> Navdata (docs/frames.md, the Tello section): FLU, ZYX, yaw counter-clockwise. The SDK
gives pitch/roll/yaw in degrees, vgx/vgy/vgz in dm/s, tof in cm; their signs are taken as
front-right-down (pitch > 0 nose up, yaw > 0 clockwise, vgy > 0 to the right), which the SDK
text does not state: unverified on a real drone. Protocol facts: [ref §6.1], [ref §6.2], [ref §6.3], [ref §6.6].
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import astuple, dataclass
from typing import Any

import av
import djitellopy.tello as djitellopy_tello
import numpy as np
from djitellopy import Tello, TelloException

from imavctl.errors import ImavError
from imavctl.messages import (
    AIRBORNE_MODES,
    CameraFrame,
    DroneCommand,
    FlightMode,
    ModeCommand,
    Navdata,
)
from imavctl.platform.driver import ControlLevel
from imavctl.platform.link import DriverCounters, ModeKeepingDriver, receive_datagrams
from imavctl.platform.tello import (
    SDK_STATE_PORT,
    SDK_VIDEO_PORT,
    TELLO_LINK_TIMEOUT_S,
    VIDEO_DATAGRAM_BYTES,
)

STATE_KEYS = ("pitch", "roll", "yaw", "vgx", "vgy", "vgz", "tof", "h", "bat")
"""State fields a datagram must carry to become a Navdata."""
TOF_GROUND_CM = 10
"""The ToF reading at and below which the drone is taken to be on the floor (estimate)."""

_MAX_VIDEO_BUFFER_BYTES = 4 * 1024 * 1024
RC_PERIOD_S = 1.0 / 20.0
"""The rc sender's period while airborne (s)."""

_LANDED_AFTER_S = 0.5  # h == 0 this long while airborne: the firmware landed on its own
_JOIN_S = 2.0
_RECV_POLL_S = 0.2  # socket timeouts: how fast a reader thread notices close()
_REPLY_SOCKET_LOCK = threading.Lock()


class TelloLinkError(ImavError):
    """The Tello did not answer (no reply to ``command``, no state datagram, a refused command)."""


@dataclass
class TelloCounters(DriverCounters):
    """The Tello driver's counters (``navdata_packets``: state datagrams accepted;
    ``navdata_malformed``: dropped, not ASCII or missing a field of STATE_KEYS)."""

    navdata_foreign: int = 0
    """Datagrams on the state socket from another address (dropped)."""
    frames_decoded: int = 0
    rc_sent: int = 0
    commands_rejected: int = 0
    """Non-finite DroneCommands (sent as 0)."""
    mode_commands_failed: int = 0
    """take-off / land commands the drone refused or did not answer."""


def _use_own_reply_socket() -> None:
    """Give djitellopy its process-wide reply socket on an ephemeral port, once (see module doc)."""
    with _REPLY_SOCKET_LOCK:
        if djitellopy_tello.threads_initialized:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("", 0))
        djitellopy_tello.client_socket = sock
        threading.Thread(
            target=Tello.udp_response_receiver, name="djitellopy-replies", daemon=True
        ).start()
        djitellopy_tello.threads_initialized = True


def _rc_value(cmd: float) -> int:
    return round(100.0 * max(-1.0, min(1.0, cmd)))


def rc_from_command(command: DroneCommand) -> tuple[int, int, int, int]:
    """``rc a b c d`` (each -100..100) for a normalized DroneCommand (see the module docstring)."""
    return (
        _rc_value(command.roll_cmd),
        _rc_value(command.pitch_cmd),
        _rc_value(command.climb_rate_cmd),
        -_rc_value(command.yaw_rate_cmd),
    )


def navdata_from_state(state: dict[str, Any], time_s: float, mode: FlightMode) -> Navdata:
    """One parsed state datagram as imavctl's Navdata (FLU; units and signs in docs/frames.md).

    Raises KeyError when a field of STATE_KEYS is missing, ValueError when one is not a number.
    """
    tof_cm = float(state["tof"])
    return Navdata(
        time_s=time_s,
        mode=mode,
        roll_rad=math.radians(float(state["roll"])),
        pitch_rad=-math.radians(float(state["pitch"])),
        yaw_rad=-math.radians(float(state["yaw"])),
        altitude_m=0.0 if tof_cm <= TOF_GROUND_CM else tof_cm / 100.0,
        vx_body_mps=float(state["vgx"]) / 10.0,
        vy_body_mps=-float(state["vgy"]) / 10.0,
        battery_pct=float(state["bat"]),
    )


class TelloDriver(ModeKeepingDriver):
    """One Tello (EDU) at ``address`` (platform "tello", attitude-level commands).

    Connects on construction: binds its state and video sockets, enters SDK mode (``command``),
    sends ``port`` when the ports are not the SDK's, waits for the first state datagram, starts
    the video stream, then the rc sender.

    Parameters
    ----------
    address : str
        The drone's IPv4 address (192.168.10.1 in its own access point; in station mode the
        address its DHCP server gave it; an emulator's loopback address).
    state_port, video_port : int
        Local UDP ports for the state string and the H.264 stream (0: the OS picks one; anything
        but 8890/11111 needs a firmware with the SDK 3.0 ``port`` command).
    link_timeout_s : float
        ``link_ok()`` is False once the last state datagram is older than this (s; ten state
        periods by default, ``TELLO_LINK_TIMEOUT_S``).
    video : bool
        Start the video stream and its decoder.
    connect_timeout_s : float
        How long to wait for the first state datagram after ``command`` (s).
    clock : callable
        Time source of the Navdata/CameraFrame stamps and the link timeout (s).
    """

    platform = "tello"
    control_level = ControlLevel.ATTITUDE

    def __init__(
        self,
        address: str,
        *,
        state_port: int = SDK_STATE_PORT,
        video_port: int = SDK_VIDEO_PORT,
        link_timeout_s: float = TELLO_LINK_TIMEOUT_S,
        video: bool = True,
        connect_timeout_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not link_timeout_s > 0.0:
            raise ValueError("link_timeout_s must be > 0")
        super().__init__(f"tello-{address}", link_timeout_s, clock)
        self.address = address
        self.clock = clock
        self.counters = TelloCounters()
        self.rc_enabled = True
        """Fault hook / test hook: False stops the rc sender (the firmware's 15 s timer runs)."""
        self._command = DroneCommand()
        self._ground_since_s: float | None = None
        if Tello.LOGGER.level < logging.WARNING:
            # djitellopy logs every command (rc 20 times a second) at INFO
            Tello.LOGGER.setLevel(logging.WARNING)

        self._state_sock = self._bind(state_port)
        self._video_sock = self._bind(video_port) if video else None
        self.state_port = self._state_sock.getsockname()[1]
        # without video the firmware still needs a valid video port in ``port``
        self.video_port = (
            self._video_sock.getsockname()[1] if self._video_sock else video_port or SDK_VIDEO_PORT
        )
        _use_own_reply_socket()
        self.tello = Tello(host=address)
        self.tello.vs_udp_port = self.video_port
        try:
            self._start(self._state_loop, "state")
            self.tello.connect(wait_for_state=False)
            if self.state_port != SDK_STATE_PORT or self.video_port != SDK_VIDEO_PORT:
                self.tello.set_network_ports(self.state_port, self.video_port)
            deadline = time.monotonic() + connect_timeout_s
            while self.latest_navdata() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            if self.latest_navdata() is None:
                raise TelloLinkError(
                    f"Tello {address}: no state datagram on UDP {self.state_port} "
                    f"within {connect_timeout_s} s of entering SDK mode"
                )
            if self._video_sock is not None:
                self.tello.streamon()
                self._start(self._video_loop, "video")
        except TelloException as exc:
            self.close()
            raise TelloLinkError(f"Tello {address}: {exc}") from exc
        except BaseException:
            self.close()
            raise
        self._start(self._rc_loop, "rc")
        self._start(self._mode_loop, "modes")

    # ------------------------------------------------------------------ Driver
    def frame(self) -> CameraFrame | None:
        return self._frame.take() if self.link_ok() else None

    def send_command(self, command: DroneCommand) -> None:
        if not all(math.isfinite(v) for v in astuple(command)):
            self.counters.commands_rejected += 1
            command = DroneCommand()
        with self._lock:
            self._command = command

    def send_mode(self, command: ModeCommand) -> None:
        if command is ModeCommand.EMERGENCY:
            with self._lock:
                self._mode = FlightMode.EMERGENCY
            self.tello.emergency()
            return
        with self._lock:
            queued = self._change_mode_locked(command)
        if queued:
            self._modes.put(command)

    def close(self) -> None:
        """Stop the threads (each joined with a timeout) and close the sockets.

        A drone still airborne is sent ``land`` (not waited for). djitellopy's process-wide reply
        thread stays: it serves every driver of the process.
        """
        with self._lock:
            airborne = self._mode in AIRBORNE_MODES
        if airborne and not self._stop.is_set():
            with contextlib.suppress(OSError):
                self.tello.send_command_without_return("land")
        self._join_threads(_JOIN_S)
        for sock in (self._state_sock, self._video_sock):
            if sock is not None:
                sock.close()
        tello = getattr(self, "tello", None)
        if tello is not None:
            tello.is_flying = False  # djitellopy's __del__ would otherwise land, blocking
            tello.stream_on = False
            djitellopy_tello.drones.pop(self.address, None)

    # ------------------------------------------------------------------ threads
    @staticmethod
    def _bind(port: int) -> socket.socket:
        """A UDP socket on ``port`` of every local interface."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("", port))
        except OSError as exc:
            sock.close()
            raise TelloLinkError(
                f"cannot bind UDP *:{port}: {exc}",
                hint="another process holds the port: give each drone its own port (0 = any)",
            ) from exc
        sock.settimeout(_RECV_POLL_S)
        return sock

    def _state_loop(self) -> None:
        receive_datagrams(self._state_sock, self._stop, 4096, self._on_state)

    def _on_state(self, data: bytes, sender: tuple[str, int]) -> None:
        if sender[0] != self.address:
            self.counters.navdata_foreign += 1
            return
        try:
            state = Tello.parse_state(data.decode("ascii"))
            now = self.clock()
            with self._lock:
                self._infer_landing(state, now)
                self._navdata.put(navdata_from_state(state, now, self._mode))
                self._last_rx_s = now
        except (UnicodeDecodeError, KeyError, ValueError, TypeError):
            self.counters.navdata_malformed += 1
            return
        self.counters.navdata_packets += 1
        own = djitellopy_tello.drones.get(self.address)
        if own is not None:
            own["state"] = state

    def _infer_landing(self, state: dict[str, Any], now_s: float) -> None:
        """The firmware landed on its own (15 s silence, low battery): h at 0 for a while."""
        if self._mode not in (FlightMode.HOVERING, FlightMode.FLYING, FlightMode.LANDING):
            self._ground_since_s = None
            return
        if int(state["h"]) > 0:
            self._ground_since_s = None
        elif self._ground_since_s is None:
            self._ground_since_s = now_s
        elif now_s - self._ground_since_s >= _LANDED_AFTER_S:
            self._mode = FlightMode.LANDED
            self._ground_since_s = None

    def _rc_loop(self) -> None:
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            next_s += RC_PERIOD_S
            now = time.monotonic()
            if next_s < now:  # fell behind (a stalled host): do not burst
                next_s = now + RC_PERIOD_S
            with self._lock:
                flying = self._mode is FlightMode.FLYING and self._move
                airborne = self._mode in (FlightMode.HOVERING, FlightMode.FLYING)
                command = self._command
            if not (airborne and self.rc_enabled):
                continue
            a, b, c, d = rc_from_command(command) if flying else (0, 0, 0, 0)
            try:
                self.tello.send_rc_control(a, b, c, d)
            except OSError:
                continue
            self.counters.rc_sent += 1

    def _mode_loop(self) -> None:
        while (command := self._next_mode_command()) is not None:
            own = djitellopy_tello.drones.get(self.address)
            if own is not None:
                # nothing is outstanding here, so anything queued is a stale reply (the ``ok``
                # to ``emergency``, a late one after a timeout): djitellopy would take it for
                # this command's
                own["responses"].clear()
            try:
                if command is ModeCommand.TAKE_OFF:
                    self.tello.takeoff()
                else:
                    self.tello.land()
                ok = True
            except (TelloException, OSError):
                ok = False
                self.counters.mode_commands_failed += 1
            with self._lock:
                if command is ModeCommand.TAKE_OFF and self._mode is FlightMode.TAKING_OFF:
                    if ok:
                        self._mode = FlightMode.FLYING if self._move else FlightMode.HOVERING
                    else:
                        self._mode = FlightMode.LANDED
                elif command is ModeCommand.LAND and self._mode is FlightMode.LANDING and ok:
                    self._mode = FlightMode.LANDED

    def _video_loop(self) -> None:
        sock = self._video_sock
        assert sock is not None
        codec = av.CodecContext.create("h264", "r")
        buffer = bytearray()
        while not self._stop.is_set():
            try:
                data, (host, _port) = sock.recvfrom(VIDEO_DATAGRAM_BYTES + 64)
            except TimeoutError:
                continue
            except OSError:
                return
            if host != self.address:
                continue
            buffer += data
            if len(data) >= VIDEO_DATAGRAM_BYTES and len(buffer) < _MAX_VIDEO_BUFFER_BYTES:
                continue
            chunk, buffer = bytes(buffer), bytearray()
            try:
                for packet in codec.parse(chunk):
                    for decoded in codec.decode(packet):
                        image = np.ascontiguousarray(decoded.to_ndarray(format="gray"))
                        self._frame.put(CameraFrame(self.clock(), image))
                        self.counters.frames_decoded += 1
            except av.error.FFmpegError:
                self.counters.decode_errors += 1
