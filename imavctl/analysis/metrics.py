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
        self._windows = [
            (wall, window) for wall, window in self.arena.windows
        ]

    def sample(
        self,
        now_s: float,
        truth: np.ndarray,
        airborne: np.ndarray,
        localized: list[tuple | None],
        odometry: list[tuple | None],
    ) -> None:
        """truth: (N, 6) poses; airborne: (N,) bool; localized/odometry: per drone pose or None."""
        r = self._radius_m
        idx = np.flatnonzero(airborne)
        if len(idx):
            clear = self._obstacles.clearance(truth[idx, :2]) - r
            for k, i in enumerate(idx):
                stats = self.drones[i]
                stats.flight_time_s += self.sample_period_s
                c = float(clear[k]) - self._wall_vertical_penalty(truth[i])
                stats.min_clearance_m = min(stats.min_clearance_m, c)
                colliding = c < 0.0
                if colliding and not stats.in_collision:
                    stats.collisions += 1
                    self.collision_events.append({"t_s": round(now_s, 2), "drone": i + 1, "with": "obstacle"})
                stats.in_collision = colliding
        if len(idx) > 1:
            p = truth[idx, :3]
            d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
            iu = np.triu_indices(len(idx), 1)
            pair_d = d[iu]
            self.min_separation_m = min(self.min_separation_m, float(pair_d.min()))
            for a, b, dist in zip(iu[0], iu[1], pair_d):
                key = (int(idx[a]), int(idx[b]))
                if dist < 2 * r:
                    if key not in self._pair_in_collision:
                        self._pair_in_collision.add(key)
                        self.drone_drone_collisions += 1
                        self.collision_events.append({"t_s": round(now_s, 2), "drone": key[0] + 1, "with": f"drone{key[1] + 1}"})
                else:
                    self._pair_in_collision.discard(key)
        for i in range(self.n_drones):
            if not airborne[i]:
                continue
            stats = self.drones[i]
            if localized[i] is not None:
                e = localized[i]
                err = math.dist(e[:3], truth[i, :3])
                stats.loc_sq += err * err
                stats.loc_max_m = max(stats.loc_max_m, err)
                stats.loc_yaw_sq += wrap_angle(e[3] - truth[i, 3]) ** 2
                stats.loc_n += 1
            if odometry[i] is not None:
                err = math.dist(odometry[i][:3], truth[i, :3])
                stats.odo_sq += err * err
                stats.odo_n += 1

    def _wall_vertical_penalty(self, pose: np.ndarray) -> float:
        """A drone inside a window's opening but above/below it hits the wall: report it."""
        r = self._radius_m
        for wall, window in self._windows:
            ux, uy = wall.direction
            dx, dy = pose[0] - wall.start[0], pose[1] - wall.start[1]
            along = dx * ux + dy * uy
            across = abs(-dx * uy + dy * ux)
            if across < wall.thickness_m / 2 + r and window.from_m <= along <= window.to_m:
                if pose[2] - r < window.bottom_m or pose[2] + r > window.top_m:
                    return 10.0  # forces a collision
        return 0.0

    def collisions_of(self, i: int) -> int:
        """Collisions drone i took part in: with obstacles and with other drones (0-based index)."""
        with_drones = sum(
            1 for e in self.collision_events
            if e["with"].startswith("drone") and (e["drone"] == i + 1 or e["with"] == f"drone{i + 1}")
        )
        return self.drones[i].collisions + with_drones

    def swarm_summary(self) -> dict:
        """The report's swarm-level safety keys."""
        return {
            "collisions": self.drone_drone_collisions + sum(s.collisions for s in self.drones),
            "drone_drone_collisions": self.drone_drone_collisions,
            "collision_events": self.collision_events[:100],
            "min_separation_m": self.min_separation_m if math.isfinite(self.min_separation_m) else None,
        }

    def per_drone(self, i: int) -> dict:
        s = self.drones[i]
        return {
            "localization_rms_m": math.sqrt(s.loc_sq / s.loc_n) if s.loc_n else None,
            "localization_max_m": s.loc_max_m if s.loc_n else None,
            "localization_yaw_rms_deg": math.degrees(math.sqrt(s.loc_yaw_sq / s.loc_n)) if s.loc_n else None,
            "odometry_rms_m": math.sqrt(s.odo_sq / s.odo_n) if s.odo_n else None,
            "min_obstacle_clearance_m": s.min_clearance_m if math.isfinite(s.min_clearance_m) else None,
            "obstacle_collisions": s.collisions,
            "flight_time_s": s.flight_time_s,
        }
