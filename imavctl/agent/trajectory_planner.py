"""Trajectory Planner module [ref §2.1, §4.2]: the replan rules around A*.

Rules (the paper's, with the original code's numbers):
- plan when the goal changes; replan only when the drone is off its path by more than
  ``off_path_tolerance_m`` (0.6 m), or an obstacle (another drone, or a newly mapped obstacle)
  enters the remaining path;
- other drones (as the Supervisor reports them) count only when nearer than ``neighbour_radius_m``; each is a disc of
  ``other_drone_radius_m`` + the inflation (keep-out 1.5 m on IMAV);
- the goal occupied by another drone (nearer to it than ``goal_occupied_m``) -> wait: empty
  trajectory, status "waiting" (the paper's rule);
- beyond the paper, a *contested* goal (inside another drone's keep-out but not occupied) has a
  right of way decided from the shared poses alone: the drone nearer to the goal goes first (ties:
  the lower id), the others wait (:func:`imavctl.planning.deconfliction.right_of_way`);
- no feasible path -> empty trajectory, status "no_path" (the controller hovers);
- a needed replan while a path is being flown first publishes an empty trajectory (status
  "replanning"), the new path on the next cycle (the original's convention);
- beyond the paper, a drone that drifts into the inflation buffer of a static obstacle, deeper
  than ``BUFFER_GUARD_M`` and than where its path began, replans from where it is ("buffer"):
  the path keeps the buffer, but a draft can push the drone across it well inside the 0.6 m
  off-path tolerance. The safety margin (0.24 m of the AR Drone's 0.5 m inflation) is what
  tracking and localization errors may use; a path that passes a wall's end 0.1 m outside the
  buffer, flown 0.4 m off it across a steady draft, touched the wall (the warehouse example, 3
  drones, seed 2, real profile: drone 3's way round the bay's east wall to a yield spot, under
  giving-way rules that made drones yield more than today's);
- starting inside another drone's keep-out is allowed: that keep-out shrinks to the current
  distance so the drone can move away but not closer (no deadlock);
- beyond the paper, waits end (deadlock-free, still decentralized): a waiting drone shares its
  intent (the goal it waits for) with its pose, and the drone ids are a total priority order; a
  waiting drone that blocks a waiting drone of higher priority gives way to a reachable yield
  spot, a drone that keeps moving gives way to one that has waited long, and bounded waits end
  the remaining gridlocks; every drone also shares the goal it flies to, and of two drones
  heading for goals close together the nearer goes first (rule 10). The rules and why every
  wait ends:
  :mod:`imavctl.planning.deconfliction`; this drone's side of them (the goal to plan for) is
  :class:`imavctl.planning.giving_way.GiveWay`. Without a conflict nothing changes (the paper's
  behaviour);
- beyond the paper, a drone that must wait where it has little room beyond the inflation
  clearance (a window's opening, beside a wall) first flies to a spot with room and waits there,
  still sharing its wait (rule 9; :attr:`TrajectoryPlanner.waiting` says so);
- every rule takes a neighbour's keep-out from one figure (:meth:`TrajectoryPlanner.
  neighbour_keepout_m`: grown when its last pose is stale), computed once per neighbour a cycle;
- ``holding`` tells the agent when the drone holds its place for others (waiting, at a yield
  spot): its yaw commander then turns the camera to the known markers.
The a-priori map is the arena's known poles and known windows; an Obstacles message, when given,
replaces it (it lists known + mapped poles and the wall pieces as currently known). Either way a
window whose opening, less the drone's vertical clearance at both edges (the figure the mission
validator checks window legs with), does not hold the goal's altitude is closed in the map: the
map is a plan view, and a path, a yield spot or a spot with room behind a window at the wrong
height would fly the drone into the wall below or above it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from imavctl import messages
from imavctl.agent.path_check import XY, path_check_kernel, remaining_path
from imavctl.arena.geometry import known_windows
from imavctl.arena.model import Arena
from imavctl.planning import PlannerConfig
from imavctl.planning.costs import (
    DroneDisc,
    Element,
    StaticCosts,
    drone_array,
    elements_from_arena,
    elements_from_obstacles,
    static_costs,
)
from imavctl.planning.deconfliction import contest_wait, pad_clear, right_of_way
from imavctl.planning.field import FieldParams, evaluate_segments
from imavctl.planning.giving_way import GiveWay
from imavctl.planning.roadmap import Roadmap, get_roadmap
from imavctl.planning.search import PlanResult, clamp_drones, plan_path

CLOSING_M = 0.1  # inside a higher-priority drone's keep-out, replan once it came this much nearer
# replan once the drone came this far into the inflation buffer of a static obstacle (and this much
# deeper than where its path began): what tracking error spends of the safety margin
BUFFER_GUARD_M = 0.05


class TrajectoryPlanner:
    """One drone's trajectory planner: the replan rules of this module around :func:`plan_path`.

    Parameters
    ----------
    arena
        The arena; its known poles and known windows are the a-priori map.
    config
        Planner parameters (potential field, links, replan tolerances, keep-outs).
    roadmap
        The arena's roadmap; by default the process-wide cached one.
    drone_id
        This drone's id (breaks right-of-way ties with other drones).
    """

    def __init__(
        self,
        arena: Arena,
        config: PlannerConfig | None = None,
        roadmap: Roadmap | None = None,
        drone_id: int = 0,
    ):
        self.arena = arena
        self.config = config or PlannerConfig()
        self.roadmap = roadmap or get_roadmap(arena, self.config.roadmap)
        self.inflation_m = self.roadmap.inflation_m
        self.keepout_m = self.config.keepout_m(self.inflation_m, arena.drone.neighbour_radius_m)
        self.drone_id = drone_id
        # "on the goal": the other drone's hull within our inflated goal region (IMAV: 1.0 m)
        self.goal_occupied_m = 2.0 * self.inflation_m
        self._apriori = elements_from_arena(
            arena, include_unknown_poles=False, open_windows=known_windows(arena)
        )
        self._elements: list[Element] = []
        self._element_keys: list[tuple] = []
        self._obstacles_message: messages.Obstacles | None = (
            None  # the last one (a resent object costs nothing)
        )
        self._obstacles_seen: tuple | None = None  # (poles, walls) of the last Obstacles message
        self._static: StaticCosts | None = None
        # windows the drone cannot pass at its goal's altitude are closed in its map
        self._vertical_clearance_m = arena.drone.vertical_clearance_m
        self._closed_windows: tuple[str, ...] = ()
        self._map_elements: list[Element] = []  # the a-priori map, or the detector's view
        self._set_elements(self._apriori)
        self._goal: messages.Point3 | None = None
        self._path: list[XY] = []
        self._path_array_of: list[XY] | None = None
        self._path_xy = np.zeros((0, 2))
        self._pending = False
        self._map_changed = False
        self._last_attempt: tuple | None = None
        self.last_status = "idle"
        self.last_plan: PlanResult | None = None
        self.last_trigger = ""
        self.plans = 0  # A* runs
        self.replans = 0  # replans triggered while flying a path (off path, drone, map)
        self.conflicts = 0  # replans and waits caused by another drone
        # giving way to other drones (rules 3-8 of planning.deconfliction)
        self.give_way = GiveWay(
            arena, self.roadmap, self.config, drone_id, self.keepout_m, self._static_costs
        )
        self._mission_goal: messages.Point3 | None = None
        self._inside_m: dict[int, float] = {}  # distance (m) to each nearby drone at the last plan
        self._start_clearance_m = math.inf  # static clearance (m) where the last path began
        self._keepouts: dict[int, float] = {}  # each neighbour's keep-out this cycle (m)
        # the nearby drones heading for a goal (rule 10): (id, x, y, goal x, goal y), m
        self._heading: list[tuple[int, float, float, float, float]] = []

    def reset(self) -> None:
        """Forget the goal and the path (e.g. the controller restarted): the next step plans anew.

        The map (obstacle view) and the counters are kept."""
        self._goal, self._path, self._pending, self._last_attempt = None, [], False, None
        self.give_way.state = None
        self.last_status = "idle"

    # --- inputs -------------------------------------------------------------------------------
    def _set_obstacles(self, obstacles: messages.Obstacles) -> None:
        """The detector sends its whole view at the localization rate, mostly unchanged: the
        same poles and walls as last time are the same elements (no conversion, no key)."""
        if obstacles is self._obstacles_message:
            return
        self._obstacles_message = obstacles
        seen = (obstacles.poles, obstacles.walls)
        if seen == self._obstacles_seen:
            return
        self._obstacles_seen = seen
        self._set_elements(elements_from_obstacles(obstacles))

    def _set_elements(self, elements: list[Element]) -> None:
        self._map_elements = elements
        elements = elements + self._window_closures()
        keys = [e.key for e in elements]
        if self._static is not None and keys == self._element_keys:
            return
        self._elements = elements
        self._element_keys = keys
        self._static = static_costs(
            self.roadmap,
            elements,
            self.config.potential_weight,
            self.config.potential_sharpness_per_m,
        )
        self._map_changed = True

    def _window_closures(self) -> list[Element]:
        """A solid piece over each window in ``_closed_windows`` (the arena's windows whose
        opening, less the drone's vertical clearance at both edges, does not hold the altitude
        flown): a planner that knows only where walls stand routed a drone at 1.2 m through a
        window open from 1.6 m (the warehouse example, 5 drones, seed 8: a yield spot behind the
        high window)."""
        out = []
        for wall, w in self.arena.windows:
            if w.name in self._closed_windows:
                cx, cy = wall.point_at((w.from_m + w.to_m) / 2.0)
                ux, uy = wall.direction
                rect = (cx, cy, (w.to_m - w.from_m) / 2.0, wall.thickness_m / 2.0, ux, uy)
                out.append(
                    Element(f"{wall.name} ({w.name}, closed at this altitude)", "rect", rect)
                )
        return out

    def _set_altitude(self, z_m: float) -> None:
        """Close the windows the drone cannot pass at ``z_m`` (m), open the others again."""
        c = self._vertical_clearance_m
        closed = tuple(
            w.name
            for _, w in self.arena.windows
            if not w.bottom_m + c - 1e-6 <= z_m <= w.top_m - c + 1e-6
        )
        if closed != self._closed_windows:
            self._closed_windows = closed
            self._set_elements(self._map_elements)

    def nearby_drones(
        self, xy: XY, neighbours: list[messages.Neighbour], now_s: float | None = None
    ) -> list[DroneDisc]:
        """Drones nearer than the neighbourhood radius; the others are ignored entirely.

        Which drones are reported is the Supervisor's call (paper: off-line drones are not
        reported); it keeps a silent drone, marked offline, during a grace time, and we still
        avoid it then, around its last known position. Given ``now_s``, a neighbour whose last
        pose is stale gets a keep-out grown by the drift it may have made since
        (``PlannerConfig.stale_margin_m``): a drone its agent no longer commands hovers on its
        firmware, which holds a speed, not a place."""
        return self._discs(xy, neighbours, lambda n: self.neighbour_keepout_m(n, now_s))

    def _discs(
        self,
        xy: XY,
        neighbours: list[messages.Neighbour],
        keepout_m: Callable[[messages.Neighbour], float],
    ) -> list[DroneDisc]:
        """The neighbours nearer than the neighbourhood radius as discs of ``keepout_m(n)``."""
        r = self.config.neighbour_radius_m
        return [
            DroneDisc(n.drone_id, n.x, n.y, keepout_m(n))
            for n in neighbours
            if math.hypot(n.x - xy[0], n.y - xy[1]) < r
        ]

    def neighbour_keepout_m(self, n: messages.Neighbour, now_s: float | None = None) -> float:
        """The centre distance (m) kept from neighbour ``n``: the keep-out, grown by the drift
        it may have made since its last pose when that is stale at ``now_s`` (s; None: the
        plain keep-out). The one figure for the path around it and for every deconfliction
        rule (yield spots clear of it, its goal and path covered, closing in on it). Grown too by
        how far its pose may be off by its own account (``uncertainty_m``: a resumed agent not yet
        re-localized shares where it was before its gap, and its drone has drifted since)."""
        keepout_m = self.keepout_m + n.uncertainty_m
        if now_s is None:
            return keepout_m
        return keepout_m + self.config.stale_margin_m(now_s - n.last_heard_s)

    @property
    def yields(self) -> int:
        """Times this drone gave way to another (rules 3-8)."""
        return self.give_way.yields

    # --- the module ---------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        pose: messages.Pose6,
        goal: messages.Point3 | None,
        obstacles: messages.Obstacles | None,
        neighbours: list[messages.Neighbour],
    ) -> messages.Trajectory | None:
        """One planner cycle: plan, replan, wait or keep the current path.

        Parameters
        ----------
        now_s
            Time (s), stamped on a published trajectory.
        pose
            The drone's estimated (x, y, z, yaw, pitch, roll) in m and rad; only x, y are used.
        goal
            Where to go (x, y, z in m; z is the published waypoints' altitude); None: idle.
        obstacles
            The obstacle detector's current view (replaces the a-priori map), or None to keep
            the last one.
        neighbours
            Other drones as the supervisor reports them; those nearer than
            ``config.neighbour_radius_m`` are keep-out discs.

        Returns
        -------
        messages.Trajectory or None
            A new trajectory (status "planned", "replanning", "waiting", "no_path" or "idle";
            all but "planned" carry no waypoints: hover), or None when nothing changed.
        """
        xy = (float(pose[0]), float(pose[1]))
        if goal is not None:
            self._set_altitude(float(goal[2]))
        if obstacles is not None:
            self._set_obstacles(obstacles)
        map_changed, self._map_changed = self._map_changed, False
        self._mission_goal = goal
        # each neighbour's keep-out, once a cycle: the path around it and every rule use it
        self._keepouts = {n.drone_id: self.neighbour_keepout_m(n, now_s) for n in neighbours}
        goal = self.give_way.goal_for(now_s, xy, goal, neighbours, self.last_status, self._keepouts)
        drones = self._discs(xy, neighbours, lambda n: self._keepouts[n.drone_id])
        r = self.config.neighbour_radius_m
        self._heading = [
            (n.drone_id, n.x, n.y, n.goal_x, n.goal_y)
            for n in neighbours
            if n.heading and math.hypot(n.x - xy[0], n.y - xy[1]) < r
        ]

        if goal is None:
            had = self._goal is not None or self._path or self.last_status not in ("idle",)
            self._goal, self._path, self._pending = None, [], False
            if had:
                return self._publish(now_s, (), None, "idle")
            return None

        goal_changed = (
            self._goal is None or math.dist(goal, self._goal) > self.config.goal_change_tolerance_m
        )
        trigger = ""
        if goal_changed:
            self._goal = goal
            trigger = "goal"
        elif self._pending:
            trigger = self.last_trigger
        elif self._path:
            trigger = self._path_trigger(xy, drones, map_changed)
            if trigger:
                self.replans += 1
                if trigger == "drone":
                    self.conflicts += 1
        else:
            # no path (no_path / waiting): try again only when something changed
            key = (
                round(xy[0], 1),
                round(xy[1], 1),
                tuple((q.drone_id, round(q.x, 2), round(q.y, 2)) for q in drones),
                self._static,  # itself, not its id: an id can be reused once the object is freed
                self._heading_key(),
            )
            if key != self._last_attempt:
                trigger = "retry"
        if not trigger:
            return None
        self.last_trigger = trigger
        if self._path and self.config.empty_before_replan and not self._pending:
            self._path, self._pending = [], True
            return self._publish(now_s, (), goal, "replanning")
        self._pending = False
        return self._plan(now_s, xy, goal, drones)

    def clear_to_take_off(
        self, xy: XY, neighbours: list[messages.Neighbour], now_s: float | None = None
    ) -> bool:
        """True when no flying drone is within its keep-out (grown when its pose is stale at
        ``now_s``) of ``xy`` (m), the pad: the take-off rule of
        :mod:`imavctl.planning.deconfliction`."""
        return pad_clear(xy, [(n.x, n.y, self.neighbour_keepout_m(n, now_s)) for n in neighbours])

    def holding(self, xy: XY) -> bool:
        """True when the drone at ``xy`` (m) holds its place for other drones: it waits (right
        of way, or no path with drones near), or it is at its yield spot. It has no direction
        of travel to watch (the yaw commander points the camera at markers then)."""
        if self.give_way.state is not None:
            return self.give_way.holding(xy)
        if self.last_status == "waiting":
            return True
        return self.last_status == "no_path" and bool(self._inside_m)

    @property
    def waiting(self) -> bool:
        """True while this drone waits for its mission goal: status "waiting" or "no_path" (not
        giving way), or on its way to a spot with room to wait at (rule 9)."""
        if self.give_way.state is not None:
            return self.give_way.making_room
        return self.last_status in ("waiting", "no_path")

    def waiting_for_xy(self) -> XY | None:
        """The intent to share: the goal (x, y in m) this drone waits for, None if it moves."""
        g = self._mission_goal
        if g is None or not self.waiting:
            return None
        return (float(g[0]), float(g[1]))

    def heading_for_xy(self) -> XY | None:
        """The intent to share when not waiting: the goal (x, y in m) this drone flies to (the
        mission's, or a spot it gives way to), None if it waits or has none."""
        g = self._goal
        if g is None or self.waiting or self._mission_goal is None:
            return None
        return (float(g[0]), float(g[1]))

    def _heading_key(self) -> tuple:
        """The shared goals of the drones heading somewhere, rounded (a retry when one changes)."""
        return tuple((d, round(gx, 2), round(gy, 2)) for d, _, _, gx, gy in self._heading)

    def _keepout(self, drone_id: int) -> float:
        """This cycle's keep-out (m) of neighbour ``drone_id`` (the plain one if not reported)."""
        return self._keepouts.get(drone_id, self.keepout_m)

    def _right_of_way(
        self, xy: XY, goal_xy: XY, drones: list[DroneDisc]
    ) -> tuple[bool, list[DroneDisc]]:
        """Rule 1's contested goal (:func:`imavctl.planning.deconfliction.right_of_way`), and
        rule 10's contested free goal (:func:`imavctl.planning.deconfliction.contest_wait`)."""
        margin_m = self.roadmap.margin_m
        wait, drones = right_of_way(
            self.drone_id, xy, goal_xy, drones, self.goal_occupied_m, margin_m
        )
        if wait or not self._heading:
            return wait, drones
        return contest_wait(self.drone_id, xy, goal_xy, self._heading, self.keepout_m), drones

    def _path_trigger(self, xy: XY, drones: list[DroneDisc], map_changed: bool) -> str:
        # the rest of the path always ends at path[-1]: the right of way needs no projection, so
        # one kernel call measures the distance off the path and checks the keep-outs on it
        wait, drones = self._right_of_way(xy, self._path[-1], drones)
        discs = drone_array([] if wait else clamp_drones(xy, drones, self.roadmap.margin_m))
        off, covered = path_check_kernel(self._path_array(), float(xy[0]), float(xy[1]), discs)
        if off > self.config.off_path_tolerance_m:
            return "off_path"
        if self._in_buffer(xy):
            return "buffer"
        if wait or covered or self._closing_in(xy, drones):
            return "drone"
        if map_changed:
            return self._map_trigger(xy)
        return ""

    def _clearance_m(self, xy: XY) -> float:
        """Distance (m) from ``xy`` to the nearest static obstacle of the drone's map."""
        return self._static_costs().obstacles.point_clearance(xy[0], xy[1])

    def _in_buffer(self, xy: XY) -> bool:
        """True when the drone drifted into a static obstacle's inflation buffer by more than
        ``BUFFER_GUARD_M``, and by that much more than where its path began (a path may begin
        inside it, and leads out)."""
        limit_m = min(self.inflation_m, self._start_clearance_m) - BUFFER_GUARD_M
        return self._clearance_m(xy) < limit_m

    def _closing_in(self, xy: XY, drones: list[DroneDisc]) -> bool:
        """True when a drone of higher priority inside our keep-out came nearer than at our last
        plan: the keep-out of a drone we are inside shrinks to the current distance, which stops
        us closing in on it but not two moving drones converging; the lower priority replans."""
        closing = False
        for q in drones:
            d = math.hypot(q.x - xy[0], q.y - xy[1])
            keepout = self._keepout(q.drone_id)  # as before the right of way shrank it
            if q.drone_id >= self.drone_id or d >= keepout:
                continue
            if d < self._inside_m.get(q.drone_id, keepout) - CLOSING_M:
                closing = True
        return closing

    def _map_trigger(self, xy: XY) -> str:
        """ "map" when a newly known obstacle enters the rest of the path (deeper than we are now)."""
        _, rest = remaining_path(self._path, xy)
        pts = [xy, *rest]
        static = self._static_costs()
        start_d = self._clearance_m(xy) - self.inflation_m
        ev = evaluate_segments(
            np.array(pts[:-1]),
            np.array(pts[1:]),
            static.obstacles,
            drone_array([]),
            FieldParams(
                self.inflation_m,
                self.config.potential_weight,
                self.config.potential_sharpness_per_m,
                self.roadmap.config.sample_step_m,
            ),
        )
        if float(ev.min_static.min()) < min(0.0, start_d) - 1e-6:
            return "map"
        return ""

    def _static_costs(self) -> StaticCosts:
        assert self._static is not None, "set in __init__"
        return self._static

    def _path_array(self) -> np.ndarray:
        """The current path as an (n, 2) array, remade only when the path changes."""
        if self._path_array_of is not self._path:
            self._path_array_of = self._path
            self._path_xy = np.array(self._path, dtype=np.float64).reshape(-1, 2)
        return self._path_xy

    def _plan(
        self, now_s: float, xy: XY, goal: messages.Point3, drones: list[DroneDisc]
    ) -> messages.Trajectory | None:
        self._last_attempt = (
            round(xy[0], 1),
            round(xy[1], 1),
            tuple((q.drone_id, round(q.x, 2), round(q.y, 2)) for q in drones),
            self._static,  # itself, not its id: an id can be reused once the object is freed
            self._heading_key(),
        )
        self._inside_m = {q.drone_id: math.hypot(q.x - xy[0], q.y - xy[1]) for q in drones}
        gxy = (float(goal[0]), float(goal[1]))
        wait, drones = self._right_of_way(xy, gxy, drones)
        if wait:
            self._path = []
            if self.last_status != "waiting":
                self.conflicts += 1
                return self._publish(now_s, (), goal, "waiting")
            return None
        self.plans += 1
        result = plan_path(
            self.roadmap,
            self._static_costs(),
            xy,
            gxy,
            drones,
            weight=self.config.potential_weight,
            sharpness_per_m=self.config.potential_sharpness_per_m,
            k_connect=self.config.k_connect,
            simplify=self.config.simplify,
        )
        self.last_plan = result
        if not result.ok:
            self._path = []
            if self.last_status != "no_path":
                return self._publish(now_s, (), goal, "no_path")
            return None
        self._path = list(result.points)
        self._start_clearance_m = self._clearance_m(xy)
        z = float(goal[2])
        return self._publish(now_s, tuple((x, y, z) for x, y in result.points), goal, "planned")

    def _publish(self, now_s: float, waypoints, goal, status: str) -> messages.Trajectory:
        self.last_status = status
        return messages.Trajectory(
            time_s=now_s, waypoints=tuple(waypoints), goal=goal, status=status
        )
