"""Textbook truth geometry of a fleet over an arena (an oracle for tests, never production).

Written from the definitions in imavctl/analysis/metrics.py's docstrings, by brute force over a
whole sequence of frames, without the production code's obstacle tables:

- obstacle clearance of an airborne drone: the signed distance in the plane from its centre to
  the nearest pole (a disc), solid piece of wall (a rectangle: the wall minus its window
  openings) or the outside of the arena bounds, minus the drone radius; while its centre is over a
  window's opening (within half the wall's thickness plus the radius of the wall's centre line,
  between the opening's edges) also the vertical clearance to the wall below and above the
  opening. A collision is the start of a run of negative clearances among the drone's airborne
  samples;
- separation: the 3-D centre distance of every pair of drones that have flown (airborne now, or
  landed after flying); a drone-drone collision is the start of a run of distances below twice
  the radius;
- localization / odometry error: the 3-D distance (and yaw difference) of the estimate from the
  truth over the airborne samples that have one.

Rectangles are polygons here: the signed distance is the distance to the nearest edge, negative
inside (a convex point-in-polygon test), not the production code's box formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def _segment_distance(p, a, b) -> float:
    """Distance from point p to the segment a-b (all 2-D)."""
    ax, ay = b[0] - a[0], b[1] - a[1]
    t = ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / (ax * ax + ay * ay)
    t = min(1.0, max(0.0, t))
    return math.hypot(p[0] - (a[0] + t * ax), p[1] - (a[1] + t * ay))


def _polygon_signed_distance(p, corners) -> float:
    """Signed distance from p to a convex polygon (corners in order): negative inside."""
    n = len(corners)
    edges = [(corners[k], corners[(k + 1) % n]) for k in range(n)]
    d = min(_segment_distance(p, a, b) for a, b in edges)
    sides = [(b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) for a, b in edges]
    inside = all(s > 0 for s in sides) or all(s < 0 for s in sides)
    return -d if inside else d


def _solid_intervals(length_m: float, openings: list[tuple[float, float]]) -> list[tuple]:
    """[0, length_m] minus the union of the openings, as intervals."""
    solid = [(0.0, length_m)]
    for lo, hi in openings:
        cut = []
        for a, b in solid:
            if hi <= a or lo >= b:
                cut.append((a, b))
                continue
            if lo > a:
                cut.append((a, lo))
            if hi < b:
                cut.append((hi, b))
        solid = cut
    return solid


def wall_polygons(arena) -> list[list[tuple[float, float]]]:
    """The corners of every solid piece of every wall (all windows open: the truth)."""
    out = []
    for wall in arena.walls:
        (x0, y0), (x1, y1) = wall.start, wall.end
        length = math.hypot(x1 - x0, y1 - y0)
        ux, uy = (x1 - x0) / length, (y1 - y0) / length
        nx, ny = -uy * wall.thickness_m / 2, ux * wall.thickness_m / 2
        for a, b in _solid_intervals(length, [(w.from_m, w.to_m) for w in wall.windows]):
            pa = (x0 + ux * a, y0 + uy * a)
            pb = (x0 + ux * b, y0 + uy * b)
            out.append(
                [
                    (pa[0] + nx, pa[1] + ny),
                    (pb[0] + nx, pb[1] + ny),
                    (pb[0] - nx, pb[1] - ny),
                    (pa[0] - nx, pa[1] - ny),
                ]
            )
    return out


def obstacle_clearance_m(arena, x: float, y: float, z: float) -> float:
    """Signed clearance (m) of a drone centred at (x, y, z) to the arena's obstacles."""
    r = arena.drone.radius_m
    b = arena.bounds
    if b.x_min <= x <= b.x_max and b.y_min <= y <= b.y_max:
        bounds_d = min(x - b.x_min, b.x_max - x, y - b.y_min, b.y_max - y)
    else:  # the outside of the box is the obstacle: minus the distance to the box
        bounds_d = -math.hypot(
            max(b.x_min - x, 0.0, x - b.x_max), max(b.y_min - y, 0.0, y - b.y_max)
        )
    d = [bounds_d]
    d += [math.hypot(x - p.center[0], y - p.center[1]) - p.radius_m for p in arena.poles]
    d += [_polygon_signed_distance((x, y), poly) for poly in wall_polygons(arena)]
    c = min(d) - r
    for wall in arena.walls:
        (x0, y0), (x1, y1) = wall.start, wall.end
        length = math.hypot(x1 - x0, y1 - y0)
        along = ((x - x0) * (x1 - x0) + (y - y0) * (y1 - y0)) / length
        across = abs((x - x0) * (y1 - y0) - (y - y0) * (x1 - x0)) / length
        for w in wall.windows:
            if across < wall.thickness_m / 2 + r and w.from_m <= along <= w.to_m:
                c = min(c, z - r - w.bottom_m, w.top_m - z - r)
    return c


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _rising_edges(flags: list[bool]) -> list[int]:
    """Indices where a run of True starts."""
    return [k for k, f in enumerate(flags) if f and (k == 0 or not flags[k - 1])]


