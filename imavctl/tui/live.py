"""The live view of ``imavctl run``: one row per drone, a swarm summary line, operator keys.

Pure rendering from status dicts (``AgentStatus.to_dict()`` plus the realtime extras) so it can
be tested in a recorded Console; the key reader is separate and only used on a TTY.
"""

from __future__ import annotations

import math
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

OFFLINE_AFTER_S = 5.0  # a status older than this: the agent is offline (the paper's 5 s)
LINK_WARN_AFTER_S = 2.0  # the drivers' link timeout: before that a drone cannot have been heard
MAX_DRONE_ID = 99
KEYS_HELP = (
    "keys: l<n>⏎ land drone n · L land all · e<n>⏎ emergency stop drone n · Esc cancel · "
    "Ctrl-C land all and stop"
)
KEYS_HELP_SHORT = "keys: l<n>⏎ land n · L land all · e<n>⏎ motors off n · Esc · ^C land+stop"
COMPACT_BELOW_COLUMNS = 160  # narrower consoles get the compact view
AIRBORNE_MODES = ("flying", "hovering", "taking_off", "landing")

_MODE_STYLE = {
    "flying": "green",
    "hovering": "cyan",
    "taking_off": "yellow",
    "landing": "yellow",
    "landed": "dim",
    "emergency": "bold red",
    "unknown": "dim",
}


def _num(value: Any, fmt: str = "{:.2f}", none: str = "-") -> str:
    if value is None or isinstance(value, bool):
        return none
    try:
        v = float(value)
    except (TypeError, ValueError):
        return none
    return fmt.format(v) if math.isfinite(v) else none


def _task(st: dict) -> str:
    count = st.get("task_count") or 0
    index = st.get("task_index") or 0
    label = st.get("task_label") or ""
    lap = st.get("lap_index") or 0
    text = f"{min(index + 1, count) if count else 0}/{count}"
    if label:
        text += f" {label}"
    if lap:
        text += f" (lap {lap})"
    if st.get("mission_completed"):
        text += " ✓ done"
    return text[:34]


def _neighbours(st: dict) -> str:
    parts = []
    for n in st.get("neighbours") or []:
        mark = "on" if n.get("online") else "OFF"
        parts.append(f"{n.get('id')}:{mark} {_num(n.get('age_s'), '{:.1f}')}s")
    return ", ".join(parts) or "-"


def _link(st: dict | None, age_s: float | None) -> tuple[str, str]:
    if st is None or age_s is None:
        return "no status", "dim"
    if age_s > OFFLINE_AFTER_S:
        return f"OFFLINE {age_s:.1f}s", "bold red"
    # before the clock has run for the link timeout no drone can have been heard yet
    lost = not st.get("link_ok", True) and _float(st.get("time_s")) > LINK_WARN_AFTER_S
    drone = " (drone link lost)" if lost else ""
    return f"online {age_s:.1f}s{drone}", "red" if drone else "green"


