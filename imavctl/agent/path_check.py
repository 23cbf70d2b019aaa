"""The trajectory planner's path check [ref §2.1]: how far the drone is from the path it flies,
what is left of that path, and whether another drone's keep-out covers the rest, in one
compiled call (:class:`imavctl.agent.trajectory_planner.TrajectoryPlanner` checks its path at
20 Hz, the paper's replan rules: off the path by more than the tolerance, or an obstacle on
what remains of it)."""

from __future__ import annotations

import math

import numpy as np

from imavctl.jit import njit, warmup

XY = tuple[float, float]


@njit
def point_segment(px, py, ax, ay, bx, by) -> tuple[float, float]:
    """(distance, t in [0, 1]) from the point p to the segment a -> b (m)."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = 0.0 if den <= 0.0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / den))
    return math.hypot(px - ax - t * dx, py - ay - t * dy), t


@njit
def closest_on_path(path, x, y):
    """(distance from (x, y) to the polyline ``path`` (n, 2), index of the first point after the
    closest point, the closest point's x, y): the rest of the path is that point, then
    ``path[index:]``."""
    n = path.shape[0]
    if n == 1:
        return math.hypot(path[0, 0] - x, path[0, 1] - y), 1, path[0, 0], path[0, 1]
    off, k0, t0 = math.inf, 0, 0.0
    for k in range(n - 1):
        d, t = point_segment(x, y, path[k, 0], path[k, 1], path[k + 1, 0], path[k + 1, 1])
        if d < off - 1e-12:
            off, k0, t0 = d, k, t
    ax, ay, bx, by = path[k0, 0], path[k0, 1], path[k0 + 1, 0], path[k0 + 1, 1]
    return off, k0 + 1, ax + t0 * (bx - ax), ay + t0 * (by - ay)


def remaining_path(path: list[XY], xy: XY) -> tuple[float, list[XY]]:
    """Distance (m) from ``xy`` to the polyline and the rest of it from the closest point on."""
    off, k0, px, py = closest_on_path(
        np.array(path, dtype=np.float64).reshape(-1, 2), float(xy[0]), float(xy[1])
    )
    if len(path) == 1:
        return off, [path[0]]
    return off, [(px, py), *path[k0:]]


@njit
def path_check_kernel(path, x, y, drones):
    """(distance from (x, y) to the path, whether a drone keep-out covers the rest of it), in one
    call (the planner checks its path at 20 Hz). ``drones`` is (D, 3): x, y, keep-out radius."""
    n = path.shape[0]
    off, k0, px, py = closest_on_path(path, x, y)
    # the rest: (x, y) -> (px, py) -> path[k0] -> ... -> path[n - 1]
    for q in range(drones.shape[0]):
        qx, qy, keepout = drones[q, 0], drones[q, 1], drones[q, 2]
        if point_segment(qx, qy, x, y, px, py)[0] < keepout:
            return off, True
        ax, ay = px, py
        for k in range(k0, n):
            if point_segment(qx, qy, ax, ay, path[k, 0], path[k, 1])[0] < keepout:
                return off, True
            ax, ay = path[k, 0], path[k, 1]
    return off, False


@warmup
def _warm() -> None:
    path_check_kernel(
        np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), 0.1, 0.1, np.array([[0.5, 0.5, 0.3]])
    )
