"""`imavctl plan --arena PATH --from X,Y --to X,Y`: one planner query, for people debugging a mission.

Exit 0 with the path, 1 when there is none (the reason names the blocking obstacle), 2 on bad input.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import typer
from rich.table import Table

from imavctl.arena import load_arena
from imavctl.arena.geometry import obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.cli.common import cli_errors, stdout
from imavctl.dsl.checks import point_checker
from imavctl.errors import ImavError, SourceLocation, UsageError
from imavctl.planning import PlannerConfig, plan_ground_truth
from imavctl.planning.reachability import explain_blocking, window_at, windows_passed
from imavctl.planning.roadmap import get_roadmap

XY = tuple[float, float]


class NoPathError(ImavError):
    """The planner found no path (exit 1)."""


def parse_xy(text: str, option: str) -> XY:
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError
    except ValueError:
        raise UsageError(
            f"{option} {text!r} is not a point",
            SourceLocation(option),
            hint=f"write it as X,Y in metres, e.g. {option} 6.35,-2.0",
        ) from None
    return (x, y)


def _flyable(arena: Arena, xy: XY, option: str) -> None:
    """The rule validate applies to waypoints (E301/E302): exit 2 when the drone cannot be here."""
    problem = point_checker(arena).check(xy)
    if problem is not None:
        raise UsageError(
            f"{option} {problem.message} [{problem.code}]",
            SourceLocation(option),
            hint=problem.hint,
        )


def _drone_blockers(
    world: Arena, start: XY, goal: XY, others: list[XY], config: PlannerConfig, roadmap
) -> tuple[str, XY, str] | None:
    """When only the other drones block: the first drone whose keep-out the free path enters."""
    keepout = config.keepout_m(roadmap.inflation_m, world.drone.neighbour_radius_m)
    for k, (x, y) in enumerate(others, start=1):
        if math.dist(start, (x, y)) <= keepout:
            return (
                f"drone {k}",
                (x, y),
                f"the start is inside the {keepout:.2f} m keep-out of drone {k} at ({x:.2f}, {y:.2f})",
            )
    free = plan_ground_truth(world, start, goal, [], config, roadmap)
    if not free.ok:
        return None
    for a, b in itertools.pairwise(free.points):
        for k, (x, y) in enumerate(others, start=1):
            ax, ay = a
            dx, dy = b[0] - ax, b[1] - ay
            t = max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / max(dx * dx + dy * dy, 1e-18)))
            if math.dist((ax + t * dx, ay + t * dy), (x, y)) <= keepout:
                return (
                    f"drone {k}",
                    (x, y),
                    f"drone {k} at ({x:.2f}, {y:.2f}) blocks the route (its keep-out is "
                    f"{keepout:.2f} m); without the other drones the path exists",
                )
    return None


def path_report(arena: Arena, points: list[XY], z_m: float | None = None) -> dict:
    """Waypoints, length, minimum clearance (to obstacle surfaces, ground truth) and windows."""
    obs = obstacles_from_arena(arena)
    infl = arena.drone.inflation_radius_m
    clearances = (obs.segment_clearance(a, b) for a, b in itertools.pairwise(points))
    best = min(clearances, key=lambda c: c[0], default=(math.inf, None, ""))
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
    return {
        "ok": True,
        "waypoints": [
            [round(x, 3), round(y, 3)] + ([z_m] if z_m is not None else []) for x, y in points
        ],
        "length_m": round(length, 3),
        "min_clearance_m": round(best[0], 3) if math.isfinite(best[0]) else None,
        "min_clearance_to": best[2] or None,
        "min_clearance_at": [round(best[1][0], 3), round(best[1][1], 3)] if best[1] else None,
        "inflation_m": infl,
        "windows": windows_passed(arena, points),
    }


@cli_errors
def plan(
    arena: Path = typer.Option(..., "--arena", help="arena TOML file"),
    from_: str = typer.Option(..., "--from", help="start X,Y in metres"),
    to: str = typer.Option(..., "--to", help="goal X,Y in metres"),
    drone: list[str] | None = typer.Option(
        None, "--drone", help="another drone at X,Y (repeatable); all given drones count"
    ),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Plan one 2-D path on the GROUND-TRUTH arena (every pole, every window open).

    Agents in flight plan on what they know (known poles and windows, plus what their obstacle
    detector maps); this command shows what the real arena allows. Obstacles are inflated by the
    arena's drone inflation radius; other drones keep 1.0 m + the inflation.
    """
    start = parse_xy(from_, "--from")
    goal = parse_xy(to, "--to")
    others = [parse_xy(d, "--drone") for d in (drone or [])]
    world = load_arena(arena)
    _flyable(world, start, "--from")
    _flyable(world, goal, "--to")
    config = PlannerConfig()
    roadmap = get_roadmap(world, config.roadmap)
    result = plan_ground_truth(world, start, goal, others, config, roadmap)
    infl = roadmap.inflation_m
    if not result.ok:
        name: str | None
        where: XY | None
        if result.reason == "goal_occupied":
            at = result.where or goal
            name, where, detail = (
                result.blocking,
                at,
                f"the goal is inside the keep-out of {result.blocking} at ({at[0]:.2f}, {at[1]:.2f})",
            )
        elif others and (blocker := _drone_blockers(world, start, goal, others, config, roadmap)):
            name, where, detail = blocker
        elif result.reason in ("start_blocked", "goal_blocked"):
            point = start if result.reason == "start_blocked" else goal
            hit = window_at(world, point, 0.0)
            name = (
                hit[1].name if hit is not None and hit[1].width_m <= 2 * infl else result.blocking
            )
            where = point
            which = "start" if result.reason == "start_blocked" else "goal"
            detail = (
                f"the {which} ({point[0]:.2f}, {point[1]:.2f}) is within {infl:.2f} m of {name}"
            )
            if hit is not None and name == hit[1].name:
                detail += f" ({name} is {hit[1].width_m:.2f} m wide, the drone needs more than {2 * infl:.2f} m)"
        else:  # the other drones were found not to block above
            name, where, detail = explain_blocking(world, start, goal, infl)
            if others and name is None:
                detail = "other drones block every route"
        if as_json:
            stdout.print_json(
                data={
                    "ok": False,
                    "reason": result.reason,
                    "blocking": name,
                    "where": list(where) if where else None,
                    "detail": detail,
                }
            )
            raise typer.Exit(1)
        raise NoPathError(
            f"no path from ({start[0]:g}, {start[1]:g}) to ({goal[0]:g}, {goal[1]:g}): {detail}",
            SourceLocation(str(arena)),
            hint=(
                "move the start, the goal or the other drones (--drone): drones keep out of each "
                "other's way"
                if name and name.startswith("drone ")
                else "move the point away from the obstacle or check the arena's windows and poles"
            ),
        )
    report = path_report(world, list(result.points))
    report["cost"] = round(result.cost, 3)
    if as_json:
        stdout.print_json(data=report)
        return
    stdout.print(
        f"[bold green]path[/bold green] from ({start[0]:g}, {start[1]:g}) to ({goal[0]:g}, {goal[1]:g}) in arena '{world.name}' (ground truth)"
    )
    table = Table(box=None, pad_edge=False)
    table.add_column("#", justify="right")
    table.add_column("x (m)", justify="right")
    table.add_column("y (m)", justify="right")
    for k, (x, y) in enumerate(report["waypoints"]):
        table.add_row(str(k), f"{x:.2f}", f"{y:.2f}")
    stdout.print(table)
    stdout.print(f"length {report['length_m']:.2f} m")
    stdout.print(
        f"minimum clearance {report['min_clearance_m']:.2f} m to {report['min_clearance_to']} "
        f"(inflation {infl:.2f} m, margin {report['min_clearance_m'] - infl:.2f} m)"
    )
    stdout.print("windows " + (", ".join(report["windows"]) if report["windows"] else "none"))
