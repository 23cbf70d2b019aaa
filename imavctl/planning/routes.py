"""The yield spot search's geometry, compiled: route lengths, keep-out discs and polylines.

:func:`route_lengths` orders the yield spot candidates of :mod:`imavctl.planning.deconfliction`
(nearest by air, not by straight line). It is called on every planner cycle of every drone that
waits near others, so its search is one compiled kernel (:func:`route_kernel`: Dijkstra with the
keep-out test of each edge it relaxes; :func:`open_links` and :func:`link_samples` are the
drone's links to the roadmap); its oracle is a textbook Dijkstra on an explicitly built graph
(``tests/oracles/graph_search.py``, ``tests/test_routes.py``). The candidates' distance tests
are kernels too: :func:`clear_of` (keep-out discs), :func:`polyline_distance` and
:func:`far_from_paths` (the paths a spot must keep clear of; oracle
``tests/oracles/polyline.py``). They have their own module so that editing the deconfliction
rules does not invalidate the kernel cache (:mod:`imavctl.jit` drops every cached kernel when a
module with kernels changes).
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.jit import njit, warmup
from imavctl.planning.astar import _heap_pop, _heap_push
from imavctl.planning.costs import DroneDisc, StaticCosts, discs_key, drone_array
from imavctl.planning.roadmap import Roadmap
from imavctl.planning.search import clamp_drones

XY = tuple[float, float]

_OPEN, _CLOSED = 1, 2  # route_kernel's memo of an edge's keep-out test (0: not tested yet)


@njit
def route_kernel(
    nodes, adj_start, adj_node, adj_edge, lengths, edge_geom, static_cost, discs, near, link_m
):
    """Shortest route length (m) from a point to every roadmap node, inf where there is none.

    ``near`` are the nodes the point links to, ``link_m`` the straight length of each link (m;
    -1: the link is closed, see :func:`open_links`). An edge is open when it keeps out of every
    disc of ``discs`` ((D, 3) x, y, keep-out radius in m: the point-segment distance is larger
    than the radius) and has a finite ``static_cost``. ``nodes``,
    ``lengths``, ``edge_geom`` and the CSR adjacency (``adj_start``, ``adj_node``, ``adj_edge``)
    are the roadmap's. An edge is tested when it is first relaxed: a drone boxed in by the others
    costs only its links.
    """
    n = nodes.shape[0]
    dist = np.full(n, np.inf)
    size_max = near.shape[0] + adj_node.shape[0] + 1
    f, g, v = np.empty(size_max), np.empty(size_max), np.empty(size_max, dtype=np.int64)
    size = 0
    for i in range(near.shape[0]):
        if link_m[i] >= 0.0:
            dist[near[i]] = link_m[i]
            size = _heap_push(f, g, v, size, link_m[i], link_m[i], near[i])
    state = np.zeros(lengths.shape[0], dtype=np.int8)
    while size > 0:
        d, u = f[0], v[0]
        size = _heap_pop(f, g, v, size)
        if d > dist[u]:
            continue
        for k in range(adj_start[u], adj_start[u + 1]):
            e = adj_edge[k]
            if state[e] == 0:
                free = math.isfinite(static_cost[e])
                ex, ey = edge_geom[e, 2], edge_geom[e, 3]
                for q in range(discs.shape[0]):
                    if not free:
                        break
                    rx, ry = discs[q, 0] - edge_geom[e, 0], discs[q, 1] - edge_geom[e, 1]
                    t = min(max((rx * ex + ry * ey) * edge_geom[e, 4], 0.0), 1.0)
                    free = np.hypot(t * ex - rx, t * ey - ry) > discs[q, 2]
                state[e] = _OPEN if free else _CLOSED
            if state[e] == _CLOSED:
                continue
            w = adj_node[k]
            nd = d + lengths[e]
            if nd < dist[w]:
                dist[w] = nd
                size = _heap_push(f, g, v, size, nd, nd, w)
    return dist


_SLACK_M = 1e-6  # beyond any rounding of a coordinate difference (m): skipping is exact


@njit
def clear_of(points, discs):
    """(n,) True where a point of ``points`` (n, 2) is outside every disc of ``discs`` ((m, 3)
    x, y, radius; m): at least the disc's radius from its centre. A distance is computed only
    inside the radius's box (it is never below either coordinate difference), and only the discs
    whose centres lie within the largest radius in x are looked at (sorted by x)."""
    ok = np.ones(points.shape[0], dtype=np.bool_)
    by_x = np.argsort(discs[:, 0])
    xs = discs[by_x, 0]
    reach = 0.0
    for j in range(discs.shape[0]):
        if discs[j, 2] > reach:  # a NaN radius never excludes: it cannot widen the window
            reach = discs[j, 2]
    reach += _SLACK_M
    for i in range(points.shape[0]):
        for k in range(np.searchsorted(xs, points[i, 0] - reach), xs.shape[0]):
            if xs[k] > points[i, 0] + reach:
                break
            j = by_x[k]
            dx, dy, r = points[i, 0] - discs[j, 0], points[i, 1] - discs[j, 1], discs[j, 2]
            if abs(dx) < r and abs(dy) < r and np.hypot(dx, dy) < r:
                ok[i] = False
                break
    return ok


@njit
def open_links(nodes, near, discs, x, y):
    """(k,) True where the straight link from (x, y) to node ``near[i]`` keeps out of every disc
    of ``discs`` ((D, 3) x, y, keep-out radius in m: the point-segment distance is larger than
    the radius)."""
    out = np.zeros(near.shape[0], dtype=np.bool_)
    for i in range(near.shape[0]):
        dx, dy = nodes[near[i], 0] - x, nodes[near[i], 1] - y
        den = dx * dx + dy * dy
        free = True
        for q in range(discs.shape[0]):
            px, py = discs[q, 0] - x, discs[q, 1] - y
            t = min(max((px * dx + py * dy) / den, 0.0), 1.0) if den > 0.0 else 0.0
            if not np.hypot(px - t * dx, py - t * dy) > discs[q, 2]:
                free = False
                break
        out[i] = free
    return out


@njit
def link_samples(nodes, near, counts, x, y):
    """(sum(counts), 2) points along the link from (x, y) to each node ``near[i]``: ``counts[i]``
    (>= 2) evenly spaced from (x, y) to the node, both ends included, link after link (the
    points of ``numpy.linspace``, computed as it does: index times step, the end exact)."""
    out = np.empty((counts.sum(), 2))
    row = 0
    for i in range(near.shape[0]):
        ex, ey = nodes[near[i], 0] - x, nodes[near[i], 1] - y
        step = 1.0 / (counts[i] - 1)
        for j in range(counts[i]):
            t = 1.0 if j == counts[i] - 1 else j * step
            out[row, 0], out[row, 1] = x + t * ex, y + t * ey
            row += 1
    return out


@njit
def smallest_k(values, count):
    """The indices of the ``count`` smallest of ``values`` (n,), in ascending order, and whether
    that order is the only one: no two of the ``count + 1`` smallest are equal and none is NaN
    (then it is ``numpy.argsort(values)[:count]``, whatever the sort; else the caller sorts).
    By insertion into a sorted buffer, one pass."""
    n = values.shape[0]
    keep = min(count + 1, n)
    best, best_v = np.empty(keep, dtype=np.int64), np.empty(keep)
    size = 0
    for i in range(n):
        v = values[i]
        if np.isnan(v):
            return best[:0], False
        if size == keep and v >= best_v[size - 1]:
            continue
        k = size if size < keep else keep - 1
        while k > 0 and best_v[k - 1] > v:
            best_v[k], best[k] = best_v[k - 1], best[k - 1]
            k -= 1
        best_v[k], best[k] = v, i
        size = min(size + 1, keep)
    for j in range(1, size):
        if best_v[j] == best_v[j - 1]:
            return best[:0], False
    return best[: min(count, n)], True


@njit
def segment_distance(px, py, ax, ay, bx, by):
    """Distance (m) from the point (px, py) to the segment from (ax, ay) to (bx, by): to the
    projection of the point on the segment's line, clamped to the segment."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = 0.0
    if den > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy) / den
        if t < 0.0:  # written out so that a NaN stays one, as numpy.clip keeps it
            t = 0.0
        elif t > 1.0:
            t = 1.0
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


