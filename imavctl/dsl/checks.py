"""Geometric checks of a mission against its arena: points, legs through walls and windows.

``check_leg`` is deliberately the ONE place that decides whether a straight leg between two
waypoints is flyable with respect to walls; ``dsl/leg_reach.py`` adds the planner's roadmap
(poles included). ``PointChecker`` is the one rule for where the drone may be.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from imavctl.arena.geometry import ObstacleSet, obstacles_from_arena
from imavctl.arena.model import Arena, Wall, Window, close_pairs
from imavctl.dsl.context import fmt_value
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE, LinkLossFailsafe

T = TypeVar("T")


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


def fmt_xy(xy: tuple[float, float]) -> str:
    return f"({fmt_value(xy[0])}, {fmt_value(xy[1])})"


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def segment_crossing(p: tuple[float, float], q: tuple[float, float], wall: Wall) -> float | None:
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


def window_text(wall: Wall, window: Window) -> str:
    a, b = wall.point_at(window.from_m), wall.point_at(window.to_m)
    return (
        f"{window.name} ({fmt_value(window.width_m)} m wide, from {fmt_xy(a)} to {fmt_xy(b)}, "
        f"z {fmt_value(window.bottom_m)}-{fmt_value(window.top_m)} m)"
    )


def altitude_band(arena: Arena, window: Window) -> tuple[float, float]:
    """The altitudes (m, open interval) a leg may cross ``window`` at: its opening less the drone's
    vertical clearance at both edges (empty when low >= high)."""
    clear = arena.drone.vertical_clearance_m
    return window.bottom_m + clear, window.top_m - clear


def altitude_problem(
    arena: Arena,
    wall: Wall,
    window: Window,
    altitude_m: float | None,
    crossing: tuple[float, float],
    routed: bool,
    also: Sequence[Window] = (),
) -> LegProblem | None:
    """E304 when the leg's altitude is not inside the window's opening less the drone's
    vertical clearance (half its size plus its vertical margin) at either edge. ``also``: the
    other windows the same leg passes; the hint's altitude fits them all, or says none does."""
    if altitude_m is None or not math.isfinite(altitude_m):
        return None
    clear = arena.drone.vertical_clearance_m
    low, high = altitude_band(arena, window)
    if low < altitude_m < high:
        return None
    via = "the planner takes it through" if routed else "it crosses"
    opening = f"{window.name}, which is open between z {fmt_value(window.bottom_m)} and {fmt_value(window.top_m)} m"
    need = (
        f"the drone needs {fmt_value(clear)} m above and below it (half its {fmt_value(arena.drone.size_m)} m "
        f"size plus a {fmt_value(arena.drone.vertical_margin_m)} m altitude margin)"
    )
    others = list({w.name: w for w in also if w.name != window.name}.values())
    both_low = max([low, *(altitude_band(arena, w)[0] for w in others)])
    both_high = min([high, *(altitude_band(arena, w)[1] for w in others)])
    if low >= high:
        hint = f"{window.name} is too low for this drone at any altitude: use another window"
    elif both_low < both_high:
        hint = (
            f"fly this leg at an altitude between {fmt_value(both_low)} and {fmt_value(both_high)} m, "
            f"e.g. give the point a z of {fmt_value((both_low + both_high) / 2)}"
        )
    else:
        bands = ", ".join(
            f"{w.name} {fmt_value(a)}-{fmt_value(b)} m"
            for w in [window, *others]
            for a, b in [altitude_band(arena, w)]
        )
        hint = (
            f"no one altitude fits every window this leg passes ({bands}): add a point between "
            "them and change the altitude there"
        )
    if routed:
        hint += "; or add a point in front of a window at this leg's height"
    return LegProblem(
        "E304",
        f"this leg flies at z {fmt_value(altitude_m)} m but {via} {opening}: {need}",
        hint,
        wall.name,
        window.name,
        crossing,
    )


def window_centre(ww: tuple[Wall, Window]) -> tuple[float, float]:
    return ww[0].point_at((ww[1].from_m + ww[1].to_m) / 2)


def dist_to(xy: tuple[float, float], ww: tuple[Wall, Window]) -> float:
    """Distance (m) from ``xy`` to the window's centre."""
    return math.dist(xy, window_centre(ww))


