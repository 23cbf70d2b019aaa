"""The mission clock of ``imavctl run``, followed from the World's heartbeats.

The World publishes its mission time (``world/clock``, 5 Hz); an agent process (and the launcher)
keeps ``offset = max(world_time - monotonic)`` over the heartbeats of the last 2 s (network delay
only makes the difference smaller; the window follows a world that had to drop lag), so
``now = monotonic + offset`` works across machines.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

from imavctl.comms.codec import WorldClock
from imavctl.comms.zenoh_bus import RejectedMessage

# clock offset = max over this window: drops delay, follows a world that lagged
OFFSET_WINDOW_S = 2.0
# the world's time never runs ahead of the wall clock, so the offset (world - monotonic) can grow
# only by what the first heartbeat's delay hid; more than this is a forged or corrupt clock
CLOCK_JUMP_S = 3.0


class WorldClockFollower:
    """Mission time from the world's heartbeats (thread-safe; fed by the Zenoh thread).

    A heartbeat whose offset is more than ``CLOCK_JUMP_S`` above the first one's is rejected
    (``clock_jump``): the world's time never runs faster than the wall clock, so a jump (``time_s``
    1000 at 40 s) is forged or corrupt and must not end the run. The bound is against the first
    offset, not the latest, so neither a slow first heartbeat locks the clock out nor can a
    forger walk it forward step by step."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.offset_s: float | None = None
        self.running = False
        self.stopping = False
        self.n_drones = 0
        self.last_heard_mono: float | None = None
        self.resumed_mono: float | None = None
        self._first_offset_s: float | None = None
        self._samples: deque[tuple[float, float]] = deque()

    def on_clock(self, _key: str, clock: WorldClock, mono: float | None = None) -> None:
        mono = time.monotonic() if mono is None else mono
        with self._lock:
            first = self._first_offset_s
            if clock.running and first is not None and clock.time_s - mono > first + CLOCK_JUMP_S:
                raise RejectedMessage(
                    "clock_jump",
                    f"world clock {clock.time_s:.2f} s, {clock.time_s - mono - first:.2f} s "
                    "ahead of the wall clock since the first heartbeat",
                )
            if clock.running and first is None:
                self._first_offset_s = clock.time_s - mono
            self.last_heard_mono = mono
            self.n_drones = clock.n_drones
            self.stopping = self.stopping or clock.stopping
            if clock.running:
                samples = self._samples
                samples.append((mono, clock.time_s - mono))
                while samples and samples[0][0] < mono - OFFSET_WINDOW_S:
                    samples.popleft()
                self.offset_s = max(sample for _, sample in samples)
                self.running = True

    def now(self, mono: float) -> float | None:
        with self._lock:
            return None if self.offset_s is None else mono + self.offset_s

    def silent_s(self, mono: float) -> float:
        """Seconds since the world was last heard, counted from the resumption of a frozen
        process (a SIGSTOPped agent has heard nothing while stopped: not the world's fault)."""
        with self._lock:
            if self.last_heard_mono is None:
                return math.inf
            since = self.last_heard_mono
            if self.resumed_mono is not None:
                since = max(since, self.resumed_mono)
            return mono - since

    def mark_resumed(self, mono: float) -> None:
        """This process was not running for a while: give the world's heartbeats time to arrive."""
        with self._lock:
            self.resumed_mono = mono
