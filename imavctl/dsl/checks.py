"""Geometric checks of a mission against its arena: points, legs through walls and windows.

``check_leg`` is deliberately the ONE place that decides whether a straight leg between two
waypoints is flyable with respect to walls; the planner issue replaces it with roadmap
reachability. Poles are not considered here: the planner routes around them.
"""

from __future__ import annotations

import itertools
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
    arena: Arena,
    wall: Wall,
    window: Window,
    altitude_m: float | None,
    crossing: tuple[float, float],
    routed: bool,
) -> LegProblem | None:
    """E304 when the leg's altitude is not inside the window's opening less the drone's
    vertical clearance (half its size plus its vertical margin) at either edge."""
    if altitude_m is None or not math.isfinite(altitude_m):
        return None
    clear = arena.drone.vertical_clearance_m
    low, high = window.bottom_m + clear, window.top_m - clear
    if low < altitude_m < high:
        return None
    via = "the planner takes it through" if routed else "it crosses"
    opening = (
        f"{window.name}, which is open between z {_fmt(window.bottom_m)} and {_fmt(window.top_m)} m"
    )
    need = (
        f"the drone needs {_fmt(clear)} m above and below it (half its {_fmt(arena.drone.size_m)} m "
        f"size plus a {_fmt(arena.drone.vertical_margin_m)} m altitude margin)"
    )
    if low < high:
        hint = (
            f"fly this leg at an altitude between {_fmt(low)} and {_fmt(high)} m, e.g. give the "
            f"point a z of {_fmt((low + high) / 2)}"
        )
    else:
        hint = f"{window.name} is too low for this drone at any altitude: use another window"
    if routed:
        hint += "; or add a point in front of a window at this leg's height"
    return LegProblem(
        "E304",
        f"this leg flies at z {_fmt(altitude_m)} m but {via} {opening}: {need}",
        hint,
        wall.name,
        window.name,
        crossing,
    )


def _window_centre(ww: tuple[Wall, Window]) -> tuple[float, float]:
    return ww[0].point_at((ww[1].from_m + ww[1].to_m) / 2)


def _approach_point(
    arena: Arena, ww: tuple[Wall, Window], side_of: tuple[float, float]
) -> tuple[float, float] | None:
    """A free point in front of a window on ``side_of``'s side (checked like a waypoint)."""
    wall, _ = ww
    cx, cy = _window_centre(ww)
    ux, uy = wall.direction
    nx, ny = -uy, ux
    side = 1.0 if (side_of[0] - cx) * nx + (side_of[1] - cy) * ny >= 0 else -1.0
    checker = point_checker(arena)
    for dist in (1.0, 1.5, 0.75, 2.0, 2.5):
        p = (round(cx + side * nx * dist, 2), round(cy + side * ny * dist, 2))
        if checker.check(p) is None:
            return p
    return None


