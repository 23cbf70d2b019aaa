"""The compiled mission: a validated graph of tasks the mission scheduler executes.

Tasks run in order (``next`` edges); a ``laps`` task loops over its body until its time budget
is spent, then finishes the lap it is in. Coordinates are resolved (no names left) and in the
world frame, metres; angles in degrees here (the file format), radians in the agent.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from imavctl.config import FiniteFloat, StrictModel

SCHEMA_VERSION = 1


class Span(StrictModel):
    """Where a task came from in the .imav source (1-based, end exclusive column)."""

    line: int
    col: int
    end_line: int
    end_col: int


class LookAt(StrictModel):
    """Where the camera looks during a move: a point (e.g. a pole centre), a fixed yaw, or keep yaw."""

    kind: Literal["point", "direction", "keep"]
    point: tuple[FiniteFloat, FiniteFloat] | None = None
    pole: str | None = Field(default=None, description="pole name when the point is a pole centre")
    pole_known: bool | None = None
    yaw_deg: FiniteFloat | None = None


class Tolerance(StrictModel):
    """Completion tolerance of a move: every axis and the yaw within these (original: 0.4 m, 20 deg)."""

    x_m: FiniteFloat = Field(default=0.4, gt=0)
    y_m: FiniteFloat = Field(default=0.4, gt=0)
    z_m: FiniteFloat = Field(default=0.4, gt=0)
    yaw_deg: FiniteFloat = Field(default=20.0, gt=0)


class TaskBase(StrictModel):
    id: int
    span: Span | None = None
    label: str = ""


class TakeOffTask(TaskBase):
    kind: Literal["take_off"] = "take_off"


class GotoTask(TaskBase):
    kind: Literal["goto"] = "goto"
    target: tuple[FiniteFloat, FiniteFloat, FiniteFloat]
    point_name: str | None = None
    look_at: LookAt = LookAt(kind="keep")
    keep_xy: bool = Field(
        default=False,
        description="climb/turn in place: fly to target z keeping the drone's own x, y (each drone "
        "starts on its own pad); target x, y are drone 1's pad, for summaries only",
    )


class HoverTask(TaskBase):
    """The drone's own hover (controller off) for a duration."""

    kind: Literal["hover"] = "hover"
    duration_s: FiniteFloat = Field(gt=0)


class SleepTask(TaskBase):
    """Keep holding the current reference (controller on) for a duration."""

    kind: Literal["sleep"] = "sleep"
    duration_s: FiniteFloat = Field(gt=0)


class LapsTask(TaskBase):
    kind: Literal["laps"] = "laps"
    budget_s: FiniteFloat = Field(gt=0, description="time budget; the lap in progress is finished")
    body: list[GotoTask] = Field(min_length=1)


class LandTask(TaskBase):
    """Land where the drone is, or (in_zone) at the first free landing spot of the arena."""

    kind: Literal["land"] = "land"
    in_zone: bool = False
    spots: list[tuple[FiniteFloat, FiniteFloat]] = Field(default_factory=list)
    altitude_m: FiniteFloat | None = None
    look_at: LookAt = Field(
        default=LookAt(kind="keep"),
        description="yaw while going to the spot and landing (original: yaw -90 deg at the landing point)",
    )
    hover_before_s: FiniteFloat = Field(
        default=0.0,
        ge=0,
        description="`after hover 0.5 s`: the drone's own hover over the spot before it lands (the original's)",
    )


Task = Annotated[
    TakeOffTask | GotoTask | HoverTask | SleepTask | LapsTask | LandTask,
    Field(discriminator="kind"),
]


class MissionSettings(StrictModel):
    altitude_m: FiniteFloat = Field(default=1.5, gt=0)
    tolerance: Tolerance = Tolerance()
    cruise_speed_mps: FiniteFloat = Field(default=0.5, gt=0, description="for duration estimates")
    neighbour_timeout_s: FiniteFloat = Field(
        default=5.0, gt=0, description="paper: offline after 5 s"
    )
    offline_grace_s: FiniteFloat = Field(
        default=10.0, ge=0, description="last pose kept as an obstacle"
    )
    stuck_timeout_s: FiniteFloat = Field(
        default=60.0,
        gt=0,
        description="no progress (no path, or waiting) this long: report it and land at a safe spot",
    )


class TaskGraph(StrictModel):
    """A compiled mission: what the mission scheduler of every drone executes.

    Attributes
    ----------
    schema_version
        The JSON format's version (``imavctl validate --emit graph``).
    mission, arena
        The mission's name and the name of the arena it was checked against.
    source_file
        The ``.imav`` file it was compiled from (for messages).
    settings
        Cruise altitude (m), completion tolerances (m, deg), cruise speed (m/s), neighbour
        offline timeout and grace (s).
    tasks
        In order: take-off, gotos (targets in metres, world frame), hovers and sleeps (s),
        laps (a body of gotos and a budget in s), land. Task ids are unique; a lap's waypoints
        have ids ``1000 * lap id + k``.
    """

    schema_version: int = SCHEMA_VERSION
    mission: str
    arena: str
    source_file: str = ""
    settings: MissionSettings = MissionSettings()
    tasks: list[Task]

    def flat_moves(self) -> list[GotoTask]:
        """Every goto in order, laps bodies once: for summaries and reachability checks."""
        moves: list[GotoTask] = []
        for task in self.tasks:
            if isinstance(task, GotoTask):
                moves.append(task)
            elif isinstance(task, LapsTask):
                moves.extend(task.body)
        return moves
