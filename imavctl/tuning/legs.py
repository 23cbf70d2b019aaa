"""Legs the tuner optimizes over: from a compiled mission, or the representative IMAV 2013 lap.

A leg is what the trajectory controller flies between two accepted moves: a straight segment of
``length_m``, entered after turning ``turn_deg`` (left positive) from the previous leg's direction,
while the yaw re-points by ``yaw_change_deg`` (modelled as a step at the leg's start: conservative).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from pydantic import Field

from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import wrap_angle

if TYPE_CHECKING:
    from imavctl.dsl.taskgraph import TaskGraph

# [ref §3.7] (Set A, "vueltas"): waypoint -> pole looked at. Clockwise lap 1.5 m outside
# the known-pole square; 4.3 m legs.
IMAV2013_LAP: list[tuple[tuple[float, float], tuple[float, float]]] = [
    ((-0.3, 1.7), (1.2, 3.2)),
    ((-0.3, 6.0), (1.2, 3.2)),
    ((-0.3, 10.3), (1.2, 8.8)),
    ((4.0, 10.3), (1.2, 8.8)),
    ((8.3, 10.3), (6.8, 8.8)),
    ((8.3, 6.0), (6.8, 8.8)),
    ((8.3, 1.7), (6.8, 3.2)),
    ((4.0, 1.7), (6.8, 3.2)),
    ((-0.3, 1.7), (1.2, 3.2)),
]


class Leg(StrictModel):
    length_m: FiniteFloat = Field(ge=0.0)
    turn_deg: FiniteFloat = Field(
        default=0.0, ge=-180.0, le=180.0, description="heading change at the start, left +"
    )
    yaw_change_deg: FiniteFloat = Field(
        default=0.0, ge=0.0, le=180.0, description="yaw re-pointing during the leg"
    )
    label: str = ""


def _wrap_deg(a: float) -> float:
    return math.degrees(wrap_angle(math.radians(a)))


def legs_from_waypoints(
    points: Sequence[tuple[float, float]],
    yaws_deg: Sequence[float | None],
    labels: Sequence[str] | None = None,
) -> list[Leg]:
    """Legs between consecutive waypoints. ``yaws_deg[i]`` is the yaw wanted on arrival at point i
    (None = keep); the turn of the first leg is 0 (it starts from a stop)."""
    legs: list[Leg] = []
    prev_heading: float | None = None
    yaw = yaws_deg[0]
    for i in range(1, len(points)):
        (x0, y0), (x1, y1) = points[i - 1], points[i]
        length = math.hypot(x1 - x0, y1 - y0)
        heading = math.degrees(math.atan2(y1 - y0, x1 - x0)) if length > 1e-6 else prev_heading
        turn = (
            0.0 if (prev_heading is None or heading is None) else _wrap_deg(heading - prev_heading)
        )
        target = yaws_deg[i] if yaws_deg[i] is not None else yaw
        change = abs(_wrap_deg(target - yaw)) if (target is not None and yaw is not None) else 0.0
        legs.append(
            Leg(
                length_m=length,
                turn_deg=turn,
                yaw_change_deg=change,
                label=labels[i] if labels else f"leg {i}",
            )
        )
        prev_heading = heading if length > 1e-6 else prev_heading
        yaw = target
    return legs


def imav2013_lap_legs() -> list[Leg]:
    """The 8 legs of one Set A lap, entered from the previous lap (turns and yaws are periodic)."""
    pts = [p for p, _ in IMAV2013_LAP]
    looks = [lk for _, lk in IMAV2013_LAP]
    # yaw wanted on arrival at point i: look at the pole of move i from point i
    yaws = [math.degrees(math.atan2(ly - py, lx - px)) for (px, py), (lx, ly) in zip(pts, looks)]
    # prepend the last leg so the first leg gets its periodic turn and yaw change
    pts = [pts[-2], *pts]
    yaws = [yaws[-2], *yaws]
    legs = legs_from_waypoints(pts, yaws)[1:]
    return [leg.model_copy(update={"label": f"lap leg {i + 1}"}) for i, leg in enumerate(legs)]


def legs_from_taskgraph(graph: TaskGraph) -> list[Leg]:
    """Legs between the mission's gotos in order (laps bodies once). Look-at points become yaws."""
    moves = graph.flat_moves()
    pts: list[tuple[float, float]] = []
    yaws: list[float | None] = []
    labels: list[str] = []
    for move in moves:
        x, y = float(move.target[0]), float(move.target[1])
        look = move.look_at
        if look.kind == "point" and look.point is not None:
            yaw = math.degrees(math.atan2(look.point[1] - y, look.point[0] - x))
        elif look.kind == "direction" and look.yaw_deg is not None:
            yaw = float(look.yaw_deg)
        else:
            yaw = None
        pts.append((x, y))
        yaws.append(yaw)
        labels.append(move.label or move.point_name or f"goto {move.id}")
    if len(pts) < 2:
        return []
    return legs_from_waypoints(pts, yaws, labels)
