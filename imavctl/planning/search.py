"""A* over the roadmap (Euclidean heuristic: consistent because every cost >= length) + shortcuts.

``plan_path`` is pure: roadmap + static costs + other drones in, a 2-D path (or the reason there is
none) out. The start and goal are virtual nodes linked to their k nearest *visible* roadmap nodes
(and to each other when the straight segment is free).

``plan_path`` runs compiled kernels (``plan_kernel``: connections + A*, ``shortcut_kernel``);
``plan_path_reference`` (numpy + heapq: ``astar``, ``heuristic``, ``drone_cost_list``,
``shortcut_reference``) is the readable definition they are tested against (same outcome, same
optimal cost to 1e-9; in practice the same nodes and expansions).
"""

from __future__ import annotations

import heapq
import itertools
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
    evaluate_segments_reference,
    field_sum_min,
    near_box,
    obstacle_arrays,
    potential_scalar,
    segment_eval,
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
            return PlanResult(
                False, reason="goal_occupied", blocking=f"drone {q.drone_id}", where=(q.x, q.y)
            )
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
    origins[ns + 1 :] = goal
    targets = np.vstack([roadmap.nodes[cand_s], np.array([goal]), roadmap.nodes[cand_g]])
    ev = evaluate_segments_reference(
        origins, targets, obs, infl, drones, weight, sharpness_per_m, step
    )
    drone_ok = ev.min_drone > margin
    free_s = (ev.min_static[: ns + 1] >= start_limit) & drone_ok[: ns + 1]
    free_g = ((ev.min_static[ns + 1 :] > margin) & drone_ok[ns + 1 :]).tolist()
    costs = ev.cost.tolist()
    start_edges: list[tuple[int, float]] = []
    for k in np.nonzero(free_s[:ns])[0].tolist()[:k_connect]:
        start_edges.append((int(cand_s[k]), costs[k]))
    if free_s[ns]:
        start_edges.append((n + 1, costs[ns]))
    if not start_edges:
        _, near = obs.nearest(np.array([start]))
        return PlanResult(
            False, reason="start_blocked", blocking=near[0] if near else None, where=start
        )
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
        pts = shortcut_reference(
            pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit
        )
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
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


def shortcut_reference(
    pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit
) -> list[XY]:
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
            ev = evaluate_segments_reference(
                arr[i : i + 1], arr[js], obs, infl, drones, weight, sharpness_per_m, 2.0 * step
            )
            limit = start_limit if (i == 0 and start_limit < margin) else 2.0 * margin
            chain = cum[js] - cum[i]
            ok = (
                (ev.min_static > limit)
                & (ev.min_drone > 2.0 * margin)
                & (ev.cost <= chain * (1.0 + SHORTCUT_TOLERANCE) + 1e-9)
            )
            hits = np.nonzero(ok)[0]
            if len(hits):
                j = int(js[hits[-1]])
        out.append(pts[j])
        i = j
    return out


# --- compiled search (what plan_path runs) ----------------------------------------------------


