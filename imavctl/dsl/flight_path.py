"""The path a drone flies in the knowledge replay (imavctl/dsl/knowledge.py).

Its legs (straight legs from its pad, laps flown twice, the landing leg to the nearest spot), the
yaw the mission's rules give along a leg, and each leg's route as the drone's planner would plan
it on the map the drone knows (``KnownMapRouter``). What the drone knows is the replay's business:
the router is told which unknown poles are mapped and which windows are open.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from imavctl.arena.model import Arena
from imavctl.dsl.checks import segment_crossing
from imavctl.dsl.taskgraph import GotoTask, LandTask, LapsTask, LookAt, Span, TakeOffTask, TaskGraph
from imavctl.planning import PlannerConfig
from imavctl.planning.costs import StaticCosts, elements_from_arena, static_costs
from imavctl.planning.roadmap import get_roadmap
from imavctl.planning.search import plan_path

MIN_LOOK_DISTANCE_M = 0.10
"""Closer than this to a look-at point the yaw is kept (as the agent's yaw commander)."""


@dataclass(frozen=True)
class Leg:
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    look: LookAt
    span: Span | None
    what: str  # "goto", "land", "take-off"


def planned_legs(graph: TaskGraph, arena: Arena, pad_index: int) -> list[Leg]:
    """The planned path of the drone on pad ``pad_index``: straight legs, laps flown twice (the
    second lap flies with what the first mapped), the landing leg to the nearest spot."""
    pad = arena.pads[pad_index]
    pos = (pad.x, pad.y, 0.0)
    legs: list[Leg] = []

    def fly(target: tuple[float, float, float], look: LookAt, span: Span | None, what: str) -> None:
        nonlocal pos
        legs.append(Leg(pos, target, look, span, what))
        pos = target

    for task in graph.tasks:
        if isinstance(task, TakeOffTask):
            fly(
                (pos[0], pos[1], arena.drone.take_off_height_m),
                LookAt(kind="keep"),
                task.span,
                "take-off",
            )
        elif isinstance(task, GotoTask):
            target = (pos[0], pos[1], task.target[2]) if task.keep_xy else task.target
            fly(tuple(map(float, target)), task.look_at, task.span, "goto")  # type: ignore[arg-type]
        elif isinstance(task, LapsTask):
            body = task.body
            for _ in range(2):
                for wp in body:
                    fly(tuple(map(float, wp.target)), wp.look_at, wp.span, "goto")  # type: ignore[arg-type]
        elif isinstance(task, LandTask) and task.in_zone and task.spots:
            spot = min(task.spots, key=lambda s: math.hypot(s[0] - pos[0], s[1] - pos[1]))
            z = task.altitude_m if task.altitude_m is not None else pos[2]
            fly((spot[0], spot[1], z), task.look_at, task.span, "land")
    return legs


def look_yaw(look: LookAt, x: float, y: float, previous: float) -> float:
    """The yaw (rad) at (x, y) under the leg's look rule; ``previous`` when it keeps the yaw."""
    if look.kind == "point" and look.point is not None:
        dx, dy = look.point[0] - x, look.point[1] - y
        return math.atan2(dy, dx) if math.hypot(dx, dy) >= MIN_LOOK_DISTANCE_M else previous
    if look.kind == "direction" and look.yaw_deg is not None:
        return math.radians(look.yaw_deg)
    return previous


def _point_segment_m(
    c: tuple[float, float], p: tuple[float, float], q: tuple[float, float]
) -> float:
    """Distance from point c to segment p-q (m)."""
    dx, dy = q[0] - p[0], q[1] - p[1]
    den = dx * dx + dy * dy
    t = 0.0 if den < 1e-12 else min(1.0, max(0.0, ((c[0] - p[0]) * dx + (c[1] - p[1]) * dy) / den))
    return math.hypot(p[0] + t * dx - c[0], p[1] + t * dy - c[1])


class KnownMapRouter:
    """Routes a leg as the drone's planner would on the map it knows (cost maps cached per map)."""

    def __init__(self, arena: Arena, unknown_poles: frozenset[str]):
        self.arena = arena
        self.unknown_poles = unknown_poles
        self.planner = PlannerConfig()
        self.roadmap = get_roadmap(arena, self.planner.roadmap)
        self._static: dict[tuple[frozenset[str], frozenset[str]], StaticCosts] = {}

    def route(
        self, leg: Leg, mapped: frozenset[str], opened: frozenset[str]
    ) -> list[tuple[float, float]]:
        """The leg with the unknown poles ``mapped`` and the windows ``opened``: the straight
        line when it keeps clear of every known or mapped pole, else the planner's path on the
        known map (straight when there is none: E307 says why)."""
        p, q = (leg.start[0], leg.start[1]), (leg.end[0], leg.end[1])
        if math.dist(p, q) < 1e-6:
            return [p, q]
        crosses = any(segment_crossing(p, q, wall) is not None for wall in self.arena.walls)
        need = self.arena.drone.inflation_radius_m + 0.1
        near_pole = any(
            (pole.known or pole.name in mapped)
            and _point_segment_m(pole.center, p, q) < pole.radius_m + need
            for pole in self.arena.poles
        )
        if not crosses and not near_pole:
            return [p, q]
        key = (mapped, opened)
        static = self._static.get(key)
        if static is None:
            unmapped = self.unknown_poles - mapped
            elements = [
                e
                for e in elements_from_arena(
                    self.arena, include_unknown_poles=True, open_windows=set(opened)
                )
                if e.name not in unmapped
            ]
            static = static_costs(
                self.roadmap,
                elements,
                self.planner.potential_weight,
                self.planner.potential_sharpness_per_m,
            )
            self._static[key] = static
        result = plan_path(
            self.roadmap,
            static,
            p,
            q,
            [],
            weight=self.planner.potential_weight,
            sharpness_per_m=self.planner.potential_sharpness_per_m,
            k_connect=self.planner.k_connect,
            simplify=self.planner.simplify,
        )
        if not result.ok or len(result.points) < 2:
            return [p, q]
        return [(float(x), float(y)) for x, y in result.points]
