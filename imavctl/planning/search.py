"""Path search: a minimum-cost 2-D path over the roadmap between any two points, then shortcuts.

:func:`plan_path` is pure: roadmap + static costs + other drones in, a path (or the reason there
is none) out. The start and goal are virtual nodes linked to their k nearest *visible* roadmap
nodes (and to each other when the straight segment is free); A* (:mod:`imavctl.planning.astar`)
finds the cheapest chain, and greedy shortcuts (the original's postCost rule) straighten it where
a direct segment is free and no costlier. Everything after the drone checks is compiled.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from imavctl.jit import njit, warmup
from imavctl.planning.astar import Graph, Links, astar_kernel
from imavctl.planning.costs import DroneDisc, StaticCosts, discs_key, drone_array
from imavctl.planning.field import (
    FieldParams,
    ObstacleArrays,
    near_box,
    obstacle_arrays,
    segment_eval,
)
from imavctl.planning.roadmap import Roadmap

XY = tuple[float, float]
INF = math.inf
SHORTCUT_TOLERANCE = 0.002  # relative: sampling noise between a chain and its shortcut


@dataclass(frozen=True, slots=True)
class PlanResult:
    """A planned 2-D path (m), or why there is none.

    reason: "" (ok) | "start_blocked" | "goal_blocked" | "goal_occupied" | "no_path";
    ``blocking`` names the obstacle or drone, ``where`` is the blocked point; ``cost`` is the
    path's cost before shortcuts (>= its length, m), ``raw_points`` the A* chain before them.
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


PLANNED, GOAL_BLOCKED, START_BLOCKED, NO_PATH = 0, 1, 2, 3  # plan_kernel's status


@njit
def _point_clearance(x, y, obstacles, near, field) -> float:
    """Distance from (x, y) to the nearest inflated static surface among ``near`` (m)."""
    no_drones = np.zeros((0, 3))
    return segment_eval(
        x, y, x, y, obstacles, no_drones, near, field, -math.inf, np.bool_(False), -math.inf
    )[1]


@njit
def _links(x, y, candidates, nodes, obstacles, drones, near, field, floor, strict, margin_m, k):
    """The first ``k`` candidate nodes whose segment from (x, y) is free, with their costs."""
    out_nodes = np.empty(k + 1, dtype=np.int64)
    out_costs = np.empty(k + 1)
    count = 0
    for v in candidates:
        if count == k:
            break
        cost, _, _, free = segment_eval(
            x, y, nodes[v, 0], nodes[v, 1], obstacles, drones, near, field, floor, strict, margin_m
        )
        if free:
            out_nodes[count], out_costs[count] = v, cost
            count += 1
    return out_nodes, out_costs, count


@njit
def plan_kernel(graph, obstacles, drones, field, margin_m, start_xy, goal_xy, k_connect, simplify):
    """Start/goal clearance, links to the nearest visible nodes, A*, shortcuts, in one call (a
    call with named tuples costs several microseconds to dispatch: one per plan).

    Returns (status, chain, g values, expansions, kept), status one of PLANNED, GOAL_BLOCKED,
    START_BLOCKED, NO_PATH; ``chain`` is S, nodes, G; ``kept`` the indices into the chain of the
    points the shortcuts keep (all of them without ``simplify``). The links see the obstacles and
    drones near the box of start, goal and all 3 k candidates, and a link stops at its first
    sample that is not free (its cost is then not needed). The first segment must keep
    ``start_limit`` (less than the margin when the start itself is closer than that to an
    obstacle).
    """
    nodes = graph.nodes
    n = nodes.shape[0]
    sx, sy, gx, gy = start_xy[0], start_xy[1], goal_xy[0], goal_xy[1]
    no_chain, no_g = np.zeros(0, dtype=np.int64), np.zeros(0)
    near = near_box(
        min(sx, gx), min(sy, gy), max(sx, gx), max(sy, gy), obstacles, drones[:0], field
    )
    if _point_clearance(gx, gy, obstacles, near, field) <= margin_m:
        return GOAL_BLOCKED, no_chain, no_g, 0, no_chain
    start_limit = min(margin_m, _point_clearance(sx, sy, obstacles, near, field) - 1e-6)

    count = min(n, 3 * k_connect)
    cand_s = nearest_kernel(nodes, sx, sy, count)
    cand_g = nearest_kernel(nodes, gx, gy, count)
    # the box of every link: samples run from an origin o to o + (target - o)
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
    near = near_box(lo_x, lo_y, hi_x, hi_y, obstacles, drones, field)

    start_nodes, start_costs, ns = _links(
        sx,
        sy,
        cand_s,
        nodes,
        obstacles,
        drones,
        near,
        field,
        start_limit,
        np.bool_(False),
        margin_m,
        k_connect,
    )
    cost, _, _, free = segment_eval(
        sx, sy, gx, gy, obstacles, drones, near, field, start_limit, np.bool_(False), margin_m
    )
    if free:
        start_nodes[ns], start_costs[ns] = n + 1, cost
        ns += 1
    if ns == 0:
        return START_BLOCKED, no_chain, no_g, 0, no_chain
    goal_nodes, goal_costs, ng = _links(
        gx,
        gy,
        cand_g,
        nodes,
        obstacles,
        drones,
        near,
        field,
        margin_m,
        np.bool_(True),
        margin_m,
        k_connect,
    )
    chain, gvals, expanded = astar_kernel(
        graph,
        drones,
        field.weight,
        field.sharpness_per_m,
        start_xy,
        goal_xy,
        Links(start_nodes[:ns], start_costs[:ns]),
        Links(goal_nodes[:ng], goal_costs[:ng]),
    )
    m = chain.shape[0]
    if m == 0:
        return NO_PATH, chain, gvals, expanded, no_chain
    if not simplify or m <= 2:
        return PLANNED, chain, gvals, expanded, np.arange(m)
    points = np.empty((m, 2))
    points[0, 0], points[0, 1] = sx, sy
    for i in range(1, m - 1):
        points[i, 0], points[i, 1] = nodes[chain[i], 0], nodes[chain[i], 1]
    points[m - 1, 0], points[m - 1, 1] = gx, gy
    coarse = FieldParams(field.inflation_m, field.weight, field.sharpness_per_m, 2.0 * field.step_m)
    kept = shortcut_kernel(points, gvals, obstacles, drones, coarse, margin_m, start_limit)
    return PLANNED, chain, gvals, expanded, kept


