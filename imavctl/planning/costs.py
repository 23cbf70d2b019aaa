"""Potential-field edge costs: static obstacles, mapped obstacles, other drones.

Potential (a better-behaved equivalent of reference Sec. 4): with ``d`` the metric signed distance
to an obstacle's *inflated* surface, ``U(d) = 1 / (1 + exp(k d))`` (0.5 on the surface, ~0 far away)
and anything with ``d <= 0`` is blocked (the edge is removed, cost = inf). The original used
A = 1e10 on a dimensionless implicit function and summed the arc length of (s, U(s)); that makes
costs span 10 orders of magnitude. Here the cost of a segment is

    cost = integral over the segment of (1 + w * sum_obstacles U(d(s))) ds  >= its length,

so Euclidean distance is a consistent A* heuristic and A* is optimal for this cost. Because the
integrand is a sum over obstacles, each obstacle contributes an independent per-edge *column*
(integral and minimum clearance), cached by geometry on the roadmap.

The hot paths are numba kernels (``column_kernel``, ``segments_kernel`` / ``segment_eval``,
``add_column_kernel``) next to their numpy references (``column_reference``,
``evaluate_segments_reference``, ``field_sum_min``), which tests compare them with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from imavctl import messages
from imavctl.arena.geometry import ObstacleSet, wall_rectangles
from imavctl.arena.model import Arena
from imavctl.jit import njit, warmup
from imavctl.planning.roadmap import Roadmap

Array = NDArray[np.float64]


NEGLIGIBLE = 1e-4  # potentials below this are treated as zero when skipping far obstacles


def potential_reach_m(sharpness_per_m: float) -> float:
    """Distance beyond an inflated surface where U < NEGLIGIBLE (1.15 m at k = 8 /m)."""
    return math.log(1.0 / NEGLIGIBLE) / sharpness_per_m if sharpness_per_m > 0 else 1e9


def potential(d_m: Array, sharpness_per_m: float) -> Array:
    """U = 1 / (1 + exp(k d)); clipped exponent so far-away points give exactly ~0, never overflow."""
    return 1.0 / (1.0 + np.exp(np.minimum(sharpness_per_m * d_m, 60.0)))


KEY_RESOLUTION = 0.01


@dataclass(frozen=True, slots=True)
class Element:
    """One obstacle: a circle (cx, cy, r) or a rectangle (cx, cy, half_len, half_thick, ux, uy)."""

    name: str
    kind: str  # "circle" | "rect"
    params: tuple[float, ...]
    _key: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # the key is read several times per obstacle message: computed once
        object.__setattr__(
            self, "_key", (self.kind, *tuple(round(p / KEY_RESOLUTION) for p in self.params))
        )

    @property
    def key(self) -> tuple:
        """Geometry rounded to KEY_RESOLUTION: mapped obstacles jitter by millimetres between
        messages; changes below 1 cm neither re-cost the roadmap nor count as a map change."""
        return self._key


def elements_from_arena(
    arena: Arena, *, include_unknown_poles: bool = True, open_windows: set[str] | None = None
) -> list[Element]:
    """Poles and solid wall pieces (bounds excluded: the planner always adds them)."""
    out = [
        Element(p.name, "circle", (float(p.center[0]), float(p.center[1]), float(p.radius_m)))
        for p in arena.poles
        if include_unknown_poles or p.known
    ]
    for wall in arena.walls:
        for name, rect in wall_rectangles(wall, open_windows):
            out.append(Element(name, "rect", tuple(float(v) for v in rect)))
    return out


def elements_from_obstacles(obstacles: messages.Obstacles) -> list[Element]:
    """The obstacle detector's view (it replaces the a-priori map as a whole)."""
    out = [
        Element(p.name, "circle", (p.center_xy[0], p.center_xy[1], p.radius_m))
        for p in obstacles.poles
    ]
    for w in obstacles.walls:
        (x0, y0), (x1, y1) = w.start_xy, w.end_xy
        length = math.hypot(x1 - x0, y1 - y0)
        if length <= 1e-9:
            continue
        out.append(
            Element(
                w.name,
                "rect",
                (
                    (x0 + x1) / 2,
                    (y0 + y1) / 2,
                    length / 2,
                    w.thickness_m / 2,
                    (x1 - x0) / length,
                    (y1 - y0) / length,
                ),
            )
        )
    return out


