"""Arena model loaded from TOML (see arenas/imav2013.toml for a documented example).

Everything is in the world frame (x along the window wall, y away from the take-off side,
z up; metres, degrees in the file, radians in code via the ``*_rad`` properties).
"""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path

from pydantic import Field, field_validator, model_validator

from imavctl.config import FiniteFloat, StrictModel, load_model
from imavctl.errors import ConfigError, SourceLocation

Point2 = tuple[FiniteFloat, FiniteFloat]


class Bounds(StrictModel):
    """The flyable box. The planner and the simulator keep drones inside it."""

    x_min: FiniteFloat
    x_max: FiniteFloat
    y_min: FiniteFloat
    y_max: FiniteFloat
    ceiling_m: FiniteFloat = Field(default=3.0, gt=0.0)

    @model_validator(mode="after")
    def _ordered(self) -> Bounds:
        if self.x_min >= self.x_max:
            raise ValueError("x_min must be smaller than x_max")
        if self.y_min >= self.y_max:
            raise ValueError("y_min must be smaller than y_max")
        return self


class Window(StrictModel):
    """An opening in a wall, measured along the wall from its start point."""

    name: str
    from_m: FiniteFloat = Field(description="distance along the wall where the opening starts")
    to_m: FiniteFloat
    bottom_m: FiniteFloat = Field(ge=0.0)
    top_m: FiniteFloat
    known: bool = Field(
        default=False, description="agents know where it is before seeing its markers"
    )
    left_marker_ids: list[int] = Field(
        default_factory=list, description="markers on the from_m edge"
    )
    right_marker_ids: list[int] = Field(
        default_factory=list, description="markers on the to_m edge"
    )

    @model_validator(mode="after")
    def _ordered(self) -> Window:
        if self.from_m >= self.to_m:
            raise ValueError("from_m must be smaller than to_m")
        if self.bottom_m >= self.top_m:
            raise ValueError("bottom_m must be smaller than top_m")
        return self

    @property
    def width_m(self) -> float:
        return self.to_m - self.from_m


class Wall(StrictModel):
    """A straight wall (or a planner-only net) of some thickness, with optional windows."""

    name: str
    start: Point2
    end: Point2
    thickness_m: FiniteFloat = Field(gt=0.0)
    height_m: FiniteFloat = Field(default=3.0, gt=0.0)
    windows: list[Window] = Field(default_factory=list)

    @model_validator(mode="after")
    def _windows_inside(self) -> Wall:
        length = self.length_m
        if length <= 0.0:
            raise ValueError("start and end must differ")
        for window in self.windows:
            if window.from_m < 0.0 or window.to_m > length:
                raise ValueError(
                    f"window {window.name!r} spans {window.from_m}..{window.to_m} m but the wall is "
                    f"{length:.2f} m long"
                )
        return self

    @property
    def length_m(self) -> float:
        return math.dist(self.start, self.end)

    @property
    def direction(self) -> tuple[float, float]:
        length = self.length_m
        return ((self.end[0] - self.start[0]) / length, (self.end[1] - self.start[1]) / length)

    def point_at(self, along_m: float) -> tuple[float, float]:
        ux, uy = self.direction
        return (self.start[0] + ux * along_m, self.start[1] + uy * along_m)

    def solid_pieces(self, windows: list[Window] | None = None) -> list[tuple[float, float]]:
        """Intervals (along the wall, metres) that are solid given which windows are open."""
        openings = sorted(
            (w.from_m, w.to_m) for w in (self.windows if windows is None else windows)
        )
        pieces, cursor = [], 0.0
        for start, stop in openings:
            if start > cursor:
                pieces.append((cursor, start))
            cursor = max(cursor, stop)
        if cursor < self.length_m:
            pieces.append((cursor, self.length_m))
        return pieces


class Pole(StrictModel):
    """A vertical cylinder. Unknown poles are ground truth for the simulator only."""

    name: str
    center: Point2
    radius_m: FiniteFloat = Field(gt=0.0)
    height_m: FiniteFloat = Field(default=3.0, gt=0.0)
    known: bool = True
    marker_ids: list[int] = Field(default_factory=list)


class Marker(StrictModel):
    """A square ArUco marker; its pose's x axis is the outward normal (the side it faces)."""

    id: int = Field(ge=0)
    x: FiniteFloat
    y: FiniteFloat
    z: FiniteFloat
    yaw_deg: FiniteFloat
    pitch_deg: FiniteFloat = 0.0
    roll_deg: FiniteFloat = 0.0
    size_m: FiniteFloat = Field(default=0.253, gt=0.0)
    known: bool = True
    on: str = Field(description="the pole or window the marker is attached to")

    @property
    def pose(self) -> tuple[float, float, float, float, float, float]:
        """[x, y, z, yaw, pitch, roll] in metres and radians."""
        return (
            self.x,
            self.y,
            self.z,
            math.radians(self.yaw_deg),
            math.radians(self.pitch_deg),
            math.radians(self.roll_deg),
        )


