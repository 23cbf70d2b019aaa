"""Textbook distance from a point to a polyline (oracle for tests, never production).

The distance to a segment is the least of the distances to its two ends and, when the foot of
the perpendicular from the point falls between them, the length of that perpendicular (the
cross product over the segment's length); to a polyline, the least over its segments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise

Point = tuple[float, float]


def segment_distance(p: Point, a: Point, b: Point) -> float:
    """Distance from ``p`` to the segment ``a``-``b`` (a point when a == b)."""
    ends = min(math.dist(p, a), math.dist(p, b))
    length = math.dist(a, b)
    if length == 0.0:
        return ends
    along = ((p[0] - a[0]) * (b[0] - a[0]) + (p[1] - a[1]) * (b[1] - a[1])) / length
    if not 0.0 <= along <= length:
        return ends
    cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    return min(ends, abs(cross) / length)


def polyline_distance(p: Point, path: Sequence[Point]) -> float:
    """Distance from ``p`` to the polyline through ``path`` (>= 1 vertex; one: the vertex)."""
    if len(path) == 1:
        return math.dist(p, path[0])
    return min(segment_distance(p, a, b) for a, b in pairwise(path))