def obstacle_set(
    elements: list[Element], bounds: tuple[float, float, float, float] | None
) -> ObstacleSet:
    circles = [e for e in elements if e.kind == "circle"]
    rects = [e for e in elements if e.kind == "rect"]
    return ObstacleSet(
        tuple(e.name for e in circles),
        np.array([e.params for e in circles], dtype=float).reshape(-1, 3),
        tuple(e.name for e in rects),
        np.array([e.params for e in rects], dtype=float).reshape(-1, 6),
        bounds,
    )


def column(
    roadmap: Roadmap, element: Element | None, sharpness_per_m: float
) -> tuple[Array, Array]:
    """(potential integral, minimum sampled distance to the inflated surface) per edge; cached.

    ``element`` None is the arena boundary.
    """
    key = ("bounds",) if element is None else element.key
    key = (*key, round(sharpness_per_m, 6))
    hit = roadmap.columns.get(key)
    if hit is not None:
        return hit
    result = column_values(roadmap, element, sharpness_per_m)
    roadmap.columns[key] = result
    return result


def column_values(
    roadmap: Roadmap, element: Element | None, sharpness_per_m: float
) -> tuple[Array, Array]:
    """:func:`column` uncached (compiled :func:`column_reference`)."""
    if element is None:
        kind, params = 0, np.array(roadmap.bounds, dtype=np.float64)
    else:
        kind, params = (
            (1 if element.kind == "circle" else 2),
            np.array(element.params, dtype=np.float64),
        )
    integral, minimum = np.empty(roadmap.n_edges), np.empty(roadmap.n_edges)
    column_kernel(
        roadmap.samples,
        roadmap.sample_start,
        roadmap.sample_weight,
        kind,
        params,
        roadmap.inflation_m,
        sharpness_per_m,
        integral,
        minimum,
    )
    return integral, minimum


def column_reference(
    roadmap: Roadmap, element: Element | None, sharpness_per_m: float
) -> tuple[Array, Array]:
    """:func:`column` in numpy, uncached: the documented reference for :func:`column_kernel`."""
    obs = ObstacleSet(bounds=roadmap.bounds) if element is None else obstacle_set([element], None)
    d = obs.distances(roadmap.samples)[:, 0] - roadmap.inflation_m
    u = potential(d, sharpness_per_m)
    integral = np.bincount(
        roadmap.sample_edge, weights=u * roadmap.sample_weight, minlength=roadmap.n_edges
    )
    minimum = np.minimum.reduceat(d, roadmap.sample_start)
    return integral, minimum


@njit
def column_kernel(
    samples,
    sample_start,
    sample_weight,
    kind,
    params,
    inflation_m,
    sharpness_per_m,
    out_integral,
    out_min,
):
    """One obstacle's column over every roadmap edge in one pass (a new mapped pole re-costs the
    ~53k samples; numpy needed ~10 full-size temporaries). ``kind``: 0 the bounds (x_min, x_max,
    y_min, y_max), 1 a circle (cx, cy, r), 2 a rectangle (cx, cy, half_len, half_thick, ux, uy);
    distances as ObstacleSet.distances."""
    n_edges = sample_start.shape[0]
    n_samples = samples.shape[0]
    for e in range(n_edges):
        stop = sample_start[e + 1] if e + 1 < n_edges else n_samples
        acc, low = 0.0, math.inf
        for i in range(sample_start[e], stop):
            x, y = samples[i, 0], samples[i, 1]
            if kind == 0:
                d = min(min(min(x - params[0], params[1] - x), y - params[2]), params[3] - y)
            elif kind == 1:
                d = math.hypot(x - params[0], y - params[1]) - params[2]
            else:
                dx, dy = x - params[0], y - params[1]
                along = abs(dx * params[4] + dy * params[5]) - params[2]
                across = abs(-dx * params[5] + dy * params[4]) - params[3]
                d = math.hypot(max(along, 0.0), max(across, 0.0)) + min(max(along, across), 0.0)
            d -= inflation_m
            acc += potential_scalar(d, sharpness_per_m) * sample_weight[i]
            low = min(low, d)
        out_integral[e], out_min[e] = acc, low


