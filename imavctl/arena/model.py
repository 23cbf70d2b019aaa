"""Arena model loaded from TOML (see arenas/imav2013.toml for a documented example).

Everything is in the world frame (x along the window wall, y away from the take-off side,
z up; metres, degrees in the file, radians in code via the ``*_rad`` properties).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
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
    on: str = Field(description="the pole, window or wall the marker is attached to")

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

    vertical_margin_m: FiniteFloat = Field(
        default=0.10,
        ge=0.0,
        description="altitude error allowed for when flying through a window (m): the controller "
        "holds altitude within a few centimetres (rms 0.04 m), 0.10 m covers its peaks",
    )

    @property
    def radius_m(self) -> float:
        return self.size_m / 2.0

    @property
    def vertical_clearance_m(self) -> float:
        """Half the size plus the vertical margin (0.26 + 0.10 = 0.36 m for the AR Drone): a leg
        through a window flies at least this far below its top and above its bottom. The drone
        is a sphere of half its size there, as in the simulator's collision figures."""
        return self.radius_m + self.vertical_margin_m

    @property
    def inflation_radius_m(self) -> float:
        """Half the size plus the safety margin: 0.26 + 0.24 = 0.50 m, the original's 0.5 m."""
        return self.radius_m + self.safety_margin_m


