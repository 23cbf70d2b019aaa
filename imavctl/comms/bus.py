"""Pose sharing between agents: the Bus protocol and the in-process bus of lockstep runs.

Agents share only their poses (as in the paper). The in-process bus delivers with injectable
latency, jitter and loss, seeded, on the virtual clock; the Zenoh bus (zenoh_bus.py) carries the
same messages between processes.
"""

from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from imavctl.messages import PoseShare

_LOG_TRIM = 4096  # entries read by every receiver before the log drops them


class Bus(Protocol):
    def publish(self, message: PoseShare) -> None:
        """Send this agent's pose to every other agent."""

    def receive(self, now_s: float) -> list[PoseShare]:
        """Pose messages from other agents delivered by ``now_s`` (each returned once)."""


@dataclass
class LinkQuality:
    """Injected faults on pose messages: loss probability, latency and jitter (seconds)."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0


class InProcessNetwork:
    """The shared medium of a lockstep run: one queue per receiving agent."""

    def __init__(
        self, drone_ids: list[int], rng: np.random.Generator, quality: LinkQuality | None = None
    ):
        # per receiver: a heap of (deliver_at_s, order, message); tuples compare in C
        self._queues: dict[int, list[tuple[float, int, PoseShare]]] = {i: [] for i in drone_ids}
        # a message that reaches every receiver at one time (no loss, no jitter) is kept once,
        # in this log (delivery times non-decreasing) instead of in every queue; each receiver
        # reads it from its cursor on (the log's first entries are dropped once all have read them)
        self._log: list[tuple[float, int, PoseShare]] = []
        self._cursor: dict[int, int] = dict.fromkeys(drone_ids, 0)
        self._trim_at = _LOG_TRIM  # a cursor this far on: look for entries all have read
        self._rng = rng
        self._order = 0
        self.default_quality = quality or LinkQuality()
        self.sender_quality: dict[int, LinkQuality] = {}
        self.silenced: set[int] = set()  # fault: agent goes silent (its messages vanish)
        self.sent = 0
        self.dropped = 0
        self.now_s = 0.0

    def endpoint(self, drone_id: int) -> InProcessBus:
        return InProcessBus(self, drone_id)

    def _send(self, message: PoseShare) -> None:
        self.sent += 1
        sender = message.drone_id
        if sender in self.silenced:
            self.dropped += 1
            return
        quality = self.sender_quality.get(sender, self.default_quality)
        if not (quality.loss > 0.0 or quality.jitter_s > 0.0):  # no draws: one delivery time
            deliver_at_s, order, log = self.now_s + quality.latency_s, self._order, self._log
            # the orders the queues would have given it (one per receiver): the same sequence
            self._order += len(self._queues) - (sender in self._queues)
            if not log or log[-1][0] <= deliver_at_s:
                log.append((deliver_at_s, order + 1, message))
                return
            for receiver, queue in self._queues.items():
                if receiver != sender:
                    order += 1
                    heapq.heappush(queue, (deliver_at_s, order, message))
            return
        for receiver, queue in self._queues.items():
            if receiver == sender:
                continue
            if quality.loss > 0.0 and self._rng.random() < quality.loss:
                self.dropped += 1
                continue
            delay = quality.latency_s
            if quality.jitter_s > 0.0:
                delay += abs(self._rng.normal(0.0, quality.jitter_s))
            self._order += 1
            heapq.heappush(queue, (self.now_s + delay, self._order, message))

    def _receive(self, drone_id: int, now_s: float) -> list[PoseShare]:
        log, start = self._log, self._cursor[drone_id]
        logged: list[tuple[float, int, PoseShare]] = []
        if start < len(log) and log[start][0] <= now_s:
            end = bisect.bisect_right(log, (now_s, math.inf), lo=start)
            logged = [entry for entry in log[start:end] if entry[2].drone_id != drone_id]
            self._cursor[drone_id] = end
            if end > self._trim_at:
                self._trim_log()
        queue = self._queues[drone_id]
        if not queue or queue[0][0] > now_s:
            return [entry[2] for entry in logged]
        # the due messages in (delivery time, order) as popping them one by one gives them; a
        # sorted list is still a heap for the rest
        queue.sort()
        due = bisect.bisect_right(queue, (now_s, math.inf))
        entries = queue[:due]
        del queue[:due]
        if logged:
            entries = sorted(entries + logged)  # the orders differ: no message is compared
        return [entry[2] for entry in entries]

    def _trim_log(self) -> None:
        """Drop the log's entries every receiver has read (a receiver that reads none, not
        launched or silenced, keeps them all, as its queue would)."""
        read = min(self._cursor.values())
        if read > _LOG_TRIM:
            del self._log[:read]
            for receiver in self._cursor:
                self._cursor[receiver] -= read
        self._trim_at = max(self._cursor.values()) + _LOG_TRIM


class InProcessBus:
    def __init__(self, network: InProcessNetwork, drone_id: int):
        self._network = network
        self.drone_id = drone_id

    def publish(self, message: PoseShare) -> None:
        self._network._send(message)

    def receive(self, now_s: float) -> list[PoseShare]:
        return self._network._receive(self.drone_id, now_s)