@njit
def add_column_kernel(total, blocking, integral, minimum, limit_m, index):
    """total += integral; edges first blocked (minimum <= limit) by this column get ``index``
    (one pass instead of four full-size numpy temporaries per obstacle)."""
    for e in range(total.shape[0]):
        total[e] += integral[e]
        if blocking[e] == -1 and minimum[e] <= limit_m:
            blocking[e] = index


@dataclass(eq=False)
class StaticCosts:
    """Edge costs for one set of static elements (+ bounds): reused while the obstacle set is unchanged."""

    elements: tuple[Element, ...]
    cost: Array  # (E,) length + w * integral; inf where blocked
    blocking: NDArray[
        np.int64
    ]  # (E,) index into elements of the blocking element (-1 none, -2 bounds)
    obstacles: ObstacleSet  # the same elements + bounds, for connections and shortcuts
    _cost_list: list[float] | None = None
    _adjacency_cost: Array | None = None

    def adjacency_cost(self, roadmap: Roadmap) -> Array:
        """cost[roadmap.adj_edge]: the compiled A* reads a node's edges contiguously; made on first use."""
        if self._adjacency_cost is None:
            self._adjacency_cost = np.ascontiguousarray(self.cost[roadmap.adj_edge])
        return self._adjacency_cost

    @property
    def cost_list(self) -> list[float]:
        """cost as a Python list (what the reference A* reads); made on first use."""
        if self._cost_list is None:
            self._cost_list = self.cost.tolist()
        return self._cost_list


def static_costs(
    roadmap: Roadmap, elements: list[Element], weight: float, sharpness_per_m: float
) -> StaticCosts:
    key = ("static", tuple(e.key for e in elements), round(weight, 6), round(sharpness_per_m, 6))
    hit = roadmap.static_sets.get(key)
    if hit is not None and tuple(e.name for e in hit.elements) == tuple(e.name for e in elements):
        return hit
    total = np.zeros(roadmap.n_edges)
    blocking = np.full(roadmap.n_edges, -1, dtype=np.int64)
    limit = roadmap.margin_m
    integral, minimum = column(roadmap, None, sharpness_per_m)
    add_column_kernel(total, blocking, integral, minimum, limit, -2)
    for k, element in enumerate(elements):
        integral, minimum = column(roadmap, element, sharpness_per_m)
        add_column_kernel(total, blocking, integral, minimum, limit, k)
    cost = roadmap.lengths + weight * total
    cost[blocking != -1] = np.inf
    result = StaticCosts(tuple(elements), cost, blocking, obstacle_set(elements, roadmap.bounds))
    roadmap.static_sets[key] = result
    return result


@dataclass(frozen=True, slots=True)
class DroneDisc:
    """Another drone as the planner sees it: keep-out radius already includes the inflation."""

    drone_id: int
    x: float
    y: float
    keepout_m: float


DRONE_REACH_M = 0.8  # the drones' potential is cut 0.8 m beyond the keep-out (U < 1.7e-3 at k = 8)


