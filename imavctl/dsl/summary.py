"""Mission summary: tasks, waypoints, path length and an estimated duration at cruise speed.

The estimate flies straight legs (the planner's detours around poles and through windows are
not counted) from drone 1's pad; laps run whole laps until the budget is spent, the lap in
progress is finished (original executor, facts Sec. 3.1). Take-off 3.0 s and landing at
0.5 m/s are the original simulator's (facts Sec. 8.1).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from imavctl.arena.model import Arena
from imavctl.dsl.taskgraph import (
    GotoTask,
    HoverTask,
    LandTask,
    LapsTask,
    SleepTask,
    TakeOffTask,
    TaskGraph,
)

TAKE_OFF_S = 3.0  # original simulator: linear climb to 0.7 m in 3.0 s
LANDING_SPEED_MPS = 0.5  # original simulator: LANDING descends at 0.5 m/s


@dataclass(frozen=True)
class MissionSummary:
    mission: str
    arena: str
    tasks: int
    waypoints: int
    laps_waypoints: int
    path_length_m: float  # one lap counted once
    lap_length_m: float
    laps: int  # whole laps flown in the budget (at least one)
    laps_budget_s: float
    cruise_speed_mps: float
    estimated_duration_s: float
    per_drone_duration_s: tuple[float, ...] = ()  # from each pad, in pad order (battery.py)
    battery_usable_s: float | None = None  # the platform's flight time less its reserve

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(graph: TaskGraph, arena: Arena, pad_index: int = 0) -> MissionSummary:
    """The summary of the flight from pad ``pad_index`` (default the first: drone 1)."""
    speed = graph.settings.cruise_speed_mps
    pad = arena.pads[pad_index]
    pos = (pad.x, pad.y, 0.0)
    path = lap_len_total = budget_total = 0.0
    duration = 0.0
    laps_flown = 0
    laps_waypoints = 0

    def move(target: tuple[float, float, float]) -> float:
        nonlocal pos
        d = math.dist(pos, target)
        pos = target
        return d

    for task in graph.tasks:
        if isinstance(task, TakeOffTask):
            pos = (pos[0], pos[1], arena.drone.take_off_height_m)
            duration += TAKE_OFF_S
        elif isinstance(task, GotoTask):
            target = (pos[0], pos[1], task.target[2]) if task.keep_xy else task.target
            d = move(target)
            path += d
            duration += d / speed
        elif isinstance(task, (HoverTask, SleepTask)):
            duration += task.duration_s
        elif isinstance(task, LapsTask):
            laps_waypoints += len(task.body)
            entry = move(task.body[0].target)
            lap = 0.0
            for wp in task.body[1:]:
                lap += move(wp.target)
            lap += math.dist(pos, task.body[0].target) if len(task.body) > 1 else 0.0
            pos = task.body[-1].target
            lap_time = lap / speed
            n = max(1, math.ceil(task.budget_s / lap_time)) if lap_time > 0 else 1
            # the last lap ends at the last waypoint, not back at the first
            closing = (
                math.dist(task.body[-1].target, task.body[0].target) if len(task.body) > 1 else 0.0
            )
            flown = n * lap - closing
            path += entry + lap
            lap_len_total += lap
            budget_total += task.budget_s
            laps_flown += n
            duration += (entry + flown) / speed if lap_time > 0 else task.budget_s
        elif isinstance(task, LandTask):
            if task.in_zone and task.spots:
                spot = task.spots[0]
                d = move((spot[0], spot[1], pos[2]))
                path += d
                duration += d / speed
            duration += task.hover_before_s + pos[2] / LANDING_SPEED_MPS
    moves = graph.flat_moves()
    return MissionSummary(
        mission=graph.mission,
        arena=graph.arena,
        tasks=len(graph.tasks),
        waypoints=len(moves),
        laps_waypoints=laps_waypoints,
        path_length_m=round(path, 2),
        lap_length_m=round(lap_len_total, 2),
        laps=laps_flown,
        laps_budget_s=budget_total,
        cruise_speed_mps=speed,
        estimated_duration_s=round(duration, 1),
    )


def format_duration(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes} min {secs:02d} s" if minutes else f"{secs} s"