@njit
def polyline_distance(points, path):
    """(n,) distance (m) from each of ``points`` (n, 2) to the polyline ``path`` (k, 2), k >= 1
    (one vertex: the distance to it; none: inf)."""
    out = np.full(points.shape[0], np.inf)
    k = path.shape[0]
    for i in range(points.shape[0]):
        for s in range(max(1, k - 1) if k else 0):
            e = min(s + 1, k - 1)
            d = segment_distance(
                points[i, 0], points[i, 1], path[s, 0], path[s, 1], path[e, 0], path[e, 1]
            )
            if d < out[i] or np.isnan(d):  # numpy.minimum's choice, a NaN included
                out[i] = d
    return out


@njit
def far_from_paths(points, mask, vertices, starts, need_m):
    """(n,) True where ``mask`` is and the point of ``points`` (n, 2) is at least ``need_m`` (m)
    from each polyline: polyline p is ``vertices[starts[p]:starts[p + 1]]`` (each >= 1 vertex;
    one: a point). The same test as ``polyline_distance(...) >= need_m`` for every polyline,
    stopped at the first segment nearer than ``need_m`` (a NaN distance fails, as there)."""
    out = mask.copy()
    for i in range(points.shape[0]):
        for p in range(starts.shape[0] - 1):
            if not out[i]:
                break
            a, k = starts[p], starts[p + 1] - starts[p]
            for s in range(max(1, k - 1) if k else 0):
                e = a + min(s + 1, k - 1)
                d = segment_distance(
                    points[i, 0],
                    points[i, 1],
                    vertices[a + s, 0],
                    vertices[a + s, 1],
                    vertices[e, 0],
                    vertices[e, 1],
                )
                if not d >= need_m:
                    out[i] = False
                    break
    return out


