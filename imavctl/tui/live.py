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
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

OFFLINE_AFTER_S = 5.0  # a status older than this: the agent is offline (the paper's 5 s)
KEYS_HELP = (
    "keys: l<n> land drone n · L land all · e<n> emergency stop drone n · Ctrl-C land all and stop"
)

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
    drone = "" if st.get("link_ok", True) else " (drone link lost)"
    return f"online {age_s:.1f}s{drone}", "red" if drone else "green"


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
        return [
            str(drone_id),
            "-",
            "-",
            "-",
            "-",
            "-",
            "-",
            Text(link_text, style=link_style),
            "-",
            "-",
            "",
        ]
    mode = str(st.get("flight_mode", "unknown"))
    state = str(st.get("supervisor_state", ""))
    if not st.get("launched", True):
        state = f"waiting launch @{_num(st.get('launch_s'), '{:.0f}')}s"
    pose = (
        f"{_num(st.get('x'))} {_num(st.get('y'))} {_num(st.get('z'))} "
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


def summary_line(
    statuses: dict[int, dict],
    ages: dict[int, float],
    n_drones: int,
    mission_time_s: float,
    limit_s: float | None,
) -> str:
    modes = [str(statuses[i].get("flight_mode")) for i in statuses]
    airborne = sum(m in ("flying", "hovering", "taking_off", "landing") for m in modes)
    offline = sum(1 for i in range(1, n_drones + 1) if ages.get(i, math.inf) > OFFLINE_AFTER_S)
    done = sum(1 for st in statuses.values() if st.get("mission_completed"))
    waiting = sum(1 for st in statuses.values() if st.get("waiting"))
    conflicts = sum(int(st.get("conflicts") or 0) for st in statuses.values())
    poses = sum(int(st.get("poses_received") or 0) for st in statuses.values())
    limit = f"/{limit_s:.0f}" if limit_s is not None and math.isfinite(limit_s) else ""
    return (
        f"t {mission_time_s:.1f}{limit} s · {n_drones} drones · airborne {airborne} · "
        f"offline {offline} · completed {done} · waiting {waiting} · conflicts {conflicts} · "
        f"poses received {poses}"
    )


def swarm_view(
    statuses: dict[int, dict],
    ages: dict[int, float],
    n_drones: int,
    mission_time_s: float = 0.0,
    limit_s: float | None = None,
    title: str = "imavctl run",
    events: dict[int, str] | None = None,
    message: str = "",
) -> Group:
    """The whole live view as one renderable."""
    table = Table(title=title, expand=False, pad_edge=False)
    for name in COLUMNS:
        table.add_column(name, overflow="fold")
    for i in range(1, n_drones + 1):
        table.add_row(*drone_row(i, statuses.get(i), ages.get(i), events))
    parts: list[Any] = [
        table,
        Text(summary_line(statuses, ages, n_drones, mission_time_s, limit_s), style="bold"),
    ]
    parts.append(Text(KEYS_HELP, style="dim"))
    if message:
        parts.append(Text(message, style="yellow"))
    return Group(*parts)


def status_lines(
    statuses: dict[int, dict],
    ages: dict[int, float],
    n_drones: int,
    mission_time_s: float = 0.0,
    limit_s: float | None = None,
    events: dict[int, str] | None = None,
) -> list[str]:
    """The same information as plain text lines (``--no-tui``)."""
    lines = []
    for i in range(1, n_drones + 1):
        row = drone_row(i, statuses.get(i), ages.get(i), events)
        cells = [c.plain if isinstance(c, Text) else str(c) for c in row]
        lines.append(" | ".join(f"{name}={cell}" for name, cell in zip(COLUMNS, cells)))
    lines.append(summary_line(statuses, ages, n_drones, mission_time_s, limit_s))
    return lines


class KeyParser:
    """Operator keys: ``l`` + digit lands that drone, ``L`` lands all, ``e`` + digit emergency."""

    def __init__(self) -> None:
        self._pending: str | None = None

    def feed(self, char: str) -> tuple[str, int | None] | None:
        if self._pending is not None:
            command, self._pending = self._pending, None
            if char.isdigit() and char != "0":
                return (command, int(char))
            return None
        if char == "L":
            return ("land", None)
        if char == "l":
            self._pending = "land"
        elif char == "e":
            self._pending = "emergency"
        return None


class KeyReader:
    """Reads keys from a TTY stdin in cbreak mode (Ctrl-C still interrupts) on a daemon thread."""

    def __init__(self, on_command: Callable[[str, int | None], None]):
        self.on_command = on_command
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

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=0.5)
        if self._old is not None:
            import termios

            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._old)
