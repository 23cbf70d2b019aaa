"""Battery budget: the mission's estimated flight time per drone against the platform's.

Each drone's estimate is the summary's (imavctl/dsl/summary.py: straight legs at cruise speed,
whole laps, take-off and landing) flown from its own pad. The platform's flight time and reserve
are the AR Drone 2.0's (imavctl/platform/ardrone.py, ``BatteryBudget``, with their sources).
E309 when some drone's estimate leaves less than the reserve.
"""

from __future__ import annotations

from imavctl.arena.model import Arena
from imavctl.dsl.ast import SrcSpan
from imavctl.dsl.diagnostics import Diagnostic
from imavctl.dsl.summary import format_duration, summarize
from imavctl.dsl.taskgraph import LandTask, LapsTask, TaskGraph
from imavctl.platform.ardrone import ARDRONE_BATTERY, BatteryBudget


def per_drone_durations(graph: TaskGraph, arena: Arena) -> tuple[float, ...]:
    """Estimated flight time (s) of the drone on each pad, in pad order."""
    return tuple(summarize(graph, arena, i).estimated_duration_s for i in range(len(arena.pads)))


def battery_diagnostics(
    graph: TaskGraph,
    arena: Arena,
    file: str = "",
    budget: BatteryBudget = ARDRONE_BATTERY,
) -> list[Diagnostic]:
    """E309 when a drone's estimated flight time exceeds the flight time less the reserve."""
    durations = per_drone_durations(graph, arena)
    if not durations:
        return []
    worst = max(range(len(durations)), key=lambda i: durations[i])
    if durations[worst] <= budget.usable_s:
        return []
    where = next((t for t in graph.tasks if isinstance(t, LapsTask)), None) or next(
        (t for t in graph.tasks if isinstance(t, LandTask)), None
    )
    span = where.span if where is not None else None
    return [
        Diagnostic(
            "E309",
            f"drone {worst + 1} (pad {arena.pads[worst].name}) needs about "
            f"{format_duration(durations[worst])} of flight, but the battery gives "
            f"{format_duration(budget.flight_time_s)} and {budget.reserve_fraction:.0%} must stay "
            f"in reserve: at most {format_duration(budget.usable_s)}",
            SrcSpan(span.line, span.col, span.end_line, span.end_col) if span else None,
            f"shorten the laps budget or the route by "
            f"{format_duration(durations[worst] - budget.usable_s)} or more",
            file,
        )
    ]
