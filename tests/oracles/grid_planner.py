"""Textbook grid planner: shortest paths in the inflated free space (an oracle for tests).

A fine grid (0.1 m) over the arena, a cell free when its centre is farther than the inflation from
every obstacle (the arena's own geometry, not the planner's), 16-connected moves (at most 2.7 %
longer than the true shortest path), Dijkstra with a binary heap.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from imavctl.arena.geometry import obstacles_from_arena

GRID_M = 0.1
_MOVES = [
    (1, 0),
    (0, 1),
    (-1, 0),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
    (2, 1),
    (1, 2),
    (-1, 2),
    (-2, 1),
    (-2, -1),
    (-1, -2),
    (1, -2),
    (2, -1),
]


class GridPlanner:
    """Fine-grid (0.1 m) shortest path in the inflated free space, 16-connected (<= 2.7 % long)."""

    def __init__(self, arena):
        self.obs = obstacles_from_arena(arena)
        self.infl = arena.drone.inflation_radius_m
        b = arena.bounds
        self.x0, self.y0 = b.x_min, b.y_min
        self.nx = round((b.x_max - b.x_min) / GRID_M) + 1
        self.ny = round((b.y_max - b.y_min) / GRID_M) + 1
        gx, gy = np.meshgrid(
            self.x0 + GRID_M * np.arange(self.nx),
            self.y0 + GRID_M * np.arange(self.ny),
            indexing="ij",
        )
        clear = self.obs.clearance(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(
            self.nx, self.ny
        )
        self.free = clear > self.infl
        self.clear = clear

    def cell(self, xy):
        return round((xy[0] - self.x0) / GRID_M), round((xy[1] - self.y0) / GRID_M)

    def length(self, start, goal) -> float:
        s, g = self.cell(start), self.cell(goal)
        free, nx, ny = self.free, self.nx, self.ny
        dist = {s: 0.0}
        heap = [(0.0, s)]
        steps = [(dx, dy, GRID_M * math.hypot(dx, dy)) for dx, dy in _MOVES]
        while heap:
            d, (i, j) = heapq.heappop(heap)
            if (i, j) == g:
                return d
            if d > dist[(i, j)]:
                continue
            for dx, dy, c in steps:
                a, b = i + dx, j + dy
                if 0 <= a < nx and 0 <= b < ny and free[a, b]:
                    sx, sy = (dx > 0) - (dx < 0), (dy > 0) - (dy < 0)
                    if abs(dx) == 2 and not (free[i + sx, j] and free[i + sx, j + dy]):
                        continue
                    if abs(dy) == 2 and not (free[i, j + sy] and free[i + dx, j + sy]):
                        continue
                    nd = d + c
                    if nd < dist.get((a, b), math.inf):
                        dist[(a, b)] = nd
                        heapq.heappush(heap, (nd, (a, b)))
        return math.inf