def check_leg(
    arena: Arena,
    start_xy: tuple[float, float],
    end_xy: tuple[float, float],
    altitude_m: float | None = None,
    routed_guess: bool = True,
) -> LegProblem | None:
    """Can the drone get from start to end with respect to the walls? None if yes.

    A leg crossing a wall inside a window needs that window wider than the inflated drone
    (> 2 x inflation radius); a leg crossing a solid part of a wall is accepted when some window
    of the arena fits (the planner routes through it). With ``altitude_m``, the leg's altitude
    must lie inside the opening of each window it crosses less the drone's vertical clearance
    (``DroneFootprint.vertical_clearance_m``) at both edges; for a crossing of a solid part the
    nearest fitting window stands in for the route when ``routed_guess`` (without the planner).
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
                best = min(fitting, key=lambda ww: math.dist(crossing, _window_centre(ww)))
                hint = f"go through {_window_text(*best)} instead"
                front = _approach_point(arena, best, start_xy)
                if front is not None:
                    hint += f": e.g. add a goto to {fmt_xy(front)}, a free point in front of it"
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
            problem = _altitude_problem(arena, wall, inside, altitude_m, crossing, routed=False)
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
        if not routed_guess:
            continue  # the caller checks the planner's real route
        best_wall, best_window = min(
            fitting, key=lambda ww: math.dist(crossing, _window_centre(ww))
        )
        problem = _altitude_problem(
            arena, best_wall, best_window, altitude_m, crossing, routed=True
        )
        if problem:
            return problem
    return None


class PointChecker:
    """Bounds and inflated-obstacle checks for waypoints (ground truth: all poles, all walls).

    The one rule for "can the drone be at this point": ``imavctl validate`` applies it to every
    waypoint and ``imavctl plan`` to its start and goal. A point needs more than the inflation
    radius (m) of clearance from every pole, wall piece and the bounds.
    """

    def __init__(self, arena: Arena):
        self.arena = arena
        self.radius_m = arena.drone.inflation_radius_m
        self.obstacles: ObstacleSet = obstacles_from_arena(arena, include_bounds=False)

    def clearance(self, xy: tuple[float, float]) -> tuple[float, str]:
        """Distance (m) to the nearest obstacle surface or the bounds, and its name."""
        b = self.arena.bounds
        x, y = xy
        edge = min(x - b.x_min, b.x_max - x, y - b.y_min, b.y_max - y)
        clearance, name = math.inf, ""
        if self.obstacles.names:
            values, names = self.obstacles.nearest(np.array([[x, y]], dtype=float))
            clearance, name = float(values[0]), names[0]
        if edge < clearance:
            clearance, name = edge, "arena boundary"
        return clearance, name

    def free_many(self, points: np.ndarray) -> np.ndarray:
        """(K,) bool: which points (K, 2) pass :meth:`check` (one vectorized query)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        b = self.arena.bounds
        x, y = pts[:, 0], pts[:, 1]
        edge = np.minimum.reduce([x - b.x_min, b.x_max - x, y - b.y_min, b.y_max - y])
        clearance = edge
        if self.obstacles.names and len(pts):
            clearance = np.minimum(edge, self.obstacles.clearance(pts))
        return (edge >= 0.0) & (clearance >= self.radius_m)

    def check(self, xy: tuple[float, float]) -> PointProblem | None:
        """None when the drone fits at ``xy`` (metres), else E301 (outside) or E302 (too near)."""
        b = self.arena.bounds
        x, y = xy
        if not (b.x_min <= x <= b.x_max and b.y_min <= y <= b.y_max):
            return PointProblem(
                "E301",
                f"point {fmt_xy(xy)} is outside the arena (x {_fmt(b.x_min)}..{_fmt(b.x_max)}, "
                f"y {_fmt(b.y_min)}..{_fmt(b.y_max)} m)",
                f"keep points at least {_fmt(self.radius_m)} m inside the bounds of arena "
                f"{self.arena.name!r}",
                "arena boundary",
            )
        clearance, name = self.clearance(xy)
        if clearance > self.radius_m or (clearance == self.radius_m and math.isfinite(clearance)):
            return None
        opening = _opening_at(self.arena, xy)
        if opening is not None:
            name = opening.name
            what = f"in the opening of {name} ({_fmt(opening.width_m)} m wide)"
            where = what
        else:
            what = f"pole {name}" if name in self.arena.pole_by_name else name
            where = f"inside {what}" if clearance < 0 else f"{_fmt(clearance)} m from {what}"
        drone = self.arena.drone
        return PointProblem(
            "E302",
            f"point {fmt_xy(xy)} is {where}; the drone needs {_fmt(self.radius_m)} m of clearance "
            f"(half its {_fmt(drone.size_m)} m size plus a {_fmt(drone.safety_margin_m)} m margin)",
            f"move the point at least {_fmt(self.radius_m - clearance)} m further away from "
            f"{name if opening is not None else what}",
            name,
        )


# How far (m) a take-off climb or a landing descent may carry the drone sideways: the firmware's
# hover holds a velocity, not the pad, so a draft moves it. 0.36-0.48 m measured in the
# simulator's real profile on the lab example; real AR Drones drift on take-off too.
TAKE_OFF_DRIFT_M = 0.5