def route_lengths(
    roadmap: Roadmap,
    static: StaticCosts,
    xy: XY,
    drones: list[DroneDisc],
    k_connect: int,
) -> np.ndarray:
    """Length (m) of the shortest roadmap route from ``xy`` to every node, inf where none.

    A route uses only edges the static costs leave open and that stay out of every drone's
    keep-out (one we are already inside shrinks as :func:`imavctl.planning.search.clamp_drones`
    does, so we may leave it); ``xy`` links to its ``k_connect`` nearest nodes whose straight
    segment keeps the inflation clearance and the keep-outs. This orders yield spot candidates
    by how far the drone must fly, not by straight-line distance (a spot just behind a wall is
    near in a straight line and far by air)."""
    key = ("route_lengths", float(xy[0]), float(xy[1]), discs_key(drones), k_connect)

    def computed() -> np.ndarray:
        route = _route_lengths(roadmap, static, xy, drones, k_connect)
        route.flags.writeable = False  # shared by the calls with these inputs
        return route

    return static.answer(key, roadmap, computed)


def _route_lengths(
    roadmap: Roadmap, static: StaticCosts, xy: XY, drones: list[DroneDisc], k_connect: int
) -> np.ndarray:
    """:func:`route_lengths`, computed."""
    nodes = roadmap.nodes
    if len(nodes) == 0:
        return np.full(0, math.inf)
    discs = drone_array(clamp_drones(xy, drones, roadmap.margin_m))
    count = max(1, k_connect)
    d = np.hypot(nodes[:, 0] - xy[0], nodes[:, 1] - xy[1])
    near, distinct = smallest_k(d, count)
    if not distinct:  # equal distances: numpy's sort decides which are nearest, as it always did
        near = np.argsort(d)[:count].astype(np.int64)
    x, y = float(xy[0]), float(xy[1])
    # the static clearance only of the links clear of the drones (a drone boxed in by the
    # others has none: no route), every link's samples in one query
    links = np.flatnonzero(open_links(nodes, near, discs, x, y))
    if not len(links):
        return np.full(len(nodes), math.inf)
    link_m = np.full(len(near), -1.0)
    link_m[links] = [math.dist(xy, nodes[v]) for v in near[links].tolist()]
    counts = np.maximum(
        2, np.ceil(link_m[links] / roadmap.config.sample_step_m).astype(np.int64) + 1
    )
    pts = link_samples(nodes, near[links], counts, x, y)
    clearance = np.minimum.reduceat(static.obstacles.clearance(pts), np.cumsum(counts) - counts)
    link_m[links[clearance < roadmap.inflation_m - roadmap.margin_m]] = -1.0
    return route_kernel(
        nodes,
        roadmap.adj_start,
        roadmap.adj_node,
        roadmap.adj_edge,
        roadmap.lengths,
        roadmap.edge_geom,
        static.cost,
        discs,
        near,
        link_m,
    )


@warmup
def _warm() -> None:
    """Two nodes, one edge, a disc: every branch of route_kernel (links, a closed edge), the
    links' tests, and the polyline tests."""
    nodes = np.array([[0.0, 0.0], [1.0, 0.0]])
    geom = np.array([[0.0, 0.0, 1.0, 0.0, 1.0, 1.0]])
    near = np.array([0, 1])
    for disc in (np.zeros((0, 3)), np.array([[0.5, 0.1, 0.2]])):
        open_links(nodes, near, disc, 0.0, -0.5)
        route_kernel(
            nodes,
            np.array([0, 1, 2]),
            np.array([1, 0]),
            np.array([0, 0]),
            np.ones(1),
            geom,
            np.ones(1),
            disc,
            near,
            np.array([0.5, -1.0]),
        )
    link_samples(nodes, near, np.array([2, 3]), 0.0, -0.5)
    smallest_k(np.array([1.0, 0.5]), 1)
    clear_of(nodes, np.array([[0.0, 0.1, 0.2]]))
    polyline_distance(nodes, nodes)
    far_from_paths(nodes, np.ones(2, dtype=bool), nodes, np.array([0, 2]), 0.5)
