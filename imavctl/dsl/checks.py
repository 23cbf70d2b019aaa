"""Geometric checks of a mission against its arena: points, legs through walls and windows.

``check_leg`` is deliberately the ONE place that decides whether a straight leg between two
waypoints is flyable with respect to walls; the planner issue replaces it with roadmap
reachability. Poles are not considered here: the planner routes around them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from imavctl.arena.geometry import ObstacleSet, obstacles_from_arena
from imavctl.arena.model import Arena, Wall, Window
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE, LinkLossFailsafe


@dataclass(frozen=True)
class LegProblem:
    """Why a leg cannot be flown: E303 (wall/window) or E304 (altitude vs window opening)."""

    code: str
    message: str
    hint: str
    wall: str
    window: str | None
    crossing_xy: tuple[float, float]


@dataclass(frozen=True)
class PointProblem:
    code: str  # E301 outside bounds, E302 inside an inflated obstacle
    message: str
    hint: str
    obstacle: str


def _fmt(v: float) -> str:
    return f"{v:.2f}".rstrip("0").rstrip(".") if abs(v) < 1e6 else f"{v:.3g}"


def fmt_xy(xy: tuple[float, float]) -> str:
    return f"({_fmt(xy[0])}, {_fmt(xy[1])})"


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def _segment_crossing(p: tuple[float, float], q: tuple[float, float], wall: Wall) -> float | None:
    """Distance along the wall where segment p->q crosses its centre line (None if it does not)."""
    a, b = wall.start, wall.end
    rx, ry = q[0] - p[0], q[1] - p[1]
    sx, sy = b[0] - a[0], b[1] - a[1]
    denom = _cross(rx, ry, sx, sy)
    if abs(denom) < 1e-12:
        return None  # parallel (a leg along the wall has its points inside the wall: E302)
    t = _cross(a[0] - p[0], a[1] - p[1], sx, sy) / denom
    u = _cross(a[0] - p[0], a[1] - p[1], rx, ry) / denom
    if not (0.0 <= t <= 1.0 and 0.0 <= u <= 1.0):
        return None
    return u * wall.length_m


def passable_windows(arena: Arena) -> list[tuple[Wall, Window]]:
    """Windows wider than the inflated drone (width > 2 x inflation radius)."""
    need = 2.0 * arena.drone.inflation_radius_m
    return [(wall, w) for wall, w in arena.windows if w.width_m > need]


def _window_text(wall: Wall, window: Window) -> str:
    a, b = wall.point_at(window.from_m), wall.point_at(window.to_m)
    return (
        f"{window.name} ({_fmt(window.width_m)} m wide, from {fmt_xy(a)} to {fmt_xy(b)}, "
        f"z {_fmt(window.bottom_m)}-{_fmt(window.top_m)} m)"
    )


def _altitude_problem(
    wall: Wall,
    window: Window,
    altitude_m: float | None,
    crossing: tuple[float, float],
    routed: bool,
) -> LegProblem | None:
    if altitude_m is None or not math.isfinite(altitude_m):
        return None
    if window.bottom_m < altitude_m < window.top_m:
        return None
    via = "the planner takes it through" if routed else "it crosses"
    return LegProblem(
        "E304",
        f"this leg flies at z {_fmt(altitude_m)} m but {via} {window.name}, which is open only between "
        f"z {_fmt(window.bottom_m)} and {_fmt(window.top_m)} m",
        f"fly this leg at an altitude between {_fmt(window.bottom_m)} and {_fmt(window.top_m)} m, "
        f"e.g. give the point a z of {_fmt((window.bottom_m + window.top_m) / 2)}",
        wall.name,
        window.name,
        crossing,
    )


def check_leg(
    arena: Arena,
    start_xy: tuple[float, float],
    end_xy: tuple[float, float],
    altitude_m: float | None = None,
) -> LegProblem | None:
    """Can the drone get from start to end with respect to the walls? None if yes.

    A leg crossing a wall inside a window needs that window wider than the inflated drone
    (> 2 x inflation radius); a leg crossing a solid part of a wall is accepted when some window
    of the arena fits (the planner routes through it). Crossing heights must lie strictly inside
    the window's opening (bottom_m, top_m) when ``altitude_m`` is given.
    """
    radius = arena.drone.inflation_radius_m
    need = 2.0 * radius
    fitting = passable_windows(arena)
    for wall in arena.walls:
        along = _segment_crossing(start_xy, end_xy, wall)
        if along is None:
            continue
        crossing = wall.point_at(along)
        inside = next((w for w in wall.windows if w.from_m <= along <= w.to_m), None)
        if inside is not None and inside.width_m <= need:
            if fitting:
                best = min(
                    fitting,
                    key=lambda ww: math.dist(
                        crossing, ww[0].point_at((ww[1].from_m + ww[1].to_m) / 2)
                    ),
                )
                centre = best[0].point_at((best[1].from_m + best[1].to_m) / 2)
                hint = (
                    f"go through {_window_text(*best)} instead: e.g. add a goto to a point in front of it, "
                    f"near {fmt_xy((centre[0], centre[1] - 1.0 if start_xy[1] < centre[1] else centre[1] + 1.0))}"
                )
            else:
                hint = (
                    "no window of this arena is wide enough; fly a smaller drone or widen a window"
                )
            return LegProblem(
                "E303",
                f"this leg goes through {inside.name}, which is {_fmt(inside.width_m)} m wide: too small for the "
                f"inflated drone, which needs more than 2 x {_fmt(radius)} m = {_fmt(need)} m",
                hint,
                wall.name,
                inside.name,
                crossing,
            )
        if inside is not None:
            problem = _altitude_problem(wall, inside, altitude_m, crossing, routed=False)
            if problem:
                return problem
            continue
        if not fitting:
            return LegProblem(
                "E303",
                f"this leg crosses {wall.name} at {fmt_xy(crossing)} and no window of the arena is wide enough "
                f"for the drone inflated to {_fmt(need)} m",
                "keep the mission on one side of the wall, or use an arena with a wider window",
                wall.name,
                None,
                crossing,
            )
        best_wall, best = min(
            fitting,
            key=lambda ww: math.dist(crossing, ww[0].point_at((ww[1].from_m + ww[1].to_m) / 2)),
        )
        problem = _altitude_problem(best_wall, best, altitude_m, crossing, routed=True)
        if problem:
            return problem
    return None


class PointChecker:
    """Bounds and inflated-obstacle checks for waypoints (ground truth: all poles, all walls)."""

    def __init__(self, arena: Arena):
        self.arena = arena
        self.radius_m = arena.drone.inflation_radius_m
        self.obstacles: ObstacleSet = obstacles_from_arena(arena, include_bounds=False)

    def check(self, xy: tuple[float, float]) -> PointProblem | None:
        b = self.arena.bounds
        x, y = xy
        if not (b.x_min <= x <= b.x_max and b.y_min <= y <= b.y_max):
            return PointProblem(
                "E301",
                f"point {fmt_xy(xy)} is outside the arena (x {_fmt(b.x_min)}..{_fmt(b.x_max)}, "
                f"y {_fmt(b.y_min)}..{_fmt(b.y_max)} m)",
                f"keep points at least {_fmt(self.radius_m)} m inside the bounds of arena {self.arena.name!r}",
                "arena boundary",
            )
        edge = min(x - b.x_min, b.x_max - x, y - b.y_min, b.y_max - y)
        clearance, name = math.inf, ""
        if self.obstacles.names:
            values, names = self.obstacles.nearest(np.array([[x, y]], dtype=float))
            clearance, name = float(values[0]), names[0]
        if edge < clearance:
            clearance, name = edge, "arena boundary"
        if clearance >= self.radius_m:
            return None
        what = f"pole {name}" if name in self.arena.pole_by_name else name
        where = f"inside {what}" if clearance < 0 else f"{_fmt(clearance)} m from {what}"
        return PointProblem(
            "E302",
            f"point {fmt_xy(xy)} is {where}; the drone needs {_fmt(self.radius_m)} m of clearance "
            f"(half its {_fmt(self.arena.drone.size_m)} m size plus a {_fmt(self.arena.drone.safety_margin_m)} m margin)",
            f"move the point at least {_fmt(self.radius_m - clearance)} m further away from {what}",
            name,
        )


def check_leg_reachable(
    arena: Arena,
    start_xy: tuple[float, float],
    end_xy: tuple[float, float],
    altitude_m: float | None = None,
) -> LegProblem | None:
    """The wall rules of ``check_leg`` (their explicit messages: a window too narrow, a crossing
    height outside the opening), then reachability on the planner's roadmap with the footprint in
    the ground-truth arena: a leg is valid only if the planner can really fly it (E306)."""
    problem = check_leg(arena, start_xy, end_xy, altitude_m)
    if problem is not None:
        return problem
    if math.dist(start_xy, end_xy) < 1e-6:
        return None
    from imavctl.planning.reachability import (
        check_leg as roadmap_check,
    )  # roadmap built once, cached

    result = roadmap_check(arena, start_xy, end_xy)
    if result.reachable:
        return None
    where = result.where or end_xy
    return LegProblem(
        "E306",
        f"no flyable path for this leg: {result.detail}"
        + (
            f" (blocked by {result.blocking})"
            if result.blocking and result.blocking not in result.detail
            else ""
        ),
        f"try `imavctl plan --arena <arena> --from {start_xy[0]:.2f},{start_xy[1]:.2f} --to {end_xy[0]:.2f},{end_xy[1]:.2f}`, "
        "or add an intermediate point on a free route",
        result.blocking or "",
        None,
        (float(where[0]), float(where[1])),
    )


def offline_grace_problem(
    timeout_s: float, grace_s: float, altitude_m: float, failsafe: LinkLossFailsafe | None = None
) -> tuple[str, str] | None:
    """W505 (message, hint) when ``offline timeout`` + ``offline grace`` (s) end before the
    platform's link-loss failsafe has landed a silent drone flying at ``altitude_m`` (m)."""
    failsafe = failsafe or LINK_LOSS_FAILSAFE
    on_ground_s = failsafe.on_ground_after_s(altitude_m)
    if timeout_s + grace_s >= on_ground_s - 1e-9:
        return None
    return (
        f"offline grace {_fmt(grace_s)} s is shorter than the drone's failsafe: a silent drone "
        f"hovers {_fmt(failsafe.hover_after_s)} s, lands after {_fmt(failsafe.land_after_s)} s and "
        f"descends from {_fmt(altitude_m)} m at {_fmt(failsafe.descent_mps)} m/s, so it may fly "
        f"{_fmt(on_ground_s)} s after its last pose; the agents keep it as an obstacle that long",
        f"write `offline grace {math.ceil(on_ground_s - timeout_s)} s` (or more) to say so",
    )
