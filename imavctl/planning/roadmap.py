"""PRM roadmap: nodes + k-nearest edges, built once per arena, with per-edge sample points.

Why this shape (the original [ref §4.2] sampled 3500 uniform + 500 window nodes, 5 nearest,
and let the cost function reject collisions): a *jittered grid* covers the free space evenly with
fewer nodes (about 1500 on the IMAV arena at a 0.40 m pitch), so A* stays in the low milliseconds;
dense patches through every window and rings around every pole give the narrow passages enough
nodes; k = 10 nearest neighbours keep the graph connected with near-straight paths.

Everything static is precomputed: edge lengths, sample points every <= ``sample_step_m`` along each
edge, and (lazily, cached per geometry) one *column* per obstacle element: its potential integral
and its minimum sampled clearance on every edge. Opening a window or mapping a pole is therefore a
different choice of columns, not a rebuild. Edges that cross the always-solid part of a wall or
leave the bounds (inflated) are dropped at build time: they can never be flown.
"""

from __future__ import annotations

import heapq
import io
import json
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from imavctl.arena.geometry import ObstacleSet, obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.cache import cache_dir, code_digest, key_of, write_atomic
from imavctl.config import FiniteFloat, StrictModel

Array = NDArray[np.float64]


class RoadmapConfig(StrictModel):
    """Roadmap density and sampling (defaults chosen for a <= 5 ms replan on the IMAV arena)."""

    seed: int = Field(
        default=0, description="numpy Generator seed for the grid jitter (deterministic)"
    )
    spacing_m: FiniteFloat = Field(
        default=0.40,
        gt=0.05,
        description="jittered-grid pitch; the original used 3500 uniform nodes",
    )
    jitter: FiniteFloat = Field(
        default=0.5, ge=0.0, le=1.0, description="jitter as a fraction of the pitch"
    )
    k_neighbours: int = Field(
        default=10, ge=2, le=40, description="k nearest neighbours per node (original: 5)"
    )
    window_nodes: bool = Field(
        default=True,
        description="dense node patch through each window (original: 500 in the big-window box)",
    )
    window_reach_m: FiniteFloat = Field(
        default=1.6, gt=0.0, description="patch extent on each side of the wall"
    )
    window_step_m: FiniteFloat = Field(
        default=0.20, gt=0.01, description="patch pitch along the window normal"
    )
    pole_rings: bool = Field(default=True, description="two rings of nodes around each pole")
    sample_step_m: FiniteFloat = Field(
        default=0.10,
        gt=0.005,
        description="edge sampling step (original STEP_SIZE_IN_INTEGRATION_S 0.1 m)",
    )
    landmarks: int = Field(
        default=8,
        ge=0,
        le=32,
        description="ALT landmarks (farthest-point) for the A* heuristic; 0 = Euclidean only",
    )


class LruCache:
    """A small bounded cache: mapped obstacles jitter, so geometry keys keep coming; old ones go."""

    def __init__(self, max_items: int):
        self.max_items = max_items
        self._data: OrderedDict = OrderedDict()

    def get(self, key):
        value = self._data.get(key)
        if value is not None:
            self._data.move_to_end(key)
        return value

    def __setitem__(self, key, value) -> None:
        self._data[key] = value
        self._data.move_to_end(key)
        while len(self._data) > self.max_items:
            self._data.popitem(last=False)

    def __len__(self) -> int:
        return len(self._data)


@dataclass(eq=False)
class Roadmap:
    """The graph and its static per-edge data. ``columns`` caches obstacle columns by geometry."""

    config: RoadmapConfig
    inflation_m: float
    bounds: tuple[float, float, float, float]
    nodes: Array  # (N, 2) m
    edges: NDArray[np.int64]  # (E, 2), i < j
    lengths: Array  # (E,) m
    adjacency: list[list[tuple[int, int]]]  # node -> [(neighbour, edge)]
    samples: Array  # (S, 2) m, contiguous per edge
    sample_weight: Array  # (S,) trapezoid weights: sum(U * w) = integral of U along the edge
    sample_start: NDArray[np.int64]  # (E,) first sample of each edge
    nodes_list: list[tuple[float, float]]  # nodes as tuples (the path's points)
    edge_geom: Array  # (E, 6) ax, ay, dx, dy (m), 1/len^2, len (m)
    # ``adjacency`` as CSR arrays for the compiled A*: node u's (neighbour, edge) pairs are
    # adj_node/adj_edge[adj_start[u]:adj_start[u + 1]], in the same order
    adj_start: NDArray[np.int64]
    adj_node: NDArray[np.int64]
    adj_edge: NDArray[np.int64]
    adj_geom: Array  # edge_geom[adj_edge]
    node_landmarks: Array  # (N, L) length-graph distance of each node to each ALT landmark
    columns: LruCache = field(default_factory=lambda: LruCache(256))  # obstacle columns, ~130 kB
    static_sets: LruCache = field(default_factory=lambda: LruCache(16))  # StaticCosts per set

    @property
    def margin_m(self) -> float:
        """Clearance is 1-Lipschitz, so between samples it can dip by at most half a step."""
        return self.config.sample_step_m / 2.0

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def n_edges(self) -> int:
        return len(self.edges)


