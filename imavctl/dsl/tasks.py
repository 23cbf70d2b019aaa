"""Statements to tasks: points, gotos, climbs, hovers, sleeps, laps and land.

Besides the tasks, ``build_tasks`` returns the resolved waypoints in flight order for the leg
checks (imavctl/dsl/legs.py); the strings "laps-start"/"laps-end" delimit a lap's body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from imavctl.arena.model import Arena
from imavctl.dsl import ast
from imavctl.dsl.checks import (
    LANDING_RADIUS_M,
    LANDING_SPOT_MARGIN_M,
    TAKE_OFF_DRIFT_M,
    crowded_landing_spots,
    crowded_pads,
    fmt_xy,
    landing_spot_spacing_m,
    pad_spacing_m,
    vertical_clearance_problem,
)
from imavctl.dsl.context import Context, fmt_value, to_span
from imavctl.dsl.names import resolve_look, resolve_point
from imavctl.dsl.settings import is_task
from imavctl.dsl.taskgraph import (
    GotoTask,
    HoverTask,
    LandTask,
    LapsTask,
    SleepTask,
    TakeOffTask,
    Task,
)


@dataclass
class Resolved:
    """A waypoint with coordinates resolved (metres; z nan = keep the altitude), for the legs."""

    xyz: tuple[float, float, float]
    span: ast.SrcSpan
    keep_xy: bool = False


Flight = list[Resolved | str]


def _task(ctx: Context, task_id: int, span: ast.SrcSpan) -> dict[str, Any]:
    """The fields every task has: its id, its source span and its label (the source line)."""
    return {"id": task_id, "span": to_span(span), "label": ctx.line_label(span)}


def collect_points(ctx: Context, stmts: list[ast.Statement]) -> None:
    """The mission's ``point NAME = (x, y[, z])`` definitions into ``ctx.points`` (E105 twice)."""
    poles = {p.name for p in ctx.arena.poles} if ctx.arena else set()
    for s in stmts:
        if not isinstance(s, ast.PointDef):
            continue
        if s.name in ctx.points:
            prev = ctx.points[s.name][0]
            ctx.report(
                "E105",
                f"point '{s.name}' is defined twice (first on line {prev.span.line})",
                s.name_span,
                "give each point its own name",
            )
            continue
        if s.name in poles:
            ctx.report(
                "E105",
                f"'{s.name}' is already the name of a pole",
                s.name_span,
                "choose another name for the point",
            )
            continue
        p = s.point
        ok = ctx.finite(p.x, "coordinate") & ctx.finite(p.y, "coordinate")
        z = None
        if p.z is not None:
            z = ctx.altitude(p.z, "the point's altitude")
            ok = ok and z is not None
        if ok:
            ctx.points[s.name] = (s, (p.x.value, p.y.value, z))
        else:
            ctx.points[s.name] = (s, (0.0, 0.0, None))
            ctx.bad_points.add(s.name)


def goto_task(ctx: Context, s: ast.Goto, task_id: int, flight: Flight) -> GotoTask | None:
    xyz, name = resolve_point(ctx, s.target)
    if name is not None and name in ctx.bad_points:
        xyz = None
    look = resolve_look(ctx, s.look)
    if xyz is None or look is None:
        return None
    z = xyz[2] if xyz[2] is not None else ctx.altitude_m
    flight.append(Resolved((xyz[0], xyz[1], z), s.target.span))
    return GotoTask(
        **_task(ctx, task_id, s.span), target=(xyz[0], xyz[1], z), point_name=name, look_at=look
    )


def _laps(ctx: Context, s: ast.Laps, laps_id: int, flight: Flight) -> LapsTask | None:
    budget = ctx.duration(s.budget, "laps time budget")
    body: list[GotoTask] = []
    flight.append("laps-start")
    ok = budget is not None
    for k, wp in enumerate(s.body):
        task = goto_task(ctx, wp, laps_id * 1000 + k + 1, flight)
        if task is None:
            ok = False
        else:
            body.append(task)
    flight.append("laps-end")
    if not ok or not body or budget is None:
        return None
    fields = _task(ctx, laps_id, s.head_span) | {"span": to_span(s.span)}  # labelled by its head
    return LapsTask(**fields, budget_s=budget, body=body)


def _check_drift_room(
    ctx: Context, places: list[tuple[str, tuple[float, float]]], s: ast.Statement
) -> None:
    """W508 at ``s`` for each pad / landing spot a take-off or landing drift could touch."""
    assert ctx.arena is not None
    for what, xy in places:
        problem = vertical_clearance_problem(ctx.arena, xy, what)
        if problem is not None:
            ctx.report("W508", problem[0], s.span, problem[1])


