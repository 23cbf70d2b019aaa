"""What the real drivers share: the counters the runtime reads, the newest-item hand-off (reader
threads ``put``, the agent's step ``take``s: it never waits on a socket), the link's age, threads
(the emulators' too), the flight mode of drivers that keep it themselves, and a datagram reader
(the emulators' too)."""

from __future__ import annotations

import math
import queue
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Self, TypeVar

from imavctl.messages import AIRBORNE_MODES, CameraFrame, FlightMode, ModeCommand, Navdata

T = TypeVar("T")


@dataclass
class DriverCounters:
    """What a driver saw since it opened (pre-flight check, report); each driver adds its own."""

    navdata_packets: int = 0
    navdata_malformed: int = 0
    decode_errors: int = 0
    """Camera frames that could not be decoded."""


class Latest(Generic[T]):
    """The newest item of a stream, each handed out once (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: T | None = None
        self._new = False

    def put(self, value: T) -> None:
        with self._lock:
            self._value, self._new = value, True

    def take(self) -> T | None:
        """The newest item if it was not handed out yet, else None."""
        with self._lock:
            if not self._new:
                return None
            self._new = False
            return self._value

    def peek(self) -> T | None:
        """The newest item, whether or not ``take`` already handed it out (None before one)."""
        with self._lock:
            return self._value


class Threads:
    """A lock, a stop flag and daemon threads named ``thread_prefix-name``, joined by ``close``
    (a context manager): the base of the drivers and the emulators."""

    def __init__(self, thread_prefix: str) -> None:
        self._thread_prefix = thread_prefix
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def _start(self, target: Callable[[], None], name: str) -> None:
        thread = threading.Thread(target=target, name=f"{self._thread_prefix}-{name}", daemon=True)
        self._threads.append(thread)
        thread.start()

    def _join_threads(self, timeout_s: float) -> None:
        self._stop.set()
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout_s)

    def close(self) -> None:
        self._join_threads(2.0)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LinkedDriver(Threads):
    """Base of the real drivers: navdata and frames handed out once; ``link_ok()`` is False once
    the last thing heard (``_last_rx_s`` on ``link_clock``, s) is older than ``link_timeout_s``."""

    def __init__(
        self, thread_prefix: str, link_timeout_s: float, link_clock: Callable[[], float]
    ) -> None:
        super().__init__(thread_prefix)
        self.link_timeout_s = link_timeout_s
        self._link_clock = link_clock
        self._navdata: Latest[Navdata] = Latest()
        self._frame: Latest[CameraFrame] = Latest()
        self._last_rx_s = -math.inf

    def navdata(self) -> Navdata | None:
        return self._navdata.take()

    def frame(self) -> CameraFrame | None:
        return self._frame.take()

    def latest_navdata(self) -> Navdata | None:
        """The newest navdata, whether or not ``navdata()`` already returned it."""
        return self._navdata.peek()

    def link_ok(self) -> bool:
        with self._lock:
            return self._link_clock() - self._last_rx_s <= self.link_timeout_s


class ModeKeepingDriver(LinkedDriver):
    """A driver whose vehicle does not report our flight modes (Tello, MAVLink): the mode follows
    the commands sent and their replies; take-off and landing run in a mode thread of their own
    (``_modes``, None ends it)."""

    def __init__(
        self, thread_prefix: str, link_timeout_s: float, link_clock: Callable[[], float]
    ) -> None:
        super().__init__(thread_prefix, link_timeout_s, link_clock)
        self._mode = FlightMode.LANDED
        self._move = False
        self._modes: queue.Queue[ModeCommand | None] = queue.Queue()

    @property
    def flight_mode(self) -> FlightMode:
        """The mode the driver believes the vehicle is in (from its commands and telemetry)."""
        with self._lock:
            return self._mode

    def _change_mode_locked(self, command: ModeCommand, can_reset: bool = True) -> bool:
        """The mode a command (not EMERGENCY) leads to (lock held); True when the mode thread
        must carry it out (take-off, land). RESET leaves EMERGENCY only when ``can_reset``."""
        mode = self._mode
        if command is ModeCommand.MOVE:
            self._move = True
            if mode is FlightMode.HOVERING:
                self._mode = FlightMode.FLYING
        elif command is ModeCommand.HOVER:
            self._move = False
            if mode is FlightMode.FLYING:
                self._mode = FlightMode.HOVERING
        elif command is ModeCommand.RESET:
            if mode is FlightMode.EMERGENCY and can_reset:
                self._mode = FlightMode.LANDED
        elif command is ModeCommand.TAKE_OFF:
            if mode is FlightMode.LANDED:
                self._mode = FlightMode.TAKING_OFF
                self._move = False
                return True
        elif command is ModeCommand.LAND and mode in AIRBORNE_MODES:
            self._mode = FlightMode.LANDING
            return True
        return False

    def _next_mode_command(self) -> ModeCommand | None:
        """The next take-off or land for the mode thread; None: the driver is closing."""
        command = self._modes.get()
        return None if self._stop.is_set() else command

    def _join_threads(self, timeout_s: float) -> None:
        self._stop.set()
        self._modes.put(None)
        super()._join_threads(timeout_s)


def receive_datagrams(
    sock: socket.socket,
    stop: threading.Event,
    size: int,
    handle: Callable[[bytes, tuple[str, int]], None],
) -> None:
    """Hand each datagram on ``sock`` (a timeout set) with its sender to ``handle`` until ``stop``
    is set or the socket is closed (a reader thread of a driver or an emulator)."""
    while not stop.is_set():
        try:
            data, sender = sock.recvfrom(size)
        except TimeoutError:
            continue
        except OSError:
            return
        handle(data, sender)