def front_points(
    arena: Arena,
    ww: tuple[Wall, Window],
    side_of: tuple[float, float],
    distances_m: tuple[float, ...],
) -> Iterator[tuple[float, float]]:
    """The free points (checked like a waypoint; rounded to cm) in front of a window on
    ``side_of``'s side, at each of ``distances_m`` (m) from its centre along the wall's normal."""
    wall, _ = ww
    cx, cy = window_centre(ww)
    ux, uy = wall.direction
    nx, ny = -uy, ux
    side = 1.0 if (side_of[0] - cx) * nx + (side_of[1] - cy) * ny >= 0 else -1.0
    checker = point_checker(arena)
    for dist in distances_m:
        p = (round(cx + side * nx * dist, 2), round(cy + side * ny * dist, 2))
        if checker.check(p) is None:
            yield p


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
    E303's hint here names the nearest window wide enough (of the same wall first);
    ``leg_reach.check_leg_reachable`` adds a point in front of it checked to be flyable.
    """
    radius = arena.drone.inflation_radius_m
    need = 2.0 * radius
    fitting = passable_windows(arena)
    crossings = []
    for wall in arena.walls:
        along = segment_crossing(start_xy, end_xy, wall)
        if along is not None:
            inside = next((w for w in wall.windows if w.from_m <= along <= w.to_m), None)
            crossings.append((wall, wall.point_at(along), inside))
    passed = [w for _, _, w in crossings if w is not None and w.width_m > need]
    if fitting:  # for E304's hint: where the planner will likely take the solid crossings
        passed += [
            min(fitting, key=lambda ww: math.dist(at, window_centre(ww)))[1]
            for _, at, w in crossings
            if w is None
        ]
    for wall, crossing, inside in crossings:
        if inside is not None and inside.width_m <= need:
            hint = "no window of this arena is wide enough; fly a smaller drone or widen a window"
            if fitting:
                best = min(fitting, key=lambda ww: (ww[0] is not wall, dist_to(crossing, ww)))
                hint = f"go through {window_text(*best)} instead"
            return LegProblem(
                "E303",
                f"this leg goes through {inside.name}, which is {fmt_value(inside.width_m)} m wide: too small for the "
                f"inflated drone, which needs more than 2 x {fmt_value(radius)} m = {fmt_value(need)} m",
                hint,
                wall.name,
                inside.name,
                crossing,
            )
        if inside is not None:
            problem = altitude_problem(
                arena, wall, inside, altitude_m, crossing, routed=False, also=passed
            )
            if problem:
                return problem
            continue
        if not fitting:
            return LegProblem(
                "E303",
                f"this leg crosses {wall.name} at {fmt_xy(crossing)} and no window of the arena is wide enough "
                f"for the drone inflated to {fmt_value(need)} m",
                "keep the mission on one side of the wall, or use an arena with a wider window",
                wall.name,
                None,
                crossing,
            )
        if not routed_guess:
            continue  # the caller checks the planner's real route
        best_wall, best_window = min(fitting, key=lambda ww: math.dist(crossing, window_centre(ww)))
        problem = altitude_problem(
            arena, best_wall, best_window, altitude_m, crossing, routed=True, also=passed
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
                f"point {fmt_xy(xy)} is outside the arena (x {fmt_value(b.x_min)}..{fmt_value(b.x_max)}, "
                f"y {fmt_value(b.y_min)}..{fmt_value(b.y_max)} m)",
                f"keep points at least {fmt_value(self.radius_m)} m inside the bounds of arena "
                f"{self.arena.name!r}",
                "arena boundary",
            )
        clearance, name = self.clearance(xy)
        if clearance > self.radius_m or (clearance == self.radius_m and math.isfinite(clearance)):
            return None
        opening = _opening_at(self.arena, xy)
        if opening is not None:
            name = opening.name
            what = f"in the opening of {name} ({fmt_value(opening.width_m)} m wide)"
            where = what
        else:
            what = f"pole {name}" if name in self.arena.pole_by_name else name
            where = f"inside {what}" if clearance < 0 else f"{fmt_value(clearance)} m from {what}"
        drone = self.arena.drone
        return PointProblem(
            "E302",
            f"point {fmt_xy(xy)} is {where}; the drone needs {fmt_value(self.radius_m)} m of clearance "
            f"(half its {fmt_value(drone.size_m)} m size plus a {fmt_value(drone.safety_margin_m)} m margin)",
            f"move the point at least {fmt_value(self.radius_m - clearance)} m further away from "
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
        f"{what} {fmt_xy(xy)} is {fmt_value(clearance)} m from {near}: taking off or landing there, "
        f"a draft may carry the drone {fmt_value(TAKE_OFF_DRIFT_M)} m sideways, plus its "
        f"{fmt_value(radius_m)} m radius would touch it",
        f"in arena {arena.name!r}, keep it at least {fmt_value(need_m)} m from walls, poles and the "
        f"bounds (move it {fmt_value(need_m - clearance)} m further from {near})",
    )


LANDING_RADIUS_M = 0.15
"""How near its spot (m) a landing drone is when it sets down: the landing flare's rule, the same
figure as ``LANDING_RADIUS_M`` of agent/mission_scheduler.py (a test checks they agree)."""

LANDING_SPOT_MARGIN_M = 0.20
"""Two landing drones' localization errors at touchdown (m), 0.10 m each: the real profile's
estimates were 0.05-0.10 m off at the landings of the IMAV sweep."""


def landing_spot_spacing_m(arena: Arena) -> float:
    """The least distance (m) between two landing spots: each drone sets down within
    ``LANDING_RADIUS_M`` of its spot (2 x 0.15 m), the drones' hulls (0.52 m for the AR Drone)
    and ``LANDING_SPOT_MARGIN_M``: 1.02 m for the AR Drone."""
    return 2.0 * LANDING_RADIUS_M + arena.drone.size_m + LANDING_SPOT_MARGIN_M


def crowded_landing_spots(arena: Arena) -> list[tuple[int, int, float]]:
    """Pairs (i, j, distance in m; 0-based, i < j) of the landing zone's spots nearer each other
    than :func:`landing_spot_spacing_m`."""
    spots = arena.landing_zone.spots if arena.landing_zone else []
    return close_pairs(spots, landing_spot_spacing_m(arena))


def pad_spacing_m(arena: Arena) -> float:
    """The least distance (m) between two take-off pads: a drone taking off drifts up to
    :data:`TAKE_OFF_DRIFT_M` sideways towards the drone still standing on the next pad, and their
    hulls need the drone's size between their centres: 0.5 + 0.52 = 1.02 m for the AR Drone."""
    return TAKE_OFF_DRIFT_M + arena.drone.size_m