def drone_cost_list(
    roadmap: Roadmap,
    static: StaticCosts,
    drones: list[DroneDisc],
    weight: float,
    sharpness_per_m: float,
) -> list[float]:
    """The static cost list with the drones' potential added and their keep-outs blocked.

    Only edges near a drone are touched (midpoint spatial hash). Blocking uses the exact
    point-segment distance; the potential integral uses Simpson's rule on the edge (ends + middle).
    """
    if not drones:
        return static.cost_list
    parts = [roadmap.edges_near((q.x, q.y), q.keepout_m + DRONE_REACH_M) for q in drones]
    owner = np.repeat(np.arange(len(drones)), [len(p) for p in parts])
    idx = np.concatenate(parts)
    if len(idx) == 0:
        return static.cost_list
    disc = np.array([[q.x, q.y, q.keepout_m] for q in drones])[owner]  # (M, 3), all drones at once
    g = roadmap.edge_geom[idx]
    ax, ay, dx, dy = g[:, 0], g[:, 1], g[:, 2], g[:, 3]
    rx, ry = disc[:, 0] - ax, disc[:, 1] - ay  # drone relative to edge start
    t = np.clip((rx * dx + ry * dy) * g[:, 4], 0.0, 1.0)
    dist = np.hypot(t * dx - rx, t * dy - ry) - disc[:, 2]
    near = np.nonzero(dist < DRONE_REACH_M)[0]
    idx, dist, g, rx, ry, ko = idx[near], dist[near], g[near], rx[near], ry[near], disc[near, 2]
    dx, dy = g[:, 2], g[:, 3]
    d3 = (
        np.stack(
            [np.hypot(rx, ry), np.hypot(0.5 * dx - rx, 0.5 * dy - ry), np.hypot(dx - rx, dy - ry)]
        )
        - ko
    )
    u3 = potential(d3, sharpness_per_m)
    u = (u3[0] + 4.0 * u3[1] + u3[2]) * (weight / 6.0) * g[:, 5]  # Simpson's rule x length
    out = static.cost + np.bincount(idx, weights=u, minlength=roadmap.n_edges)
    out[idx[dist <= 0.0]] = math.inf
    return out.tolist()


def field_sum_min(
    points: Array, obstacles: ObstacleSet, inflation_m: float, sharpness_per_m: float
) -> tuple[Array, Array]:
    """(sum of potentials, min distance to an inflated surface) per point.

    Obstacles farther than the potential's reach from the points' bounding box are skipped: they
    can neither block nor add more than NEGLIGIBLE to the sum.
    """
    x = points[:, 0]
    y = points[:, 1]
    reach = inflation_m + potential_reach_m(sharpness_per_m)
    lo_x, hi_x = float(x.min()), float(x.max())
    lo_y, hi_y = float(y.min()), float(y.max())
    if obstacles.bounds:
        x_min, x_max, y_min, y_max = obstacles.bounds
        dmin = (
            np.minimum(np.minimum(x - x_min, x_max - x), np.minimum(y - y_min, y_max - y))
            - inflation_m
        )
        usum = potential(dmin, sharpness_per_m)
    else:
        dmin = np.full(len(points), np.inf)
        usum = np.zeros(len(points))
    c = obstacles.circles
    if len(c):
        pad = c[:, 2] + reach
        c = c[
            (c[:, 0] > lo_x - pad)
            & (c[:, 0] < hi_x + pad)
            & (c[:, 1] > lo_y - pad)
            & (c[:, 1] < hi_y + pad)
        ]
        if len(c):
            d = np.hypot(x[:, None] - c[None, :, 0], y[:, None] - c[None, :, 1]) - (
                c[None, :, 2] + inflation_m
            )
            usum = usum + potential(d, sharpness_per_m).sum(axis=1)
            dmin = np.minimum(dmin, d.min(axis=1))
    r = obstacles.rects
    if len(r):
        pad = r[:, 2] + r[:, 3] + reach
        r = r[
            (r[:, 0] > lo_x - pad)
            & (r[:, 0] < hi_x + pad)
            & (r[:, 1] > lo_y - pad)
            & (r[:, 1] < hi_y + pad)
        ]
        if len(r):
            dx = x[:, None] - r[None, :, 0]
            dy = y[:, None] - r[None, :, 1]
            along = np.abs(dx * r[None, :, 4] + dy * r[None, :, 5]) - r[None, :, 2]
            across = np.abs(dy * r[None, :, 4] - dx * r[None, :, 5]) - r[None, :, 3]
            d = (
                np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))
                + np.minimum(np.maximum(along, across), 0.0)
                - inflation_m
            )
            usum = usum + potential(d, sharpness_per_m).sum(axis=1)
            dmin = np.minimum(dmin, d.min(axis=1))
    return usum, dmin


@dataclass(frozen=True, slots=True)
class SegmentEval:
    cost: Array  # (M,)
    min_static: Array  # (M,) min sampled distance to inflated static surfaces
    min_drone: Array  # (M,) min sampled distance to drone keep-outs (inf if none)


