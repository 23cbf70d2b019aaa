"""Leg reachability for ``imavctl validate``: can the inflated drone fly from A to B on the roadmap?

Uses the ground-truth arena (every pole, every window open): a mission is valid when it can be
flown in the real arena. This replaces a purely geometric wall check: a window narrower than
twice the inflation radius (the IMAV small window, 0.90 m < 1.00 m) is impassable, the big one
(1.64 m) is not, and a leg whose end points sit on the far side of a wall is routed through a
window that fits.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import astuple, dataclass

import numpy as np

from imavctl.arena.model import Arena
from imavctl.cache import code_digest, key_of, read_json, write_json
from imavctl.planning import PlannerConfig, ground_truth_elements, plan_ground_truth
from imavctl.planning.costs import obstacle_set
from imavctl.planning.roadmap import get_roadmap
from imavctl.planning.search import PlanResult

XY = tuple[float, float]


@dataclass(frozen=True, slots=True)
class LegResult:
    """reachable; path length (m, None if unreachable); the blocking obstacle's name and where."""

    reachable: bool
    length_m: float | None
    blocking: str | None
    where: XY | None
    detail: str = ""
    waypoints: tuple[XY, ...] = ()
    windows: tuple[str, ...] = ()  # windows the planned path passes, in order


def windows_passed(arena: Arena, points) -> list[str]:
    """Windows whose opening a polyline crosses (in order)."""
    out: list[str] = []
    for a, b in itertools.pairwise(points):
        for wall, window in arena.windows:
            ux, uy = wall.direction
            sa = -(a[0] - wall.start[0]) * uy + (a[1] - wall.start[1]) * ux
            sb = -(b[0] - wall.start[0]) * uy + (b[1] - wall.start[1]) * ux
            if sa == sb or ((sa > 0) == (sb > 0) and sa != 0 and sb != 0):
                continue
            t = sa / (sa - sb)
            px, py = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
            along = (px - wall.start[0]) * ux + (py - wall.start[1]) * uy
            if window.from_m <= along <= window.to_m and (not out or out[-1] != window.name):
                out.append(window.name)
    return out


def window_at(arena: Arena, xy: XY, inflation_m: float):
    """The (wall, window) whose opening (grown by the inflation) contains ``xy``, or None."""
    for wall, window in arena.windows:
        ux, uy = wall.direction
        dx, dy = xy[0] - wall.start[0], xy[1] - wall.start[1]
        along = dx * ux + dy * uy
        across = abs(-dx * uy + dy * ux)
        if (
            window.from_m - inflation_m <= along <= window.to_m + inflation_m
            and across <= wall.thickness_m / 2 + inflation_m
        ):
            return wall, window
    return None


def _window_detail(window, inflation_m: float) -> str:
    return (
        f"{window.name} is {window.width_m:.2f} m wide; the drone needs more than "
        f"{2 * inflation_m:.2f} m (its inflation radius {inflation_m:.2f} m on each side)"
    )


