"""Vectorized clearance queries against an arena's obstacles (circles, rectangles, bounds).

``clearance`` is the signed distance from a point to the nearest obstacle surface (negative
inside), before inflation; a point is free for the drone when clearance > inflation radius.
Used by validate, the planner (roadmap + costs) and the simulator's collision metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.model import Arena, Wall
from imavctl.jit import njit, warmup

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ObstacleSet:
    """Obstacles in the plane. Circles: (cx, cy, r). Rectangles: centre, half sizes, direction."""

    circle_names: tuple[str, ...] = ()
    circles: Array = field(default_factory=lambda: np.zeros((0, 3)))
    rect_names: tuple[str, ...] = ()
    rects: Array = field(
        default_factory=lambda: np.zeros((0, 6))
    )  # cx, cy, half_len, half_thick, ux, uy
    bounds: tuple[float, float, float, float] | None = None  # x_min, x_max, y_min, y_max

    @property
    def names(self) -> tuple[str, ...]:
        return self.circle_names + self.rect_names + (("arena boundary",) if self.bounds else ())

    def distances(self, points: Array) -> Array:
        """(K, n_obstacles) signed distances from each point to each obstacle (bounds last)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        columns = []
        if len(self.circles):
            d = pts[:, None, :] - self.circles[None, :, :2]
            columns.append(np.hypot(d[..., 0], d[..., 1]) - self.circles[None, :, 2])
        if len(self.rects):
            r = self.rects
            dx = pts[:, None, 0] - r[None, :, 0]
            dy = pts[:, None, 1] - r[None, :, 1]
            along = np.abs(dx * r[None, :, 4] + dy * r[None, :, 5]) - r[None, :, 2]
            across = np.abs(-dx * r[None, :, 5] + dy * r[None, :, 4]) - r[None, :, 3]
            outside = np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))
            inside = np.minimum(np.maximum(along, across), 0.0)
            columns.append(outside + inside)
        if self.bounds:
            x_min, x_max, y_min, y_max = self.bounds
            inner = np.minimum.reduce(
                [pts[:, 0] - x_min, x_max - pts[:, 0], pts[:, 1] - y_min, y_max - pts[:, 1]]
            )
            columns.append(inner[:, None])
        if not columns:
            return np.full((len(pts), 0), np.inf)
        return np.concatenate(columns, axis=1)

    def clearance(self, points: Array) -> Array:
        """(K,) signed distance to the nearest obstacle (inf if there is none)."""
        d = self.distances(points)
        return d.min(axis=1) if d.shape[1] else np.full(len(d), np.inf)

    def point_clearance(self, x: float, y: float) -> float:
        """``clearance`` of the one point (x, y) (m), the same number in one compiled call: the
        planner asks it of the drone's position every cycle."""
        x_min, x_max, y_min, y_max = (float(b) for b in self.bounds or (-np.inf, np.inf) * 2)
        return _point_clearance_k(
            float(x), float(y), self.circles, self.rects, x_min, x_max, y_min, y_max
        )  # floats: one compiled signature

    def nearest(self, points: Array) -> tuple[Array, list[str]]:
        d = self.distances(points)
        if not d.shape[1]:
            return np.full(len(d), np.inf), ["" for _ in range(len(d))]
        idx = d.argmin(axis=1)
        names = self.names
        return d[np.arange(len(d)), idx], [names[i] for i in idx]

    def segment_clearance(
        self, start: tuple[float, float], end: tuple[float, float], step_m: float = 0.02
    ) -> tuple[float, tuple[float, float], str]:
        """Minimum clearance along a segment: (clearance, where, obstacle name)."""
        length = math.dist(start, end)
        n = max(2, math.ceil(length / step_m) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts = np.asarray(start, dtype=float) * (1 - t) + np.asarray(end, dtype=float) * t
        values, names = self.nearest(pts)
        k = int(values.argmin())
        return float(values[k]), (float(pts[k, 0]), float(pts[k, 1])), names[k]


@njit
def _point_clearance_k(x, y, circles, rects, x_min, x_max, y_min, y_max) -> float:
    """``ObstacleSet.distances``'s arithmetic for one point, reduced to its minimum (no bounds:
    infinite ones, which never win)."""
    best = min(x - x_min, x_max - x, y - y_min, y_max - y)
    for i in range(circles.shape[0]):
        best = min(best, np.hypot(x - circles[i, 0], y - circles[i, 1]) - circles[i, 2])
    for i in range(rects.shape[0]):
        dx, dy = x - rects[i, 0], y - rects[i, 1]
        along = abs(dx * rects[i, 4] + dy * rects[i, 5]) - rects[i, 2]
        across = abs(-dx * rects[i, 5] + dy * rects[i, 4]) - rects[i, 3]
        outside = np.hypot(max(along, 0.0), max(across, 0.0))
        best = min(best, outside + min(max(along, across), 0.0))
    return best


@warmup
def _warm() -> None:
    ObstacleSet(
        circles=np.ones((1, 3)), rects=np.ones((1, 6)), bounds=(0.0, 1.0, 0.0, 1.0)
    ).point_clearance(0.5, 0.5)


def wall_rectangles(
    wall: Wall, open_windows: set[str] | None = None
) -> list[tuple[str, tuple[float, ...]]]:
    """Solid pieces of a wall as rectangles; ``open_windows`` None means every window is open."""
    windows = [w for w in wall.windows if open_windows is None or w.name in open_windows]
    ux, uy = wall.direction
    rects: list[tuple[str, tuple[float, ...]]] = []
    for a, b in wall.solid_pieces(windows):
        cx, cy = wall.point_at((a + b) / 2.0)
        label = wall.name if len(wall.windows) == 0 else f"{wall.name} (x-along {a:.2f}-{b:.2f} m)"
        rects.append((label, (cx, cy, (b - a) / 2.0, wall.thickness_m / 2.0, ux, uy)))
    return rects


def obstacles_from_arena(
    arena: Arena,
    *,
    include_unknown_poles: bool = True,
    open_windows: set[str] | None = None,
    include_bounds: bool = True,
    include_poles: bool = True,
) -> ObstacleSet:
    """The arena's obstacles. Ground truth by default (all poles, all windows open).

    An agent's a-priori map is ``include_unknown_poles=False`` and ``open_windows`` = the known
    windows; the obstacle detector adds what it maps.
    """
    poles = [p for p in arena.poles if include_poles and (include_unknown_poles or p.known)]
    circles = np.array([[p.center[0], p.center[1], p.radius_m] for p in poles]).reshape(-1, 3)
    rect_names, rects = [], []
    for wall in arena.walls:
        for name, rect in wall_rectangles(wall, open_windows):
            rect_names.append(name)
            rects.append(rect)
    b = arena.bounds
    return ObstacleSet(
        tuple(p.name for p in poles),
        circles,
        tuple(rect_names),
        np.array(rects, dtype=float).reshape(-1, 6),
        (b.x_min, b.x_max, b.y_min, b.y_max) if include_bounds else None,
    )


def known_windows(arena: Arena) -> set[str]:
    return {w.name for _, w in arena.windows if w.known}
