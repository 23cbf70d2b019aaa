"""Can the drone fly a leg of a mission at all: the wall rules, then a straight line, then the roadmap.

``check_leg_reachable`` is what ``validate`` asks of every leg: the wall and window rules of
``checks.check_leg``; a leg whose straight line keeps the planner's margin from every obstacle
(``StraightChecker``, exact, no sampling) is flyable as it is; any other needs a path in the
planner's roadmap of the ground-truth arena (E306 otherwise, naming the pole that blocks it).
The ``*_many`` forms answer for many legs in one vectorized query.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.dsl.checks import (
    LegProblem,
    altitude_band,
    altitude_problem,
    check_leg,
    dist_to,
    fmt_xy,
    front_points,
    passable_windows,
    per_arena,
    window_centre,
    window_text,
)
from imavctl.dsl.context import fmt_value


def slab_interval(n: int, slabs) -> tuple[np.ndarray, np.ndarray]:
    """The part ``lo..hi`` of ``n`` segments ``a + t d`` (t in 0..1) inside boxes given per axis
    as slabs ``(p0, d, h)``: the segment's start and direction along the axis, the box's half
    width (arrays of ``n``). ``lo > hi``: the segment misses the box."""
    lo, hi = np.zeros(n), np.ones(n)
    for p0, d, h in slabs:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - p0) / d, (h - p0) / d
        parallel = np.abs(d) < 1e-15
        inside = np.abs(p0) < h
        tmin = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        tmax = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        lo, hi = np.maximum(lo, tmin), np.minimum(hi, tmax)
    return lo, hi


class StraightChecker:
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
            lo, hi = slab_interval(
                len(a),
                (
                    (px * ux + py * uy, d[:, 0] * ux + d[:, 1] * uy, half_len + need),
                    (-px * uy + py * ux, -d[:, 0] * uy + d[:, 1] * ux, half_thick + need),
                ),
            )
            ok &= lo > hi
        return ok

    def clear(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Whether the straight leg a-b (m) keeps more than ``need_m`` from every obstacle."""
        return bool(self.clear_many(np.array([a]), np.array([b]))[0])


straight_checker = per_arena(StraightChecker)
"""The arena's StraightChecker, built once per arena object."""


def check_leg_reachable(
    arena: Arena,
    start_xy: tuple[float, float],
    end_xy: tuple[float, float],
    altitude_m: float | None = None,
    *,
    straight_clear: bool | None = None,
    crosses_wall: bool | None = None,
    hints: bool = True,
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
    hints
        False: E303 (a window too narrow) with the wall rules' hint, not the one checked to be
        flyable (which asks this function of the new legs itself).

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
        if problem is not None and problem.code == "E303" and problem.window and hints:
            hint = _detour_hint(arena, problem, start_xy, end_xy, altitude_m)
            return dataclasses.replace(problem, hint=hint)
        if problem is not None:
            return problem
    if straight_clear is None:
        straight_clear = straight_checker(arena).clear(start_xy, end_xy)
    if math.dist(start_xy, end_xy) < 1e-6 or straight_clear:
        return None
    from imavctl.planning.reachability import check_leg as roadmap_check

    result = roadmap_check(arena, start_xy, end_xy)  # the roadmap is built once per arena
    if result.reachable:
        if altitude_m is not None:
            by_name = {w.name: (wall, w) for wall, w in arena.windows}
            passed = [by_name[name][1] for name in result.windows]
            for name in result.windows:
                wall, window = by_name[name]
                found = altitude_problem(
                    arena,
                    wall,
                    window,
                    altitude_m,
                    window_centre((wall, window)),
                    routed=True,
                    also=passed,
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


def _detour_hint(
    arena: Arena,
    problem: LegProblem,
    start_xy: tuple[float, float],
    end_xy: tuple[float, float],
    altitude_m: float | None,
) -> str:
    """E303's hint for a leg through a window too narrow: the nearest window of the same wall
    wide enough (of any wall when it has none), at the leg's altitude or else the middle of the
    window's band, with a free point in front of it on the start's side from which both new legs
    are flyable at that altitude (checked as validate checks legs)."""
    crossing = problem.crossing_xy
    fitting = passable_windows(arena)
    same = [ww for ww in fitting if ww[0].name == problem.wall]
    candidates = sorted(same or fitting, key=lambda ww: dist_to(crossing, ww))
    for ww in candidates:
        low, high = altitude_band(arena, ww[1])
        if low >= high:
            continue
        z = altitude_m
        if z is not None and not low < z < high:
            z = round((low + high) / 2, 2)
        for front in front_points(arena, ww, start_xy, (1.0, 1.5, 0.75, 2.0, 2.5)):
            legs = ((start_xy, front), (front, end_xy))
            if all(check_leg_reachable(arena, a, b, z, hints=False) is None for a, b in legs):
                at, point, also = "", fmt_xy(front), ""
                if z is not None and z != altitude_m:  # both new legs at the window's z
                    at = f" at z {fmt_value(z)} m, which this leg's altitude does not fit"
                    point = f"({fmt_value(front[0])}, {fmt_value(front[1])}, {fmt_value(z)})"
                    also = f", and give this point a z of {fmt_value(z)}"
                return (
                    f"go through {window_text(*ww)} instead{at}: e.g. add a goto to {point}, a free "
                    f"point in front of it{also}"
                )
    if not candidates:
        return problem.hint
    return (
        f"go through {window_text(*candidates[0])} instead (no point in front of it was found "
        "from which both legs fly: find the way with `imavctl plan`)"
    )


def straight_legs_clear(arena: Arena, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(K,) bool: which legs' straight lines keep the planner's margin from every obstacle."""
    return straight_checker(arena).clear_many(starts, ends)


def legs_crossing_walls(arena: Arena, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(K,) bool: which legs cross some wall's centre line (the test of ``segment_crossing``,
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
