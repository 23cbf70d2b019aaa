"""Ground-truth metrics of a run: what the paper reports and what it could not measure.

Fed by the runtime with the World's truth and each agent's estimates at a fixed rate (20 Hz by
default); the agents' own tracking errors (estimate vs trajectory reference, paper Table 1) come
from Agent.summary().
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.geometry import wrap_angle
from imavctl.jit import njit, warmup

# Columns of the windows table of _truth_geometry: wall start, wall direction, the half thickness
# plus the drone radius, the window's extent along the wall and its bottom and top.
W_X0, W_Y0, W_UX, W_UY, W_HALF, W_FROM, W_TO, W_BOTTOM, W_TOP = range(9)


@njit
def _truth_geometry(
    truth, airborne, circles, rects, bounds, windows, radius_m, clearance_out, distance_out
):
    """Clearances of the airborne drones and their pairwise distances, in one call.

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
        self._obstacles = obstacles_from_arena(self.arena)
        self._radius_m = self.arena.drone.radius_m
        self._windows = [(wall, window) for wall, window in self.arena.windows]
        # The truth map as plain arrays for _truth_geometry.
        obstacles = self._obstacles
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
                for wall, window in self._windows
            ],
            dtype=float,
        ).reshape(-1, 9)
        self._clearance = np.zeros(self.n_drones)
        self._distance = np.zeros((self.n_drones, self.n_drones))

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
        _truth_geometry(
            truth,
            flying,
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
        if len(idx) > 1:
            distance = self._distance.tolist()
            pair_min = math.inf
            contact = 2 * self._radius_m
            for a, i in enumerate(idx):
                row = distance[i]
                for j in idx[a + 1 :]:
                    dist = row[j]
                    pair_min = min(pair_min, dist)
                    key = (i, j)
                    if dist < contact:
                        if key not in self._pair_in_collision:
                            self._pair_in_collision.add(key)
                            self.drone_drone_collisions += 1
                            self.collision_events.append(
                                {"t_s": round(now_s, 2), "drone": i + 1, "with": f"drone{j + 1}"}
                            )
                    else:
                        self._pair_in_collision.discard(key)
            self.min_separation_m = min(self.min_separation_m, pair_min)
        rows = None
        for i in idx:
            e, o = localized[i], odometry[i]
            if e is None and o is None:
                continue
            if rows is None:
                rows = truth.tolist()
            t = rows[i]
            stats = self.drones[i]
            if e is not None:
                err = math.dist(e[:3], t[:3])
                stats.loc_sq += err * err
                stats.loc_max_m = max(stats.loc_max_m, err)
                stats.loc_yaw_sq += wrap_angle(e[3] - t[3]) ** 2
                stats.loc_n += 1
            if o is not None:
                err = math.dist(o[:3], t[:3])
                stats.odo_sq += err * err
                stats.odo_n += 1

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
        s = self.drones[i]
        return {
            "localization_rms_m": math.sqrt(s.loc_sq / s.loc_n) if s.loc_n else None,
            "localization_max_m": s.loc_max_m if s.loc_n else None,
            "localization_yaw_rms_deg": math.degrees(math.sqrt(s.loc_yaw_sq / s.loc_n))
            if s.loc_n
            else None,
            "odometry_rms_m": math.sqrt(s.odo_sq / s.odo_n) if s.odo_n else None,
            "min_obstacle_clearance_m": s.min_clearance_m
            if math.isfinite(s.min_clearance_m)
            else None,
            "obstacle_collisions": s.collisions,
            "flight_time_s": s.flight_time_s,
        }


@warmup
def _warm_up() -> None:
    """Compile (or load) _truth_geometry with the argument types SwarmMetrics.sample passes."""
    n = 2
    _truth_geometry(
        np.zeros((n, 6)),
        np.ones(n, dtype=np.bool_),
        np.zeros((1, 3)),
        np.zeros((1, 6)),
        np.array([-1.0, 1.0, -1.0, 1.0]),
        np.zeros((1, 9)),
        0.1,
        np.zeros(n),
        np.zeros((n, n)),
    )
