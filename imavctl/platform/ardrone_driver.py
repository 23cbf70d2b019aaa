"""The AR.Drone 2.0 driver: the Driver protocol over the drone's own WiFi protocol.

Three links, each served by its own daemon thread, so the agent's step never waits on a socket
(``navdata()`` and ``frame()`` return the latest item or None):

- **AT commands**, UDP ``at_port`` (5556): a sender thread sends one datagram every
  ``COMMAND_PERIOD_S`` (30 Hz, the SDK's recommended 30 ms): the queued one-shot commands
  (FTRIM, CONFIG_IDS + CONFIG, CTRL), then REF (take-off bit held while flying, the emergency
  bit held until the drone's emergency state flips, as node-ar-drone does) and PCMD (progressive
  flag with the agent's command while the mode is MOVE, flag 0 = the drone's own hover
  otherwise), preceded by COMWDG while the navdata shows the communication-watchdog bit or when
  the sender itself was more than the watchdog's 50 ms late. Sequence numbers
  strictly increase (one ``AtEncoder``).
- **Navdata**, UDP ``navdata_port`` (5554): the wake-up datagram ``01 00 00 00`` starts the
  stream (sent again whenever navdata stops for ``LINK_TIMEOUT_S``); while the drone is in
  bootstrap mode the sender asks for demo mode (``general:navdata_demo`` TRUE), waits for the
  command-ack bit and clears it with ``CTRL 5,0``. Packets are decoded and checksum-verified by
  :mod:`imavctl.platform.ardrone_protocol`; a malformed packet is counted and dropped, and so is
  one whose sequence number is not above the last (unless the stream was silent for
  ``LINK_TIMEOUT_S``: the drone restarts its numbering after a link loss).
- **Video**, TCP ``video_port`` (5555): PaVE frames are split by ``PaveParser`` and decoded by
  PyAV's H.264 decoder into grayscale ``CameraFrame``s (cropped to the PaVE display size);
  frames before the first IDR frame are skipped (they cannot be decoded). The connection is
  retried every second while the driver is open.

Ports are parameters: a real drone is at 192.168.1.1 with the standard ports; the emulator
(``imavctl.emulate.ardrone``) listens on a loopback address such as 127.0.0.2 with the standard
ports, or on any address with ports the OS chose (the tests). Protocol facts and their sources:
docs/reference.md, the AR Drone 2.0 section (network and AT commands, navdata, video).
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import av
import numpy as np

from imavctl.messages import CameraFrame, DroneCommand, FlightMode, ModeCommand
from imavctl.platform import ardrone_protocol as proto
from imavctl.platform.ardrone_pave import FrameType, PaveHeader, PaveParser
from imavctl.platform.ardrone_protocol import AtEncoder, State
from imavctl.platform.driver import ControlLevel
from imavctl.platform.link import DriverCounters, LinkedDriver

COMMAND_PERIOD_S = 1.0 / 30.0
"""One AT datagram this often (s): 30 Hz, the SDK recommends a command every 30 ms."""
LINK_TIMEOUT_S = 0.5
"""``link_ok()`` is False once the newest navdata is older than this (s); navdata silent this
long, the wake-up datagram is sent again."""
_RECV_TIMEOUT_S = 0.1  # how often the reader threads look at the stop flag
_CONFIG_RETRY_S = 0.5  # resend CONFIG / CTRL 5 this often until the ack bit answers


@dataclass
class ArdroneCounters(DriverCounters):
    """The AR Drone's counters (``navdata_malformed``: bad magic, size or checksum)."""

    navdata_stale: int = 0
    """Packets dropped because their sequence number was not above the last one."""
    frames_decoded: int = 0
    commands_sent: int = 0
    """AT commands sent (lines, not datagrams)."""
    wake_ups_sent: int = 0


