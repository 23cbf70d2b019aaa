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

from imavctl.planning.costs import DroneDisc, StaticCosts, drone_cost_list, evaluate_segments, field_sum_min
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
    """Minimum-cost path from ``start`` to ``goal`` (2-D), avoiding static obstacles and drones."""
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
    ev = evaluate_segments(origins, targets, obs, infl, drones, weight, sharpness_per_m, step)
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
        pts = shortcut(pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit)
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


def shortcut(pts, gvals, obs, infl, drones, weight, sharpness_per_m, step, margin, start_limit) -> list[XY]:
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
            ev = evaluate_segments(arr[i:i + 1], arr[js], obs, infl, drones, weight, sharpness_per_m, 2.0 * step)
            limit = start_limit if (i == 0 and start_limit < margin) else 2.0 * margin
            chain = cum[js] - cum[i]
            ok = (ev.min_static > limit) & (ev.min_drone > 2.0 * margin) & (ev.cost <= chain * (1.0 + SHORTCUT_TOLERANCE) + 1e-9)
            hits = np.nonzero(ok)[0]
            if len(hits):
                j = int(js[hits[-1]])
        out.append(pts[j])
        i = j
    return out