def explain_blocking(
    arena: Arena, start: XY, end: XY, inflation_m: float
) -> tuple[str | None, XY | None, str]:
    """The first obstacle the straight segment start->end enters (inflated), named for people."""
    obs = obstacle_set(
        ground_truth_elements(arena),
        (arena.bounds.x_min, arena.bounds.x_max, arena.bounds.y_min, arena.bounds.y_max),
    )
    length = math.dist(start, end)
    n = max(2, math.ceil(length / 0.02) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.asarray(start) * (1 - t) + np.asarray(end) * t
    values, names = obs.nearest(pts)
    inside = np.nonzero(values <= inflation_m)[0]
    if len(inside) == 0:
        return (
            None,
            None,
            "the straight line is clear; the roadmap found no connection (try a denser roadmap)",
        )
    k = int(inside[0])
    where = (round(float(pts[k, 0]), 3), round(float(pts[k, 1]), 3))
    # If the line passes through a window that is too narrow, that window is the culprit.
    for kk in inside.tolist():
        hit = window_at(arena, (float(pts[kk, 0]), float(pts[kk, 1])), 0.0)
        if hit is not None:
            _, window = hit
            at = (round(float(pts[kk, 0]), 3), round(float(pts[kk, 1]), 3))
            return window.name, at, _window_detail(window, inflation_m)
    name = names[k]
    detail = f"the straight line enters {name} (inflated by {inflation_m:.2f} m) at ({where[0]:.2f}, {where[1]:.2f})"
    for wall in arena.walls:
        if name.startswith(wall.name) and wall.windows:
            narrow = [w for w in wall.windows if w.width_m <= 2 * inflation_m]
            if len(narrow) == len(wall.windows):
                return (
                    narrow[0].name,
                    where,
                    f"{detail}, and every window of {wall.name} is too narrow: "
                    + _window_detail(narrow[0], inflation_m),
                )
    return name, where, detail


_LEG_MEMOS: dict[str, dict[str, list]] = {}


def _decode(value: list) -> LegResult:
    reachable, length_m, blocking, where, detail, waypoints, windows = value
    return LegResult(
        bool(reachable),
        length_m,
        blocking,
        (where[0], where[1]) if where is not None else None,
        detail,
        tuple((p[0], p[1]) for p in waypoints),
        tuple(windows),
    )


def check_leg(
    arena: Arena, start_xy: XY, end_xy: XY, config: PlannerConfig | None = None
) -> LegResult:
    """Is the leg flyable by the inflated drone (ground-truth arena, no other drones)?

    Answers are kept on disk (:mod:`imavctl.cache`, kind ``legs``: one entry per arena, planner
    settings and imavctl source), so validating a mission again needs neither the roadmap nor a
    compiled kernel."""
    config = config or PlannerConfig()
    start = (float(start_xy[0]), float(start_xy[1]))
    end = (float(end_xy[0]), float(end_xy[1]))
    key = key_of(["legs-1", arena.model_dump_json(), config.model_dump_json(), code_digest()])
    memo = _LEG_MEMOS.get(key)
    if memo is None:
        stored = read_json("legs", key)
        memo = stored if isinstance(stored, dict) else {}
        _LEG_MEMOS[key] = memo
    leg = f"{start[0]!r},{start[1]!r},{end[0]!r},{end[1]!r}"
    if leg in memo:
        try:
            return _decode(memo[leg])
        except (TypeError, ValueError, IndexError):
            pass  # a damaged entry: recomputed
    result = _check_leg(arena, start, end, config)
    memo[leg] = list(astuple(result))  # JSON: the fields in order, tuples as lists
    write_json("legs", key, memo)
    return result


def _check_leg(arena: Arena, start: XY, end: XY, config: PlannerConfig) -> LegResult:
    roadmap = get_roadmap(arena, config.roadmap)
    infl = roadmap.inflation_m
    obs = obstacle_set(ground_truth_elements(arena), roadmap.bounds)
    clear, near = obs.nearest(np.array([start]))
    if clear[0] <= infl:
        result = PlanResult(False, reason="start_blocked", blocking=near[0], where=start)
    else:
        result = plan_ground_truth(arena, start, end, None, config, roadmap)
    if result.ok:
        windows = tuple(windows_passed(arena, result.points))
        return LegResult(True, result.length_m, None, None, "", result.points, windows)
    if result.reason in ("start_blocked", "goal_blocked"):
        point = start if result.reason == "start_blocked" else end
        which = "start" if result.reason == "start_blocked" else "end"
        hit = window_at(arena, point, 0.0)
        if hit is not None and hit[1].width_m <= 2 * infl:
            return LegResult(
                False,
                None,
                hit[1].name,
                point,
                f"the leg's {which} point is in {hit[1].name}: " + _window_detail(hit[1], infl),
            )
        blocking = result.blocking or "an obstacle"
        return LegResult(
            False,
            None,
            blocking,
            point,
            f"the leg's {which} point ({point[0]:.2f}, {point[1]:.2f}) is within {infl:.2f} m of "
            f"{blocking}",
        )
    name, where, detail = explain_blocking(arena, start, end, infl)
    return LegResult(False, None, name, where, "no path on the roadmap: " + detail)