def _check_spot_spacing(ctx: Context, arena: Arena, s: ast.Land) -> None:
    """E310 at ``s`` for each pair of landing spots too near for two drones landing on them."""
    spots = arena.landing_zone.spots if arena.landing_zone else []
    need = landing_spot_spacing_m(arena)
    for i, j, dist in crowded_landing_spots(arena):
        ctx.report(
            "E310",
            f"landing spots {i + 1} {fmt_xy(spots[i])} and {j + 1} {fmt_xy(spots[j])} are "
            f"{fmt_value(dist)} m apart: two drones landing on them need {fmt_value(need)} m (each "
            f"sets down within {fmt_value(LANDING_RADIUS_M)} m of its spot, plus the drone's "
            f"{fmt_value(arena.drone.size_m)} m and {fmt_value(LANDING_SPOT_MARGIN_M)} m for their "
            "localization errors)",
            s.span,
            f"in arena {arena.name!r}, move landing_zone.spots[{i}] or [{j}] at least "
            f"{fmt_value(need - dist)} m further apart",
        )


def _check_pad_spacing(ctx: Context, arena: Arena, s: ast.Statement) -> None:
    """W510 at ``s`` for each pair of pads too near for a drone taking off beside another."""
    pads, need = arena.pads, pad_spacing_m(arena)
    for i, j, dist in crowded_pads(arena):
        ctx.report(
            "W510",
            f"pads {pads[i].name} {fmt_xy((pads[i].x, pads[i].y))} and {pads[j].name} "
            f"{fmt_xy((pads[j].x, pads[j].y))} are {fmt_value(dist)} m apart: a drone taking off "
            f"may drift {fmt_value(TAKE_OFF_DRIFT_M)} m sideways, and with the drone's "
            f"{fmt_value(arena.drone.size_m)} m it would touch the one still standing on the "
            f"other pad ({fmt_value(need)} m needed)",
            s.span,
            f"in arena {arena.name!r}, move pads[{i}] or [{j}] at least "
            f"{fmt_value(need - dist)} m further apart",
        )


def _land(ctx: Context, s: ast.Land, task_id: int, flight: Flight) -> LandTask | None:
    look = resolve_look(ctx, s.look)
    spots: list[tuple[float, float]] = []
    arena = ctx.arena
    if s.in_zone and arena is not None:
        if arena.landing_zone is None:
            ctx.report(
                "E305",
                f"arena '{arena.name}' has no landing zone",
                s.span,
                "use plain `land` to land where the drone is",
            )
        else:
            spots = list(arena.landing_zone.spots)
            _check_drift_room(ctx, [(f"landing spot {k}", xy) for k, xy in enumerate(spots, 1)], s)
            if len(arena.pads) > 1:  # more than one drone may land there
                _check_spot_spacing(ctx, arena, s)
            flight.append(Resolved((spots[0][0], spots[0][1], math.nan), s.span))
    hover_s: float | None = 0.0
    if s.hover_before is not None:
        hover_s = ctx.duration(s.hover_before, "hover time before landing")
    if look is None or hover_s is None:
        return None
    return LandTask(
        **_task(ctx, task_id, s.span),
        in_zone=s.in_zone,
        spots=spots,
        look_at=look,
        hover_before_s=hover_s,
    )


def build_tasks(ctx: Context, stmts: list[ast.Statement]) -> tuple[list[Task], Flight]:
    """The tasks (ids from 1 in order; a lap's waypoints are ``1000 * lap id + k``) and the flight."""
    tasks: list[Task] = []
    flight: Flight = []
    next_id = 1
    for s in stmts:
        if not is_task(s):
            continue
        task: Task | None = None
        if isinstance(s, ast.TakeOff):
            task = TakeOffTask(**_task(ctx, next_id, s.span))
            flight.append("take-off")
            if ctx.arena is not None:
                _check_drift_room(ctx, [(f"pad {p.name}", (p.x, p.y)) for p in ctx.arena.pads], s)
                _check_pad_spacing(ctx, ctx.arena, s)
        elif isinstance(s, ast.Goto):
            task = goto_task(ctx, s, next_id, flight)
        elif isinstance(s, ast.Climb):
            alt = ctx.altitude(s.altitude, "climb altitude")
            look = resolve_look(ctx, s.look)
            if alt is not None and look is not None:
                pad = ctx.arena.pads[0] if ctx.arena else None
                xy = (pad.x, pad.y) if pad else (0.0, 0.0)
                task = GotoTask(
                    **_task(ctx, next_id, s.span),
                    target=(xy[0], xy[1], alt),
                    look_at=look,
                    keep_xy=True,
                )
                flight.append(Resolved((math.nan, math.nan, alt), s.altitude.span, keep_xy=True))
        elif isinstance(s, ast.Pause):
            d = ctx.duration(s.duration, f"{s.kind} time")
            if d is not None:
                cls = HoverTask if s.kind == "hover" else SleepTask
                task = cls(**_task(ctx, next_id, s.span), duration_s=d)
        elif isinstance(s, ast.Laps):
            task = _laps(ctx, s, next_id, flight)
        elif isinstance(s, ast.Land):
            task = _land(ctx, s, next_id, flight)
        if task is not None:
            tasks.append(task)
        next_id += 1
    return tasks, flight