def _float(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return 0.0
    return v if math.isfinite(v) else 0.0


def flight_mode(st: dict) -> str:
    """What the drone itself reports (its navdata, when the launcher hears it), else the agent's
    view: a drone landed by its own failsafe or stopped by an emergency shows so even when its
    agent is silent."""
    return str(st.get("drone_mode") or st.get("flight_mode") or "unknown")


def altitude(st: dict) -> Any:
    """The drone's own altitude when it is not flying (the estimators stop then: after an
    emergency stop the estimate stays where the motors went off), else the estimate."""
    if flight_mode(st) not in AIRBORNE_MODES:
        measured = st.get("drone_altitude_m")
        if measured is not None:
            return measured
        if flight_mode(st) == "emergency":
            return 0.0  # motors off: on the floor
    return st.get("z")


def _wait(st: dict) -> str:
    bits = []
    if st.get("waiting"):
        bits.append("WAITING")
    planner = st.get("planner_status")
    if (
        planner
        and planner not in ("planned", "idle")
        and not (planner == "waiting" and st.get("waiting"))
    ):
        bits.append(str(planner))
    bits.append(f"c{st.get('conflicts') or 0}/r{st.get('replans') or 0}")
    return " ".join(dict.fromkeys(bits))


def _last_event(st: dict, memory: dict[int, str] | None) -> str:
    events = st.get("events") or []
    drone = st.get("drone_id")
    if events:
        text = str(events[-1][1])
        if memory is not None and drone is not None:
            memory[drone] = text
        return text[:40]
    if memory is not None and drone in memory:
        return memory[drone][:40]
    return ""


def drone_row(
    drone_id: int, st: dict | None, age_s: float | None, events: dict[int, str] | None = None
) -> list[Any]:
    link_text, link_style = _link(st, age_s)
    if st is None:
        return [str(drone_id), *["-"] * 6, Text(link_text, style=link_style), "-", "-", ""]
    mode = flight_mode(st)
    state = str(st.get("supervisor_state", ""))
    if not st.get("launched", True):
        state = f"waiting launch @{_num(st.get('launch_s'), '{:.0f}')}s"
    pose = (
        f"{_num(st.get('x'))} {_num(st.get('y'))} {_num(altitude(st))} "
        f"{_num(None if st.get('yaw_rad') is None else math.degrees(st['yaw_rad']), '{:.0f}')}°"
    )
    return [
        str(drone_id),
        Text(mode, style=_MODE_STYLE.get(mode, "")),
        state,
        _task(st),
        pose,
        _num(st.get("localization_sigma_m"), "{:.2f} m"),
        _num(st.get("battery_pct"), "{:.0f}%"),
        Text(link_text, style=link_style),
        _neighbours(st),
        _wait(st),
        _last_event(st, events),
    ]


COLUMNS = (
    "drone",
    "mode",
    "supervisor",
    "task",
    "pose x y z yaw",
    "loc σ",
    "batt",
    "link (last status)",
    "neighbours (id:state age)",
    "wait/conflicts",
    "last event",
)


def _compact_row(drone_id: int, st: dict | None, age_s: float | None) -> list[Any]:
    """``drone_row``'s essential columns (#, mode, task, z, batt, link, last event), the link
    said shorter and the altitude for the pose."""
    row = drone_row(drone_id, st, age_s)
    link = row[7].plain.replace("online ", "on ").replace(" (drone link lost)", " LOST")
    z = "-" if st is None else _num(altitude(st), "{:.2f}")
    return [row[0], row[1], row[3], z, row[6], Text(link, style=row[7].style), row[10]]


@dataclass
class SwarmView:
    """The whole live view as one renderable; it lays itself out for the console it is drawn on.
    Narrow consoles (an 80x24 terminal) get one line per drone with the essential columns, and
    the swarm line, the key help and the key feedback come first so no height cut can hide them."""

    statuses: dict[int, dict]
    ages: dict[int, float]
    n_drones: int
    mission_time_s: float = 0.0
    limit_s: float | None = None
    title: str = "imavctl run"
    events: dict[int, str] | None = None
    message: str = ""

    def summary(self, short: bool = False) -> str:
        """The swarm line: mission time, drones airborne, offline, completed, waiting, ..."""
        statuses, n_drones, limit_s = self.statuses, self.n_drones, self.limit_s
        airborne = sum(flight_mode(st) in AIRBORNE_MODES for st in statuses.values())
        offline = sum(
            1 for i in range(1, n_drones + 1) if self.ages.get(i, math.inf) > OFFLINE_AFTER_S
        )
        done = sum(1 for st in statuses.values() if st.get("mission_completed"))
        waiting = sum(1 for st in statuses.values() if st.get("waiting"))
        conflicts = sum(int(st.get("conflicts") or 0) for st in statuses.values())
        poses = sum(int(st.get("poses_received") or 0) for st in statuses.values())
        limit = f"/{limit_s:.0f}" if limit_s is not None and math.isfinite(limit_s) else ""
        if short:
            return (
                f"t {self.mission_time_s:.1f}{limit} s · {n_drones} drones · air {airborne} · "
                f"off {offline} · done {done} · wait {waiting} · confl {conflicts} · poses {poses}"
            )
        return (
            f"t {self.mission_time_s:.1f}{limit} s · {n_drones} drones · airborne {airborne} · "
            f"offline {offline} · completed {done} · waiting {waiting} · conflicts {conflicts} · "
            f"poses received {poses}"
        )

    def lines(self) -> list[str]:
        """The same information as plain text lines (``--no-tui``)."""
        lines = []
        for i in range(1, self.n_drones + 1):
            row = drone_row(i, self.statuses.get(i), self.ages.get(i), self.events)
            cells = [c.plain if isinstance(c, Text) else str(c) for c in row]
            lines.append(" | ".join(f"{name}={cell}" for name, cell in zip(COLUMNS, cells)))
        return [*lines, self.summary()]

    def _full(self) -> Group:
        table = Table(title=self.title, expand=False, pad_edge=False)
        for name in COLUMNS:
            table.add_column(name, overflow="fold")
        for i in range(1, self.n_drones + 1):
            table.add_row(*drone_row(i, self.statuses.get(i), self.ages.get(i), self.events))
        parts: list[Any] = [table, Text(self.summary(), style="bold"), Text(KEYS_HELP, style="dim")]
        if self.message:
            parts.append(Text(self.message, style="yellow"))
        return Group(*parts)

    def _compact(self, width: int, height: int | None) -> Group:
        head: list[Any] = [
            Text(self.title, style="bold", no_wrap=True, overflow="ellipsis"),
            Text(self.summary(short=True), style="bold"),
            Text(KEYS_HELP_SHORT, style="dim", no_wrap=True, overflow="ellipsis"),
            Text(self.message or " ", style="yellow", no_wrap=True, overflow="ellipsis"),
        ]
        table = Table(box=None, pad_edge=False, padding=(0, 1), expand=False, show_edge=False)
        fixed = sum(COLUMNS_COMPACT_WIDTHS.values()) + 2 * len(COLUMNS_COMPACT_WIDTHS)
        widths = {**COLUMNS_COMPACT_WIDTHS, "last event": max(8, width - fixed - 1)}
        for name, column_width in widths.items():
            table.add_column(
                name,
                width=column_width,
                no_wrap=True,
                overflow="ellipsis",
                justify="right" if name in ("#", "z", "batt") else "left",
            )
        rows = list(range(1, self.n_drones + 1))
        room = None if height is None else max(1, height - len(head) - 2)  # header + "more"
        if room is not None and len(rows) > room:
            rows, hidden = rows[: room - 1], len(rows) - (room - 1)
        else:
            hidden = 0
        for i in rows:
            table.add_row(*_compact_row(i, self.statuses.get(i), self.ages.get(i)))
        parts = [*head, table]
        if hidden:
            parts.append(Text(f"… {hidden} more drones (a wider terminal shows them)", style="dim"))
        return Group(*parts)

    def __rich_console__(self, console: Any, options: Any) -> Any:
        if options.max_width < COMPACT_BELOW_COLUMNS:
            yield self._compact(options.max_width, options.height or console.height)
        else:
            yield self._full()


COLUMNS_COMPACT_WIDTHS = {"#": 2, "mode": 10, "task": 16, "z": 4, "batt": 4, "link": 12}


_KEY_COMMANDS = {"l": "land", "e": "emergency"}


class KeyParser:
    """Operator keys. ``L`` lands all at once. ``l`` or ``e``, then the drone's number (1-99),
    then Enter (or space) lands that drone or stops its motors; Esc, Backspace past the start,
    or any other key cancels. ``pending`` is what has been typed so far (for the feedback line)."""

    def __init__(self) -> None:
        self._command: str | None = None
        self._digits = ""
        self.feedback = ""

    @property
    def pending(self) -> str:
        if self._command is None:
            return ""
        return f"{self._command} drone {self._digits or '_'} (Enter to send, Esc to cancel)"

    def _cancel(self, why: str) -> None:
        self._command, self._digits, self.feedback = None, "", why

    def feed(self, char: str) -> tuple[str, int | None] | None:
        if self._command is None:
            if char == "L":
                self.feedback = ""
                return ("land", None)
            if char in _KEY_COMMANDS:
                self._command, self._digits = _KEY_COMMANDS[char], ""
                self.feedback = self.pending
            return None
        if char.isdigit() and char.isascii():
            if len(self._digits) >= len(str(MAX_DRONE_ID)):
                self._cancel(f"cancelled: drones are 1-{MAX_DRONE_ID}")
                return None
            self._digits += char
            self.feedback = self.pending
            return None
        if char in ("\x7f", "\b"):
            if not self._digits:
                self._cancel("cancelled")
            else:
                self._digits = self._digits[:-1]
                self.feedback = self.pending
            return None
        if char in ("\r", "\n", " "):
            command, digits = self._command, self._digits
            if not digits or not 1 <= int(digits) <= MAX_DRONE_ID:
                self._cancel(f"cancelled: no drone {digits or '(none typed)'}")
                return None
            self._command, self._digits, self.feedback = None, "", ""
            return (command, int(digits))
        self._cancel("cancelled")
        return None


class KeyReader:
    """Reads keys from a TTY stdin in cbreak mode (Ctrl-C still interrupts) on a daemon thread."""

    def __init__(
        self,
        on_command: Callable[[str, int | None], None],
        on_feedback: Callable[[str], None] | None = None,
    ):
        self.on_command = on_command
        self.on_feedback = on_feedback  # what is being typed, or why it was cancelled
        self.parser = KeyParser()
        self._old: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.enabled = sys.stdin is not None and sys.stdin.isatty()

    def __enter__(self) -> KeyReader:
        if not self.enabled:
            return self
        import termios
        import tty

        fd = sys.stdin.fileno()
        self._old = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._run, name="keys", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        import select

        fd = sys.stdin.fileno()
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            char = os.read(fd, 1).decode(errors="ignore")
            if not char:
                return
            command = self.parser.feed(char)
            if command is not None:
                self.on_command(*command)
            elif self.on_feedback is not None and self.parser.feedback:
                self.on_feedback(self.parser.feedback)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=0.5)
        if self._old is not None:
            import termios

            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._old)