class Pad(StrictModel):
    """A take-off pad; drone k (1-based) takes off from pads[k-1]."""

    name: str
    x: FiniteFloat
    y: FiniteFloat
    yaw_deg: FiniteFloat = 90.0


class LandingZone(StrictModel):
    """Where missions land; ``spots`` are assigned first-free at run time."""

    name: str = "landing"
    center: Point2
    size: Point2
    spots: list[Point2] = Field(min_length=1)


class DroneFootprint(StrictModel):
    """The vehicle's size and the planner's inflation (obstacles grow by inflation_radius_m)."""

    model: str = "Parrot AR.Drone 2.0 (indoor hull)"
    size_m: FiniteFloat = Field(default=0.52, gt=0.0)
    safety_margin_m: FiniteFloat = Field(default=0.24, ge=0.0)
    take_off_height_m: FiniteFloat = Field(default=0.7, gt=0.0)
    neighbour_radius_m: FiniteFloat = Field(
        default=1.0,
        ge=0.0,
        description="the planner avoids other drones as discs of this radius plus its inflation: the "
        "original's 1.0 m for AR Drones, whose ultrasound altimeters interfere when nearer (paper Sec. 4)",
    )

    @property
    def radius_m(self) -> float:
        return self.size_m / 2.0

    @property
    def inflation_radius_m(self) -> float:
        """Half the size plus the safety margin: 0.26 + 0.24 = 0.50 m, the original's 0.5 m."""
        return self.radius_m + self.safety_margin_m


class Arena(StrictModel):
    name: str
    description: str = ""
    bounds: Bounds
    drone: DroneFootprint = Field(default_factory=DroneFootprint)
    walls: list[Wall] = Field(default_factory=list)
    poles: list[Pole] = Field(default_factory=list)
    markers: list[Marker] = Field(default_factory=list)
    pads: list[Pad] = Field(min_length=1)
    landing_zone: LandingZone | None = None
    points: dict[str, Point2] = Field(
        default_factory=dict, description="named points missions may use"
    )

    @field_validator("name")
    @classmethod
    def _name_ok(cls, value: str) -> str:
        if not value.strip():
            raise ValueError("must not be empty")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> Arena:
        seen: set[str] = set()
        names = (
            [w.name for w in self.walls]
            + [p.name for p in self.poles]
            + [p.name for p in self.pads]
        )
        names += [w.name for wall in self.walls for w in wall.windows]
        for name in names:
            if name in seen:
                raise ValueError(
                    f"name {name!r} is used twice (walls, windows, poles and pads share one namespace)"
                )
            seen.add(name)
        ids: set[int] = set()
        attachable = {p.name for p in self.poles} | {
            w.name for wall in self.walls for w in wall.windows
        }
        for marker in self.markers:
            if marker.id in ids:
                raise ValueError(f"marker id {marker.id} is defined twice")
            ids.add(marker.id)
            if marker.on not in attachable:
                raise ValueError(
                    f"marker {marker.id} is on {marker.on!r}, which is not a pole or window"
                )
        for pole in self.poles:
            for mid in pole.marker_ids:
                if mid not in ids:
                    raise ValueError(f"pole {pole.name!r} lists marker {mid}, which is not defined")
        return self

    @cached_property
    def marker_by_id(self) -> dict[int, Marker]:
        return {m.id: m for m in self.markers}

    @cached_property
    def pole_by_name(self) -> dict[str, Pole]:
        return {p.name: p for p in self.poles}

    @cached_property
    def windows(self) -> list[tuple[Wall, Window]]:
        return [(wall, window) for wall in self.walls for window in wall.windows]

    def pad_for(self, drone_index: int) -> Pad:
        """Pad of drone ``drone_index`` (0-based)."""
        if drone_index >= len(self.pads):
            raise ConfigError(
                f"arena {self.name!r} has {len(self.pads)} take-off pads but drone {drone_index + 1} needs one",
                SourceLocation(self.name, key="pads"),
                hint="add [[pads]] entries to the arena file or fly fewer drones",
            )
        return self.pads[drone_index]


def load_arena(path: Path | str) -> Arena:
    return load_model(Arena, Path(path))
