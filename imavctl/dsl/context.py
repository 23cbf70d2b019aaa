"""State shared by the compiler's passes: the arena, the diagnostics so far, resolved names.

Each pass (settings, names, tasks, order, legs) is a module of functions taking a ``Context``;
the context reports diagnostics and checks single values (finite, durations, altitudes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from imavctl.arena.model import Arena
from imavctl.dsl import ast
from imavctl.dsl.diagnostics import Diagnostic, excerpt
from imavctl.dsl.taskgraph import MissionSettings, Span

MAX_TOTAL_DURATION_S = 1e9
"""Sums of durations (a mission's hovers, sleeps and laps budgets) must stay below this (about 32
years): each value may be finite while their sum overflows to inf."""


def fmt_value(v: float) -> str:
    """A number for messages: two decimals without trailing zeros, huge values in %g."""
    if not math.isfinite(v):
        return str(v)
    if abs(v) >= 1e6:
        return f"{v:.3g}"
    return f"{v:.2f}".rstrip("0").rstrip(".")


def to_span(s: ast.SrcSpan) -> Span:
    """The task graph's span of an AST span."""
    return Span(line=s.line, col=s.col, end_line=s.end_line, end_col=s.end_col)


@dataclass
class Context:
    """What the passes share. ``points``: the mission's points, name -> (definition, (x, y, z))
    with z None meaning the mission altitude; ``bad_points``: points defined with an invalid
    value (already reported)."""

    source_lines: list[str]
    file: str
    arena: Arena | None
    header_arena_ok: bool = True
    diags: list[Diagnostic] = field(default_factory=list)
    points: dict[str, tuple[ast.PointDef, tuple[float, float, float | None]]] = field(
        default_factory=dict
    )
    altitude_m: float = MissionSettings().altitude_m
    bad_points: set[str] = field(default_factory=set)
    total_duration_s: float = 0.0

    def report(
        self, code: str, message: str, span: ast.SrcSpan | None, hint: str | None = None
    ) -> None:
        self.diags.append(Diagnostic(code, message, span, hint, self.file))

    def finite(self, q: ast.Quantity, what: str) -> bool:
        if math.isfinite(q.value):
            return True
        self.report(
            "E201",
            f"{what} {excerpt(q.raw)!r} is not a finite number",
            q.span,
            "write a plain number such as 1.5 (values that overflow, inf and nan are not allowed)",
        )
        return False

    def duration(self, q: ast.Quantity, what: str) -> float | None:
        """A duration in seconds (> 0), counted in the mission's total (E207 if that overflows)."""
        if not self.finite(q, what):
            return None
        if q.value <= 0:
            self.report(
                "E202",
                f"{what} must be greater than zero, got {excerpt(q.raw)!r}",
                q.span,
                "e.g. `hover 1 s` or `laps for 5 min:`",
            )
            return None
        if math.isinf(self.total_duration_s):
            return None  # E207 already reported once
        total = self.total_duration_s + q.value
        if not total < MAX_TOTAL_DURATION_S:
            self.report(
                "E207",
                f"the mission's durations add up to {fmt_value(total)} s with this {what}: more "
                f"than the {fmt_value(MAX_TOTAL_DURATION_S)} s a mission may last",
                q.span,
                "hover, sleep and laps durations are seconds or minutes, e.g. `hover 2 s`",
            )
            self.total_duration_s = math.inf
            return None
        self.total_duration_s = total
        return q.value

    def altitude(self, q: ast.Quantity, what: str) -> float | None:
        """An altitude in metres strictly between the floor and the arena's ceiling."""
        if not self.finite(q, what):
            return None
        arena = self.arena
        ceiling = arena.bounds.ceiling_m if arena is not None else None
        if q.value <= 0 or (ceiling is not None and q.value >= ceiling):
            top = (
                f"the {fmt_value(ceiling)} m ceiling of arena '{excerpt(arena.name)}'"
                if arena is not None and ceiling is not None
                else "the ceiling"
            )
            self.report(
                "E203",
                f"{what} {fmt_value(q.value)} m is not between 0 and {top}",
                q.span,
                "indoor missions fly at about 1.5 m (the original's cruise altitude)",
            )
            return None
        return q.value

    def line_label(self, span: ast.SrcSpan) -> str:
        """The statement's source text without its comment (at most 120 characters)."""
        if 1 <= span.line <= len(self.source_lines):
            return self.source_lines[span.line - 1].split("#", 1)[0].strip()[:120]
        return ""
