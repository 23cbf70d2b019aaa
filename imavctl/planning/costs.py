"""Edge costs of the roadmap: static obstacles (poles, wall pieces, the bounds) and other drones.

The cost of an edge is the integral of (1 + w * sum of the obstacles' potentials) along it
(:mod:`imavctl.planning.field`), >= its length, so Euclidean distance is a consistent A*
heuristic. Because the integrand is a sum over obstacles, each obstacle contributes an
independent per-edge *column* (its potential integral and minimum sampled clearance), computed
once per geometry (:func:`column_kernel`) and cached on the roadmap: opening a window or mapping
a pole picks other columns, it does not rebuild anything. The other drones' potential is added
during the search, only to the edges A* relaxes (:mod:`imavctl.planning.astar`).

Why this potential: the original used A = 1e10 on a dimensionless implicit function and summed
the arc length of (s, U(s)), which makes costs span 10 orders of magnitude; a metric distance and
a bounded U keep them comparable with lengths.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.geometry import ObstacleSet, wall_rectangles
from imavctl.arena.model import Arena
from imavctl.jit import njit, warmup
from imavctl.planning.astar import Graph
from imavctl.planning.field import potential_scalar
from imavctl.planning.roadmap import LruCache, Roadmap

if TYPE_CHECKING:  # annotations only: validate need not import the message types
    from imavctl import messages

Array = NDArray[np.float64]
T = TypeVar("T")


KEY_RESOLUTION = 0.01
_KEY_STEPS_PER_M = 100  # 1 / KEY_RESOLUTION, an integer: k / 100 is the double nearest k cm


@dataclass(frozen=True, slots=True)
class Element:
    """One obstacle: a circle (cx, cy, r) or a rectangle (cx, cy, half_len, half_thick, ux, uy).

    ``params`` is the geometry on the KEY_RESOLUTION grid (the direction of a rectangle: its
    rounded components, normalised): everything costed from an element is a function of its key
    alone, so a cached column or cost set is the same whichever geometry of the same key was
    costed first (the validation's true pole, another drone's estimate, an earlier message).
    Positions given in whole centimetres are unchanged."""

    name: str
    kind: str  # "circle" | "rect"
    params: tuple[float, ...]
    _key: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # the key is read several times per obstacle message: computed once
        steps = tuple(round(p * _KEY_STEPS_PER_M) for p in self.params)
        snapped = [k / _KEY_STEPS_PER_M for k in steps]
        if self.kind == "rect":
            norm = math.hypot(steps[4], steps[5])
            snapped[4:6] = (steps[4] / norm, steps[5] / norm) if norm else self.params[4:6]
        object.__setattr__(self, "params", tuple(snapped))
        object.__setattr__(self, "_key", (self.kind, *steps))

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
    """The elements (and bounds) as an :class:`ObstacleSet` (distances, names of the nearest)."""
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
    """:func:`column` uncached: one pass of :func:`column_kernel` over the roadmap's samples."""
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
    """Edge costs for one set of static elements (+ bounds): reused while the obstacle set is
    unchanged. ``blocking`` (E,): index into ``elements`` of the element that blocks each edge
    (-1 none, -2 the bounds)."""

    elements: tuple[Element, ...]
    cost: Array  # (E,) length + w * integral (m); inf where blocked
    blocking: NDArray[np.int64]
    obstacles: ObstacleSet  # the same elements + bounds, for connections and shortcuts
    _graph: Graph | None = None
    _node_clearance: Array | None = None
    # answers of the pure searches over these costs (a route_lengths or plan_path call with
    # the very inputs of a recent one: a hovering drone's planner asks the same cycle after cycle)
    answers: LruCache = field(default_factory=lambda: LruCache(64))

    def graph(self, roadmap: Roadmap) -> Graph:
        """The roadmap with these costs as A* reads it (a node's edges contiguous: cost in
        adjacency order); made on first use."""
        if self._graph is None:
            self._graph = Graph(
                roadmap.adj_start,
                roadmap.adj_node,
                np.ascontiguousarray(self.cost[roadmap.adj_edge]),
                roadmap.adj_geom,
                roadmap.nodes,
                roadmap.node_landmarks,
            )
        return self._graph

    def answer(self, key: tuple, roadmap: Roadmap, compute: Callable[[], T]) -> T:
        """``compute()``'s answer, or the one a recent call with ``key`` on ``roadmap`` got (a
        pure search over these costs: the same inputs, the same answer)."""
        hit = self.answers.get(key)
        if hit is not None and hit[0] is roadmap:
            return hit[1]
        value = compute()
        self.answers[key] = (roadmap, value)
        return value

    def node_clearance(self, roadmap: Roadmap) -> Array:
        """(N,) clearance (m) of each roadmap node from these obstacles (computed on first use)."""
        if self._node_clearance is None:
            self._node_clearance = self.obstacles.clearance(roadmap.nodes)
        return self._node_clearance


def static_costs(
    roadmap: Roadmap, elements: list[Element], weight: float, sharpness_per_m: float
) -> StaticCosts:
    """The roadmap's edge costs with these static elements and the bounds (cached per geometry,
    weight and sharpness on the roadmap); an edge within half a sampling step of an inflated
    surface is blocked."""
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
    """Another drone as the planner sees it: a disc whose keep-out radius (m) already includes
    the inflation; x, y in m."""

    drone_id: int
    x: float
    y: float
    keepout_m: float


_NO_DRONES = np.zeros((0, 3))


def discs_key(drones: list[DroneDisc]) -> tuple:
    """The drones' figures (id, x, y, keep-out) as one flat tuple: a memo key hashed in C (a
    tuple of DroneDiscs hashes each through its Python ``__hash__``, on every lookup)."""
    return tuple([v for q in drones for v in (q.drone_id, q.x, q.y, q.keepout_m)])


def drone_array(drones: list[DroneDisc]) -> Array:
    """(D, 3) x, y, keep-out radius (m): the kernels' view of the other drones."""
    if not drones:
        return _NO_DRONES
    return np.array([(q.x, q.y, q.keepout_m) for q in drones], dtype=np.float64)


@warmup
def _warm() -> None:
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