class Arena(StrictModel):
    """The static world a mission flies in, as loaded from an arena TOML file.

    Attributes
    ----------
    name, description
        The name missions use in their header (``in arena "NAME"``) and a line for people.
    bounds
        The flyable box (metres, world frame) and the ceiling (m).
    drone
        The vehicle's footprint: size, safety margin and the planner's inflation radius (m).
    walls, poles, markers, pads
        Obstacles, ArUco markers (metres, degrees), take-off pads (drone k uses ``pads[k-1]``).
    landing_zone
        Where ``land in landing zone`` lands (spots assigned first-free), or None.
    points
        Named points (x, y in metres) that missions may use.

    Structural rules (unique names and marker ids, markers attached to a pole or window) are
    checked on construction; the layout rules (everything inside the bounds and windows and wall
    markers inside their walls) by :func:`layout_problems`, which :func:`load_arena` applies.
    """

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
        attachable = (
            {p.name for p in self.poles}
            | {w.name for wall in self.walls for w in wall.windows}
            | {wall.name for wall in self.walls}
        )
        for marker in self.markers:
            if marker.id in ids:
                raise ValueError(f"marker id {marker.id} is defined twice")
            ids.add(marker.id)
            if marker.on not in attachable:
                raise ValueError(
                    f"marker {marker.id} is on {marker.on!r}, which is not a pole, window or wall"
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


MARKER_ON_WALL_TOLERANCE_M = 0.05
"""How far a window's marker may sit off its wall's face (m): markers are glued on the surface."""


def _fmt_xy(x: float, y: float) -> str:
    return f"({x:g}, {y:g})"


def _obstacle_at(arena: Arena, x: float, y: float) -> str | None:
    """The pole or wall (its whole footprint, windows included) whose footprint holds (x, y)."""
    for pole in arena.poles:
        if math.dist((x, y), pole.center) < pole.radius_m:
            return f"pole {pole.name!r}"
    for wall in arena.walls:
        ux, uy = wall.direction
        dx, dy = x - wall.start[0], y - wall.start[1]
        along, across = dx * ux + dy * uy, abs(-dx * uy + dy * ux)
        if 0.0 <= along <= wall.length_m and across < wall.thickness_m / 2.0:
            return f"wall {wall.name!r}"
    return None


def close_pairs(
    points: Sequence[tuple[float, float]], need_m: float
) -> list[tuple[int, int, float]]:
    """Pairs (i, j, distance in m; 0-based, i < j, in that order) of ``points`` (x, y in m) nearer
    each other than ``need_m`` (pads, landing spots)."""
    return [
        (i, j, d)
        for (i, a), (j, b) in itertools.combinations(enumerate(points), 2)
        if (d := math.dist(a, b)) < need_m - 1e-9
    ]


def layout_problems(arena: Arena) -> list[tuple[str, str]]:
    """What is placed where it cannot be: a list of (key path, reason), empty when all is well.

    Checked: wall ends, poles (centre and radius), markers, pads, landing spots and named points
    inside the bounds (x, y, metres; on the boundary counts as inside); pads and landing spots
    outside every pole and wall footprint; pads at least the drone's size apart (closer, the
    drones standing on them overlap; validate's W510 asks for the take-off drift on top); window
    openings below their wall's height; markers of a window or a
    wall on that wall (along it, within its thickness plus ``MARKER_ON_WALL_TOLERANCE_M`` of its
    centre line, between the floor and its height), markers of a pole on its surface (within
    ``MARKER_ON_WALL_TOLERANCE_M`` of its radius, below its height) and markers below the
    ceiling. Key paths use the file's keys: ``poles[3] (P4).center``.
    """
    b = arena.bounds
    out: list[tuple[str, str]] = []
    box = f"x {b.x_min:g}..{b.x_max:g}, y {b.y_min:g}..{b.y_max:g} m"

    def outside(key: str, what: str, x: float, y: float) -> None:
        if not (b.x_min <= x <= b.x_max and b.y_min <= y <= b.y_max):
            out.append((key, f"{what} {_fmt_xy(x, y)} is outside the bounds ({box})"))

    window_wall: dict[str, Wall] = {}  # a marker's host wall, by its window's or its own name
    for i, wall in enumerate(arena.walls):
        window_wall[wall.name] = wall
        key = f"walls[{i}] ({wall.name})"
        outside(f"{key}.start", "the wall's start", *wall.start)
        outside(f"{key}.end", "the wall's end", *wall.end)
        for j, window in enumerate(wall.windows):
            window_wall[window.name] = wall
            if window.top_m > wall.height_m:
                out.append(
                    (
                        f"{key}.windows[{j}] ({window.name}).top_m",
                        f"the window's top {window.top_m:g} m is above the wall's height "
                        f"{wall.height_m:g} m",
                    )
                )
    for i, pole in enumerate(arena.poles):
        key, (x, y), r = f"poles[{i}] ({pole.name})", pole.center, pole.radius_m
        outside(f"{key}.center", "the pole's centre", x, y)
        over = max(b.x_min - (x - r), x + r - b.x_max, b.y_min - (y - r), y + r - b.y_max)
        if over > 1e-9 and b.x_min <= x <= b.x_max and b.y_min <= y <= b.y_max:
            out.append(
                (
                    f"{key}.radius_m",
                    f"the pole's {r:g} m radius around {_fmt_xy(x, y)} reaches {over:.2f} m "
                    f"outside the bounds ({box})",
                )
            )
    for i, marker in enumerate(arena.markers):
        key = f"markers[{i}] ({marker.id})"
        outside(f"{key}.x", "the marker", marker.x, marker.y)
        if not 0.0 <= marker.z <= b.ceiling_m:
            out.append(
                (
                    f"{key}.z",
                    f"the marker's z {marker.z:g} m is not between the floor "
                    f"and the {b.ceiling_m:g} m ceiling",
                )
            )
        on_pole = arena.pole_by_name.get(marker.on)
        if on_pole is not None:
            off = abs(math.dist((marker.x, marker.y), on_pole.center) - on_pole.radius_m)
            if off > MARKER_ON_WALL_TOLERANCE_M or marker.z > on_pole.height_m:
                out.append(
                    (
                        f"{key}.x",
                        f"marker {marker.id} is on pole {on_pole.name!r} but {_fmt_xy(marker.x, marker.y)} "
                        f"z {marker.z:g} m is not on its surface (within {MARKER_ON_WALL_TOLERANCE_M:g} m "
                        f"of its {on_pole.radius_m:g} m radius around {_fmt_xy(*on_pole.center)}, below its "
                        f"{on_pole.height_m:g} m height)",
                    )
                )
        host = window_wall.get(marker.on)
        if host is None:
            continue
        ux, uy = host.direction
        dx, dy = marker.x - host.start[0], marker.y - host.start[1]
        along, across = dx * ux + dy * uy, abs(-dx * uy + dy * ux)
        limit = host.thickness_m / 2.0 + MARKER_ON_WALL_TOLERANCE_M
        if not (0.0 <= along <= host.length_m and across <= limit and marker.z <= host.height_m):
            out.append(
                (
                    f"{key}.x",
                    f"marker {marker.id} is on {marker.on!r} but {_fmt_xy(marker.x, marker.y)} "
                    f"z {marker.z:g} m is not on its wall {host.name!r} (within {limit:g} m of "
                    f"the wall's centre line, along its {host.length_m:.2f} m, below its "
                    f"{host.height_m:g} m height)",
                )
            )
    places = [
        (f"pads[{i}] ({pad.name})", "the pad", (pad.x, pad.y)) for i, pad in enumerate(arena.pads)
    ]
    if arena.landing_zone is not None:
        places += [
            (f"landing_zone.spots[{i}]", "the landing spot", spot)
            for i, spot in enumerate(arena.landing_zone.spots)
        ]
    size = arena.drone.size_m
    for i, j, d in close_pairs([(pad.x, pad.y) for pad in arena.pads], size):
        a, c = arena.pads[i], arena.pads[j]
        out.append(
            (
                f"pads[{j}] ({c.name})",
                f"the pad is {d:.2f} m from pad {a.name!r}: two drones standing on them "
                f"overlap (the drone is {size:g} m across)",
            )
        )
    for key, what, (x, y) in places:
        outside(key, what, x, y)
        inside = _obstacle_at(arena, x, y)
        if inside is not None:
            out.append(
                (key, f"{what} {_fmt_xy(x, y)} is inside {inside}: no drone can stand there")
            )
    for name, point in arena.points.items():
        outside(f"points.{name}", "the point", *point)
    return out


def load_arena(path: Path | str) -> Arena:
    """Load and check an arena TOML file.

    Parameters
    ----------
    path
        The arena file (UTF-8 TOML, see ``arenas/imav2013.toml`` for a documented example).

    Returns
    -------
    Arena
        The arena; lengths in metres, angles in degrees as in the file.

    Raises
    ------
    UsageError
        The file is missing, not a regular file or too large (exit 2).
    ConfigError
        The file is not UTF-8 TOML, a key is unknown or has a bad value, or the layout is wrong
        (see :func:`layout_problems`); the error names the file and the key path.
    """
    arena = load_model(Arena, Path(path), "arena file")
    problems = layout_problems(arena)
    if problems:
        key, reason = problems[0]
        message = reason + "".join(f"\n  also {k}: {r}" for k, r in problems[1:10])
        if len(problems) > 10:
            message += f"\n  and {len(problems) - 10} more"
        raise ConfigError(
            message,
            SourceLocation(str(path), key=key),
            hint="everything must lie inside [bounds] (a pole's whole radius too), pads and landing "
            "spots clear of poles and walls and pads a drone's size apart, a window's markers on "
            "its wall and a pole's on its surface",
        )
    return arena
