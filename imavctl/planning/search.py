"""A* over the roadmap (Euclidean heuristic: consistent because every cost >= length) + shortcuts.

``plan_path`` is pure: roadmap + static costs + other drones in, a 2-D path (or the reason there is
none) out. The start and goal are virtual nodes linked to their k nearest *visible* roadmap nodes
(and to each other when the straight segment is free).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from imavctl.jit import njit, warmup
from imavctl.planning.costs import (
    DRONE_REACH_M,
    DroneDisc,
    StaticCosts,
    drone_array,
    drone_cost_list,
    evaluate_segments_arrays,
    evaluate_segments_reference,
    field_sum_min,
    potential_scalar,
)
from imavctl.planning.roadmap import Roadmap

XY = tuple[float, float]
INF = math.inf
SHORTCUT_TOLERANCE = 0.002  # relative: sampling noise between a chain and its shortcut


@dataclass(frozen=True, slots=True)
class PlanResult:
    """A planned 2-D path, or why there is none.

    reason: "" (ok) | "start_blocked" | "goal_blocked" | "goal_occupied" | "no_path".
    """

    ok: bool
    points: tuple[XY, ...] = ()
    cost: float = INF
    length_m: float = INF
    reason: str = ""
    blocking: str | None = None
    where: XY | None = None
    expanded: int = 0
    raw_points: tuple[XY, ...] = ()


def clamp_drones(start: XY, drones: list[DroneDisc], margin_m: float) -> list[DroneDisc]:
    """Shrink the keep-out of a drone we are already inside, so we may move away (never closer)."""
    out = []
    for q in drones:
        dist = math.hypot(start[0] - q.x, start[1] - q.y)
        if dist - q.keepout_m <= margin_m + 0.01:
            out.append(DroneDisc(q.drone_id, q.x, q.y, max(0.0, dist - margin_m - 0.02)))
        else:
            out.append(q)
    return out


def astar(
    adjacency: list[list[tuple[int, int]]],
    cost: list[float],
    h: list[float],
    start_edges: list[tuple[int, float]],
    goal_edges: dict[int, float],
) -> tuple[list[int], list[float], int]:
    """A* from virtual node S = N to virtual node G = N + 1; returns (nodes, g values, expansions)."""
    n = len(adjacency)
    s_id, g_id = n, n + 1
    g = [INF] * (n + 2)
    parent = [-1] * (n + 2)
    g[s_id] = 0.0
    heap: list[tuple[float, float, int]] = [(h[s_id], 0.0, s_id)]
    push, pop = heapq.heappush, heapq.heappop
    expanded = 0
    goal_get = goal_edges.get
    while heap:
        _, gu, u = pop(heap)
        if gu > g[u]:
            continue
        if u == g_id:
            break
        expanded += 1
        if u == s_id:
            for v, c in start_edges:
                ng = gu + c
                if ng < g[v]:
                    g[v] = ng
                    parent[v] = u
                    push(heap, (ng + h[v], ng, v))
            continue
        for v, e in adjacency[u]:
            ng = gu + cost[e]
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                push(heap, (ng + h[v], ng, v))
        c = goal_get(u)
        if c is not None:
            ng = gu + c
            if ng < g[g_id]:
                g[g_id] = ng
                parent[g_id] = u
                push(heap, (ng, ng, g_id))
    if g[g_id] == INF:
        return [], [], expanded
    chain = [g_id]
    while chain[-1] != s_id:
        chain.append(parent[chain[-1]])
    chain.reverse()
    return chain, [g[v] for v in chain], expanded


def heuristic(roadmap: Roadmap, goal: XY, goal_edges: dict[int, float]) -> np.ndarray:
    """Consistent lower bound on the cost from each node to the goal.

    max(Euclidean, ALT): with D_L the length-graph distances from landmark L and c the goal's linked
    nodes, cost(n -> goal) >= D_L[G] - D_L[n] where D_L[G] = min_c (D_L[c] + |c goal|), and
    >= D_L[n] - max_c (D_L[c] - |c goal|). Each term changes by at most an edge's length across an
    edge (and every cost >= length), so the max stays consistent: A* remains optimal. The ALT term
    sees the wall: a leg that must detour through a window expands a few hundred nodes fewer.
    """
    h = np.hypot(roadmap.nodes[:, 0] - goal[0], roadmap.nodes[:, 1] - goal[1])
    d = roadmap.landmark_dist
    if len(d) and goal_edges:
        cs = np.fromiter(goal_edges.keys(), dtype=np.int64, count=len(goal_edges))
        link = np.hypot(roadmap.nodes[cs, 0] - goal[0], roadmap.nodes[cs, 1] - goal[1])
        dc = d[:, cs]
        d_goal = (dc + link).min(axis=1)
        upper = (dc - link).max(axis=1)
        alt = np.maximum(d_goal[:, None] - d, d - upper[:, None]).max(axis=0)
        h = np.maximum(h, alt)
    return h


def plan_path_reference(
    roadmap: Roadmap,
    static: StaticCosts,
    start: XY,
    goal: XY,
    drones: list[DroneDisc] | None = None,
    *,
    weight: float,
    sharpness_per_m: float,
    k_connect: int = 10,
    simplify: bool = True,
) -> PlanResult:
    """:func:`plan_path` in numpy and Python (heapq A*): the documented reference it is tested against."""
    drones = list(drones or [])
    margin = roadmap.margin_m
    infl = roadmap.inflation_m
    obs = static.obstacles
    step = roadmap.config.sample_step_m
    for q in drones:
        if math.hypot(goal[0] - q.x, goal[1] - q.y) <= q.keepout_m:
            return PlanResult(False, reason="goal_occupied", blocking=f"drone {q.drone_id}", where=(q.x, q.y))
    _, d_ends = field_sum_min(np.array([start, goal]), obs, infl, sharpness_per_m)
    if d_ends[1] <= margin:
        _, goal_name = obs.nearest(np.array([goal]))
        return PlanResult(False, reason="goal_blocked", blocking=goal_name[0], where=goal)
    drones = clamp_drones(start, drones, margin)
    start_limit = min(margin, float(d_ends[0]) - 1e-6)

    count = min(roadmap.n_nodes, 3 * k_connect)
    n = roadmap.n_nodes
    # one batch: start -> its nearest nodes, start -> goal (direct), goal -> its nearest nodes
    cand_s = roadmap.nearest_nodes(start, count)
    cand_g = roadmap.nearest_nodes(goal, count)
    ns, ng = len(cand_s), len(cand_g)
    origins = np.empty((ns + 1 + ng, 2))
    origins[: ns + 1] = start
    origins[ns + 1:] = goal
    targets = np.vstack([roadmap.nodes[cand_s], np.array([goal]), roadmap.nodes[cand_g]])
    ev = evaluate_segments_reference(origins, targets, obs, infl, drones, weight, sharpness_per_m, step)
    drone_ok = ev.min_drone > margin
    free_s = (ev.min_static[: ns + 1] >= start_limit) & drone_ok[: ns + 1]
    free_g = ((ev.min_static[ns + 1:] > margin) & drone_ok[ns + 1:]).tolist()
    costs = ev.cost.tolist()
    start_edges: list[tuple[int, float]] = []
    for k in np.nonzero(free_s[:ns])[0].tolist()[:k_connect]:
        start_edges.append((int(cand_s[k]), costs[k]))
    if free_s[ns]:
        start_edges.append((n + 1, costs[ns]))
    if not start_edges:
        _, near = obs.nearest(np.array([start]))
        return PlanResult(False, reason="start_blocked", blocking=near[0] if near else None, where=start)
    goal_edges: dict[int, float] = {}
    for k in range(ng):
        if free_g[k] and len(goal_edges) < k_connect:
            goal_edges[int(cand_g[k])] = costs[ns + 1 + k]
    cost = drone_cost_list(roadmap, static, drones, weight, sharpness_per_m)
    h = heuristic(roadmap, goal, goal_edges).tolist()
    h.append(math.hypot(start[0] - goal[0], start[1] - goal[1]))
    h.append(0.0)
    chain, gvals, expanded = astar(roadmap.adjacency, cost, h, start_edges, goal_edges)
    if not chain:
        return PlanResult(False, reason="no_path", expanded=expanded)
    nodes_list = roadmap.nodes_list
    pts: list[XY] = [start] + [nodes_list[v] for v in chain[1:-1]] + [goal]
    raw = tuple(pts)
    if simplify and len(pts) > 2:
        pts = shortcut_reference(pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit)
    length = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
    return PlanResult(True, tuple(pts), gvals[-1], length, expanded=expanded, raw_points=raw)


def _candidates(i: int, m: int, near: int = 8) -> np.ndarray:
    """Later path points to try from point i: the next ``near`` ones, then geometrically sparser, and the goal."""
    js = list(range(i + 2, min(m, i + 1 + near) + 1))
    step = 2.0
    j = i + 1 + near
    while j < m:
        j = int(i + 1 + near + step)
        step *= 1.5
        if j < m:
            js.append(j)
    if js[-1] != m:
        js.append(m)
    return np.asarray(js)


def shortcut_reference(pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit) -> list[XY]:
    """Greedy shortcuts (the original's postCost rule, reference Sec. 4): from each kept point jump
    to the farthest candidate later point whose straight segment is free and no costlier than the
    chain it replaces. Candidates thin out with distance along the path (bounded work per jump)."""
    arr = np.asarray(pts, dtype=float)
    cum = np.asarray(gvals, dtype=float)
    out = [pts[0]]
    i, m = 0, len(pts) - 1
    while i < m:
        j = i + 1
        if i + 2 <= m:
            js = _candidates(i, m)
            # sampled twice as coarsely as the roadmap, so the clearance test keeps twice the margin
            ev = evaluate_segments_reference(arr[i:i + 1], arr[js], obs, infl, drones, weight, sharpness_per_m, 2.0 * step)
            limit = start_limit if (i == 0 and start_limit < margin) else 2.0 * margin
            chain = cum[js] - cum[i]
            ok = (ev.min_static > limit) & (ev.min_drone > 2.0 * margin) & (ev.cost <= chain * (1.0 + SHORTCUT_TOLERANCE) + 1e-9)
            hits = np.nonzero(ok)[0]
            if len(hits):
                j = int(js[hits[-1]])
        out.append(pts[j])
        i = j
    return out


# --- compiled search (what plan_path runs) ----------------------------------------------------


@njit
def _heap_less(f, g, v, a, b) -> bool:
    """Entry a before entry b: heapq's tuple order (f, g, node), so expansions match the reference."""
    if f[a] != f[b]:
        return f[a] < f[b]
    if g[a] != g[b]:
        return g[a] < g[b]
    return v[a] < v[b]


@njit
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


@njit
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


@njit
def edge_cost_with_drones(e, static_cost, edge_geom, drones, weight, sharpness_per_m) -> float:
    """One edge of :func:`drone_cost_list`: static cost + the drones' Simpson potential, inf
    inside a keep-out. Same arithmetic as the reference; a drone farther than its reach from the
    edge (midpoint distance - half length, a lower bound) is skipped as the reference's hash does."""
    c = static_cost[e]
    if drones.shape[0] == 0 or c == math.inf:
        return c
    ax, ay, dx, dy, inv2, length = edge_geom[e, 0], edge_geom[e, 1], edge_geom[e, 2], edge_geom[e, 3], edge_geom[e, 4], edge_geom[e, 5]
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


@njit
def astar_kernel(adj_start, adj_node, adj_edge, static_cost, edge_geom, nodes, landmark_dist, drones, weight, sharpness_per_m, start_xy, goal_xy, start_nodes, start_costs, goal_nodes, goal_costs):
    """:func:`astar` + :func:`heuristic` + :func:`drone_cost_list` in one loop over CSR arrays.

    Virtual nodes: S = N, G = N + 1 (a start edge to N + 1 is the direct start-goal segment).
    Edge costs with the drones and the heuristic are computed only for the edges and nodes A*
    touches. Returns (chain of node ids S .. G, their g values, expansions); empty if no path.
    """
    n = nodes.shape[0]
    s_id, g_id = n, n + 1
    n_land = landmark_dist.shape[0]
    use_alt = n_land > 0 and goal_nodes.shape[0] > 0
    d_goal = np.empty(n_land)
    upper = np.empty(n_land)
    if use_alt:
        for l in range(n_land):
            lo, hi = math.inf, -math.inf
            for j in range(goal_nodes.shape[0]):
                c = goal_nodes[j]
                link = math.hypot(nodes[c, 0] - goal_xy[0], nodes[c, 1] - goal_xy[1])
                lo = min(lo, landmark_dist[l, c] + link)
                hi = max(hi, landmark_dist[l, c] - link)
            d_goal[l], upper[l] = lo, hi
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
    cap = adj_node.shape[0] + start_nodes.shape[0] + n + 4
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
                        h[v] = _node_heuristic(v, nodes, goal_xy, landmark_dist, d_goal, upper, use_alt)
                    size = _heap_push(hf, hg, hv, size, ng + h[v], ng, v)
            continue
        for k in range(adj_start[u], adj_start[u + 1]):
            v = adj_node[k]
            ng = gu + edge_cost_with_drones(adj_edge[k], static_cost, edge_geom, drones, weight, sharpness_per_m)
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                if h[v] < 0.0:
                    h[v] = _node_heuristic(v, nodes, goal_xy, landmark_dist, d_goal, upper, use_alt)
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


@njit
def _node_heuristic(v, nodes, goal_xy, landmark_dist, d_goal, upper, use_alt) -> float:
    """:func:`heuristic` for one node: max(Euclidean, ALT)."""
    h = math.hypot(nodes[v, 0] - goal_xy[0], nodes[v, 1] - goal_xy[1])
    if use_alt:
        alt = -math.inf
        for l in range(landmark_dist.shape[0]):
            d = landmark_dist[l, v]
            alt = max(alt, max(d_goal[l] - d, d - upper[l]))
        h = max(h, alt)
    return h


def plan_path(
    roadmap: Roadmap,
    static: StaticCosts,
    start: XY,
    goal: XY,
    drones: list[DroneDisc] | None = None,
    *,
    weight: float,
    sharpness_per_m: float,
    k_connect: int = 10,
    simplify: bool = True,
) -> PlanResult:
    """Minimum-cost path from ``start`` to ``goal`` (2-D), avoiding static obstacles and drones.

    Same rules and results as :func:`plan_path_reference` (tested on random queries), with the
    segment costs, the drone re-cost and A* compiled: the drones' potential is added only to the
    edges A* relaxes, the heuristic computed only for the nodes it reaches.
    """
    drones = list(drones or [])
    margin = roadmap.margin_m
    infl = roadmap.inflation_m
    obs = static.obstacles
    step = roadmap.config.sample_step_m
    for q in drones:
        if math.hypot(goal[0] - q.x, goal[1] - q.y) <= q.keepout_m:
            return PlanResult(False, reason="goal_occupied", blocking=f"drone {q.drone_id}", where=(q.x, q.y))
    ends = np.array([start, goal], dtype=np.float64)
    _, d_ends, _ = evaluate_segments_arrays(ends, ends, obs, infl, drone_array([]), weight, sharpness_per_m, step)
    if d_ends[1] <= margin:
        _, goal_name = obs.nearest(np.array([goal]))
        return PlanResult(False, reason="goal_blocked", blocking=goal_name[0], where=goal)
    drones = clamp_drones(start, drones, margin)
    qs = drone_array(drones)
    start_limit = min(margin, float(d_ends[0]) - 1e-6)

    count = min(roadmap.n_nodes, 3 * k_connect)
    n = roadmap.n_nodes
    # one batch: start -> its nearest nodes, start -> goal (direct), goal -> its nearest nodes
    cand_s = roadmap.nearest_nodes(start, count)
    cand_g = roadmap.nearest_nodes(goal, count)
    ns, ng = len(cand_s), len(cand_g)
    origins = np.empty((ns + 1 + ng, 2))
    origins[: ns + 1] = start
    origins[ns + 1:] = goal
    targets = np.empty((ns + 1 + ng, 2))
    targets[:ns] = roadmap.nodes[cand_s]
    targets[ns] = goal
    targets[ns + 1:] = roadmap.nodes[cand_g]
    cost, min_static, min_drone = evaluate_segments_arrays(origins, targets, obs, infl, qs, weight, sharpness_per_m, step)
    drone_ok = min_drone > margin
    free_s = (min_static[: ns + 1] >= start_limit) & drone_ok[: ns + 1]
    free_g = (min_static[ns + 1:] > margin) & drone_ok[ns + 1:]
    ks = np.flatnonzero(free_s[:ns])[:k_connect]
    start_nodes = cand_s[ks]
    start_costs = cost[ks]
    if free_s[ns]:
        start_nodes = np.append(start_nodes, n + 1)
        start_costs = np.append(start_costs, cost[ns])
    if len(start_nodes) == 0:
        _, near = obs.nearest(np.array([start]))
        return PlanResult(False, reason="start_blocked", blocking=near[0] if near else None, where=start)
    kg = np.flatnonzero(free_g)[:k_connect]
    chain, gvals, expanded = astar_kernel(
        roadmap.adj_start, roadmap.adj_node, roadmap.adj_edge, static.cost, roadmap.edge_geom, roadmap.nodes,
        roadmap.landmark_dist, qs, weight, sharpness_per_m, ends[0], ends[1],
        np.ascontiguousarray(start_nodes, dtype=np.int64), np.ascontiguousarray(start_costs),
        np.ascontiguousarray(cand_g[kg], dtype=np.int64), np.ascontiguousarray(cost[ns + 1 + kg]),
    )
    expanded = int(expanded)
    if len(chain) == 0:
        return PlanResult(False, reason="no_path", expanded=expanded)
    nodes_list = roadmap.nodes_list
    pts: list[XY] = [start] + [nodes_list[v] for v in chain[1:-1].tolist()] + [goal]
    raw = tuple(pts)
    gl = gvals.tolist()
    if simplify and len(pts) > 2:
        pts = shortcut(pts, gvals, obs, infl, qs, weight, sharpness_per_m, step, margin, start_limit)
    length = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
    return PlanResult(True, tuple(pts), gl[-1], length, expanded=expanded, raw_points=raw)


def shortcut(pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit) -> list[XY]:
    """:func:`shortcut_reference` with compiled segment costs (``drones`` as a drone array)."""
    arr = np.asarray(pts, dtype=np.float64)
    cum = np.asarray(gvals, dtype=np.float64)
    out = [pts[0]]
    i, m = 0, len(pts) - 1
    while i < m:
        j = i + 1
        if i + 2 <= m:
            js = _candidates(i, m)
            cost, min_static, min_drone = evaluate_segments_arrays(arr[i:i + 1], arr[js], obs, infl, drones, weight, sharpness_per_m, 2.0 * step)
            limit = start_limit if (i == 0 and start_limit < margin) else 2.0 * margin
            chain = cum[js] - cum[i]
            ok = (min_static > limit) & (min_drone > 2.0 * margin) & (cost <= chain * (1.0 + SHORTCUT_TOLERANCE) + 1e-9)
            hits = np.flatnonzero(ok)
            if len(hits):
                j = int(js[hits[-1]])
        out.append(pts[j])
        i = j
    return out