@njit
def shortcut_kernel(points, cum, obstacles, drones, field, margin_m, start_limit):
    """Greedy shortcuts of a chain (``points`` (M, 2) m, ``cum`` its cumulative costs): from
    each kept point jump to the farthest candidate later point whose straight segment is free and
    no costlier than the chain it replaces; returns the indices of the kept points.

    Candidates from point i: the next 8, then geometrically sparser, and the last point (bounded
    work per jump); they are tried from the farthest down and the first acceptable one is taken.
    ``field.step_m`` is twice the roadmap's, so the clearance test keeps twice the margin.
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
            near = near_box(lo_x, lo_y, hi_x, hi_y, obstacles, drones, field)
            limit = start_limit if (i == 0 and start_limit < margin_m) else 2.0 * margin_m
            for k in range(nj - 1, -1, -1):
                c = js[k]
                cost, min_static, min_drone, complete = segment_eval(
                    sx,
                    sy,
                    points[c, 0],
                    points[c, 1],
                    obstacles,
                    drones,
                    near,
                    field,
                    limit,
                    np.bool_(True),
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
    """Minimum-cost 2-D path from ``start`` to ``goal``, avoiding static obstacles and drones.

    Parameters
    ----------
    roadmap
        The arena's roadmap (:func:`imavctl.planning.roadmap.get_roadmap`).
    static
        Its edge costs for the static obstacles the drone knows (:func:`static_costs`).
    start, goal
        (x, y) in m.
    drones
        Other drones as keep-out discs; one we are already inside shrinks to let us leave.
    weight, sharpness_per_m
        The potential field's w and k (1/m) in cost = length + w * integral of U.
    k_connect
        Start and goal link to this many nearest visible roadmap nodes.
    simplify
        Shortcut the A* chain.

    Returns
    -------
    PlanResult
        The path from ``start`` to ``goal`` (every segment keeps the inflation clearance from the
        static obstacles and stays out of the keep-outs), or the reason there is none.
    """
    drones = list(drones or [])
    for q in drones:
        if math.hypot(goal[0] - q.x, goal[1] - q.y) <= q.keepout_m:
            return PlanResult(
                False, reason="goal_occupied", blocking=f"drone {q.drone_id}", where=(q.x, q.y)
            )
    # a search with the inputs of a recent one has its answer (the types too: they are in it)
    key = ("plan_path", *map(_typed, (*start, *goal)), type(start), type(goal), discs_key(drones))
    key += (weight, sharpness_per_m, k_connect, simplify)
    return static.answer(
        key,
        roadmap,
        lambda: _plan_path(
            roadmap, static, start, goal, drones, weight, sharpness_per_m, k_connect, simplify
        ),
    )


def _typed(value: float) -> tuple[type, float]:
    return type(value), value


def _plan_path(
    roadmap: Roadmap,
    static: StaticCosts,
    start: XY,
    goal: XY,
    drones: list[DroneDisc],
    weight: float,
    sharpness_per_m: float,
    k_connect: int,
    simplify: bool,
) -> PlanResult:
    """:func:`plan_path` past its drone checks, searched."""
    margin = roadmap.margin_m
    obs = static.obstacles
    step = roadmap.config.sample_step_m
    qs = drone_array(clamp_drones(start, drones, margin))
    obstacles = obstacle_arrays(obs)
    field = FieldParams(float(roadmap.inflation_m), float(weight), float(sharpness_per_m), step)
    status, chain, gvals, expanded, kept = plan_kernel(
        static.graph(roadmap),
        obstacles,
        qs,
        field,
        margin,
        np.array(start, dtype=np.float64),
        np.array(goal, dtype=np.float64),
        k_connect,
        simplify,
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
    if len(kept) < len(pts):
        pts = [pts[j] for j in kept.tolist()]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    return PlanResult(True, tuple(pts), float(gvals[-1]), length, expanded=expanded, raw_points=raw)


@warmup
def _warm() -> None:
    """A 3-node line graph through every branch of plan_kernel (links, A*, a drone)."""
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    start, nbr, edge = np.array([0, 1, 3, 4]), np.array([1, 0, 2, 1]), np.array([0, 0, 1, 1])
    geom = np.array([[0.0, 0.0, 1.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]])
    obstacles = ObstacleArrays(
        np.array([[1.0, 3.0, 0.2]]),
        np.array([[1.0, -3.0, 1.0, 0.1, 1.0, 0.0]]),
        np.array([-5.0, 5.0, -5.0, 5.0]),
        True,
    )
    field = FieldParams(0.3, 4.0, 8.0, 0.1)
    plan_kernel(
        Graph(start, nbr, np.ones(4), geom[edge], nodes, np.zeros((3, 1))),
        obstacles,
        np.array([[1.0, 1.5, 0.5]]),
        field,
        0.05,
        np.array([0.0, 0.1]),
        np.array([2.0, 0.1]),
        2,
        True,
    )
