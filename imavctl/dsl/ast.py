"""AST of a .imav mission: plain frozen dataclasses, every node carries its source span.

Values are already in SI-ish base units (m, s, deg); ``raw`` keeps the source text of numbers
so diagnostics can quote them. Names are not resolved here (the compiler does that).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple


class SrcSpan(NamedTuple):
    """1-based line/col; end_col exclusive (the column after the last character).

    A NamedTuple (immutable, hashable): a big mission makes one per number, and a tuple is
    several times cheaper to build than a frozen dataclass."""

    line: int
    col: int
    end_line: int
    end_col: int


@dataclass(frozen=True)
class Quantity:
    """A number with its unit converted to the base unit (m, s, deg, m/s)."""

    value: float
    span: SrcSpan
    raw: str = ""


@dataclass(frozen=True)
class PointLit:
    x: Quantity
    y: Quantity
    z: Quantity | None
    span: SrcSpan


@dataclass(frozen=True)
class NameRef:
    name: str
    span: SrcSpan


Target = PointLit | NameRef


@dataclass(frozen=True)
class Facing:
    yaw: Quantity
    span: SrcSpan


@dataclass(frozen=True)
class LookingAt:
    target: Target
    span: SrcSpan


Look = Facing | LookingAt


@dataclass(frozen=True)
class Header:
    mission: str
    arena: str
    span: SrcSpan
    mission_span: SrcSpan
    arena_span: SrcSpan


@dataclass(frozen=True)
class Setting:
    """altitude / tolerance / offline timeout / offline grace / cruise speed."""

    name: str  # "altitude", "tolerance", "offline_timeout", "offline_grace", "stuck_timeout", "cruise_speed"
    values: tuple[Quantity, ...]
    span: SrcSpan


@dataclass(frozen=True)
class PointDef:
    name: str
    point: PointLit
    span: SrcSpan
    name_span: SrcSpan


@dataclass(frozen=True)
class TakeOff:
    span: SrcSpan


@dataclass(frozen=True)
class Goto:
    target: Target
    look: Look | None
    span: SrcSpan


@dataclass(frozen=True)
class Climb:
    """Change altitude in place (the original's first move: z only, x/y kept)."""

    altitude: Quantity
    look: Look | None
    span: SrcSpan


@dataclass(frozen=True)
class Pause:
    """``hover`` (the drone's own hover) or ``sleep`` (holding the reference) for a duration."""

    kind: Literal["hover", "sleep"]
    duration: Quantity
    span: SrcSpan


@dataclass(frozen=True)
class Land:
    in_zone: bool
    look: Look | None
    span: SrcSpan
    hover_before: Quantity | None = None  # `after hover 0.5 s`: hover over the spot, then land


@dataclass(frozen=True)
class Laps:
    budget: Quantity
    body: tuple[Goto, ...]
    span: SrcSpan
    head_span: SrcSpan  # just the `laps for ...:` line


Statement = Header | Setting | PointDef | TakeOff | Goto | Climb | Pause | Land | Laps


@dataclass(frozen=True)
class Program:
    statements: tuple[Statement, ...] = field(default_factory=tuple)
