"""Compile a .imav mission (AST with spans) into a validated TaskGraph, with static checks.

Public API (used by the CLI and other commands): :func:`compile_mission` and
:func:`load_mission`. The passes live in their own modules: settings (settings.py), names
(names.py), tasks (tasks.py), task order (order.py), waypoints and legs against the arena
(legs.py, checks.py, leg_reach.py). Arena files are found by imavctl/arena/files.py.

The compiler never raises for anything in the mission text: every problem is a Diagnostic.
Only unreadable files (mission or --arena) raise (UsageError) and malformed arena files
(ConfigError).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from imavctl.arena.files import find_arena_file, known_arena_names
from imavctl.arena.model import Arena, load_arena
from imavctl.bundled import resolve_mission_path
from imavctl.cache import code_digest, key_of, read_pickle, write_pickle
from imavctl.dsl import ast
from imavctl.dsl.battery import battery_diagnostics
from imavctl.dsl.context import Context
from imavctl.dsl.diagnostics import Diagnostic, excerpt, sort_key
from imavctl.dsl.knowledge import knowledge_diagnostics
from imavctl.dsl.legs import check_legs
from imavctl.dsl.names import did_you_mean
from imavctl.dsl.order import check_header, check_order
from imavctl.dsl.settings import collect_settings
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.dsl.tasks import build_tasks, collect_points
from imavctl.errors import ImavError, SourceLocation
from imavctl.inputs import MAX_INPUT_BYTES, byte_position, read_input_file

__all__ = ["CompileResult", "compile_mission", "did_you_mean", "find_arena_file", "load_mission"]

MAX_MISSION_BYTES = MAX_INPUT_BYTES
"""Mission files larger than this (8 MiB) are refused before reading (exit 2)."""

AST_CACHE_MAX_CHARS = 256 * 1024
"""Missions longer than this are parsed without the on-disk AST cache: a hand-written mission is
a few kB, and pickling a machine-made one's AST costs more than parsing it again (a 5 MB mission
of gotos: 6.5 s to write the entry against 5 s to parse)."""

EXAMPLE_HINT = (
    'a mission starts like: mission "demo" in arena "imav2013", then take-off, goto ..., land'
)


@dataclass
class CompileResult:
    """What :func:`compile_mission` found.

    Attributes
    ----------
    graph
        The task graph, or None when there is any error.
    diagnostics
        Every error and warning, sorted by position.
    arena
        The arena the mission was checked against (None if it was not found).
    source, file
        The mission text and the file name used in diagnostics.
    arena_file
        The arena file that was loaded (None when the arena was passed in).
    arena_name
        The arena's name as the mission header gives it (None without a header).
    """

    graph: TaskGraph | None
    diagnostics: list[Diagnostic]
    arena: Arena | None
    source: str = ""
    file: str = "<mission>"
    arena_file: Path | None = None
    arena_name: str | None = None

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.is_error]

    @property
    def warnings(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if not d.is_error]

    @property
    def valid(self) -> bool:
        return self.graph is not None and not self.errors


def _compile(ctx: Context, program: ast.Program, header_arena: str) -> TaskGraph | None:
    stmts = list(program.statements)
    if not stmts:
        ctx.report("E004", "the mission file is empty", ast.SrcSpan(1, 1, 1, 2), EXAMPLE_HINT)
        return None
    header = check_header(ctx, stmts)
    settings = collect_settings(ctx, stmts)
    collect_points(ctx, stmts)
    tasks, flight = build_tasks(ctx, stmts)
    check_order(ctx, stmts)
    if ctx.arena is not None:
        check_legs(ctx, ctx.arena, flight)
    if any(d.is_error for d in ctx.diags) or header is None or settings is None:
        return None
    try:
        return TaskGraph(
            mission=header.mission,
            arena=ctx.arena.name if ctx.arena else header_arena,
            source_file=ctx.file,
            settings=settings,
            tasks=tasks,
        )
    except ValidationError as exc:  # defensive: the checks above should have caught it
        ctx.report("E201", f"invalid value: {exc.errors()[0]['msg']}", None)
        return None


def _parse(text: str, file: str) -> tuple[ast.Program | None, list[Diagnostic]]:
    """``parser.parse``, its successful results cached on disk (keyed by the text and the code of
    dsl/, grammar included): re-validating an unchanged mission neither imports Lark nor lexes.
    Texts longer than ``AST_CACHE_MAX_CHARS`` are parsed without the cache."""
    key = None if len(text) > AST_CACHE_MAX_CHARS else key_of(["ast-1", text, code_digest("dsl")])
    program = read_pickle("ast", key) if key else None
    if isinstance(program, ast.Program):
        return program, []
    from imavctl.dsl.parser import parse

    program, syntax = parse(text, file)
    if key and program is not None and not syntax:
        write_pickle("ast", key, program)
    return program, syntax


def _read_source(path: Path, file: str) -> tuple[str | None, Diagnostic | None]:
    data = read_input_file(path, "mission file", MAX_MISSION_BYTES)
    try:
        return data.decode("utf-8"), None
    except UnicodeDecodeError as exc:
        line, col = byte_position(data, exc.start)
        return None, Diagnostic(
            "E003",
            f"byte 0x{data[exc.start]:02x} is not UTF-8 text: this does not look like a mission file",
            ast.SrcSpan(line, col, line, col + 1),
            "save the mission as plain UTF-8 text",
            file,
        )


def _nul_diagnostic(text: str, file: str) -> Diagnostic | None:
    pos = text.find("\x00")
    if pos < 0:
        return None
    line = text.count("\n", 0, pos) + 1
    col = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return Diagnostic(
        "E003",
        "the file contains NUL bytes: this does not look like a mission file",
        ast.SrcSpan(line, col, line, col + 1),
        "save the mission as plain UTF-8 text",
        file,
    )


def _unknown_arena(header: ast.Header, mission_path: Path | None, file: str) -> Diagnostic:
    known = known_arena_names(mission_path)
    guess = did_you_mean(header.arena, known)
    if guess:
        hint = f"did you mean {guess}?"
    elif known:
        hint = f"known arenas: {', '.join(known)}; or pass --arena PATH"
    else:
        hint = "pass --arena PATH to the arena file"
    name = excerpt(header.arena)
    return Diagnostic(
        "E103",
        f"unknown arena '{name}' (no arenas/{name}.toml found)",
        header.arena_span,
        hint,
        file,
    )


def compile_mission(
    path_or_text: str | Path,
    arena: Arena | None = None,
    arena_path: str | Path | None = None,
    *,
    file_name: str | None = None,
    flight_checks: bool = True,
) -> CompileResult:
    """Parse, resolve and check a mission.

    Parameters
    ----------
    path_or_text
        A ``Path`` is read as a file (a regular file of at most ``MAX_MISSION_BYTES``); a ``str``
        is always the mission text.
    arena
        The arena to check against; else loaded from ``arena_path``; else found from the
        header's arena name (imavctl/arena/files.py).
    arena_path
        An arena TOML file.
    file_name
        The name diagnostics use for the mission (default: the path, or ``<mission>``).
    flight_checks
        Also run the checks of what a flight needs once the mission is otherwise valid: the
        battery budget (battery.py, E309) and the knowledge replay (knowledge.py: E307, E308,
        W506, W507). False checks the language and the arena geometry only.

    Returns
    -------
    CompileResult
        The task graph (None on any error) and every diagnostic.

    Raises
    ------
    UsageError
        An unreadable mission or arena file (missing, not a regular file, too large).
    ConfigError
        A malformed arena file. Everything wrong inside the mission is a Diagnostic.
    """
    with _gc_paused():
        return _compile_mission(path_or_text, arena, arena_path, file_name, flight_checks)


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    """Python's cycle collector off while compiling: a big mission is millions of small acyclic
    objects (spans, quantities, tasks) and the collector rescans all of them again and again as
    they accumulate (a 5 MB mission of gotos: 16 s with it, 9 s without). Cycles made meanwhile
    are collected once it is back on."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _compile_mission(
    path_or_text: str | Path,
    arena: Arena | None,
    arena_path: str | Path | None,
    file_name: str | None,
    flight_checks: bool,
) -> CompileResult:
    mission_path: Path | None = None
    if isinstance(path_or_text, Path):  # a str is always mission text ('.imav' is a valid text too)
        mission_path = resolve_mission_path(path_or_text)  # a bundled mission by name too
        file = file_name or str(mission_path)
        text, bad = _read_source(mission_path, file)
        if text is None:
            return CompileResult(None, [bad] if bad else [], arena, "", file)
    else:
        text = str(path_or_text)
        file = file_name or "<mission>"
    arena_file: Path | None = None
    if arena is None and arena_path is not None:
        arena_file = Path(arena_path)
        arena = load_arena(arena_file)

    nul = _nul_diagnostic(text, file)
    if nul is not None:
        return CompileResult(None, [nul], arena, text, file, arena_file)

    program, syntax = _parse(text, file)
    if program is None:
        return CompileResult(None, sorted(syntax, key=sort_key), arena, text, file, arena_file)

    header = next((s for s in program.statements if isinstance(s, ast.Header)), None)
    early: list[Diagnostic] = []
    header_ok = arena is not None or header is not None  # without an arena, names cannot be checked
    if arena is None and header is not None:
        found = find_arena_file(header.arena, mission_path)
        if found is None:
            header_ok = False
            early.append(_unknown_arena(header, mission_path, file))
        else:
            arena_file = found
            arena = load_arena(found)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    ctx = Context(lines, file, arena, header_arena_ok=header_ok)
    ctx.diags.extend(early)
    graph = _compile(ctx, program, header.arena if header else "")
    if (
        flight_checks
        and graph is not None
        and arena is not None
        and not any(d.is_error for d in ctx.diags)
    ):
        ctx.diags.extend(battery_diagnostics(graph, arena, file))
        ctx.diags.extend(knowledge_diagnostics(graph, arena, file))
    diags = sorted(ctx.diags, key=sort_key)
    if any(d.is_error for d in diags):
        graph = None
    return CompileResult(
        graph, diags, arena, text, file, arena_file, header.arena if header else None
    )


def load_mission(path: str | Path, arena_path: str | Path | None = None) -> tuple[TaskGraph, Arena]:
    """Compile a mission file for flying.

    Parameters
    ----------
    path
        The ``.imav`` file.
    arena_path
        The arena TOML file (default: found from the mission header).

    Returns
    -------
    tuple[TaskGraph, Arena]
        The compiled mission and its arena.

    Raises
    ------
    ImavError
        At the first error's location (``file:line:col``, its code in the message, its hint)
        when the mission is invalid; UsageError/ConfigError as :func:`compile_mission`.
    """
    result = compile_mission(Path(path), arena_path=arena_path)
    if result.graph is None or result.arena is None:
        first = next((d for d in result.diagnostics if d.is_error), None)
        if first is None:
            raise ImavError("the mission could not be compiled", SourceLocation(str(path)))
        where = SourceLocation(
            first.file or str(path),
            first.span.line if first.span else None,
            first.span.col if first.span else None,
        )
        count = len(result.errors)
        more = (
            f" (and {count - 1} more error{'s' if count > 2 else ''}; run `imavctl validate {path}`)"
            if count > 1
            else ""
        )
        raise ImavError(f"[{first.code}] {first.message}{more}", where, first.hint)
    return result.graph, result.arena