def crowded_pads(arena: Arena) -> list[tuple[int, int, float]]:
    """Pairs (i, j, distance in m; 0-based, i < j) of pads nearer each other than
    :func:`pad_spacing_m`."""
    return close_pairs([(pad.x, pad.y) for pad in arena.pads], pad_spacing_m(arena))


def _opening_at(arena: Arena, xy: tuple[float, float]) -> Window | None:
    """The window whose opening (between its edges, within its wall's thickness) holds ``xy``."""
    for wall, window in arena.windows:
        ux, uy = wall.direction
        dx, dy = xy[0] - wall.start[0], xy[1] - wall.start[1]
        along, across = dx * ux + dy * uy, abs(-dx * uy + dy * ux)
        if window.from_m <= along <= window.to_m and across <= wall.thickness_m / 2:
            return window
    return None


def per_arena(build: Callable[[Arena], T]) -> Callable[[Arena], T]:
    """``build(arena)``, computed once per arena object (the last few arenas are kept)."""
    cache: dict[int, tuple[Arena, T]] = {}

    def get(arena: Arena) -> T:
        entry = cache.get(id(arena))
        if entry is None or entry[0] is not arena:
            if len(cache) > 8:
                cache.clear()
            entry = (arena, build(arena))
            cache[id(arena)] = entry
        return entry[1]

    return get


point_checker = per_arena(PointChecker)
"""The arena's PointChecker, built once per arena object."""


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
        f"offline grace {fmt_value(grace_s)} s is shorter than the drone's failsafe: a silent drone "
        f"hovers {fmt_value(failsafe.hover_after_s)} s, lands after {fmt_value(failsafe.land_after_s)} s and "
        f"descends from {fmt_value(altitude_m)} m at {fmt_value(failsafe.descent_mps)} m/s, so it may fly "
        f"{fmt_value(on_ground_s)} s after its last pose; the agents keep it as an obstacle that long",
        f"write `offline grace {math.ceil(on_ground_s - timeout_s)} s` (or more) to say so",
    )
