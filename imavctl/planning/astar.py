"""A* over the roadmap, compiled: one loop over CSR arrays with a binary heap.

The heuristic is max(Euclidean, ALT). Euclidean is consistent because every edge cost is >= its
length. ALT: with D_L the length-graph distances from landmark L and c the goal's linked nodes,
cost(n -> goal) >= D_L[G] - D_L[n] where D_L[G] = min_c (D_L[c] + |c goal|), and
>= D_L[n] - max_c (D_L[c] - |c goal|). Each term changes by at most an edge's length across an
edge, so the max stays consistent and A* stays optimal. The ALT term sees the wall: a leg that
must detour through a window expands a few hundred nodes fewer.

The other drones' potential (Simpson's rule on the edge) is added to the edges A* relaxes, and
the heuristic computed for the nodes it reaches, nothing else. Virtual nodes: the start S = N and
the goal G = N + 1 (a start link to N + 1 is the direct start-goal segment).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from imavctl.jit import njit
from imavctl.planning.field import DRONE_REACH_M, potential_scalar


class Graph(NamedTuple):
    """The roadmap as A* reads it: node u's neighbours are
    ``neighbour[start[u]:start[u + 1]]``, each with its edge's static cost and geometry."""

    start: NDArray[np.int64]  # (N + 1,)
    neighbour: NDArray[np.int64]  # (2E,)
    cost: NDArray[np.float64]  # (2E,) static cost of the edge to each neighbour (m)
    geometry: NDArray[np.float64]  # (2E, 6) ax, ay, dx, dy (m), 1/len^2, len (m) of that edge
    nodes: NDArray[np.float64]  # (N, 2) m
    landmarks: NDArray[np.float64]  # (N, L) length-graph distance of each node to each landmark


class Links(NamedTuple):
    """Edges between a virtual end (start or goal) and roadmap nodes."""

    nodes: NDArray[np.int64]
    costs: NDArray[np.float64]


@njit(inline="always")
def _heap_less(f, g, v, a, b) -> bool:
    """Entry a before entry b: the order (f, g, node), so ties break deterministically."""
    if f[a] != f[b]:
        return f[a] < f[b]
    if g[a] != g[b]:
        return g[a] < g[b]
    return v[a] < v[b]


@njit(inline="always")
def _heap_push(f, g, v, size, fk, gk, vk) -> int:
    i = size
    f[i], g[i], v[i] = fk, gk, vk
    while i > 0:
        parent = (i - 1) >> 1
        if _heap_less(f, g, v, i, parent):
            f[i], f[parent] = f[parent], f[i]
            g[i], g[parent] = g[parent], g[i]
            v[i], v[parent] = v[parent], v[i]
            i = parent
        else:
            break
    return size + 1


@njit(inline="always")
def _heap_pop(f, g, v, size) -> int:
    """Move the last entry to the root and sift it down; the caller read the root before."""
    size -= 1
    f[0], g[0], v[0] = f[size], g[size], v[size]
    i = 0
    while True:
        a, b, best = 2 * i + 1, 2 * i + 2, i
        if a < size and _heap_less(f, g, v, a, best):
            best = a
        if b < size and _heap_less(f, g, v, b, best):
            best = b
        if best == i:
            return size
        f[i], f[best] = f[best], f[i]
        g[i], g[best] = g[best], g[i]
        v[i], v[best] = v[best], v[i]
        i = best


@njit(inline="always")
def edge_cost_with_drones(k, static_cost, geometry, drones, weight, sharpness_per_m) -> float:
    """Cost of edge row ``k``: its static cost + the drones' potential integral (Simpson's rule:
    ends and middle), inf if the edge enters a keep-out (exact point-segment distance).

    ``drones``: (D, 3) x, y, keep-out (m). A drone farther than keep-out + DRONE_REACH_M from the
    edge adds nothing; the midpoint test (distance - half length, a lower bound) skips most."""
    c = static_cost[k]
    if drones.shape[0] == 0 or c == math.inf:
        return c
    ax, ay, dx, dy, inv2, length = (
        geometry[k, 0],
        geometry[k, 1],
        geometry[k, 2],
        geometry[k, 3],
        geometry[k, 4],
        geometry[k, 5],
    )
    acc = 0.0
    for q in range(drones.shape[0]):
        ko = drones[q, 2]
        rx, ry = drones[q, 0] - ax, drones[q, 1] - ay
        mx, my = rx - 0.5 * dx, ry - 0.5 * dy
        bound = ko + DRONE_REACH_M + 0.5 * length + 1e-9
        if mx * mx + my * my > bound * bound:
            continue
        t = min(max((rx * dx + ry * dy) * inv2, 0.0), 1.0)
        dist = math.hypot(t * dx - rx, t * dy - ry) - ko
        if dist < DRONE_REACH_M:
            if dist <= 0.0:
                return math.inf
            u0 = potential_scalar(math.hypot(rx, ry) - ko, sharpness_per_m)
            u1 = potential_scalar(math.hypot(0.5 * dx - rx, 0.5 * dy - ry) - ko, sharpness_per_m)
            u2 = potential_scalar(math.hypot(dx - rx, dy - ry) - ko, sharpness_per_m)
            acc += (u0 + 4.0 * u1 + u2) * (weight / 6.0) * length
    return c + acc


