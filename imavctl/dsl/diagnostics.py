"""Diagnostics: stable codes, severities, spans, messages and hints; compiler-style rendering.

Every check in the mission compiler reports a ``Diagnostic``; the CLI renders them as
``file:line:col: error[E123]: message`` + source line + caret + ``help:`` (or as JSON).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from imavctl.dsl.ast import SrcSpan

Severity = Literal["error", "warning"]

# code -> (severity, one-line description). Codes are stable: tests and users rely on them.
CODES: dict[str, tuple[Severity, str]] = {
    "E001": ("error", "syntax error"),
    "E002": ("error", "inconsistent indentation"),
    "E003": ("error", "the file is not UTF-8 text"),
    "E004": ("error", "the mission file is empty"),
    "E101": ("error", "missing mission header"),
    "E102": ("error", "header not on the first statement, or repeated"),
    "E103": ("error", "unknown arena, or header arena differs from the arena file"),
    "E104": ("error", "unknown name (point or pole)"),
    "E105": ("error", "duplicate name"),
    "E106": ("error", "a pole where a point to fly to is needed"),
    "E201": ("error", "number is not finite (too large, inf or nan)"),
    "E202": ("error", "duration must be greater than zero"),
    "E203": ("error", "altitude outside (0, ceiling)"),
    "E204": ("error", "tolerance out of range"),
    "E205": ("error", "offline timeout or grace out of range"),
    "E206": ("error", "cruise speed out of range"),
    "E207": ("error", "the mission's durations add up to more than a mission may last"),
    "E301": ("error", "point outside the arena bounds"),
    "E302": ("error", "point inside an obstacle (inflated by the drone's footprint)"),
    "E303": ("error", "leg crosses a wall where the drone cannot pass"),
    "E304": ("error", "altitude does not fit the window the leg crosses"),
    "E305": ("error", "the arena has no landing zone"),
    "E306": ("error", "a leg the planner cannot fly (no path on its roadmap)"),
    "E208": ("error", "stuck timeout out of range"),
    "E307": ("error", "a leg through a window the drone cannot know yet (its markers never seen)"),
    "E308": ("error", "a leg flown blind (camera facing away) towards an unmapped unknown pole"),
    "E309": ("error", "the estimated flight time does not leave the battery reserve"),
    "E310": ("error", "landing spots nearer each other than two landing drones need"),
    "E401": ("error", "take-off must be the first task"),
    "E402": ("error", "missing take-off"),
    "E403": ("error", "missing land at the end"),
    "E404": ("error", "task after land"),
    "W501": ("warning", "looking at a pole that is not known before flight"),
    "W502": ("warning", "setting given more than once (the last one wins)"),
    "W503": ("warning", "setting after the first task"),
    "W504": (
        "warning",
        "lap waypoints nearer than the drone keep-out (they block each other in a swarm)",
    ),
    "W505": ("warning", "offline grace shorter than the drone's link-loss failsafe"),
    "W506": ("warning", "a short stretch flown blind towards an unmapped unknown pole"),
    "W507": ("warning", "a long stretch with no known or mapped marker in view (odometry drift)"),
    "W508": (
        "warning",
        "a pad or landing spot nearer an obstacle than the take-off/landing drift plus the drone",
    ),
    "W509": (
        "warning",
        "a waypoint where drones wait or give way with no marker in view from any heading",
    ),
    "W510": (
        "warning",
        "take-off pads nearer each other than the take-off drift plus the drone",
    ),
}


@dataclass(frozen=True)
class Diagnostic:
    code: str
    message: str
    span: SrcSpan | None = None
    hint: str | None = None
    file: str = ""

    @property
    def severity(self) -> Severity:
        return CODES[self.code][0]

    @property
    def is_error(self) -> bool:
        return self.severity == "error"

    def to_dict(self) -> dict[str, Any]:
        s = self.span
        return {
            "file": self.file,
            "line": s.line if s else None,
            "col": s.col if s else None,
            "end_line": s.end_line if s else None,
            "end_col": s.end_col if s else None,
            "severity": self.severity,
            "code": self.code,
            "message": self.message,
            "hint": self.hint,
        }

    def location(self) -> str:
        if self.span is None:
            return self.file or "<mission>"
        return f"{self.file or '<mission>'}:{self.span.line}:{self.span.col}"


EXCERPT_CHARS = 40
"""Messages quote at most this many characters of a name or number from the mission."""


def excerpt(text: str, limit: int = EXCERPT_CHARS) -> str:
    """``text`` cut to ``limit`` characters (with '...' when cut), control characters escaped."""
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return "".join(ch if ch.isprintable() else f"\\u{ord(ch):04x}" for ch in text)


def sort_key(d: Diagnostic) -> tuple[int, int, str]:
    return (d.span.line if d.span else 0, d.span.col if d.span else 0, d.code)


def _printable(line: str) -> str:
    """Source line safe for a terminal: control characters shown as '?'."""
    return "".join(ch if (ch.isprintable() or ch == "\t") else "?" for ch in line).replace(
        "\t", " "
    )


def render(d: Diagnostic, source_lines: list[str] | None) -> str:
    """Plain-text rendering: header line, source line, caret line spanning the token, help."""
    out = [f"{d.location()}: {d.severity}[{d.code}]: {d.message}"]
    s = d.span
    if s is not None and source_lines is not None and 1 <= s.line <= len(source_lines):
        text = _printable(source_lines[s.line - 1])
        if len(text) > 200:  # keep huge lines readable: a window around the column
            start = max(0, s.col - 80)
            text = text[start : start + 160]
            col = s.col - start
        else:
            col = s.col
        gutter = f"{s.line:>4} | "
        out.append(gutter + text)
        width = (s.end_col - s.col) if s.end_line == s.line else max(1, len(text) - col + 1)
        width = max(1, min(width, max(1, len(text) - col + 1)))
        out.append(" " * (len(gutter) - 2) + "| " + " " * (col - 1) + "^" + "~" * (width - 1))
    if d.hint:
        out.append(f"  help: {d.hint}")
    return "\n".join(out)
