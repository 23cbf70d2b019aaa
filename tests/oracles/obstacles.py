"""Textbook obstacle detection from mapped markers (an oracle for tests, never production).

Written from the obstacle detector's rules (imavctl/agent/obstacle_detector.py docstring, and
docs/reference.md §4.6), without its hysteresis or caching: an unknown pole's centre is the mean,
over its mapped markers, of the point ``radius`` behind each marker along its inward normal; a
window's edges are the mean position along its wall of each edge's mapped markers, moved
``offset`` into the opening, once both edges have at least one mapped marker.
"""

from __future__ import annotations

import math


def pole_centres(arena, poses: dict[int, tuple]) -> dict[str, tuple[float, float]]:
    """Exact centre (x_m, y_m) of every unknown pole with at least one mapped marker."""
    out = {}
    for pole in arena.poles:
        if pole.known:
            continue
        pts = [
            (
                poses[m][0] - pole.radius_m * math.cos(poses[m][3]),
                poses[m][1] - pole.radius_m * math.sin(poses[m][3]),
            )
            for m in pole.marker_ids
            if m in poses
        ]
        if pts:
            out[pole.name] = (sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts))
    return out


def window_edges(arena, poses: dict[int, tuple], offset_m: float) -> dict[str, tuple[float, float]]:
    """Exact (from_m, to_m) along its wall of every unknown window both of whose edges are seen."""
    out = {}
    for wall in arena.walls:
        (x0, y0), (ux, uy) = wall.start, wall.direction
        for window in wall.windows:
            if window.known:
                continue
            left = [
                (poses[m][0] - x0) * ux + (poses[m][1] - y0) * uy
                for m in window.left_marker_ids
                if m in poses
            ]
            right = [
                (poses[m][0] - x0) * ux + (poses[m][1] - y0) * uy
                for m in window.right_marker_ids
                if m in poses
            ]
            if left and right:
                start = sum(left) / len(left) + offset_m
                stop = sum(right) / len(right) - offset_m
                if stop > start:
                    out[window.name] = (start, stop)
    return out