def vertical_clearance_problem(
    arena: Arena, xy: tuple[float, float], what: str
) -> tuple[str, str] | None:
    """W508 message and hint when ``what`` (a pad or a landing spot at ``xy``, metres) is nearer
    an obstacle or the bounds than :data:`TAKE_OFF_DRIFT_M` plus half the drone's size: a drift
    that large would touch it."""
    radius_m = arena.drone.size_m / 2.0
    need_m = TAKE_OFF_DRIFT_M + radius_m
    clearance, name = point_checker(arena).clearance(xy)
    if clearance >= need_m:
        return None
    near = f"pole {name}" if name in arena.pole_by_name else name
    return (
        f"{what} {fmt_xy(xy)} is {_fmt(clearance)} m from {near}: taking off or landing there, "
        f"a draft may carry the drone {_fmt(TAKE_OFF_DRIFT_M)} m sideways, plus its "
        f"{_fmt(radius_m)} m radius would touch it",
        f"in arena {arena.name!r}, keep it at least {_fmt(need_m)} m from walls, poles and the "
        f"bounds (move it {_fmt(need_m - clearance)} m further from {near})",
    )


def _opening_at(arena: Arena, xy: tuple[float, float]) -> Window | None:
    """The window whose opening (between its edges, within its wall's thickness) holds ``xy``."""
    for wall, window in arena.windows:
        ux, uy = wall.direction
        dx, dy = xy[0] - wall.start[0], xy[1] - wall.start[1]
        along, across = dx * ux + dy * uy, abs(-dx * uy + dy * ux)
        if window.from_m <= along <= window.to_m and across <= wall.thickness_m / 2:
            return window
    return None


_CHECKERS: dict[int, tuple[Arena, PointChecker, _Straight]] = {}


def _cached(arena: Arena) -> tuple[PointChecker, _Straight]:
    entry = _CHECKERS.get(id(arena))
    if entry is None or entry[0] is not arena:
        if len(_CHECKERS) > 8:
            _CHECKERS.clear()
        entry = (arena, PointChecker(arena), _Straight(arena))
        _CHECKERS[id(arena)] = entry
    return entry[1], entry[2]


def point_checker(arena: Arena) -> PointChecker:
    """The arena's PointChecker, built once per arena object."""
    return _cached(arena)[0]


