"""Transport delays on the virtual clock: a bounded FIFO of items due at given times.

A ``DelayLine`` holds what was sent and has not arrived yet (commands on the uplink), in the
order it was sent, each with the time it is due. The World pops the due items at the exact tick
(``World.step`` stops its batch of ticks there), so a command sent at t acts from the tick that
starts at t + d. Deterministic: nothing here reads a wall clock. The other paths need no queue:
what a drone measures is read back from the World's ring buffer of past ticks
(``World.navdata(i, now_s, delay_s)``, ``World.past_pose``), and pose sharing uses the
in-process network's latency (comms/bus.py).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class DelayLine(Generic[T]):
    """Items in sending order with their due times (s); capacity fixed at creation.

    Due times must not decrease in sending order (one delay per line), so the oldest item is
    always the next due. Pushing into a full line raises OverflowError: the capacity is sized
    from the delay and the rate of sending, so that is a bug, not a condition to ride out.
    """

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._queue: deque[tuple[float, T]] = deque()  # (due_s, item), oldest first

    def __len__(self) -> int:
        return len(self._queue)

    def __bool__(self) -> bool:
        return bool(self._queue)

    def push(self, due_s: float, item: T) -> None:
        """Queue ``item``, due at ``due_s`` (s; not before the last pushed one's)."""
        queue = self._queue
        if len(queue) >= self.capacity:
            raise OverflowError(f"delay line full ({self.capacity} items)")
        if queue and due_s < queue[-1][0]:
            raise ValueError("due times must not decrease in sending order")
        queue.append((due_s, item))

    def next_due_s(self) -> float:
        """When the oldest item is due (inf when empty)."""
        return self._queue[0][0] if self._queue else math.inf

    def pop_due(self, now_s: float) -> Iterator[T]:
        """The items due at ``now_s`` (s, with 1 ns of slack for the clock's rounding), oldest
        first, removed as they are yielded."""
        queue = self._queue
        while queue and queue[0][0] <= now_s + 1e-9:
            yield queue.popleft()[1]