def evaluate_segments_reference(
    starts: Array,
    ends: Array,
    obstacles: ObstacleSet,
    inflation_m: float,
    drones: list[DroneDisc],
    weight: float,
    sharpness_per_m: float,
    step_m: float,
) -> SegmentEval:
    """Cost and clearances of M straight segments, vectorized numpy: the documented reference
    for :func:`evaluate_segments` (same integrand as the roadmap).

    Each segment gets its own sample count (spacing <= step_m), all in one flat array.
    """
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    ends = np.atleast_2d(np.asarray(ends, dtype=float))
    if len(starts) == 1 and len(ends) > 1:
        starts = np.repeat(starts, len(ends), axis=0)
    m = len(ends)
    lengths = np.hypot(ends[:, 0] - starts[:, 0], ends[:, 1] - starts[:, 1])
    counts = np.maximum(2, np.ceil(lengths / step_m).astype(np.int64) + 1)
    first = np.zeros(m, dtype=np.int64)
    np.cumsum(counts[:-1], out=first[1:])
    seg = np.repeat(np.arange(m), counts)
    t = (np.arange(len(seg)) - first[seg]) / (counts[seg] - 1)
    flat = starts[seg] + (ends - starts)[seg] * t[:, None]
    usum, dmin = field_sum_min(flat, obstacles, inflation_m, sharpness_per_m)
    # drones: only those whose keep-out + reach touches the samples' bounding box; potential cut
    # DRONE_REACH_M beyond the keep-out, as in drone_cost_list
    lo_x, lo_y = float(flat[:, 0].min()), float(flat[:, 1].min())
    hi_x, hi_y = float(flat[:, 0].max()), float(flat[:, 1].max())
    near = [
        (q.x, q.y, q.keepout_m)
        for q in drones
        if lo_x - q.keepout_m - DRONE_REACH_M < q.x < hi_x + q.keepout_m + DRONE_REACH_M
        and lo_y - q.keepout_m - DRONE_REACH_M < q.y < hi_y + q.keepout_m + DRONE_REACH_M
    ]
    if near:
        c = np.array(near)
        dd = (
            np.hypot(flat[:, None, 0] - c[None, :, 0], flat[:, None, 1] - c[None, :, 1])
            - c[None, :, 2]
        )
        usum = usum + np.where(dd < DRONE_REACH_M, potential(dd, sharpness_per_m), 0.0).sum(axis=1)
        ddmin = np.minimum.reduceat(dd.min(axis=1), first)
    else:
        ddmin = np.full(m, np.inf)
    last = first + counts - 1
    trap = np.add.reduceat(usum, first) - 0.5 * (usum[first] + usum[last])
    mean_u = trap / (counts - 1)
    cost = lengths * (1.0 + weight * mean_u)
    seg_min = np.minimum.reduceat(dmin, first)
    return SegmentEval(cost, seg_min, ddmin)


# --- compiled kernels -------------------------------------------------------------------------
# numpy's per-call overhead on the planner's small batches (~60 segments of ~10 samples, ~15
# obstacles) was the cost, not the arithmetic: these kernels do the same sums in one call.


_U_CLIPPED = 1.0 / (1.0 + math.exp(60.0))  # the potential where the exponent is clipped


@njit
def potential_scalar(d_m: float, sharpness_per_m: float) -> float:
    """:func:`potential` for one distance (same clipped exponent; no exp call where it is clipped,
    the far half of the arena for most obstacles)."""
    z = sharpness_per_m * d_m
    if z >= 60.0:
        return _U_CLIPPED
    return 1.0 / (1.0 + math.exp(z))


@njit
def near_box(lo_x, lo_y, hi_x, hi_y, circles, rects, drones, inflation_m, sharpness_per_m):
    """Indices of the circles, rectangles and drones that count for samples in this box: the
    filter of :func:`field_sum_min` (potential reach) and of the drones (DRONE_REACH_M)."""
    reach = inflation_m + (
        math.log(1.0 / NEGLIGIBLE) / sharpness_per_m if sharpness_per_m > 0 else 1e9
    )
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
    return keep_c[:nc], keep_r[:nr], keep_q[:nq]