@njit(inline="always")
def _heap_less(f, g, v, a, b) -> bool:
    """Entry a before entry b: heapq's tuple order (f, g, node), so expansions match the reference."""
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
def edge_cost_with_drones(e, static_cost, edge_geom, drones, weight, sharpness_per_m) -> float:
    # (``e`` indexes both arrays: edges, or adjacency entries with their edges' rows)
    """One edge of :func:`drone_cost_list`: static cost + the drones' Simpson potential, inf
    inside a keep-out. Same arithmetic as the reference; a drone farther than its reach from the
    edge (midpoint distance - half length, a lower bound) is skipped as the reference's hash does."""
    c = static_cost[e]
    if drones.shape[0] == 0 or c == math.inf:
        return c
    ax, ay, dx, dy, inv2, length = (
        edge_geom[e, 0],
        edge_geom[e, 1],
        edge_geom[e, 2],
        edge_geom[e, 3],
        edge_geom[e, 4],
        edge_geom[e, 5],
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


@njit
def astar_kernel(
    adj_start,
    adj_node,
    adj_cost,
    adj_geom,
    nodes,
    node_landmarks,
    drones,
    weight,
    sharpness_per_m,
    start_xy,
    goal_xy,
    start_nodes,
    start_costs,
    goal_nodes,
    goal_costs,
):
    """:func:`astar` + :func:`heuristic` + :func:`drone_cost_list` in one loop over CSR arrays.

    Per-edge data is read in adjacency order (``adj_cost`` = static cost[adj_edge], ``adj_geom``
    = edge_geom[adj_edge]): a node's edges are contiguous, which matters when the rest of the
    simulation has evicted the roadmap from the caches. ``node_landmarks`` is
    :attr:`Roadmap.node_landmarks` ((N, L): a node's landmark distances side by side). Virtual nodes: S = N, G = N + 1 (a start edge to N + 1 is the direct start-goal segment).
    Edge costs with the drones and the heuristic are computed only for the edges and nodes A*
    touches. Returns (chain of node ids S .. G, their g values, expansions); empty if no path.
    """
    n = nodes.shape[0]
    s_id, g_id = n, n + 1
    n_land = node_landmarks.shape[1]
    use_alt = n_land > 0 and goal_nodes.shape[0] > 0
    d_goal = np.empty(n_land)
    upper = np.empty(n_land)
    if use_alt:
        for l in range(n_land):
            lo, hi = math.inf, -math.inf
            for j in range(goal_nodes.shape[0]):
                c = goal_nodes[j]
                link = math.hypot(nodes[c, 0] - goal_xy[0], nodes[c, 1] - goal_xy[1])
                lo = min(lo, node_landmarks[c, l] + link)
                hi = max(hi, node_landmarks[c, l] - link)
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
                        h[v] = _node_heuristic(
                            v, nodes, goal_xy, node_landmarks, d_goal, upper, use_alt
                        )
                    size = _heap_push(hf, hg, hv, size, ng + h[v], ng, v)
            continue
        for k in range(adj_start[u], adj_start[u + 1]):
            v = adj_node[k]
            ng = gu + edge_cost_with_drones(k, adj_cost, adj_geom, drones, weight, sharpness_per_m)
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                if h[v] < 0.0:
                    h[v] = _node_heuristic(
                        v, nodes, goal_xy, node_landmarks, d_goal, upper, use_alt
                    )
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


@njit(inline="always")
def _node_heuristic(v, nodes, goal_xy, node_landmarks, d_goal, upper, use_alt) -> float:
    """:func:`heuristic` for one node: max(Euclidean, ALT)."""
    h = math.hypot(nodes[v, 0] - goal_xy[0], nodes[v, 1] - goal_xy[1])
    if use_alt:
        alt = -math.inf
        for l in range(node_landmarks.shape[1]):
            d = node_landmarks[v, l]
            alt = max(alt, max(d_goal[l] - d, d - upper[l]))
        h = max(h, alt)
    return h


PLANNED, GOAL_BLOCKED, START_BLOCKED, NO_PATH = 0, 1, 2, 3  # plan_kernel's status


@njit
def nearest_kernel(nodes, x, y, count):
    """:meth:`Roadmap.nearest_nodes` by insertion into a sorted buffer (one pass over the nodes)."""
    count = min(count, nodes.shape[0])
    best = np.empty(count, dtype=np.int64)
    best_d = np.empty(count)
    size = 0
    for v in range(nodes.shape[0]):
        d2 = (nodes[v, 0] - x) ** 2 + (nodes[v, 1] - y) ** 2
        if size == count and d2 >= best_d[size - 1]:
            continue
        k = size if size < count else count - 1
        while k > 0 and best_d[k - 1] > d2:
            if k < count:
                best_d[k], best[k] = best_d[k - 1], best[k - 1]
            k -= 1
        best_d[k], best[k] = d2, v
        if size < count:
            size += 1
    return best


@njit
def plan_kernel(
    adj_start,
    adj_node,
    adj_cost,
    adj_geom,
    nodes,
    node_landmarks,
    circles,
    rects,
    bounds,
    has_bounds,
    drones,
    inflation_m,
    weight,
    sharpness_per_m,
    step_m,
    margin_m,
    start_xy,
    goal_xy,
    k_connect,
):
    """:func:`plan_path_reference` after its drone checks, in one call: start/goal clearance,
    connections to the nearest visible nodes, A*. Returns (status, start_limit, chain, g values,
    expansions), status one of PLANNED, GOAL_BLOCKED, START_BLOCKED, NO_PATH.

    The connection segments see the obstacles and drones of the reference's batch (its bounding
    box: start, goal and all 3 k candidates), but only until k free ones per end are found, and
    a segment stops at its first sample that is not free (its cost is then not needed).
    """
    n = nodes.shape[0]
    sx, sy, gx, gy = start_xy[0], start_xy[1], goal_xy[0], goal_xy[1]
    no_chain, no_g = np.zeros(0, dtype=np.int64), np.zeros(0)
    keep_c, keep_r, keep_q = near_box(
        min(sx, gx),
        min(sy, gy),
        max(sx, gx),
        max(sy, gy),
        circles,
        rects,
        drones[:0],
        inflation_m,
        sharpness_per_m,
    )
    _, d_goal, _, _ = segment_eval(
        gx,
        gy,
        gx,
        gy,
        circles,
        keep_c,
        rects,
        keep_r,
        bounds,
        has_bounds,
        drones[:0],
        keep_q,
        inflation_m,
        weight,
        sharpness_per_m,
        step_m,
        -math.inf,
        False,
        -math.inf,
    )
    if d_goal <= margin_m:
        return GOAL_BLOCKED, margin_m, no_chain, no_g, 0
    _, d_start, _, _ = segment_eval(
        sx,
        sy,
        sx,
        sy,
        circles,
        keep_c,
        rects,
        keep_r,
        bounds,
        has_bounds,
        drones[:0],
        keep_q,
        inflation_m,
        weight,
        sharpness_per_m,
        step_m,
        -math.inf,
        False,
        -math.inf,
    )
    start_limit = min(margin_m, d_start - 1e-6)

    count = min(n, 3 * k_connect)
    cand_s = nearest_kernel(nodes, sx, sy, count)
    cand_g = nearest_kernel(nodes, gx, gy, count)
    # the reference's batch box: samples run from an origin o to o + (target - o)
    lo_x, lo_y, hi_x, hi_y = min(sx, gx), min(sy, gy), max(sx, gx), max(sy, gy)
    for k in range(count + 1):
        if k < count:
            tx, ty = sx + (nodes[cand_s[k], 0] - sx), sy + (nodes[cand_s[k], 1] - sy)
        else:
            tx, ty = sx + (gx - sx), sy + (gy - sy)
        lo_x, hi_x, lo_y, hi_y = min(lo_x, tx), max(hi_x, tx), min(lo_y, ty), max(hi_y, ty)
    for k in range(count):
        tx, ty = gx + (nodes[cand_g[k], 0] - gx), gy + (nodes[cand_g[k], 1] - gy)
        lo_x, hi_x, lo_y, hi_y = min(lo_x, tx), max(hi_x, tx), min(lo_y, ty), max(hi_y, ty)
    keep_c, keep_r, keep_q = near_box(
        lo_x, lo_y, hi_x, hi_y, circles, rects, drones, inflation_m, sharpness_per_m
    )

    start_nodes = np.empty(k_connect + 1, dtype=np.int64)
    start_costs = np.empty(k_connect + 1)
    ns = 0
    for k in range(count):
        if ns == k_connect:
            break
        v = cand_s[k]
        cost, _, _, free = segment_eval(
            sx,
            sy,
            nodes[v, 0],
            nodes[v, 1],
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
            start_limit,
            False,
            margin_m,
        )
        if free:
            start_nodes[ns], start_costs[ns] = v, cost
            ns += 1
    cost, _, _, free = segment_eval(
        sx,
        sy,
        gx,
        gy,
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
        start_limit,
        False,
        margin_m,
    )
    if free:
        start_nodes[ns], start_costs[ns] = n + 1, cost
        ns += 1
    if ns == 0:
        return START_BLOCKED, start_limit, no_chain, no_g, 0
    goal_nodes = np.empty(k_connect, dtype=np.int64)
    goal_costs = np.empty(k_connect)
    ng = 0
    for k in range(count):
        if ng == k_connect:
            break
        v = cand_g[k]
        cost, _, _, free = segment_eval(
            gx,
            gy,
            nodes[v, 0],
            nodes[v, 1],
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
            margin_m,
            True,
            margin_m,
        )
        if free:
            goal_nodes[ng], goal_costs[ng] = v, cost
            ng += 1
    chain, gvals, expanded = astar_kernel(
        adj_start,
        adj_node,
        adj_cost,
        adj_geom,
        nodes,
        node_landmarks,
        drones,
        weight,
        sharpness_per_m,
        start_xy,
        goal_xy,
        start_nodes[:ns],
        start_costs[:ns],
        goal_nodes[:ng],
        goal_costs[:ng],
    )
    if chain.shape[0] == 0:
        return NO_PATH, start_limit, chain, gvals, expanded
    return PLANNED, start_limit, chain, gvals, expanded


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

    Same rules and results as :func:`plan_path_reference` (tested on random queries), compiled
    (:func:`plan_kernel`): the drones' potential is added only to the edges A* relaxes, the
    heuristic computed only for the nodes it reaches.
    """
    drones = list(drones or [])
    for q in drones:
        if math.hypot(goal[0] - q.x, goal[1] - q.y) <= q.keepout_m:
            return PlanResult(
                False, reason="goal_occupied", blocking=f"drone {q.drone_id}", where=(q.x, q.y)
            )
    margin = roadmap.margin_m
    infl = roadmap.inflation_m
    obs = static.obstacles
    step = roadmap.config.sample_step_m
    drones = clamp_drones(start, drones, margin)
    qs = drone_array(drones)
    circles, rects, bounds, has_bounds = obstacle_arrays(obs)
    status, start_limit, chain, gvals, expanded = plan_kernel(
        roadmap.adj_start,
        roadmap.adj_node,
        static.adjacency_cost(roadmap),
        roadmap.adj_geom,
        roadmap.nodes,
        roadmap.node_landmarks,
        circles,
        rects,
        bounds,
        has_bounds,
        qs,
        infl,
        weight,
        sharpness_per_m,
        step,
        margin,
        np.array(start, dtype=np.float64),
        np.array(goal, dtype=np.float64),
        k_connect,
    )
    if status == GOAL_BLOCKED:
        _, goal_name = obs.nearest(np.array([goal]))
        return PlanResult(False, reason="goal_blocked", blocking=goal_name[0], where=goal)
    if status == START_BLOCKED:
        _, near = obs.nearest(np.array([start]))
        return PlanResult(
            False, reason="start_blocked", blocking=near[0] if near else None, where=start
        )
    expanded = int(expanded)
    if status == NO_PATH:
        return PlanResult(False, reason="no_path", expanded=expanded)
    nodes_list = roadmap.nodes_list
    pts: list[XY] = [start] + [nodes_list[v] for v in chain[1:-1].tolist()] + [goal]
    raw = tuple(pts)
    if simplify and len(pts) > 2:
        pts = shortcut(
            pts, gvals, obs, infl, qs, weight, sharpness_per_m, step, margin, start_limit
        )
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    return PlanResult(True, tuple(pts), float(gvals[-1]), length, expanded=expanded, raw_points=raw)


def shortcut(
    pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit
) -> list[XY]:
    """:func:`shortcut_reference` compiled (:func:`shortcut_kernel`; ``drones`` as a drone array)."""
    circles, rects, bounds, has_bounds = obstacle_arrays(obs)
    kept = shortcut_kernel(
        np.asarray(pts, dtype=np.float64),
        np.asarray(gvals, dtype=np.float64),
        circles,
        rects,
        bounds,
        has_bounds,
        drones,
        infl,
        weight,
        sharpness_per_m,
        2.0 * step,
        margin,
        start_limit,
    )
    return [pts[j] for j in kept.tolist()]


@njit
def shortcut_kernel(
    points,
    cum,
    circles,
    rects,
    bounds,
    has_bounds,
    drones,
    inflation_m,
    weight,
    sharpness_per_m,
    step_m,
    margin_m,
    start_limit,
):
    """The greedy jumps of :func:`shortcut_reference`; returns the indices of the kept points.

    From point i the candidates are :func:`_candidates` (i, m), their obstacles and drones those
    of the reference's batch (its bounding box); they are tried from the farthest down and the
    first acceptable one is taken (the reference's last hit), so nearer ones are not costed.
    A segment stops at its first sample that fails a clearance limit.
    """
    m = points.shape[0] - 1
    kept = np.empty(m + 1, dtype=np.int64)
    kept[0] = 0
    n_kept = 1
    js = np.empty(m + 1, dtype=np.int64)
    i = 0
    while i < m:
        j = i + 1
        if i + 2 <= m:
            # _candidates(i, m): the next 8, then geometrically sparser, and the last point
            nj = 0
            for c in range(i + 2, min(m, i + 9) + 1):
                js[nj] = c
                nj += 1
            grow, c = 2.0, i + 9
            while c < m:
                c = int(i + 9 + grow)
                grow *= 1.5
                if c < m:
                    js[nj] = c
                    nj += 1
            if js[nj - 1] != m:
                js[nj] = m
                nj += 1
            sx, sy = points[i, 0], points[i, 1]
            lo_x, lo_y, hi_x, hi_y = sx, sy, sx, sy
            for k in range(nj):
                tx, ty = sx + (points[js[k], 0] - sx), sy + (points[js[k], 1] - sy)
                lo_x, hi_x, lo_y, hi_y = min(lo_x, tx), max(hi_x, tx), min(lo_y, ty), max(hi_y, ty)
            keep_c, keep_r, keep_q = near_box(
                lo_x, lo_y, hi_x, hi_y, circles, rects, drones, inflation_m, sharpness_per_m
            )
            # sampled twice as coarsely as the roadmap, so the clearance test keeps twice the margin
            limit = start_limit if (i == 0 and start_limit < margin_m) else 2.0 * margin_m
            for k in range(nj - 1, -1, -1):
                c = js[k]
                cost, min_static, min_drone, complete = segment_eval(
                    sx,
                    sy,
                    points[c, 0],
                    points[c, 1],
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
                    limit,
                    True,
                    2.0 * margin_m,
                )
                if (
                    complete
                    and min_static > limit
                    and min_drone > 2.0 * margin_m
                    and cost <= (cum[c] - cum[i]) * (1.0 + SHORTCUT_TOLERANCE) + 1e-9
                ):
                    j = c
                    break
        kept[n_kept] = j
        n_kept += 1
        i = j
    return kept[:n_kept]


@warmup
def _warm() -> None:
    """A 3-node line graph through every branch of plan_kernel (connections, A*, a drone)."""
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    start, nbr, edge = np.array([0, 1, 3, 4]), np.array([1, 0, 2, 1]), np.array([0, 0, 1, 1])
    geom = np.array([[0.0, 0.0, 1.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]])
    plan_kernel(
        start,
        nbr,
        np.ones(4),
        geom[edge],
        nodes,
        np.zeros((3, 1)),
        np.array([[1.0, 3.0, 0.2]]),
        np.array([[1.0, -3.0, 1.0, 0.1, 1.0, 0.0]]),
        np.array([-5.0, 5.0, -5.0, 5.0]),
        True,
        np.array([[1.0, 1.5, 0.5]]),
        0.3,
        4.0,
        8.0,
        0.1,
        0.05,
        np.array([0.0, 0.1]),
        np.array([2.0, 0.1]),
        2,
    )
    shortcut_kernel(
        nodes,
        np.array([0.0, 1.0, 2.0]),
        np.zeros((0, 3)),
        np.zeros((0, 6)),
        np.array([-5.0, 5.0, -5.0, 5.0]),
        True,
        np.zeros((0, 3)),
        0.3,
        4.0,
        8.0,
        0.2,
        0.05,
        0.05,
    )