class _Straight:
    """Exact clearance of a straight segment (no sampling) against the arena's obstacles.

    A leg whose straight line keeps more than the planner's margin (inflation radius plus half
    its sampling step) from every obstacle is the planner's direct edge: it needs no search.
    """

    def __init__(self, arena: Arena):
        from imavctl.planning import PlannerConfig

        obs = obstacles_from_arena(arena, include_bounds=False)
        self.circles = obs.circles
        self.rects = obs.rects
        b = arena.bounds
        self.bounds = (b.x_min, b.x_max, b.y_min, b.y_max)
        step = PlannerConfig().roadmap.sample_step_m
        self.need_m = arena.drone.inflation_radius_m + step / 2.0 + 1e-6

    def clear_many(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(K,) bool: :meth:`clear` for K legs at once (starts, ends: (K, 2) metres)."""
        a = np.asarray(starts, dtype=float).reshape(-1, 2)
        b = np.asarray(ends, dtype=float).reshape(-1, 2)
        need = self.need_m
        x0, x1, y0, y1 = self.bounds
        ok = np.ones(len(a), dtype=bool)
        for p in (a, b):
            edge = np.minimum.reduce([p[:, 0] - x0, x1 - p[:, 0], p[:, 1] - y0, y1 - p[:, 1]])
            ok &= edge > need
        d = b - a
        length2 = np.maximum((d * d).sum(axis=1), 1e-18)
        for cx, cy, r in self.circles:
            t = np.clip(((cx - a[:, 0]) * d[:, 0] + (cy - a[:, 1]) * d[:, 1]) / length2, 0, 1)
            gap = np.hypot(a[:, 0] + t * d[:, 0] - cx, a[:, 1] + t * d[:, 1] - cy) - r
            ok &= gap > need
        for cx, cy, half_len, half_thick, ux, uy in self.rects:
            px, py = a[:, 0] - cx, a[:, 1] - cy
            lo, hi = np.zeros(len(a)), np.ones(len(a))
            for p0, dd, h in (
                (px * ux + py * uy, d[:, 0] * ux + d[:, 1] * uy, half_len + need),
                (-px * uy + py * ux, -d[:, 0] * uy + d[:, 1] * ux, half_thick + need),
            ):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1, t2 = (-h - p0) / dd, (h - p0) / dd
                parallel = np.abs(dd) < 1e-15
                inside = np.abs(p0) < h
                tmin = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
                tmax = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
                lo, hi = np.maximum(lo, tmin), np.minimum(hi, tmax)
            ok &= lo > hi
        return ok

    def clear(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        need = self.need_m
        x0, x1, y0, y1 = self.bounds
        for x, y in (a, b):  # the free box is convex: its clearance is the end points'
            if min(x - x0, x1 - x, y - y0, y1 - y) <= need:
                return False
        ax, ay = a
        dx, dy = b[0] - ax, b[1] - ay
        length2 = dx * dx + dy * dy
        if len(self.circles):
            c = self.circles
            t = np.clip(((c[:, 0] - ax) * dx + (c[:, 1] - ay) * dy) / max(length2, 1e-18), 0, 1)
            gap = np.hypot(ax + t * dx - c[:, 0], ay + t * dy - c[:, 1]) - c[:, 2]
            if float(gap.min()) <= need:
                return False
        if len(self.rects):
            r = self.rects  # cx, cy, half_len, half_thick, ux, uy: grow by need, test crossing
            hl, ht = r[:, 2] + need, r[:, 3] + need
            ux, uy = r[:, 4], r[:, 5]
            # the segment in each rectangle's frame; slab test against the grown box (a grown
            # box contains the rounded one, so this is conservative: never calls a blocked leg clear)
            px, py = ax - r[:, 0], ay - r[:, 1]
            sa, sc = px * ux + py * uy, -px * uy + py * ux
            da, dc = dx * ux + dy * uy, -dx * uy + dy * ux
            lo, hi = np.zeros(len(r)), np.ones(len(r))
            for p0, d, h in ((sa, da, hl), (sc, dc, ht)):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1, t2 = (-h - p0) / d, (h - p0) / d
                parallel = np.abs(d) < 1e-15
                inside = np.abs(p0) < h
                tmin = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
                tmax = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
                lo, hi = np.maximum(lo, tmin), np.minimum(hi, tmax)
            if bool((lo <= hi).any()):
                return False
        return True


def check_leg_reachable(
    arena: Arena,
    start_xy: tuple[float, float],
    end_xy: tuple[float, float],
    altitude_m: float | None = None,
    *,
    straight_clear: bool | None = None,
    crosses_wall: bool | None = None,
) -> LegProblem | None:
    """Can the inflated drone fly this leg in the ground-truth arena? None if it can.

    Parameters
    ----------
    arena
        The arena (every pole, every window open).
    start_xy, end_xy
        The leg's ends (m).
    altitude_m
        The leg's altitude (m), checked against every window the leg passes.
    straight_clear
        Whether the straight line is clear, when the caller has computed it for many legs at
        once (:func:`straight_legs_clear`); None: computed here.
    crosses_wall
        Whether the leg crosses any wall's centre line (:func:`legs_crossing_walls`); False
        skips the wall rules, which only concern crossings. None: computed here.

    Returns
    -------
    LegProblem | None
        The wall rules of :func:`check_leg` first (a window too narrow: E303; a window crossed
        at a height outside its opening less the drone's vertical clearance: E304); then a leg
        whose straight line is clear is flyable as it is; else the planner's roadmap must have a
        path (E306 otherwise), and every window on the planned path must fit the altitude (E304,
        whichever wall the window is in).
    """
    if crosses_wall is not False:
        problem = check_leg(arena, start_xy, end_xy, altitude_m, routed_guess=False)
        if problem is not None:
            return problem
    if straight_clear is None:
        straight_clear = _cached(arena)[1].clear(start_xy, end_xy)
    if math.dist(start_xy, end_xy) < 1e-6 or straight_clear:
        return None
    from imavctl.planning.reachability import check_leg as roadmap_check

    result = roadmap_check(arena, start_xy, end_xy)  # the roadmap is built once per arena
    if result.reachable:
        if altitude_m is not None:
            by_name = {w.name: (wall, w) for wall, w in arena.windows}
            for name in result.windows:
                wall, window = by_name[name]
                found = _altitude_problem(
                    arena, wall, window, altitude_m, _window_centre((wall, window)), routed=True
                )
                if found is not None:
                    return found
        return None
    where = result.where or end_xy
    pole = _blocking_pole(arena, start_xy, end_xy, result.blocking)
    if pole is not None:
        name, at = pole
        result = type(result)(
            False,
            None,
            name,
            at,
            f"pole {name} blocks the only route: the path that exists without the poles passes "
            f"{fmt_xy(at)}, too near it",
        )
        where = at
    return LegProblem(
        "E306",
        f"no flyable path for this leg: {result.detail}"
        + (
            f" (blocked by {result.blocking})"
            if result.blocking and result.blocking not in result.detail
            else ""
        ),
        f"try `imavctl plan --arena <arena> --from {start_xy[0]:.2f},{start_xy[1]:.2f} "
        f"--to {end_xy[0]:.2f},{end_xy[1]:.2f}`, or add an intermediate point on a free route",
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


def straight_legs_clear(arena: Arena, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(K,) bool: which legs' straight lines keep the planner's margin from every obstacle."""
    return _cached(arena)[1].clear_many(starts, ends)


def legs_crossing_walls(arena: Arena, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(K,) bool: which legs cross some wall's centre line (the test of ``_segment_crossing``,
    with a small tolerance so that a leg touching a wall counts as crossing it)."""
    p = np.asarray(starts, dtype=float).reshape(-1, 2)
    q = np.asarray(ends, dtype=float).reshape(-1, 2)
    r = q - p
    out = np.zeros(len(p), dtype=bool)
    eps = 1e-9
    for wall in arena.walls:
        a = np.asarray(wall.start, dtype=float)
        sx, sy = wall.end[0] - a[0], wall.end[1] - a[1]
        denom = r[:, 0] * sy - r[:, 1] * sx
        ax, ay = a[0] - p[:, 0], a[1] - p[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ax * sy - ay * sx) / denom
            u = (ax * r[:, 1] - ay * r[:, 0]) / denom
        hit = (np.abs(denom) >= 1e-12) & (t >= -eps) & (t <= 1 + eps) & (u >= -eps) & (u <= 1 + eps)
        out |= hit
    return out


def _blocking_pole(
    arena: Arena, start_xy: tuple[float, float], end_xy: tuple[float, float], blocking: str | None
) -> tuple[str, tuple[float, float]] | None:
    """When the roadmap blames something that is not a pole (a wall piece the straight line
    enters, say) but the leg is flyable without the poles: the pole nearest the pole-free path."""
    if not arena.poles or (blocking is not None and blocking in arena.pole_by_name):
        return None
    from imavctl.planning.reachability import check_leg as roadmap_check

    names = {p.name for p in arena.poles}
    bare = arena.model_copy(
        update={"poles": [], "markers": [m for m in arena.markers if m.on not in names]}
    )
    free = roadmap_check(bare, start_xy, end_xy)
    if not free.reachable or len(free.waypoints) < 2:
        return None
    best: tuple[float, str, tuple[float, float]] | None = None
    for a, b in itertools.pairwise(free.waypoints):
        dx, dy = b[0] - a[0], b[1] - a[1]
        length2 = max(dx * dx + dy * dy, 1e-18)
        for p in arena.poles:
            cx, cy = p.center
            t = max(0.0, min(1.0, ((cx - a[0]) * dx + (cy - a[1]) * dy) / length2))
            at = (a[0] + t * dx, a[1] + t * dy)
            gap = math.dist(at, (cx, cy)) - p.radius_m
            if best is None or gap < best[0]:
                best = (gap, p.name, (round(at[0], 2), round(at[1], 2)))
    return (best[1], best[2]) if best is not None else None
