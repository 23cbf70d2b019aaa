"""Giving way, one drone's side of the deconfliction rules (:mod:`imavctl.planning.deconfliction`).

The trajectory planner (:mod:`imavctl.agent.trajectory_planner`) asks :meth:`GiveWay.goal_for`
each cycle which goal to plan for: the mission's, or a yield spot while this drone gives way
(rules 3-8). This class keeps the state the rules need between cycles: the yield being held,
since when this drone and each neighbour has been waiting, the drones given way to by rule 7,
and caches of the other drones' drone-free paths and of the yield spots with a marker in view.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from imavctl import messages
from imavctl.arena.model import Arena
from imavctl.planning import PlannerConfig
from imavctl.planning.costs import DroneDisc, StaticCosts
from imavctl.planning.deconfliction import (
    HOLD_ROOM_M,
    INVERSION_BOUND_S,
    ROOM_AT_M,
    WAIT_BOUND_S,
    YIELD_HOLD_S,
    covers,
    room_spot,
    yield_spot,
)
from imavctl.planning.roadmap import Roadmap
from imavctl.planning.search import plan_path
from imavctl.planning.visibility import MarkerVisibility, best_view_yaw
from imavctl.platform.camera import CameraModel

XY = tuple[float, float]
YIELD_AT_SPOT_M = 0.3  # a yielding drone this near its spot holds it (not flying there)
SPOT_RETRY_S = 1.0  # rule 7 searches again this long (s) after a search found no yield spot


@dataclass(slots=True)
class YieldState:
    """Giving way: fly to ``spot`` (m) and hold it, clear of the goal and path (m) of drone
    ``to_drone``, since ``since_s``."""

    spot: XY
    to_drone: int
    goal: XY
    path: np.ndarray
    since_s: float
    cleared: set[int] = field(default_factory=set)  # drones the spot was re-chosen for
    room: bool = False  # rule 9: a waiting drone making room for its own wait (to_drone: itself)
    planned: bool = False  # rule 9: the planner has planned a path to the spot since


class GiveWay:
    """One drone's giving way: which goal to plan for under rules 3-8.

    Parameters
    ----------
    arena
        The arena (its pads and landing spots are reserved; its markers for the view test).
    roadmap
        The roadmap the drone plans on.
    config
        The planner's parameters.
    drone_id
        This drone's id (its priority: the lower id first).
    keepout_m
        The plain keep-out (m) of a neighbour (its figure when it is not reported this cycle).
    static_costs
        ``static_costs()``: the drone's static costs now (its map changes as it maps).
    """

    def __init__(
        self,
        arena: Arena,
        roadmap: Roadmap,
        config: PlannerConfig,
        drone_id: int,
        keepout_m: float,
        static_costs: Callable[[], StaticCosts],
    ):
        self.arena = arena
        self.roadmap = roadmap
        self.config = config
        self.drone_id = drone_id
        self.keepout_m = keepout_m
        self._static_costs = static_costs
        self.state: YieldState | None = None  # the yield being held
        self.yields = 0  # times this drone gave way to a waiting drone
        # where a drone may appear unreported: the other drones' pads and the landing spots
        self._reserved: list[XY] = [
            (p.x, p.y) for k, p in enumerate(arena.pads) if k != drone_id - 1
        ] + [
            (float(x), float(y))
            for x, y in (arena.landing_zone.spots if arena.landing_zone else [])
        ]
        self._status = "idle"  # the planner's last status
        self._keepouts: dict[int, float] = {}  # each neighbour's keep-out this cycle (m)
        self._mission_goal: messages.Point3 | None = None
        self._waiting_since_s: float | None = None  # start of the current wait (s)
        self._seen_waiting_s: dict[int, float] = {}  # since when each neighbour waits (s)
        self._moved_for: set[int] = set()  # drones given way to by rule 7 in their current wait
        self._spot_tried_s: dict[int, float] = {}  # rule 7's last failed spot search, by drone (s)
        self._room_tried_s = -math.inf  # rule 9's last failed search (s)
        self._free_paths: dict[tuple, np.ndarray] = {}  # other drones' drone-free paths (cache)
        # by drone: the report last asked about, the map, and the key and path it had
        self._free_path_of: dict[int, tuple[messages.Neighbour, object, tuple, np.ndarray]] = {}
        self._visibility: MarkerVisibility | None = None  # made when a yield first asks
        self._known_markers = np.zeros(0, dtype=bool)
        self._in_view: dict[tuple, bool] = {}  # yield spot candidates with a marker in view

    def holding(self, xy: XY) -> bool:
        """True when a yield is held and the drone at ``xy`` (m) is at its spot."""
        return self.state is not None and math.dist(xy, self.state.spot) < YIELD_AT_SPOT_M

    @property
    def making_room(self) -> bool:
        """True while rule 9 takes this waiting drone to a spot with room to wait at."""
        return self.state is not None and self.state.room

    def free_path(self, q: messages.Neighbour) -> np.ndarray:
        """(n, 2) the path ``q`` would fly to the goal it waits for with no drone about (the same
        planner on the same map: every agent computes it alike); the straight segment if none."""
        # asked again for the same report (a cycle asks for each neighbour's path several
        # times): the entry found then, while the cache still holds it
        static = self._static_costs()
        last = self._free_path_of.get(q.drone_id)
        if last and last[0] is q and last[1] is static and self._free_paths.get(last[2]) is last[3]:
            return last[3]
        # the costs object itself (compared by identity), not its id: an id is reused once freed
        key = (round(q.x, 1), round(q.y, 1), round(q.goal_x, 1), round(q.goal_y, 1), static)
        if key in self._free_paths:
            path = self._free_paths[key]
            self._free_path_of[q.drone_id] = (q, static, key, path)
            return path
        if len(self._free_paths) > 64:
            self._free_paths.clear()
        result = plan_path(
            self.roadmap,
            static,
            (q.x, q.y),
            (q.goal_x, q.goal_y),
            [],
            weight=self.config.potential_weight,
            sharpness_per_m=self.config.potential_sharpness_per_m,
            k_connect=self.config.k_connect,
            simplify=self.config.simplify,
        )
        points = list(result.points) if result.ok else [(q.x, q.y), (q.goal_x, q.goal_y)]
        path = np.array(points, dtype=np.float64).reshape(-1, 2)
        self._free_paths[key] = path
        self._free_path_of[q.drone_id] = (q, static, key, path)
        return path

    def goal_for(
        self,
        now_s: float,
        xy: XY,
        goal: messages.Point3 | None,
        neighbours: list[messages.Neighbour],
        status: str,
        keepouts: dict[int, float],
    ) -> messages.Point3 | None:
        """The goal to plan for this cycle: the mission's ``goal``, or a yield spot while giving
        way (rules 3-8 of :mod:`imavctl.planning.deconfliction`).

        Parameters
        ----------
        now_s
            Time (s).
        xy
            The drone's position (m).
        goal
            The mission's goal (x, y, z in m), or None (idle: any yield ends).
        neighbours
            The other drones as reported, with their shared intents.
        status
            The planner's last status ("waiting" and "no_path" are a wait).
        keepouts
            Each neighbour's keep-out this cycle (m), by drone id.

        Returns
        -------
        (x, y, z) or None
            The goal (m) to plan for; z is the mission goal's.
        """
        self._status, self._keepouts, self._mission_goal = status, keepouts, goal
        if goal is None:
            self.state = None
            return None
        self._note_waits(now_s, neighbours)
        if self.state is not None:
            return self._keep_yielding(now_s, xy, goal, neighbours)
        if self._status not in ("waiting", "no_path"):
            self._waiting_since_s = None
            return self._give_way_moving(now_s, xy, goal, neighbours)
        if self._waiting_since_s is None:
            self._waiting_since_s = now_s
        waited_s = now_s - self._waiting_since_s
        r = self.config.neighbour_radius_m
        near = [
            q
            for q in sorted(neighbours, key=lambda n: n.drone_id)
            if q.waiting and math.hypot(q.x - xy[0], q.y - xy[1]) < r
        ]
        # rules 3 and 4: give way to a waiting drone of higher priority; rule 5: back off for a
        # waiting drone of lower priority that has found no spot of its own
        for q in near:
            # rules 4 and 5 count the longer of the two waits: ours, or q's as we have seen it
            longer_s = max(waited_s, now_s - self._seen_waiting_s.get(q.drone_id, now_s))
            if q.drone_id < self.drone_id:
                if longer_s <= WAIT_BOUND_S and not self.covers(xy, q):
                    continue
            elif longer_s <= INVERSION_BOUND_S or not self.covers(xy, q):
                continue
            path = self.free_path(q)
            spot = self.find_spot(xy, (q.goal_x, q.goal_y), path, neighbours, q.drone_id)
            if spot is None:
                continue
            self.state = YieldState(spot, q.drone_id, (q.goal_x, q.goal_y), path, now_s)
            self._waiting_since_s = None
            self.yields += 1
            return (spot[0], spot[1], float(goal[2]))
        return self._make_room(now_s, xy, goal, neighbours)

    def _make_room(
        self,
        now_s: float,
        xy: XY,
        goal: messages.Point3,
        neighbours: list[messages.Neighbour],
    ) -> messages.Point3:
        """Rule 9: a drone that must wait where it has less than ``HOLD_ROOM_M - ROOM_AT_M`` of
        room beyond the inflation clearance (in a window's opening, beside a wall) first flies to
        the nearest reachable spot with ``HOLD_ROOM_M`` of room, and waits there: a hover
        drifts. A search that finds none is tried again every ``SPOT_RETRY_S``."""
        static = self._static_costs()
        clearance_m = static.obstacles.point_clearance(xy[0], xy[1])
        if (
            clearance_m >= self.roadmap.inflation_m + HOLD_ROOM_M - ROOM_AT_M
            or now_s - self._room_tried_s < SPOT_RETRY_S
        ):
            return goal
        spot = room_spot(
            self.roadmap,
            static,
            xy,
            [DroneDisc(n.drone_id, n.x, n.y, self._keepout(n.drone_id)) for n in neighbours],
            self.keepout_m,
            self._reserved,
            weight=self.config.potential_weight,
            sharpness_per_m=self.config.potential_sharpness_per_m,
            k_connect=self.config.k_connect,
            avoid_paths=[self.free_path(n) for n in neighbours if n.waiting],
        )
        if spot is None or math.dist(spot, xy) < ROOM_AT_M:
            self._room_tried_s = now_s
            return goal
        # still a wait (its intent shared, its wait counted on): only the place changes
        self.state = YieldState(spot, self.drone_id, spot, np.array([spot]), now_s, room=True)
        return (spot[0], spot[1], float(goal[2]))

    def _note_waits(self, now_s: float, neighbours: list[messages.Neighbour]) -> None:
        """Since when each neighbour has been waiting without a break (as its shared intents
        say); a neighbour that stops waiting is forgotten, and may be given way to again."""
        waiting = {q.drone_id for q in neighbours if q.waiting}
        for d in list(self._seen_waiting_s):
            if d not in waiting:
                del self._seen_waiting_s[d]
                self._moved_for.discard(d)
                self._spot_tried_s.pop(d, None)
        for d in waiting:
            self._seen_waiting_s.setdefault(d, now_s)

    def _give_way_moving(
        self,
        now_s: float,
        xy: XY,
        goal: messages.Point3,
        neighbours: list[messages.Neighbour],
    ) -> messages.Point3:
        """Rule 7: a drone that is not waiting (it flies its mission, or holds at its goal) and
        covers a nearby drone of higher priority that has waited longer than ``WAIT_BOUND_S``
        gives way to a yield spot, once per such wait: a drone that keeps moving (laps in a
        dead-end bay) would otherwise make the other wait out its whole task. A search that finds
        no spot is tried again every ``SPOT_RETRY_S`` while the wait lasts: the drones that left
        no spot free move on (the warehouse's bay, 5 drones: holders at the bay's exits)."""
        r = self.config.neighbour_radius_m
        for q in sorted(neighbours, key=lambda n: n.drone_id):
            if (
                not q.waiting
                or q.drone_id >= self.drone_id
                or q.drone_id in self._moved_for
                or now_s - self._seen_waiting_s.get(q.drone_id, now_s) <= WAIT_BOUND_S
                or now_s - self._spot_tried_s.get(q.drone_id, -math.inf) < SPOT_RETRY_S
                or math.hypot(q.x - xy[0], q.y - xy[1]) >= r
                or not self.covers(xy, q)
            ):
                continue
            path = self.free_path(q)
            spot = self.find_spot(xy, (q.goal_x, q.goal_y), path, neighbours, q.drone_id)
            if spot is None:
                self._spot_tried_s[q.drone_id] = now_s
                continue
            self._moved_for.add(q.drone_id)
            self.state = YieldState(spot, q.drone_id, (q.goal_x, q.goal_y), path, now_s)
            self.yields += 1
            return (spot[0], spot[1], float(goal[2]))
        return goal

    def _keep_yielding(
        self, now_s: float, xy: XY, goal: messages.Point3, neighbours: list[messages.Neighbour]
    ) -> messages.Point3:
        """Hold the yield spot until the drone yielded to reached its goal (or the hold time); a
        spot that cannot be reached any more is replaced by the next one, or the yield ends."""
        y = self.state
        assert y is not None
        if y.room:  # rule 9: until there (or blocked on the way: wait where it is, search again)
            blocked = y.planned and self._status in ("waiting", "no_path")
            y.planned = y.planned or self._status not in ("waiting", "no_path")
            there = math.dist(xy, y.spot) < ROOM_AT_M
            if blocked or there or now_s - y.since_s > YIELD_HOLD_S:
                self.state = None
                if blocked:
                    self._room_tried_s = now_s
                return goal
            return (y.spot[0], y.spot[1], float(goal[2]))
        q = next((n for n in neighbours if n.drone_id == y.to_drone), None)
        arrived = q is None or math.hypot(q.x - y.goal[0], q.y - y.goal[1]) < 0.6
        if arrived or now_s - y.since_s > YIELD_HOLD_S:
            self.state = None
            return goal
        if self._status in ("waiting", "no_path") and math.dist(xy, y.spot) > YIELD_AT_SPOT_M:
            spot = self.find_spot(xy, y.goal, y.path, neighbours, y.to_drone)
            if spot is None:
                self.state = None
                return goal
            y.spot = spot
        else:
            self._clear_waiting(xy, y, neighbours)
        return (y.spot[0], y.spot[1], float(goal[2]))

    def _clear_waiting(self, xy: XY, y: YieldState, neighbours: list[messages.Neighbour]) -> None:
        """Rules 6 and 8 while holding: a yielding drone that comes to cover another waiting
        drone (its goal or path; of any priority) re-chooses its spot, clear of that drone's goal
        (higher priority) and path too when it can, once per drone and yield."""
        r = self.config.neighbour_radius_m
        for q in sorted(neighbours, key=lambda n: n.drone_id):
            if (
                not q.waiting
                or q.drone_id == y.to_drone
                or q.drone_id in y.cleared
                or math.hypot(q.x - xy[0], q.y - xy[1]) >= r
                or not self.covers(xy, q)
            ):
                continue
            y.cleared.add(q.drone_id)
            spot = self.find_spot(xy, y.goal, y.path, neighbours, y.to_drone)
            if spot is not None:
                y.spot = spot
            return

    def covers(self, xy: XY, q: messages.Neighbour) -> bool:
        """True when ``xy`` lies in the keep-out of the goal ``q`` waits for or of its path there."""
        return covers(xy, (q.goal_x, q.goal_y), self.free_path(q), self._keepout(q.drone_id))

    def _keepout(self, drone_id: int) -> float:
        """This cycle's keep-out (m) of neighbour ``drone_id`` (the plain one if not reported)."""
        return self._keepouts.get(drone_id, self.keepout_m)

    def find_spot(
        self,
        xy: XY,
        clear_goal: XY,
        clear_path: np.ndarray,
        neighbours: list[messages.Neighbour],
        to_drone: int,
    ) -> XY | None:
        drones = [DroneDisc(n.drone_id, n.x, n.y, self._keepout(n.drone_id)) for n in neighbours]
        to = next((q for q in drones if q.drone_id == to_drone), None)
        # a spot for one drone should not block another waiting drone that goes before us
        avoid = [
            (n.goal_x, n.goal_y)
            for n in neighbours
            if n.waiting and n.drone_id != to_drone and n.drone_id < self.drone_id
        ]
        return yield_spot(
            self.roadmap,
            self._static_costs(),
            xy,
            clear_goal,
            clear_path,
            drones,
            self.keepout_m if to is None else to.keepout_m,
            self._reserved,
            weight=self.config.potential_weight,
            sharpness_per_m=self.config.potential_sharpness_per_m,
            k_connect=self.config.k_connect,
            avoid_goals=avoid,
            in_view=self._marker_in_view,
            avoid_paths=[
                self.free_path(n) for n in neighbours if n.waiting and n.drone_id != to_drone
            ],
        )

    def _marker_in_view(self, xy: XY) -> bool:
        """True when a known marker is in view from ``xy`` (m) at the mission goal's altitude
        from some heading (the yaw commander's choice while holding; memoized per point)."""
        z = float(self._mission_goal[2]) if self._mission_goal is not None else 1.0
        key = (round(xy[0], 2), round(xy[1], 2), round(z, 1))
        seen = self._in_view.get(key)
        if seen is None:
            if self._visibility is None:
                self._visibility = MarkerVisibility(self.arena, CameraModel())
                self._known_markers = np.array([m.known for m in self.arena.markers], dtype=bool)
            seen = bool(
                self._known_markers.any()
                and best_view_yaw(self._visibility, xy[0], xy[1], z, self._known_markers, 0.0)[1]
            )
            self._in_view[key] = seen
        return seen
