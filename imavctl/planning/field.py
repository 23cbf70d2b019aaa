"""The potential field on straight segments, compiled: the cost and clearances of one segment.

With ``d`` the metric signed distance to an obstacle's *inflated* surface, the potential is
``U(d) = 1 / (1 + exp(k d))`` (0.5 on the surface, ~0 far away) and a segment's cost is

    cost = integral over the segment of (1 + w * sum_obstacles U(d(s))) ds  >= its length,

sampled every <= ``step_m`` (trapezoid rule). Obstacles whose potential cannot reach the samples
are skipped (:func:`near_box`). The start/goal connections and the shortcuts of the search
evaluate segments with :func:`segment_eval`; :func:`evaluate_segments` serves Python callers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.geometry import ObstacleSet
from imavctl.jit import njit, warmup

Array = NDArray[np.float64]
Index = NDArray[np.int64]

NEGLIGIBLE = 1e-4  # potentials below this are treated as zero when skipping far obstacles
DRONE_REACH_M = 0.8  # the drones' potential is cut 0.8 m beyond the keep-out (U < 1.7e-3 at k = 8)
_U_CLIPPED = 1.0 / (1.0 + math.exp(60.0))  # the potential where the exponent is clipped


class ObstacleArrays(NamedTuple):
    """Static obstacles as the kernels read them (C-contiguous float64)."""

    circles: Array  # (C, 3) cx, cy, r (m)
    rects: Array  # (R, 6) cx, cy, half length, half thickness (m), unit direction ux, uy
    bounds: Array  # (4,) x_min, x_max, y_min, y_max (m); unused if not has_bounds
    has_bounds: bool


class FieldParams(NamedTuple):
    """How the field is integrated along a segment."""

    inflation_m: float  # obstacles grow by this (the drone's radius + margin)
    weight: float  # w in the cost integrand
    sharpness_per_m: float  # k in U(d)
    step_m: float  # largest spacing of the samples on a segment


class Nearby(NamedTuple):
    """Indices of the circles, rectangles and drones that matter for some box of samples."""

    circles: Index
    rects: Index
    drones: Index


class SegmentEval(NamedTuple):
    """Per segment: cost, min sampled distance to inflated static surfaces and to drone keep-outs
    (inf if no drone), all in m."""

    cost: Array
    min_static: Array
    min_drone: Array


@njit
def potential_reach_m(sharpness_per_m: float) -> float:
    """Distance beyond an inflated surface where U < NEGLIGIBLE (1.15 m at k = 8 /m)."""
    return math.log(1.0 / NEGLIGIBLE) / sharpness_per_m if sharpness_per_m > 0 else 1e9


@njit
def potential_scalar(d_m: float, sharpness_per_m: float) -> float:
    """U(d) = 1 / (1 + exp(k d)), the exponent clipped at 60 (no overflow, no exp call in the far
    half of the arena for most obstacles)."""
    z = sharpness_per_m * d_m
    if z >= 60.0:
        return _U_CLIPPED
    return 1.0 / (1.0 + math.exp(z))


@njit
def near_box(lo_x, lo_y, hi_x, hi_y, obstacles, drones, field) -> Nearby:
    """The obstacles (potential reach + inflation) and drones (keep-out + DRONE_REACH_M) that can
    matter for samples inside the box [lo_x, hi_x] x [lo_y, hi_y]. ``drones``: (D, 3) x, y,
    keep-out radius (m)."""
    reach = field.inflation_m + potential_reach_m(field.sharpness_per_m)
    circles, rects = obstacles.circles, obstacles.rects
    keep_c = np.empty(circles.shape[0], dtype=np.int64)
    nc = 0
    for c in range(circles.shape[0]):
        pad = circles[c, 2] + reach
        if lo_x - pad < circles[c, 0] < hi_x + pad and lo_y - pad < circles[c, 1] < hi_y + pad:
            keep_c[nc] = c
            nc += 1
    keep_r = np.empty(rects.shape[0], dtype=np.int64)
    nr = 0
    for r in range(rects.shape[0]):
        pad = rects[r, 2] + rects[r, 3] + reach
        if lo_x - pad < rects[r, 0] < hi_x + pad and lo_y - pad < rects[r, 1] < hi_y + pad:
            keep_r[nr] = r
            nr += 1
    keep_q = np.empty(drones.shape[0], dtype=np.int64)
    nq = 0
    for q in range(drones.shape[0]):
        pad = drones[q, 2] + DRONE_REACH_M
        if lo_x - pad < drones[q, 0] < hi_x + pad and lo_y - pad < drones[q, 1] < hi_y + pad:
            keep_q[nq] = q
            nq += 1
    return Nearby(keep_c[:nc], keep_r[:nr], keep_q[:nq])


@njit
def segment_eval(sx, sy, ex, ey, obstacles, drones, near, field, static_floor, strict, drone_floor):
    """Cost and clearances of the segment (sx, sy) -> (ex, ey) (m), counting the obstacles and
    drones listed in ``near``: returns (cost, min static clearance, min drone clearance, complete).

    Stops early (complete False, cost inf) once a sample is closer than ``static_floor`` to a
    static surface (at or below it if ``strict``) or at or below ``drone_floor`` from a drone
    keep-out: the caller only wanted to know whether the segment is free (-inf: never stop).
    Callers pass ``strict`` as ``np.bool_(True)``/``np.bool_(False)``: a literal would compile this
    kernel (and the callers between) once per value.
    """
    # unpacked once: the loops below read plain arrays and floats
    circles, rects, bounds, has_bounds = (
        obstacles.circles,
        obstacles.rects,
        obstacles.bounds,
        obstacles.has_bounds,
    )
    near_c, near_r, near_q = near.circles, near.rects, near.drones
    inflation_m, sharpness = field.inflation_m, field.sharpness_per_m
    vx, vy = ex - sx, ey - sy
    length = math.hypot(vx, vy)
    count = max(2, np.int64(math.ceil(length / field.step_m)) + 1)
    total, first_u, last_u = 0.0, 0.0, 0.0
    seg_min, seg_drone = math.inf, math.inf
    for k in range(count):
        t = k / (count - 1)
        x, y = sx + vx * t, sy + vy * t
        if has_bounds:
            dmin = (
                min(min(x - bounds[0], bounds[1] - x), min(y - bounds[2], bounds[3] - y))
                - inflation_m
            )
            usum = potential_scalar(dmin, sharpness)
        else:
            dmin = math.inf
            usum = 0.0
        if near_c.shape[0]:
            acc = 0.0
            for c in near_c:
                d = math.hypot(x - circles[c, 0], y - circles[c, 1]) - (circles[c, 2] + inflation_m)
                acc += potential_scalar(d, sharpness)
                dmin = min(dmin, d)
            usum = usum + acc
        if near_r.shape[0]:
            acc = 0.0
            for r in near_r:
                dx, dy = x - rects[r, 0], y - rects[r, 1]
                along = abs(dx * rects[r, 4] + dy * rects[r, 5]) - rects[r, 2]
                across = abs(dy * rects[r, 4] - dx * rects[r, 5]) - rects[r, 3]
                d = (
                    math.hypot(max(along, 0.0), max(across, 0.0))
                    + min(max(along, across), 0.0)
                    - inflation_m
                )
                acc += potential_scalar(d, sharpness)
                dmin = min(dmin, d)
            usum = usum + acc
        seg_min = min(seg_min, dmin)
        if dmin < static_floor or (strict and dmin <= static_floor):
            return math.inf, seg_min, seg_drone, False
        if near_q.shape[0]:
            acc = 0.0
            for q in near_q:
                dd = math.hypot(x - drones[q, 0], y - drones[q, 1]) - drones[q, 2]
                if dd < DRONE_REACH_M:
                    acc += potential_scalar(dd, sharpness)
                seg_drone = min(seg_drone, dd)
            usum = usum + acc
            if seg_drone <= drone_floor:
                return math.inf, seg_min, seg_drone, False
        total += usum
        if k == 0:
            first_u = usum
        last_u = usum
    mean_u = (total - 0.5 * (first_u + last_u)) / (count - 1)
    return length * (1.0 + field.weight * mean_u), seg_min, seg_drone, True


@njit
def segments_kernel(starts, ends, obstacles, drones, field, out_cost, out_static, out_drone):
    """:func:`segment_eval` for every row of ``ends`` (``starts``: one row per end, or one for
    all), with the obstacles and drones near the box of *all* segments; writes the outputs."""
    m = ends.shape[0]
    one_start = starts.shape[0] == 1 and m > 1
    lo_x, lo_y, hi_x, hi_y = math.inf, math.inf, -math.inf, -math.inf
    for s in range(m):
        i = 0 if one_start else s
        sx, sy = starts[i, 0], starts[i, 1]
        # samples are sx + (ex - sx) t, monotone in t: the extremes are t = 0 and t = 1
        lx, ly = sx + (ends[s, 0] - sx), sy + (ends[s, 1] - sy)
        lo_x, hi_x = min(lo_x, sx, lx), max(hi_x, sx, lx)
        lo_y, hi_y = min(lo_y, sy, ly), max(hi_y, sy, ly)
    near = near_box(lo_x, lo_y, hi_x, hi_y, obstacles, drones, field)
    for s in range(m):
        i = 0 if one_start else s
        cost, min_static, min_drone, _ = segment_eval(
            starts[i, 0],
            starts[i, 1],
            ends[s, 0],
            ends[s, 1],
            obstacles,
            drones,
            near,
            field,
            -math.inf,
            np.bool_(False),
            -math.inf,
        )
        out_cost[s], out_static[s], out_drone[s] = cost, min_static, min_drone


_OBSTACLE_ARRAYS: dict[int, tuple[ObstacleSet, ObstacleArrays]] = {}


def obstacle_arrays(obstacles: ObstacleSet) -> ObstacleArrays:
    """The kernels' view of an obstacle set, cached on the (frozen) set."""
    hit = _OBSTACLE_ARRAYS.get(id(obstacles))
    if hit is not None and hit[0] is obstacles:
        return hit[1]
    arrays = ObstacleArrays(
        np.ascontiguousarray(obstacles.circles, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(obstacles.rects, dtype=np.float64).reshape(-1, 6),
        np.array(obstacles.bounds if obstacles.bounds else (0.0, 0.0, 0.0, 0.0), dtype=np.float64),
        bool(obstacles.bounds),
    )
    if len(_OBSTACLE_ARRAYS) > 64:
        _OBSTACLE_ARRAYS.clear()
    _OBSTACLE_ARRAYS[id(obstacles)] = (obstacles, arrays)
    return arrays


def evaluate_segments(
    starts: Array, ends: Array, obstacles: ObstacleSet, drones: Array, field: FieldParams
) -> SegmentEval:
    """Cost and clearances of M straight segments (the roadmap's integrand).

    Parameters
    ----------
    starts, ends
        (M, 2) segment ends in m; ``starts`` may have one row for all ends.
    obstacles
        The static obstacles (and bounds).
    drones
        (D, 3) other drones: x, y, keep-out radius (m).
    field
        Inflation, weight, sharpness and sampling step.
    """
    starts = np.ascontiguousarray(np.atleast_2d(np.asarray(starts, dtype=np.float64)))
    ends = np.ascontiguousarray(np.atleast_2d(np.asarray(ends, dtype=np.float64)))
    m = len(ends)
    out = SegmentEval(np.empty(m), np.empty(m), np.empty(m))
    segments_kernel(starts, ends, obstacle_arrays(obstacles), drones, field, *out)
    return out


@warmup
def _warm() -> None:
    obs = ObstacleSet(
        ("p",),
        np.array([[1.0, 1.0, 0.2]]),
        ("w",),
        np.array([[3.0, 0.0, 1.0, 0.1, 1.0, 0.0]]),
        (-5.0, 5.0, -5.0, 5.0),
    )
    evaluate_segments(
        np.zeros((1, 2)),
        np.array([[2.0, 2.0], [0.5, -1.0]]),
        obs,
        np.array([[2.0, 0.0, 1.0]]),
        FieldParams(0.5, 4.0, 8.0, 0.1),
    )
