"""Every figure of a run's report, computed once: what the paper reports and what it could not.

``sim`` and ``run`` feed one SwarmMetrics with the World's truth (collisions, separation,
clearance: 20 Hz), each agent's estimates (localization and odometry error against the truth)
and each drone's tracking samples (estimate against the trajectory reference, paper Table 1).
The tracking samples are also what the runtime records in the ``tracking`` channel, so the
table, report.json, the channel and the plots show the same numbers; ``recompute_metrics``
derives the same figures from a run log alone (``analysis/log_metrics.py``; ``imavctl report``
on a run without report.json).

Phases (as the paper's Table 1, which reports the cruise between take-off and landing):

- tracking errors (``rms_cross_track_m``, ``rms_horizontal_m``, ``rms_vertical_m``,
  ``rms_yaw_deg``) cover the ``mission`` phase only (FlightPhases): from the first task after
  take-off (the take-off, a hover and a climb in place belong to the ``take-off`` phase), once
  the drone has settled within 5 cm of its reference height, until landing starts (the land
  task, or the drone's own landing). The climb from the take-off height (0.7 m) to the mission
  altitude is a deliberate step of the reference, not a tracking error;
- localization and odometry errors against the truth cover the whole time the drone is airborne
  (localization: once the agent has an estimate; in ``run``, from its first localized status);
- collisions with obstacles and clearance cover the whole time the drone is airborne; drone-drone
  separation and collisions also count a drone that has landed after flying (a landed drone is
  an obstacle to the others; drones still on their pads before take-off are left out);
- ``flight_time_s`` is the airborne time; ``completion_time_s`` is the mission time at which the
  drone's scheduler finished its last task (None when it did not complete).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.dsl.taskgraph import GotoTask, TaskGraph
from imavctl.geometry import wrap_angle
from imavctl.jit import njit, warmup
from imavctl.messages import AIRBORNE_MODES, FlightMode

# Phases of a drone's flight for the tracking errors (see the module docstring).
PHASE_TAKE_OFF, PHASE_MISSION, PHASE_LANDING = "take-off", "mission", "landing"
SCORED_PHASE = PHASE_MISSION
SETTLED_VERTICAL_M = 0.05  # the take-off transient ends when the height first settles this close
_TAKE_OFF_KINDS = ("take_off", "hover", "sleep")
_LANDING_MODES = (FlightMode.LANDING, FlightMode.LANDED)
_TRACKING_FIELDS = (
    "cross_track_error_m",
    "horizontal_error_m",
    "vertical_error_m",
    "yaw_error_deg",
)


def airborne_mask(world: Any) -> np.ndarray:
    """(N,) bool: which drones of a World are off the ground."""
    return np.array([world.flight_mode(i) in AIRBORNE_MODES for i in range(world.n_drones)])


def first_mission_task(graph: TaskGraph) -> int:
    """Index in ``graph.tasks`` of the first task of the mission phase: the first one that is not
    the take-off, a hover/sleep or a climb in place before it."""
    for index, task in enumerate(graph.tasks):
        if task.kind in _TAKE_OFF_KINDS:
            continue
        if isinstance(task, GotoTask) and task.keep_xy:
            continue
        return index
    return len(graph.tasks)


class FlightPhases:
    """The flight phase of one drone, sample by sample (the phase the tracking errors cover).

    ``take-off`` lasts through the take-off, hovers and climbs in place before the first mission
    task, and into that task until the drone first settles within ``SETTLED_VERTICAL_M`` of its
    reference height (a climb completes within the mission's 0.4 m tolerance, so the first move
    starts with most of the 0.8 m take-off step still to fly). ``landing`` begins with the land
    task or the drone's own landing; the rest is ``mission``.
    """

    def __init__(self, graph: TaskGraph):
        self.first_mission_index = first_mission_task(graph)
        self.settled = False

    def phase(self, scheduler_output: Any, flight_mode: Any, vertical_error_m: float) -> str:
        out = scheduler_output
        if out is None:
            return PHASE_TAKE_OFF
        if out.finished or out.task_kind == "land" or flight_mode in _LANDING_MODES:
            return PHASE_LANDING
        if out.task_index < self.first_mission_index:
            return PHASE_TAKE_OFF
        if not self.settled and abs(vertical_error_m) >= SETTLED_VERTICAL_M:
            return PHASE_TAKE_OFF
        self.settled = True
        return PHASE_MISSION


def tracking_sample(agent: Any, phases: FlightPhases) -> dict | None:
    """One row of the ``tracking`` channel: the controller's errors against its reference now
    (estimate vs reference, as the paper's Table 1) and the flight phase; None while the
    controller is off (the drone's own take-off, hover or landing). ``phases`` is this drone's."""
    controller = agent.controller
    ref = controller.reference if agent.controller_active else None
    if ref is None:
        return None
    mode = agent.navdata.mode if agent.navdata is not None else None
    vertical_m = float(ref.vertical_error_m)
    return {
        "cross_track_error_m": float(ref.cross_track_error_m),
        "horizontal_error_m": float(ref.horizontal_error_m),
        "vertical_error_m": vertical_m,
        "yaw_error_deg": math.degrees(float(ref.yaw_error_rad)),
        "state": str(ref.state),
        "phase": phases.phase(agent.scheduler_output, mode, vertical_m),
    }


def rms(values: Any) -> float | None:
    """Root mean square of the finite values (None when there is none)."""
    array = np.asarray(values, dtype=float)
    array = array[np.isfinite(array)]
    return float(np.sqrt(np.mean(array * array))) if len(array) else None


# Columns of the windows table of _truth_geometry: wall start, wall direction, the half thickness
# plus the drone radius, the window's extent along the wall and its bottom and top.
W_X0, W_Y0, W_UX, W_UY, W_HALF, W_FROM, W_TO, W_BOTTOM, W_TOP = range(9)


@njit
def _truth_geometry(
    truth, airborne, circles, rects, bounds, windows, radius_m, clearance_out, distance_out
):
    """Clearances of the drones marked in ``airborne`` and their pairwise distances, in one call.

    clearance_out[i]: signed distance from drone i's centre to the nearest obstacle of the truth
    map (ObstacleSet.clearance: circles, rectangles, then the arena bounds), minus the radius; in
    a window's opening, also the vertical clearance to the wall below and above it (negative:
    the drone is in the wall by that much).
    distance_out[i, j] (i < j, both airborne): centre distance in 3-D. Other entries are untouched.
    """
    n = truth.shape[0]
    for i in range(n):
        if not airborne[i]:
            continue
        x, y, z = truth[i, 0], truth[i, 1], truth[i, 2]
        best = np.inf
        for k in range(circles.shape[0]):
            d = math.hypot(x - circles[k, 0], y - circles[k, 1]) - circles[k, 2]
            best = min(best, d)
        for k in range(rects.shape[0]):
            dx, dy = x - rects[k, 0], y - rects[k, 1]
            ux, uy = rects[k, 4], rects[k, 5]
            along = abs(dx * ux + dy * uy) - rects[k, 2]
            across = abs(-dx * uy + dy * ux) - rects[k, 3]
            d = math.hypot(max(along, 0.0), max(across, 0.0)) + min(max(along, across), 0.0)
            best = min(best, d)
        inner = min(min(x - bounds[0], bounds[1] - x), min(y - bounds[2], bounds[3] - y))
        best = min(best, inner)
        c = best - radius_m
        for k in range(windows.shape[0]):
            w = windows[k]
            dx, dy = x - w[W_X0], y - w[W_Y0]
            along = dx * w[W_UX] + dy * w[W_UY]
            across = abs(-dx * w[W_UY] + dy * w[W_UX])
            if across < w[W_HALF] and w[W_FROM] <= along <= w[W_TO]:
                # in the opening's footprint: the wall below and above it count (signed, m)
                c = min(c, (z - radius_m) - w[W_BOTTOM], w[W_TOP] - (z + radius_m))
        clearance_out[i] = c
        for j in range(i + 1, n):
            if airborne[j]:
                ex, ey, ez = x - truth[j, 0], y - truth[j, 1], z - truth[j, 2]
                distance_out[i, j] = math.sqrt(ex * ex + ey * ey + ez * ez)


@dataclass
class _DroneTruthStats:
    track_n: int = 0
    track_ct_sq: float = 0.0
    track_h_sq: float = 0.0
    track_v_sq: float = 0.0
    track_yaw_sq: float = 0.0
    loc_sq: float = 0.0
    loc_yaw_sq: float = 0.0
    loc_n: int = 0
    odo_sq: float = 0.0
    odo_n: int = 0
    loc_max_m: float = 0.0
    min_clearance_m: float = math.inf
    collisions: int = 0
    in_collision: bool = False
    flight_time_s: float = 0.0


@dataclass
class SwarmMetrics:
    """Accumulates collisions, separation, clearance and estimate errors against ground truth."""

    arena: Arena
    n_drones: int
    sample_period_s: float = 0.05
    drones: list[_DroneTruthStats] = field(default_factory=list)
    min_separation_m: float = math.inf
    drone_drone_collisions: int = 0
    _pair_in_collision: set[tuple[int, int]] = field(default_factory=set)
    collision_events: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.drones = [_DroneTruthStats() for _ in range(self.n_drones)]
        self._radius_m = self.arena.drone.radius_m
        # The truth map as plain arrays for _truth_geometry.
        obstacles = obstacles_from_arena(self.arena)
        self._circles = np.ascontiguousarray(obstacles.circles, dtype=float).reshape(-1, 3)
        self._rects = np.ascontiguousarray(obstacles.rects, dtype=float).reshape(-1, 6)
        self._bounds = np.array(
            obstacles.bounds if obstacles.bounds else (-math.inf, math.inf, -math.inf, math.inf),
            dtype=float,
        )
        self._window_table = np.array(
            [
                [
                    wall.start[0],
                    wall.start[1],
                    wall.direction[0],
                    wall.direction[1],
                    wall.thickness_m / 2 + self._radius_m,
                    window.from_m,
                    window.to_m,
                    window.bottom_m,
                    window.top_m,
                ]
                for wall, window in self.arena.windows
            ],
            dtype=float,
        ).reshape(-1, 9)
        self._clearance = np.zeros(self.n_drones)
        self._distance = np.zeros((self.n_drones, self.n_drones))
        self._has_flown = np.zeros(self.n_drones, dtype=np.bool_)

    def sample(
        self,
        now_s: float,
        truth: np.ndarray,
        airborne: np.ndarray,
        localized: list[tuple | None],
        odometry: list[tuple | None],
    ) -> None:
        """truth: (N, 6) poses; airborne: (N,) bool; localized/odometry: per drone pose or None."""
        truth = np.ascontiguousarray(truth, dtype=float)
        flying = np.ascontiguousarray(airborne, dtype=np.bool_)
        self._has_flown |= flying
        present = self._has_flown  # airborne now, or landed after a flight: separation counts it
        _truth_geometry(
            truth,
            present,
            self._circles,
            self._rects,
            self._bounds,
            self._window_table,
            self._radius_m,
            self._clearance,
            self._distance,
        )
        idx = [i for i, a in enumerate(flying.tolist()) if a]
        if idx:
            clear = self._clearance.tolist()
            for i in idx:
                stats = self.drones[i]
                stats.flight_time_s += self.sample_period_s
                c = clear[i]
                stats.min_clearance_m = min(stats.min_clearance_m, c)
                colliding = c < 0.0
                if colliding and not stats.in_collision:
                    stats.collisions += 1
                    self.collision_events.append(
                        {"t_s": round(now_s, 2), "drone": i + 1, "with": "obstacle"}
                    )
                stats.in_collision = colliding
        pairs = [i for i, a in enumerate(present.tolist()) if a]
        if len(pairs) > 1:
            distance = self._distance.tolist()
            pair_min = math.inf
            contact = 2 * self._radius_m
            touching = []  # the pairs in contact now, (i, j) in order
            for a, i in enumerate(pairs[:-1]):
                row = distance[i]
                others = pairs[a + 1 :]
                dists = [row[j] for j in others]
                pair_min = min(pair_min, *dists)  # pair by pair, as min(pair_min, dist) each
                touching += [(i, j) for j, dist in zip(others, dists) if dist < contact]
            for i, j in touching:
                if (i, j) not in self._pair_in_collision:
                    self.drone_drone_collisions += 1
                    self.collision_events.append(
                        {"t_s": round(now_s, 2), "drone": i + 1, "with": f"drone{j + 1}"}
                    )
            # every pair once present stays present (_has_flown): the set is those in contact
            self._pair_in_collision = set(touching)
            self.min_separation_m = min(self.min_separation_m, pair_min)
        rows = None
        for i in idx:
            e, o = localized[i], odometry[i]
            if e is None and o is None:
                continue
            if rows is None:
                rows = truth.tolist()
            t = rows[i]
            if e is not None:
                self.add_localization(i, math.dist(e[:3], t[:3]), wrap_angle(e[3] - t[3]))
            if o is not None:
                self.add_odometry(i, math.dist(o[:3], t[:3]))

    def add_localization(self, i: int, error_m: float, yaw_error_rad: float) -> None:
        """One localization sample of drone i (0-based): 3-D position and yaw error vs truth."""
        stats = self.drones[i]
        stats.loc_sq += error_m * error_m
        stats.loc_max_m = max(stats.loc_max_m, error_m)
        stats.loc_yaw_sq += yaw_error_rad * yaw_error_rad
        stats.loc_n += 1

    def add_odometry(self, i: int, error_m: float) -> None:
        """One odometry sample of drone i (0-based): 3-D position error vs truth."""
        stats = self.drones[i]
        stats.odo_sq += error_m * error_m
        stats.odo_n += 1

    def add_tracking(self, i: int, sample: dict) -> bool:
        """One ``tracking_sample`` of drone i (0-based), scored in the mission phase only; a
        sample without the four finite errors (a malformed status over the network) is ignored.
        Returns whether it was scored."""
        if sample.get("phase", SCORED_PHASE) != SCORED_PHASE:
            return False
        values = [sample.get(name) for name in _TRACKING_FIELDS]
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        ):
            return False
        ct, h, v, yaw_deg = (float(x) for x in values)  # type: ignore[arg-type]
        stats = self.drones[i]
        stats.track_n += 1
        stats.track_ct_sq += ct * ct
        stats.track_h_sq += h * h
        stats.track_v_sq += v * v
        stats.track_yaw_sq += math.radians(yaw_deg) ** 2
        return True

    def collisions_of(self, i: int) -> int:
        """Collisions drone i took part in: with obstacles and with other drones (0-based index)."""
        with_drones = sum(
            1
            for e in self.collision_events
            if e["with"].startswith("drone")
            and (e["drone"] == i + 1 or e["with"] == f"drone{i + 1}")
        )
        return self.drones[i].collisions + with_drones

    def swarm_summary(self) -> dict:
        """The report's swarm-level safety keys."""
        return {
            "collisions": self.drone_drone_collisions + sum(s.collisions for s in self.drones),
            "drone_drone_collisions": self.drone_drone_collisions,
            "collision_events": self.collision_events[:100],
            "min_separation_m": self.min_separation_m
            if math.isfinite(self.min_separation_m)
            else None,
        }

    def per_drone(self, i: int) -> dict:
        """Drone i's (0-based) entries of report.json's per_drone (phases: module docstring)."""
        s = self.drones[i]
        n = s.track_n
        return {
            "rms_cross_track_m": math.sqrt(s.track_ct_sq / n) if n else None,
            "rms_horizontal_m": math.sqrt(s.track_h_sq / n) if n else None,
            "rms_vertical_m": math.sqrt(s.track_v_sq / n) if n else None,
            "rms_yaw_deg": math.degrees(math.sqrt(s.track_yaw_sq / n)) if n else None,
            "tracking_samples": n,
            "localization_rms_m": math.sqrt(s.loc_sq / s.loc_n) if s.loc_n else None,
            "localization_max_m": s.loc_max_m if s.loc_n else None,
            "localization_yaw_rms_deg": math.degrees(math.sqrt(s.loc_yaw_sq / s.loc_n))
            if s.loc_n
            else None,
            "localization_samples": s.loc_n,
            "odometry_rms_m": math.sqrt(s.odo_sq / s.odo_n) if s.odo_n else None,
            "min_obstacle_clearance_m": s.min_clearance_m
            if math.isfinite(s.min_clearance_m)
            else None,
            "obstacle_collisions": s.collisions,
            "flight_time_s": s.flight_time_s,
        }


def unknown_pole_errors(arena: Arena, obstacles: Any) -> list[dict]:
    """report.json's ``unknown_poles`` of one drone: each unknown pole's true centre, the agent's
    estimate (None when not mapped) and the distance between them [m]."""
    found = {p.name: p for p in obstacles.poles} if obstacles is not None else {}
    out = []
    for pole in arena.poles:
        if pole.known:
            continue
        est = found.get(pole.name)
        entry: dict[str, Any] = {
            "name": pole.name,
            "truth": list(pole.center),
            "estimate": None,
            "error_m": None,
        }
        if est is not None:
            entry["estimate"] = [round(est.center_xy[0], 4), round(est.center_xy[1], 4)]
            entry["error_m"] = math.dist(est.center_xy, pole.center)
        out.append(entry)
    return out


@warmup
def _warm_up() -> None:
    """Compile (or load) _truth_geometry with the argument types SwarmMetrics.sample passes: the
    simulator hands it a read-only view of the fleet's state, other callers a writable array
    (numba compiles each once)."""
    n = 2
    for writable in (True, False):
        truth = np.zeros((n, 6))
        truth.flags.writeable = writable
        _truth_geometry(
            truth,
            np.ones(n, dtype=np.bool_),
            np.zeros((1, 3)),
            np.zeros((1, 6)),
            np.array([-1.0, 1.0, -1.0, 1.0]),
            np.zeros((1, 9)),
            0.1,
            np.zeros(n),
            np.zeros((n, n)),
        )