@njit
def segment_eval(
    sx,
    sy,
    ex,
    ey,
    circles,
    keep_c,
    rects,
    keep_r,
    bounds,
    has_bounds,
    drones,
    keep_q,
    inflation_m,
    weight,
    sharpness_per_m,
    step_m,
    static_floor,
    static_strict,
    drone_floor,
):
    """One segment of :func:`evaluate_segments_reference`: (cost, min static clearance, min drone
    clearance, complete). Stops early (complete False, cost inf) once a sample is closer than
    ``static_floor`` (at or below it if ``static_strict``) or at or below ``drone_floor`` from a
    drone: the caller only wanted to know whether the segment is free (-inf floors: never stop)."""
    vx, vy = ex - sx, ey - sy
    length = math.hypot(vx, vy)
    count = max(2, np.int64(math.ceil(length / step_m)) + 1)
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
            usum = potential_scalar(dmin, sharpness_per_m)
        else:
            dmin = math.inf
            usum = 0.0
        if keep_c.shape[0]:
            acc = 0.0
            for c in keep_c:
                d = math.hypot(x - circles[c, 0], y - circles[c, 1]) - (circles[c, 2] + inflation_m)
                acc += potential_scalar(d, sharpness_per_m)
                dmin = min(dmin, d)
            usum = usum + acc
        if keep_r.shape[0]:
            acc = 0.0
            for r in keep_r:
                dx, dy = x - rects[r, 0], y - rects[r, 1]
                along = abs(dx * rects[r, 4] + dy * rects[r, 5]) - rects[r, 2]
                across = abs(dy * rects[r, 4] - dx * rects[r, 5]) - rects[r, 3]
                d = (
                    math.hypot(max(along, 0.0), max(across, 0.0))
                    + min(max(along, across), 0.0)
                    - inflation_m
                )
                acc += potential_scalar(d, sharpness_per_m)
                dmin = min(dmin, d)
            usum = usum + acc
        seg_min = min(seg_min, dmin)
        if dmin < static_floor or (static_strict and dmin <= static_floor):
            return math.inf, seg_min, seg_drone, False
        if keep_q.shape[0]:
            acc = 0.0
            for q in keep_q:
                dd = math.hypot(x - drones[q, 0], y - drones[q, 1]) - drones[q, 2]
                if dd < DRONE_REACH_M:
                    acc += potential_scalar(dd, sharpness_per_m)
                seg_drone = min(seg_drone, dd)
            usum = usum + acc
            if seg_drone <= drone_floor:
                return math.inf, seg_min, seg_drone, False
        total += usum
        if k == 0:
            first_u = usum
        last_u = usum
    mean_u = (total - 0.5 * (first_u + last_u)) / (count - 1)
    return length * (1.0 + weight * mean_u), seg_min, seg_drone, True


@njit
def segments_kernel(
    starts,
    ends,
    circles,
    rects,
    bounds,
    has_bounds,
    inflation_m,
    drones,
    weight,
    sharpness_per_m,
    step_m,
    out_cost,
    out_min_static,
    out_min_drone,
):
    """:func:`evaluate_segments_reference` as one loop: the same samples (spacing <= step_m per
    segment), the same obstacle and drone filter on the bounding box of *all* samples, the same
    trapezoid mean; writes (cost, min static clearance, min drone clearance) per segment.

    ``starts`` may have one row for all ``ends``. ``drones`` is (D, 3): x, y, keep-out radius.
    """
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
    keep_c, keep_r, keep_q = near_box(
        lo_x, lo_y, hi_x, hi_y, circles, rects, drones, inflation_m, sharpness_per_m
    )
    for s in range(m):
        i = 0 if one_start else s
        cost, min_static, min_drone, _ = segment_eval(
            starts[i, 0],
            starts[i, 1],
            ends[s, 0],
            ends[s, 1],
            circles,
            keep_c,
            rects,
            keep_r,
            bounds,
            has_bounds,
            drones,
            keep_q,
            inflation_m,
            weight,
            sharpness_per_m,
            step_m,
            -math.inf,
            False,
            -math.inf,
        )
        out_cost[s], out_min_static[s], out_min_drone[s] = cost, min_static, min_drone


