"""The table of the other agents, kept from their shared poses: who is online, who went silent,
which of them the planner must still avoid, and which spots they occupy.

A neighbour silent for longer than ``neighbour_timeout_s`` is offline (paper: 5 s). Unlike the
original, which forgot it at once, its last pose stays an obstacle until the drone is known to be
on the ground: an agent that stopped talking leaves its drone to the platform's link-loss
failsafe (hover, land after a while, descend), so the pose is kept for
``failsafe.on_ground_after_s(last altitude)`` after it was last heard, or for
``neighbour_timeout_s + offline_grace_s`` if the mission asks for longer. A neighbour that said
it landed (``in_system`` false) is no obstacle; its spot stays occupied for landing choices.
The supervisor (agent/supervisor.py) keeps this table: ``NeighbourTable`` is its base class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from imavctl.messages import Neighbour, PoseShare
from imavctl.platform.ardrone import LinkLossFailsafe
from imavctl.platform.driver import AGENT_LOST_S, UNSAFE_HOLD_S

_MAX_NEIGHBOUR_SPEED_MPS = 2.0  # a neighbour's speed from its poses, capped (estimate jumps)
_RING_POINTS = 8  # where a silent neighbour may have landed: a ring this many points round
_RING_MIN_M = 0.25  # below this reach its last pose alone stands for it


class NeighbourRules(Protocol):
    """The figures the table applies (``SupervisorConfig`` has them; s)."""

    @property
    def neighbour_timeout_s(self) -> float: ...
    @property
    def offline_grace_s(self) -> float: ...
    @property
    def failsafe(self) -> LinkLossFailsafe | None: ...
    @property
    def failsafe_margin_s(self) -> float: ...


@dataclass(slots=True)
class _NeighbourRecord:
    drone_id: int
    x: float
    y: float
    z: float
    last_heard_s: float
    in_system: bool
    received: int = 0
    offline_since_s: float | None = None
    waiting: bool = False
    goal_x: float = 0.0
    goal_y: float = 0.0
    stamp_s: float = math.nan  # its last pose's own stamp
    speed_mps: float = 0.0  # horizontal, from its last two poses
    uncertainty_m: float = 0.0  # how far its last pose may be off (its own figure)
    heading: bool = False  # not waiting, it flies to (goal_x, goal_y)


@dataclass
class OfflineDetection:
    drone_id: int
    last_heard_s: float
    detected_s: float

    @property
    def delay_s(self) -> float:
        return self.detected_s - self.last_heard_s


class NeighbourTable:
    """The other agents' last shared poses, as this agent (``drone_id``) heard them.

    Attributes
    ----------
    offline_detections : list of OfflineDetection
        Each neighbour that went silent: when it was last heard and when it was marked offline.
    neighbour_poses_received : int
        The valid poses of other drones received.
    """

    def __init__(self, drone_id: int, config: NeighbourRules):
        self.drone_id = drone_id
        self.config = config
        self._neighbours: dict[int, _NeighbourRecord] = {}
        self.offline_detections: list[OfflineDetection] = []
        self.neighbour_poses_received = 0

    def receive(self, now_s: float, messages: list[PoseShare]) -> None:
        # every other agent's pose on every cycle: the names are local (a message's fields read
        # once, the count added once)
        me, table, isfinite, heard = self.drone_id, self._neighbours, math.isfinite, 0
        hypot, max_speed, inf = math.hypot, _MAX_NEIGHBOUR_SPEED_MPS, math.inf
        for msg in messages:
            drone_id = msg.drone_id
            if drone_id == me:
                continue
            x, y, z, stamp_s = msg.x, msg.y, msg.z, msg.stamp_s
            # a finite sum has finite terms; only a message failing it is looked at term by term
            if not isfinite(x + y + z + stamp_s) and not (
                isfinite(x) and isfinite(y) and isfinite(z) and isfinite(stamp_s)
            ):
                continue
            record = table.get(drone_id)
            if record is None:
                record = _NeighbourRecord(drone_id, x, y, z, now_s, msg.in_system)
                table[drone_id] = record
            dt_s = stamp_s - record.stamp_s
            if dt_s > 0.01:  # not the first pose, nor a repeat: its speed since the last one
                speed = hypot(x - record.x, y - record.y) / dt_s
                record.speed_mps = max_speed if speed > max_speed else speed  # min(), NaN kept
            record.stamp_s = stamp_s
            record.x, record.y, record.z = x, y, z
            record.last_heard_s = now_s
            record.in_system = msg.in_system
            goal_x, goal_y = msg.goal_x, msg.goal_y
            record.waiting = msg.waiting and isfinite(goal_x) and isfinite(goal_y)
            record.goal_x, record.goal_y = goal_x, goal_y
            # no goal is shared as its own position (exactly: the same floats)
            record.heading = (
                not record.waiting and isfinite(goal_x + goal_y) and (goal_x, goal_y) != (x, y)
            )
            # a non-finite or negative figure is no figure: the pose is taken as it is shared
            uncertainty_m = msg.uncertainty_m
            record.uncertainty_m = uncertainty_m if 0.0 < uncertainty_m < inf else 0.0
            record.received += 1
            record.offline_since_s = None
            heard += 1
        self.neighbour_poses_received += heard

    def keep_as_obstacle_s(self, altitude_m: float) -> float:
        """How long (s) after its last pose a silent neighbour last seen at ``altitude_m`` (m)
        may still be airborne: the failsafe's hover, landing delay and descent (plus a margin),
        or the mission's timeout + grace when that is longer; forever when the failsafe is not known
        to land the drone."""
        cfg = self.config
        if cfg.failsafe is None:  # not known to land: it may be airborne as long as it is silent
            return math.inf
        failsafe_s = cfg.failsafe.on_ground_after_s(altitude_m) + cfg.failsafe_margin_s
        return max(cfg.neighbour_timeout_s + cfg.offline_grace_s, failsafe_s)

    def neighbours(self, now_s: float) -> list[Neighbour]:
        """Neighbours the planner must avoid: flying and online, or offline but possibly still
        airborne (``keep_as_obstacle_s``)."""
        out = []
        timeout_s = self.config.neighbour_timeout_s
        for record in list(self._neighbours.values()):
            silent_s = now_s - record.last_heard_s
            online = silent_s <= timeout_s
            if not online and record.offline_since_s is None:
                record.offline_since_s = now_s
                self.offline_detections.append(
                    OfflineDetection(record.drone_id, record.last_heard_s, now_s)
                )
            if not record.in_system:
                continue
            if not online and silent_s > self.keep_as_obstacle_s(record.z):
                continue
            out.append(
                Neighbour(
                    record.drone_id,
                    record.x,
                    record.y,
                    record.z,
                    record.last_heard_s,
                    online,
                    record.waiting and online,
                    record.goal_x,
                    record.goal_y,
                    record.uncertainty_m,
                    record.heading and online,
                )
            )
        return out

    def occupied_xy(self, now_s: float) -> list[tuple[float, float]]:
        """Where other agents are, flying or landed: a landed drone still occupies its spot, and
        a silent one stays where it was last heard, so none is ever dropped. A drone silent for
        longer than ``AGENT_LOST_S`` may be one whose driver went on with its last command (up
        to ``UNSAFE_HOLD_S`` more) before landing it: a ring of points as far out as its last
        speed carries it meanwhile stands for where it may be down."""
        out = []
        for r in self._neighbours.values():
            out.append((r.x, r.y))
            silent_s = now_s - r.last_heard_s
            if silent_s <= AGENT_LOST_S:
                continue
            reach_m = r.speed_mps * min(silent_s, AGENT_LOST_S + UNSAFE_HOLD_S)
            if reach_m < _RING_MIN_M:
                continue
            for k in range(_RING_POINTS):
                angle = 2.0 * math.pi * k / _RING_POINTS
                out.append((r.x + reach_m * math.cos(angle), r.y + reach_m * math.sin(angle)))
        return out

    def neighbour_table(self, now_s: float) -> list[dict]:
        """All known agents with link state, for the status view."""
        return [
            {
                "id": r.drone_id,
                "online": now_s - r.last_heard_s <= self.config.neighbour_timeout_s,
                "age_s": round(now_s - r.last_heard_s, 2),
                "in_system": r.in_system,
            }
            for r in sorted(self._neighbours.values(), key=lambda r: r.drone_id)
        ]
