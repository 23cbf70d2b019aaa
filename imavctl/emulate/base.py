"""What the emulators share: one simulated drone on an arena pad, its threads, and the clock that
steps its physics in real time."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable

from imavctl.arena.model import Arena, Pad
from imavctl.errors import ConfigError
from imavctl.messages import FlightMode
from imavctl.platform.link import Threads
from imavctl.sim.config import SimConfig
from imavctl.sim.world import World

JOIN_S = 3.0
PHYSICS_HZ = 200.0
"""The Tello and MAVLink emulators step their physics at this rate (Hz)."""


def start_pad(arena: Arena, pad: Pad | int | str) -> Pad:
    """The pad a drone starts on: a Pad, the index of one of ``arena.pads`` or its name."""
    if isinstance(pad, Pad):
        return pad
    if isinstance(pad, int):
        return arena.pad_for(pad)
    named = [p for p in arena.pads if p.name == pad]
    if not named:
        known = ", ".join(p.name for p in arena.pads)
        raise ConfigError(f"pad {pad!r} is not in arena {arena.name!r} (pads: {known})")
    return named[0]


class PhysicsClock:
    """The physics ticks (``dt_s``, from ``start_s`` on a monotonic clock, s) due at each look; at
    most ``max_ticks`` at once (a stalled host): beyond, ``skip`` drops the time (one tick),
    otherwise the rest are stepped at the next looks."""

    def __init__(self, dt_s: float, start_s: float, max_ticks: int, *, skip: bool = False):
        self.dt_s = dt_s
        self.start_s = start_s
        self.max_ticks = max_ticks
        self.skip = skip
        self.ticks_done = 0

    def due(self, now_s: float) -> int:
        """How many ticks to step now (counted as done)."""
        due = int((now_s - self.start_s) / self.dt_s) - self.ticks_done
        if due > self.max_ticks:
            if self.skip:
                self.ticks_done += due - 1
            due = 1 if self.skip else self.max_ticks
        due = max(due, 0)
        self.ticks_done += due
        return due


class EmulatedDrone(Threads):
    """Base of the emulators: the simulated drone (``world``, drone 0, on its start pad in
    ``arena``, noise ``seed``, simulator ``config``), guarded by the lock, and the link's fault
    hook."""

    def __init__(self, arena: Arena, pad: Pad | int | str, seed: int, config: SimConfig | None):
        super().__init__("emu")
        self.arena = arena.model_copy(update={"pads": [start_pad(arena, pad)]})
        self.world = World(self.arena, 1, seed, config)
        # one tick now (landed: nothing moves) compiles the physics kernel before the sockets
        # open, so the first commands are not kept waiting behind a JIT compile
        self.world.step(self.world.config.physics_dt_s)
        self._link_up = True

    def set_link(self, up: bool) -> None:
        """Fault hook: a radio link lost both ways (False): what arrives is dropped unread and
        nothing leaves (navdata or telemetry, video); the firmware sees a silent ground station
        and its failsafe acts. True restores the link."""
        with self._lock:
            self._link_up = up

    def _start_loops(self, prefix: str, loops: list[tuple[str, Callable[[], None]]]) -> None:
        """Start a daemon thread per (name, loop), named ``<prefix>-<name>``."""
        self._thread_prefix = prefix
        for name, loop in loops:
            self._start(loop, name)

    @property
    def flight_mode(self) -> FlightMode:
        """The simulated drone's flight mode."""
        with self._lock:
            return self.world.flight_mode(0)

    def truth_pose(self) -> tuple[float, float, float, float, float, float]:
        """The simulated drone's true pose (x, y, z, yaw, pitch, roll), world frame (m, rad)."""
        with self._lock:
            return self.world.truth_pose(0)

    def truth_velocity(self) -> tuple[float, float, float]:
        """The simulated drone's true velocity (vx, vy, vz), world frame (m/s)."""
        with self._lock:
            return self.world.truth_velocity(0)

    def close(self) -> None:
        """Stop the threads (joined with timeouts) and close the sockets."""
        self._join_threads(JOIN_S)
        self._close_sockets()

    def _close_sockets(self) -> None:
        raise NotImplementedError


def accept_clients(
    server: socket.socket, stop: threading.Event, handle: Callable[[socket.socket], None]
) -> None:
    """Hand each connection to ``server`` (a timeout set) to ``handle`` until ``stop`` is set or
    the server socket is closed."""
    while not stop.is_set():
        try:
            client, _ = server.accept()
        except TimeoutError:
            continue
        except OSError:
            return
        handle(client)