_NO_DRONES = np.zeros((0, 3))


def drone_array(drones: list[DroneDisc]) -> Array:
    """(D, 3) x, y, keep-out radius: the kernels' view of the other drones."""
    if not drones:
        return _NO_DRONES
    return np.array([(q.x, q.y, q.keepout_m) for q in drones], dtype=np.float64)


def obstacle_arrays(obstacles: ObstacleSet) -> tuple[Array, Array, Array, bool]:
    """(circles, rects, bounds, has bounds) as C-contiguous float64, cached on the (frozen) set."""
    hit = _OBSTACLE_ARRAYS.get(id(obstacles))
    if hit is not None and hit[0] is obstacles:
        return hit[1]
    arrays = (
        np.ascontiguousarray(obstacles.circles, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(obstacles.rects, dtype=np.float64).reshape(-1, 6),
        np.array(obstacles.bounds if obstacles.bounds else (0.0, 0.0, 0.0, 0.0), dtype=np.float64),
        bool(obstacles.bounds),
    )
    if len(_OBSTACLE_ARRAYS) > 64:
        _OBSTACLE_ARRAYS.clear()
    _OBSTACLE_ARRAYS[id(obstacles)] = (obstacles, arrays)
    return arrays


_OBSTACLE_ARRAYS: dict[int, tuple[ObstacleSet, tuple]] = {}


def evaluate_segments_arrays(
    starts: Array,
    ends: Array,
    obstacles: ObstacleSet,
    inflation_m: float,
    drones: Array,
    weight: float,
    sharpness_per_m: float,
    step_m: float,
) -> tuple[Array, Array, Array]:
    """:func:`evaluate_segments` on arrays (drones as :func:`drone_array`): (cost, min_static, min_drone)."""
    circles, rects, bounds, has_bounds = obstacle_arrays(obstacles)
    m = len(ends)
    cost, min_static, min_drone = np.empty(m), np.empty(m), np.empty(m)
    segments_kernel(
        starts,
        ends,
        circles,
        rects,
        bounds,
        has_bounds,
        inflation_m,
        drones,
        weight,
        sharpness_per_m,
        step_m,
        cost,
        min_static,
        min_drone,
    )
    return cost, min_static, min_drone


def evaluate_segments(
    starts: Array,
    ends: Array,
    obstacles: ObstacleSet,
    inflation_m: float,
    drones: list[DroneDisc],
    weight: float,
    sharpness_per_m: float,
    step_m: float,
) -> SegmentEval:
    """Cost and clearances of M straight segments (same integrand as the roadmap); compiled
    :func:`evaluate_segments_reference` (agrees to ~1e-12: only the summation order differs)."""
    starts = np.ascontiguousarray(np.atleast_2d(np.asarray(starts, dtype=np.float64)))
    ends = np.ascontiguousarray(np.atleast_2d(np.asarray(ends, dtype=np.float64)))
    return SegmentEval(
        *evaluate_segments_arrays(
            starts,
            ends,
            obstacles,
            inflation_m,
            drone_array(drones),
            weight,
            sharpness_per_m,
            step_m,
        )
    )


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
        0.5,
        [DroneDisc(1, 2.0, 0.0, 1.0)],
        4.0,
        8.0,
        0.1,
    )
    samples = np.array([[0.0, 0.0], [1.0, 0.0]])
    out = np.empty(1), np.empty(1)
    for kind, params in (
        (0, (-5.0, 5.0, -5.0, 5.0)),
        (1, (1.0, 1.0, 0.2)),
        (2, (3.0, 0.0, 1.0, 0.1, 1.0, 0.0)),
    ):
        column_kernel(
            samples,
            np.zeros(1, dtype=np.int64),
            np.full(2, 0.5),
            kind,
            np.array(params),
            0.5,
            8.0,
            *out,
        )
    add_column_kernel(np.zeros(1), np.full(1, -1, dtype=np.int64), out[0], out[1], 0.05, -2)