def _sample_edges(nodes: Array, edges: NDArray[np.int64], step_m: float):
    p0 = nodes[edges[:, 0]]
    p1 = nodes[edges[:, 1]]
    lengths = np.hypot(*(p1 - p0).T)
    counts = np.maximum(2, np.ceil(lengths / step_m).astype(np.int64) + 1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    sample_edge = np.repeat(np.arange(len(edges), dtype=np.int64), counts)
    offset = np.arange(int(counts.sum()), dtype=np.int64) - starts[sample_edge]
    t = (offset / (counts[sample_edge] - 1))[:, None]
    samples = p0[sample_edge] * (1.0 - t) + p1[sample_edge] * t
    # trapezoid weights: the integral no longer depends on how finely an edge is sampled
    weight = (lengths / (counts - 1))[sample_edge]
    ends = np.concatenate([starts, starts + counts - 1])
    weight[ends] *= 0.5
    return lengths, samples, weight, starts


def _knn_pairs(nodes: Array, k: int) -> NDArray[np.int64]:
    n = len(nodes)
    k = min(k, n - 1)
    pairs = []
    chunk = 1024
    for a in range(0, n, chunk):
        block = nodes[a : a + chunk]
        d2 = ((block[:, None, :] - nodes[None, :, :]) ** 2).sum(axis=2)
        d2[np.arange(len(block)), np.arange(a, a + len(block))] = np.inf
        idx = np.argpartition(d2, k - 1, axis=1)[:, :k]
        rows = np.repeat(np.arange(a, a + len(block)), k)
        pairs.append(np.stack([rows, idx.ravel()], axis=1))
    p = np.concatenate(pairs)
    p = np.sort(p, axis=1)
    code = np.unique(p[:, 0] * n + p[:, 1])
    return np.stack([code // n, code % n], axis=1).astype(np.int64)


def sample_nodes(arena: Arena, config: RoadmapConfig) -> Array:
    """Jittered grid over the inflated bounds + window patches + pole rings (deterministic per seed)."""
    rng = np.random.default_rng(config.seed)
    infl = arena.drone.inflation_radius_m
    b = arena.bounds
    lo_x, hi_x, lo_y, hi_y = b.x_min + infl, b.x_max - infl, b.y_min + infl, b.y_max - infl
    s = config.spacing_m
    nx = max(2, round((hi_x - lo_x) / s) + 1)
    ny = max(2, round((hi_y - lo_y) / s) + 1)
    gx, gy = np.meshgrid(np.linspace(lo_x, hi_x, nx), np.linspace(lo_y, hi_y, ny))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    pts = pts + rng.uniform(-0.5, 0.5, pts.shape) * config.jitter * s
    parts = [pts]
    if config.window_nodes:
        for wall, window in arena.windows:
            ux, uy = wall.direction
            centre = (window.from_m + window.to_m) / 2.0
            half_free = window.width_m / 2.0 - infl
            along = (
                np.linspace(-0.8 * half_free, 0.8 * half_free, 3)
                if half_free > 0.0
                else np.zeros(1)
            )
            normal = np.arange(
                -config.window_reach_m, config.window_reach_m + 1e-9, config.window_step_m
            )
            for a in along:
                cx, cy = wall.point_at(centre + a)
                parts.append(np.stack([cx - uy * normal, cy + ux * normal], axis=1))
    if config.pole_rings:
        for k, pole in enumerate(arena.poles):
            for ring, count in ((0.15, 8), (0.45, 12)):
                r = pole.radius_m + infl + ring
                ang = np.arange(count) * (2 * math.pi / count) + 0.3 * k + ring
                parts.append(
                    np.stack(
                        [pole.center[0] + r * np.cos(ang), pole.center[1] + r * np.sin(ang)], axis=1
                    )
                )
    pts = np.concatenate(parts)
    pts[:, 0] = np.clip(pts[:, 0], lo_x, hi_x)
    pts[:, 1] = np.clip(pts[:, 1], lo_y, hi_y)
    return pts


def always_solid(arena: Arena, include_bounds: bool = True) -> ObstacleSet:
    """What blocks under any knowledge: wall pieces with every window open (and the bounds)."""
    return obstacles_from_arena(
        arena, include_poles=False, open_windows=None, include_bounds=include_bounds
    )


UNREACHABLE_M = 1e6  # stands in for inf in landmark distances (keeps the ALT arithmetic finite)


def dijkstra_lengths(
    adjacency: list[list[tuple[int, int]]], lengths: list[float], source: int
) -> list[float]:
    """Graph distances (edge lengths) from ``source`` to every node."""
    dist = [math.inf] * len(adjacency)
    dist[source] = 0.0
    heap = [(0.0, source)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v, e in adjacency[u]:
            nd = d + lengths[e]
            if nd < dist[v]:
                dist[v] = nd
                heapq.heappush(heap, (nd, v))
    return dist


def landmark_distances(adjacency, lengths: Array, count: int) -> Array:
    """ALT landmarks by farthest-point selection on the length graph (all windows open: the
    cheapest any obstacle knowledge can make it, so the bounds hold for every cost set)."""
    n = len(adjacency)
    if count == 0 or n == 0:
        return np.zeros((0, n))
    lens = lengths.tolist()
    rows = []
    seed = 0
    closest = np.full(n, np.inf)
    for _ in range(count):
        d = np.array(dijkstra_lengths(adjacency, lens, seed))
        d[~np.isfinite(d)] = UNREACHABLE_M
        rows.append(d)
        closest = np.minimum(closest, np.where(d >= UNREACHABLE_M, -1.0, d))
        seed = int(np.argmax(closest))
    return np.array(rows)


def adjacency_csr(
    adjacency: list[list[tuple[int, int]]],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(start, neighbour, edge) CSR arrays of an adjacency list, keeping each node's order."""
    start = np.zeros(len(adjacency) + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(a) for a in adjacency])
    flat = [pair for a in adjacency for pair in a]
    pairs = np.array(flat, dtype=np.int64).reshape(-1, 2)
    return start, np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])


def _adjacency(n_nodes: int, edges: NDArray[np.int64]) -> list[list[tuple[int, int]]]:
    """node -> [(neighbour, edge)], in edge order."""
    adjacency: list[list[tuple[int, int]]] = [[] for _ in range(n_nodes)]
    for e, (i, j) in enumerate(edges.tolist()):
        adjacency[i].append((j, e))
        adjacency[j].append((i, e))
    return adjacency


def build_roadmap(arena: Arena, config: RoadmapConfig | None = None) -> Roadmap:
    """Build the arena's roadmap (no cache; see :func:`get_roadmap`).

    Parameters
    ----------
    arena
        The arena: bounds, walls with their windows, poles, the drone's inflation radius (m).
    config
        Density and sampling; default :class:`RoadmapConfig`.

    Returns
    -------
    Roadmap
        Nodes at least the inflation + half a sampling step from every always-solid wall piece
        and the bounds, k-nearest-neighbour edges that keep that clearance along their whole
        length, their samples (every <= ``sample_step_m``), CSR adjacency and ALT landmarks.
    """
    config = config or RoadmapConfig()
    infl = arena.drone.inflation_radius_m
    step = config.sample_step_m
    margin = step / 2.0
    solid = always_solid(arena)
    nodes = sample_nodes(arena, config)
    nodes = nodes[solid.clearance(nodes) > infl + margin]
    # Drop near-duplicates (window patches overlap the grid) so k-NN edges stay useful.
    q = np.round(nodes / 0.05).astype(np.int64)
    _, first = np.unique(q[:, 0] * 1_000_003 + q[:, 1], return_index=True)
    nodes = nodes[np.sort(first)]
    edges = _knn_pairs(nodes, config.k_neighbours)
    lengths, samples, weight, starts = _sample_edges(nodes, edges, step)
    edge_min = np.minimum.reduceat(solid.clearance(samples), starts)
    edges = edges[edge_min > infl + margin]
    lengths, samples, weight, starts = _sample_edges(nodes, edges, step)
    adjacency = _adjacency(len(nodes), edges)
    edge_geom = np.column_stack(
        [
            nodes[edges[:, 0]],
            nodes[edges[:, 1]] - nodes[edges[:, 0]],
            1.0 / np.maximum(lengths, 1e-12) ** 2,
            lengths,
        ]
    )
    adj_start, adj_node, adj_edge = adjacency_csr(adjacency)
    landmarks = landmark_distances(adjacency, lengths, config.landmarks)
    b = arena.bounds
    return Roadmap(
        config=config,
        inflation_m=infl,
        bounds=(b.x_min, b.x_max, b.y_min, b.y_max),
        nodes=nodes,
        edges=edges,
        lengths=lengths,
        adjacency=adjacency,
        samples=samples,
        sample_weight=weight,
        sample_start=starts,
        nodes_list=[(float(x), float(y)) for x, y in nodes.tolist()],
        edge_geom=edge_geom,
        adj_start=adj_start,
        adj_node=adj_node,
        adj_edge=adj_edge,
        adj_geom=np.ascontiguousarray(edge_geom[adj_edge]),
        node_landmarks=np.ascontiguousarray(landmarks.T, dtype=np.float64),
    )


_CACHE: dict[str, Roadmap] = {}

# What a roadmap is derived from besides the arena and the settings: the code that builds it.
_BUILD_SOURCES = ("planning/roadmap.py", "arena/geometry.py", "arena/model.py", "config.py")
_ARRAYS = (
    "nodes",
    "edges",
    "lengths",
    "samples",
    "sample_weight",
    "sample_start",
    "edge_geom",
    "adj_start",
    "adj_node",
    "adj_edge",
    "adj_geom",
    "node_landmarks",
)


def disk_key(arena: Arena, config: RoadmapConfig) -> str:
    """Key of the on-disk roadmap: the arena's content, the settings, imavctl's version and the
    source of the code that builds it."""
    return key_of(
        [
            "roadmap-1",
            arena.model_dump_json(),
            config.model_dump_json(),
            code_digest(*_BUILD_SOURCES),
        ]
    )


def save_roadmap(path: Path, roadmap: Roadmap, key: str) -> bool:
    """Write the roadmap's arrays (``.npz``, no pickle) under ``key``; False when unwritable."""
    meta = {"key": key, "inflation_m": roadmap.inflation_m, "bounds": list(roadmap.bounds)}
    buffer = io.BytesIO()
    np.savez(buffer, meta=np.array(json.dumps(meta)), **{a: getattr(roadmap, a) for a in _ARRAYS})
    return write_atomic(path, buffer.getvalue())


def load_roadmap(path: Path, key: str, config: RoadmapConfig) -> Roadmap | None:
    """The roadmap stored at ``path`` under ``key``, or None (missing, corrupt, another key)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("key") != key:
                return None
            arrays = {a: data[a] for a in _ARRAYS}
    except Exception:  # a cache is a shortcut: any unreadable entry is rebuilt
        return None
    nodes = arrays["nodes"]
    return Roadmap(
        config=config,
        inflation_m=float(meta["inflation_m"]),
        bounds=tuple(float(b) for b in meta["bounds"]),  # type: ignore[arg-type]
        adjacency=_adjacency(len(nodes), arrays["edges"]),
        nodes_list=[(float(x), float(y)) for x, y in nodes.tolist()],
        **arrays,
    )


def get_roadmap(arena: Arena, config: RoadmapConfig | None = None) -> Roadmap:
    """The roadmap for this arena and settings: built once per process and kept on disk
    (:mod:`imavctl.cache`, kind ``roadmap``) for later processes, both under ``disk_key``."""
    config = config or RoadmapConfig()
    key = disk_key(arena, config)
    roadmap = _CACHE.get(key)
    if roadmap is None:
        path = cache_dir("roadmap") / f"{key}.npz"
        roadmap = load_roadmap(path, key, config)
        if roadmap is None:
            roadmap = build_roadmap(arena, config)
            save_roadmap(path, roadmap, key)
        _CACHE[key] = roadmap
    return roadmap
