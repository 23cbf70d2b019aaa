"""Leg checks: every waypoint against the arena, every leg between them flyable.

The first leg is checked from every pad (each drone takes off from its own), the next ones from
the previous point, at the take-off height first; a laps block also checks its closing leg (the
last waypoint back to the first) and the spacing of consecutive lap waypoints (W504).
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from imavctl.arena.model import Arena
from imavctl.dsl.checks import LegProblem, fmt_xy, point_checker
from imavctl.dsl.context import Context
from imavctl.dsl.leg_reach import check_leg_reachable, legs_crossing_walls, straight_legs_clear
from imavctl.dsl.tasks import Flight, Resolved

XYZ = tuple[float, float, float]


class _Legs:
    def __init__(self, ctx: Context, arena: Arena):
        self.ctx, self.arena = ctx, arena
        self.reported: set[tuple] = set()
        self.checker = point_checker(arena)
        self._cache: dict[tuple[float, float, float, float, float], LegProblem | None] = {}
        self.free_points: dict[tuple[float, float], bool] = {}
        self.clear_legs: dict[tuple[float, float, float, float], tuple[bool, bool]] = {}

    @cached_property
    def keep_out_m(self) -> float:
        """The planner's keep-out between drones (m), asked only for a laps block."""
        from imavctl.planning import PlannerConfig

        drone = self.arena.drone
        return PlannerConfig().keepout_m(drone.inflation_radius_m, drone.neighbour_radius_m)

    def lap_spacing(self, previous: Resolved, item: Resolved) -> None:
        """W504: lap waypoints nearer than the drone keep-out block each other in a swarm."""
        gap = math.dist(previous.xyz[:2], item.xyz[:2])
        if gap <= 1e-6:
            return
        keep_out = self.keep_out_m
        if gap < keep_out:
            self.ctx.report(
                "W504",
                f"this lap waypoint is {gap:.2f} m from the previous one, nearer than the "
                f"{keep_out:.2f} m the planner keeps between drones: with several drones, a drone "
                "on one waypoint makes the next drone wait",
                item.span,
                f"space lap waypoints more than {keep_out:.2f} m apart (fine for a single drone)",
            )

    def leg(
        self, start: XYZ, end: Resolved, closing: bool = False, origin: str | None = None
    ) -> None:
        z = end.xyz[2] if math.isfinite(end.xyz[2]) else start[2]
        key = (start[0], start[1], end.xyz[0], end.xyz[1], z)
        if key in self._cache:  # a repeated leg (laps, repeated gotos): checked once
            problem = self._cache[key]
        else:
            a, b = (start[0], start[1]), (end.xyz[0], end.xyz[1])
            straight_clear, crosses_wall = self.clear_legs.get(
                (a[0], a[1], b[0], b[1]), (None, None)
            )
            problem = check_leg_reachable(
                self.arena,
                a,
                b,
                altitude_m=z,
                straight_clear=straight_clear,
                crosses_wall=crosses_wall,
            )
            self._cache[key] = problem
        if problem is None:
            return
        seen = (end.span.line, end.span.col, problem.code)
        if seen in self.reported:
            return
        self.reported.add(seen)
        origin = origin or ("the end of the lap" if closing else "the previous position")
        message = (
            f"{problem.message} (leg from {origin} {fmt_xy((start[0], start[1]))} to "
            f"{fmt_xy((end.xyz[0], end.xyz[1]))})"
        )
        self.ctx.report(problem.code, message, end.span, problem.hint)

    def precompute(self, flight: Flight) -> None:
        """Point checks and straight-line clearances of every leg in two vectorized queries:
        validation stays linear and fast for missions of many thousands of waypoints."""
        points = [
            (it.xyz[0], it.xyz[1]) for it in flight if isinstance(it, Resolved) and not it.keep_xy
        ]
        unique = list(dict.fromkeys(points))
        if not unique:
            return
        free = self.checker.free_many(np.array(unique))
        self.free_points = dict(zip(unique, free.tolist(), strict=True))
        pad = self.arena.pads[0]
        starts: list[tuple[float, float]] = []
        ends: list[tuple[float, float]] = []
        pos = (pad.x, pad.y)
        for it in flight:
            if isinstance(it, Resolved) and not it.keep_xy:
                end = (it.xyz[0], it.xyz[1])
                starts.append(pos)
                ends.append(end)
                pos = end
        if starts:
            s_arr, e_arr = np.array(starts), np.array(ends)
            clear = straight_legs_clear(self.arena, s_arr, e_arr).tolist()
            crossing = legs_crossing_walls(self.arena, s_arr, e_arr).tolist()
            for a, b, c, x in zip(starts, ends, clear, crossing, strict=True):
                self.clear_legs[(a[0], a[1], b[0], b[1])] = (c, x)

    def walk(self, flight: Flight) -> None:
        arena = self.arena
        pad = arena.pads[0]
        pos: XYZ = (pad.x, pad.y, arena.drone.take_off_height_m)
        lap_first: Resolved | None = None
        lap_last: Resolved | None = None
        in_lap = False
        first_move = True
        for item in flight:
            if item == "laps-start":
                lap_first, lap_last, in_lap = None, None, True
                continue
            if item == "laps-end":
                if lap_first is not None and lap_last is not None and lap_first is not lap_last:
                    self.leg(lap_last.xyz, lap_first, closing=True)
                    self.lap_spacing(lap_last, lap_first)
                lap_first, lap_last, in_lap = None, None, False
                continue
            if isinstance(item, str):
                continue
            if item.keep_xy:
                pos = (pos[0], pos[1], item.xyz[2])
                continue
            xy = (item.xyz[0], item.xyz[1])
            z = item.xyz[2] if math.isfinite(item.xyz[2]) else pos[2]
            free = self.free_points.get(xy)
            problem = None if free else self.checker.check(xy)
            key = (item.span.line, item.span.col)
            if problem is not None and key not in self.reported:
                self.reported.add(key)
                self.ctx.report(problem.code, problem.message, item.span, problem.hint)
            elif problem is None:
                self.leg(pos, item)
                if first_move:  # every drone flies its first leg from its own pad
                    for k, other in enumerate(arena.pads[1:], start=2):
                        self.leg((other.x, other.y, pos[2]), item, origin=f"pad {k} ({other.name})")
            first_move = False
            if in_lap and lap_last is not None:
                self.lap_spacing(lap_last, item)
            pos = (xy[0], xy[1], z)
            if lap_first is None:
                lap_first = item
            lap_last = item


def check_legs(ctx: Context, arena: Arena, flight: Flight) -> None:
    """Report E301/E302 for waypoints, the leg check's findings for legs, W504 for laps."""
    legs = _Legs(ctx, arena)
    legs.precompute(flight)
    legs.walk(flight)
