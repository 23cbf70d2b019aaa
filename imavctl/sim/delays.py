"""Transport delays on the virtual clock: a fixed-size ring buffer of items due at given times.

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
        self._due = [math.inf] * capacity
        self._items: list[T | None] = [None] * capacity
        self._head = 0  # oldest
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def __bool__(self) -> bool:
        return self._size > 0

    @property
    def capacity(self) -> int:
        return len(self._due)

    def push(self, due_s: float, item: T) -> None:
        """Queue ``item``, due at ``due_s`` (s; not before the last pushed one's)."""
        cap = len(self._due)
        if self._size >= cap:
            raise OverflowError(f"delay line full ({cap} items)")
        if self._size and due_s < self._due[(self._head + self._size - 1) % cap]:
            raise ValueError("due times must not decrease in sending order")
        k = (self._head + self._size) % cap
        self._due[k], self._items[k] = due_s, item
        self._size += 1

    def next_due_s(self) -> float:
        """When the oldest item is due (inf when empty)."""
        return self._due[self._head] if self._size else math.inf

    def pop_due(self, now_s: float) -> Iterator[T]:
        """The items due at ``now_s`` (s, with 1 ns of slack for the clock's rounding), oldest
        first, removed as they are yielded."""
        cap = len(self._due)
        while self._size and self._due[self._head] <= now_s + 1e-9:
            k = self._head
            item = self._items[k]
            self._items[k] = None
            self._due[k] = math.inf
            self._head = (k + 1) % cap
            self._size -= 1
            yield item  # type: ignore[misc]