@dataclass
class Frame:
    t_s: float
    truth: list  # per drone (x, y, z, yaw, pitch, roll)
    airborne: list[bool]
    localized: list  # per drone pose or None
    odometry: list


@dataclass
class TruthFigures:
    per_drone: list[dict] = field(default_factory=list)
    min_separation_m: float | None = None
    drone_drone_collisions: int = 0
    collision_events: list[dict] = field(default_factory=list)
    margin_m: float = math.inf  # closest any clearance / separation came to its contact threshold


def truth_figures(arena, frames: list[Frame], sample_period_s: float) -> TruthFigures:
    """Every truth figure of SwarmMetrics over ``frames``, by brute force."""
    n = len(frames[0].truth)
    r = arena.drone.radius_m
    out = TruthFigures()
    for i in range(n):
        samples = [f for f in frames if f.airborne[i]]
        clear = [obstacle_clearance_m(arena, *f.truth[i][:3]) for f in samples]
        out.margin_m = min([out.margin_m] + [abs(c) for c in clear])
        starts = _rising_edges([c < 0.0 for c in clear])
        out.collision_events += [
            {"t_s": round(samples[k].t_s, 2), "drone": i + 1, "with": "obstacle"} for k in starts
        ]
        loc = [(f.localized[i], f.truth[i]) for f in samples if f.localized[i] is not None]
        odo = [(f.odometry[i], f.truth[i]) for f in samples if f.odometry[i] is not None]
        loc_e = [math.dist(e[:3], t[:3]) for e, t in loc]
        loc_yaw = [_wrap(e[3] - t[3]) for e, t in loc]
        odo_e = [math.dist(e[:3], t[:3]) for e, t in odo]
        out.per_drone.append(
            {
                "localization_rms_m": math.sqrt(sum(e * e for e in loc_e) / len(loc_e))
                if loc_e
                else None,
                "localization_max_m": max(loc_e) if loc_e else None,
                "localization_yaw_rms_deg": math.degrees(
                    math.sqrt(sum(e * e for e in loc_yaw) / len(loc_yaw))
                )
                if loc_yaw
                else None,
                "localization_samples": len(loc_e),
                "odometry_rms_m": math.sqrt(sum(e * e for e in odo_e) / len(odo_e))
                if odo_e
                else None,
                "min_obstacle_clearance_m": min(clear) if clear else None,
                "obstacle_collisions": len(starts),
                "flight_time_s": sample_period_s * len(samples),
            }
        )
    separations = []
    for i in range(n):
        for j in range(i + 1, n):
            distances, times = [], []
            for k, f in enumerate(frames):
                flown_i = any(g.airborne[i] for g in frames[: k + 1])
                flown_j = any(g.airborne[j] for g in frames[: k + 1])
                if flown_i and flown_j:
                    distances.append(math.dist(f.truth[i][:3], f.truth[j][:3]))
                    times.append(f.t_s)
            separations += distances
            out.margin_m = min([out.margin_m] + [abs(d - 2 * r) for d in distances])
            starts = _rising_edges([d < 2 * r for d in distances])
            out.drone_drone_collisions += len(starts)
            out.collision_events += [
                {"t_s": round(times[k], 2), "drone": i + 1, "with": f"drone{j + 1}"} for k in starts
            ]
    out.min_separation_m = min(separations) if separations else None
    return out