@njit(inline="always")
def _node_heuristic(v, nodes, goal_xy, landmarks, d_goal, upper, use_alt) -> float:
    """max(Euclidean, ALT) for node v."""
    h = math.hypot(nodes[v, 0] - goal_xy[0], nodes[v, 1] - goal_xy[1])
    if use_alt:
        alt = -math.inf
        for lm in range(landmarks.shape[1]):
            d = landmarks[v, lm]
            alt = max(alt, max(d_goal[lm] - d, d - upper[lm]))
        h = max(h, alt)
    return h


@njit
def astar_kernel(graph, drones, weight, sharpness_per_m, start_xy, goal_xy, start, goal):
    """Minimum-cost chain from S to G over ``graph`` plus the ``start`` and ``goal``
    :class:`Links`, the drones' potential added on the fly (``drones``: (D, 3) x, y, keep-out).

    Returns (chain of node ids S .. G, their g values, expansions); empty arrays if no path.
    """
    # unpacked once: the loops below read plain arrays
    adj_start, neighbour, static_cost, geometry = (
        graph.start,
        graph.neighbour,
        graph.cost,
        graph.geometry,
    )
    nodes, landmarks = graph.nodes, graph.landmarks
    start_nodes, start_costs, goal_nodes, goal_costs = (
        start.nodes,
        start.costs,
        goal.nodes,
        goal.costs,
    )
    n = nodes.shape[0]
    s_id, g_id = n, n + 1
    n_land = landmarks.shape[1]
    use_alt = n_land > 0 and goal_nodes.shape[0] > 0
    d_goal = np.empty(n_land)
    upper = np.empty(n_land)
    if use_alt:
        for lm in range(n_land):
            lo, hi = math.inf, -math.inf
            for j in range(goal_nodes.shape[0]):
                c = goal_nodes[j]
                link = math.hypot(nodes[c, 0] - goal_xy[0], nodes[c, 1] - goal_xy[1])
                lo = min(lo, landmarks[c, lm] + link)
                hi = max(hi, landmarks[c, lm] - link)
            d_goal[lm], upper[lm] = lo, hi
    h = np.full(n + 2, -1.0)
    h[s_id] = math.hypot(start_xy[0] - goal_xy[0], start_xy[1] - goal_xy[1])
    h[g_id] = 0.0
    goal_cost = np.full(n, math.inf)
    is_goal = np.zeros(n, dtype=np.bool_)
    for j in range(goal_nodes.shape[0]):
        goal_cost[goal_nodes[j]] = goal_costs[j]
        is_goal[goal_nodes[j]] = True
    g = np.full(n + 2, math.inf)
    parent = np.full(n + 2, -1, dtype=np.int64)
    cap = neighbour.shape[0] + start_nodes.shape[0] + n + 4
    hf, hg, hv = np.empty(cap), np.empty(cap), np.empty(cap, dtype=np.int64)
    g[s_id] = 0.0
    size = _heap_push(hf, hg, hv, 0, h[s_id], 0.0, s_id)
    expanded = 0
    while size > 0:
        gu, u = hg[0], hv[0]
        size = _heap_pop(hf, hg, hv, size)
        if gu > g[u]:
            continue
        if u == g_id:
            break
        expanded += 1
        if u == s_id:
            for j in range(start_nodes.shape[0]):
                v = start_nodes[j]
                ng = gu + start_costs[j]
                if ng < g[v]:
                    g[v] = ng
                    parent[v] = u
                    if h[v] < 0.0:
                        h[v] = _node_heuristic(v, nodes, goal_xy, landmarks, d_goal, upper, use_alt)
                    size = _heap_push(hf, hg, hv, size, ng + h[v], ng, v)
            continue
        for k in range(adj_start[u], adj_start[u + 1]):
            v = neighbour[k]
            ng = gu + edge_cost_with_drones(
                k, static_cost, geometry, drones, weight, sharpness_per_m
            )
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                if h[v] < 0.0:
                    h[v] = _node_heuristic(v, nodes, goal_xy, landmarks, d_goal, upper, use_alt)
                size = _heap_push(hf, hg, hv, size, ng + h[v], ng, v)
        if is_goal[u]:
            ng = gu + goal_cost[u]
            if ng < g[g_id]:
                g[g_id] = ng
                parent[g_id] = u
                size = _heap_push(hf, hg, hv, size, ng, ng, g_id)
    if g[g_id] == math.inf:
        return np.zeros(0, dtype=np.int64), np.zeros(0), expanded
    length = 1
    v = g_id
    while v != s_id:
        v = parent[v]
        length += 1
    chain = np.empty(length, dtype=np.int64)
    v = g_id
    for k in range(length - 1, -1, -1):
        chain[k] = v
        v = parent[v] if k > 0 else v
    gvals = np.empty(length)
    for k in range(length):
        gvals[k] = g[chain[k]]
    return chain, gvals, expanded