class ArdroneDriver(LinkedDriver):
    """One AR.Drone 2.0 over its WiFi protocol (platform "ardrone2", attitude-level commands).

    Parameters
    ----------
    address : str
        The drone's IP address (192.168.1.1 for a real drone, a loopback address for the
        emulator).
    at_port, navdata_port, video_port : int
        The drone's AT (UDP), navdata (UDP) and video (TCP) ports.
    video : bool
        Connect to the video port and decode frames.
    clock : callable
        Time source (s) stamping navdata and frames; the monotonic clock by default (the runtime
        may pass its mission clock).
    """

    platform = "ardrone2"
    control_level = ControlLevel.ATTITUDE

    def __init__(
        self,
        address: str,
        *,
        at_port: int = proto.AT_PORT,
        navdata_port: int = proto.NAVDATA_PORT,
        video_port: int = proto.VIDEO_PORT,
        video: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ):
        address = socket.gethostbyname(address)  # navdata is matched on the sender's IP
        super().__init__("ardrone", LINK_TIMEOUT_S, time.monotonic)
        self.at_addr = (address, at_port)
        self.navdata_addr = (address, navdata_port)
        self.video_addr = (address, video_port)
        self.clock = clock
        self.counters = ArdroneCounters()
        self._encoder = AtEncoder()
        self._pending: list[str] = []  # one-shot AT lines for the next datagram
        self._mode = ModeCommand.HOVER
        self._command: DroneCommand | None = None
        self._ref_takeoff = False
        self._emergency_hold_until_s = -1.0  # hold REF bit 8 until the emergency bit flips
        self._emergency_target: bool | None = None
        self._sending = True
        self._state = 0  # of the newest navdata
        self._last_seq = -1
        self._last_wake_s = -float("inf")
        self._last_config_s = -float("inf")
        self._last_send_s = -float("inf")
        self._video_sock: socket.socket | None = None

        self._at_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._nav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._at_sock.bind(("", 0))  # an ephemeral port each
            self._nav_sock.bind(("", 0))
            self._nav_sock.settimeout(_RECV_TIMEOUT_S)
        except OSError:
            self._at_sock.close()
            self._nav_sock.close()
            raise
        with self._lock:
            self._pending.append(self._encoder.ref(takeoff=False))
        self._start(self._send_loop, "at")
        self._start(self._navdata_loop, "navdata")
        if video:
            self._start(self._video_loop, "video")

    # ------------------------------------------------------------------ Driver
    def send_command(self, command: DroneCommand) -> None:
        with self._lock:
            self._command = command

    def send_mode(self, command: ModeCommand) -> None:
        now = time.monotonic()
        with self._lock:
            enc = self._encoder
            if command is ModeCommand.TAKE_OFF:
                navdata = self._navdata.peek()
                if navdata is None or navdata.mode is FlightMode.LANDED:
                    self._pending.append(enc.line("FTRIM"))
                # a REF land first: the take-off bit's rising edge is what takes off
                self._pending.append(enc.ref(takeoff=False))
                self._ref_takeoff = True
                self._mode = ModeCommand.HOVER
            elif command is ModeCommand.LAND:
                self._ref_takeoff = False
                self._mode = ModeCommand.HOVER
            elif command in (ModeCommand.HOVER, ModeCommand.MOVE):
                self._mode = command
            elif command is ModeCommand.EMERGENCY:
                self._ref_takeoff = False
                self._emergency_target = True
                self._emergency_hold_until_s = now + 1.0
            elif command is ModeCommand.RESET and self._state & State.EMERGENCY:
                self._emergency_target = False
                self._emergency_hold_until_s = now + 1.0

    def close(self) -> None:
        """Stop the threads (joined with a timeout) and close the sockets."""
        self._stop.set()
        with self._lock:
            video = self._video_sock
        if video is not None:
            with contextlib.suppress(OSError):
                video.shutdown(socket.SHUT_RDWR)
        self._join_threads(2.0)
        for sock in (self._at_sock, self._nav_sock, video):
            if sock is not None:
                sock.close()

    # ------------------------------------------------------------------ extras
    @property
    def state(self) -> int:
        """The state word of the newest navdata packet (``ardrone_protocol.State`` bits)."""
        with self._lock:
            return self._state

    def demo_mode(self) -> bool:
        """True once the drone streams demo navdata (the bootstrap is over)."""
        with self._lock:
            return bool(self._state & State.NAVDATA_DEMO) and self._navdata.peek() is not None

    @property
    def navdata_local_address(self) -> tuple[str, int]:
        """The local (address, port) the drone streams navdata to."""
        host, port = self._nav_sock.getsockname()[:2]
        return str(host), int(port)

    def set_sending(self, on: bool) -> None:
        """Fault hook: stop (False) or resume (True) every datagram to the drone (AT commands and
        navdata wake-ups), as a WiFi link loss in the uplink would."""
        with self._lock:
            self._sending = on

    # ------------------------------------------------------------------ threads
    def _datagram(self, now: float) -> tuple[bytes, int, bool]:
        """The next AT datagram (lines), how many commands it holds, and whether to wake navdata.
        Called with the lock held."""
        enc = self._encoder
        lines = self._pending
        self._pending = []
        state = self._state
        # COMWDG first, so that this datagram's PCMD counts: when the navdata shows the watchdog
        # bit, or when this thread itself was late (the drone's watchdog fires after 50 ms)
        late = now - self._last_send_s > proto.WATCHDOG_S
        fresh = now - self._last_rx_s <= self.link_timeout_s
        if (state & State.COM_WATCHDOG or late) and fresh:
            lines.insert(0, enc.line("COMWDG"))
        demo_ok = self._navdata.peek() is not None and bool(state & State.NAVDATA_DEMO)
        ack = bool(state & State.COMMAND_ACK)
        if ((fresh and not demo_ok) or (demo_ok and ack)) and (
            now - self._last_config_s >= _CONFIG_RETRY_S
        ):
            # bootstrap: ask for demo navdata; the ack bit answers, CTRL 5 clears it
            if ack:
                lines.append(enc.line("CTRL", 5, 0))
            else:
                lines.append(enc.line("CONFIG_IDS", "00000000", "00000000", "00000000"))
                lines.append(enc.line("CONFIG", "general:navdata_demo", "TRUE"))
            self._last_config_s = now
        emergency_bit = False
        if self._emergency_target is not None:
            done = bool(state & State.EMERGENCY) == self._emergency_target
            if done or now > self._emergency_hold_until_s:
                self._emergency_target = None
            else:
                emergency_bit = True
        lines.append(enc.ref(takeoff=self._ref_takeoff, emergency=emergency_bit))
        command = self._command if self._mode is ModeCommand.MOVE else None
        lines.append(enc.pcmd(command))
        wake = now - self._last_rx_s > LINK_TIMEOUT_S and now - self._last_wake_s >= LINK_TIMEOUT_S
        if wake:
            self._last_wake_s = now
        data = "".join(lines).encode("ascii")
        return data, len(lines), wake

    def _send_loop(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                sending = self._sending
                data, n, wake = self._datagram(now)
            if sending:
                try:
                    if wake:
                        self._nav_sock.sendto(proto.WAKE_UP, self.navdata_addr)
                        self.counters.wake_ups_sent += 1
                    if len(data) <= proto.AT_MAX_DATAGRAM:
                        self._at_sock.sendto(data, self.at_addr)
                        self.counters.commands_sent += n
                        with self._lock:
                            self._last_send_s = now
                except OSError:
                    pass  # no route yet (drone booting, WiFi down): the next tick retries
            next_s += COMMAND_PERIOD_S
            if next_s < now - COMMAND_PERIOD_S:  # fell behind: do not burst to catch up
                next_s = now + COMMAND_PERIOD_S
            self._stop.wait(max(0.0, next_s - time.monotonic()))

    def _navdata_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, source = self._nav_sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(_RECV_TIMEOUT_S)  # e.g. ICMP port unreachable before the drone is up
                continue
            if source[0] != self.navdata_addr[0]:
                continue  # not from our drone
            self._accept_navdata(data)

    def _accept_navdata(self, data: bytes) -> None:
        try:
            packet = proto.decode_navdata(data)
        except proto.ProtocolError:
            self.counters.navdata_malformed += 1
            return
        now = time.monotonic()
        stamp = self.clock()
        with self._lock:
            silent = now - self._last_rx_s > self.link_timeout_s
            if packet.seq <= self._last_seq and not silent:
                self.counters.navdata_stale += 1
                return
            self._last_seq = packet.seq
            self._last_rx_s = now
            self._state = packet.state
            navdata = proto.to_navdata(packet, stamp)
            if navdata is not None:
                self._navdata.put(navdata)
            self.counters.navdata_packets += 1

    def _video_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock = socket.create_connection(self.video_addr, timeout=1.0)
            except OSError:
                self._stop.wait(1.0)
                continue
            with self._lock:
                if self._stop.is_set():
                    sock.close()
                    return
                self._video_sock = sock
            try:
                self._read_video(sock)
            finally:
                with self._lock:
                    self._video_sock = None
                sock.close()
            self._stop.wait(1.0)

    def _read_video(self, sock: socket.socket) -> None:
        sock.settimeout(_RECV_TIMEOUT_S * 5)
        parser = PaveParser()
        codec = av.CodecContext.create("h264", "r")
        seen_idr = False
        while not self._stop.is_set():
            try:
                chunk = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            for header, payload in parser.feed(chunk):
                seen_idr = seen_idr or header.frame_type == FrameType.IDR
                if seen_idr:  # what comes before the first IDR frame cannot be decoded
                    self._decode(codec, header, payload)

    def _decode(self, codec: av.CodecContext, header: PaveHeader, payload: bytes) -> None:
        try:
            frames = [f for p in codec.parse(payload) for f in codec.decode(p)]  # type: ignore[attr-defined]
        except (av.FFmpegError, ValueError):
            self.counters.decode_errors += 1
            return
        for frame in frames:
            image = np.ascontiguousarray(
                frame.to_ndarray(format="gray")[: header.display_height, : header.display_width]
            )
            self._frame.put(CameraFrame(self.clock(), image))
            self.counters.frames_decoded += 1
