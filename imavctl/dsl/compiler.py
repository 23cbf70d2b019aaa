"""Compile a .imav mission (AST with spans) into a validated TaskGraph, with static checks.

Public API (used by the CLI and other commands):
  compile_mission(path_or_text, arena=None, arena_path=None) -> CompileResult
  load_mission(path, arena_path=None) -> (TaskGraph, Arena)   raises ImavError when invalid
  find_arena_file(name, mission_path) -> Path | None

The compiler never raises for anything in the mission text: every problem is a Diagnostic.
Only unreadable files (mission or --arena) raise (UsageError / ConfigError).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from imavctl.arena.model import Arena, load_arena
from imavctl.dsl import ast
from imavctl.dsl.checks import LegProblem, PointChecker, check_leg_reachable, fmt_xy
from imavctl.dsl.diagnostics import Diagnostic, sort_key
from imavctl.dsl.parser import parse
from imavctl.dsl.taskgraph import (
    GotoTask,
    HoverTask,
    LandTask,
    LapsTask,
    LookAt,
    MissionSettings,
    SleepTask,
    Span,
    TakeOffTask,
    TaskGraph,
    Tolerance,
)
from imavctl.errors import ConfigError, ImavError, SourceLocation, UsageError

# Range checks of mission settings (the schema only says > 0); origins in the comments.
OFFLINE_TIMEOUT_RANGE_S = (0.5, 60.0)  # paper: 5 s; original code: 2 s; < 0.5 s would flap at 20 Hz
OFFLINE_GRACE_RANGE_S = (0.0, 600.0)
CRUISE_SPEED_RANGE_MPS = (
    0.05,
    3.0,
)  # original vxy_max 0.7 m/s; the AR Drone flies ~4 m/s at full tilt
TOLERANCE_RANGE_M = (0.01, 5.0)
TOLERANCE_RANGE_DEG = (0.1, 180.0)


@dataclass
class CompileResult:
    graph: TaskGraph | None
    diagnostics: list[Diagnostic]
    arena: Arena | None
    source: str = ""
    file: str = "<mission>"
    arena_file: Path | None = None

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.is_error]

    @property
    def warnings(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if not d.is_error]

    @property
    def valid(self) -> bool:
        return self.graph is not None and not self.errors


# ---------------------------------------------------------------------------------------------
# Arena lookup


def _name_variants(name: str) -> list[str]:
    variants = [name, name.replace("-", "_"), name.replace("_", "-")]
    return list(dict.fromkeys(v for v in variants if v))


def _search_dirs(mission_path: Path | None) -> list[Path]:
    dirs: list[Path] = []
    if mission_path is not None:
        here = mission_path.resolve().parent
        dirs += [here, *here.parents]
    try:
        dirs.append(Path.cwd())
    except OSError:  # the working directory was removed
        pass
    return list(dict.fromkeys(dirs))


def find_arena_file(name: str, mission_path: Path | None) -> Path | None:
    """arenas/<name>.toml (or <name>.toml next to the mission) in the mission's dir, its parents, then cwd.

    '-' and '_' are interchangeable in the file name (arena "lab-small" is examples/lab_small.toml).
    """
    if not name or "/" in name or "\\" in name or name.startswith(".") or "\x00" in name:
        return None
    mission_dir = mission_path.resolve().parent if mission_path is not None else None
    for directory in _search_dirs(mission_path):
        for variant in _name_variants(name):
            candidates = [directory / "arenas" / f"{variant}.toml"]
            if directory == mission_dir:
                candidates.append(directory / f"{variant}.toml")
            for candidate in candidates:
                try:
                    if candidate.is_file():
                        return candidate
                except OSError:
                    continue
    return None


def _known_arena_names(mission_path: Path | None) -> list[str]:
    names: list[str] = []
    for directory in _search_dirs(mission_path):
        folder = directory / "arenas"
        try:
            if folder.is_dir():
                names += [p.stem for p in sorted(folder.glob("*.toml"))]
        except OSError:
            continue
    return list(dict.fromkeys(names))


# ---------------------------------------------------------------------------------------------


def did_you_mean(name: str, candidates: list[str]) -> str | None:
    """The closest candidate(s) by difflib ratio, case-insensitive: "'P3'" or "one of 'P1', 'P2'"."""
    lowered = {c.lower(): c for c in candidates}
    if name.lower() in lowered:
        return f"'{lowered[name.lower()]}'"
    scored = [
        (difflib.SequenceMatcher(None, name.lower(), low).ratio(), orig)
        for low, orig in lowered.items()
    ]
    cutoff = 0.5 if len(name) <= 3 else 0.6
    good = [(score, orig) for score, orig in scored if score >= cutoff]
    if not good:
        return None
    best = max(score for score, _ in good)
    ties = sorted(orig for score, orig in good if score == best)[:5]
    if len(ties) == 1:
        return f"'{ties[0]}'"
    return "one of " + ", ".join(f"'{t}'" for t in ties)


def _span(s: ast.SrcSpan) -> Span:
    return Span(line=s.line, col=s.col, end_line=s.end_line, end_col=s.end_col)


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    return f"{v:.2f}".rstrip("0").rstrip(".")


@dataclass
class _Resolved:
    """A waypoint with coordinates resolved, for the leg checks."""

    xyz: tuple[float, float, float]
    span: ast.SrcSpan
    keep_xy: bool = False


@dataclass
class _Compiler:
    program: ast.Program
    source_lines: list[str]
    file: str
    arena: Arena | None
    header_arena_ok: bool = True
    diags: list[Diagnostic] = field(default_factory=list)
    points: dict[str, tuple[ast.PointDef, tuple[float, float, float | None]]] = field(
        default_factory=dict
    )
    altitude_m: float = MissionSettings().altitude_m
    bad_points: set[str] = field(
        default_factory=set
    )  # defined with an invalid value (already reported)
    leg_check: Callable[..., LegProblem | None] = check_leg_reachable

    def report(
        self, code: str, message: str, span: ast.SrcSpan | None, hint: str | None = None
    ) -> None:
        self.diags.append(Diagnostic(code, message, span, hint, self.file))

    # -- values ------------------------------------------------------------------------------

    def finite(self, q: ast.Quantity, what: str) -> bool:
        if math.isfinite(q.value):
            return True
        self.report(
            "E201",
            f"{what} {q.raw!r} is not a finite number",
            q.span,
            "write a plain number such as 1.5 (values that overflow, inf and nan are not allowed)",
        )
        return False

    def duration(self, q: ast.Quantity, what: str) -> float | None:
        if not self.finite(q, what):
            return None
        if q.value <= 0:
            self.report(
                "E202",
                f"{what} must be greater than zero, got {q.raw!r}",
                q.span,
                "e.g. `hover 1 s` or `laps for 5 min:`",
            )
            return None
        return q.value

    def altitude(self, q: ast.Quantity, what: str) -> float | None:
        if not self.finite(q, what):
            return None
        ceiling = self.arena.bounds.ceiling_m if self.arena else None
        if q.value <= 0 or (ceiling is not None and q.value >= ceiling):
            top = (
                f"the {_fmt(ceiling)} m ceiling of arena '{self.arena.name}'"
                if self.arena
                else "the ceiling"
            )
            self.report(
                "E203",
                f"{what} {_fmt(q.value)} m is not between 0 and {top}",
                q.span,
                "indoor missions fly at about 1.5 m (the original's cruise altitude)",
            )
            return None
        return q.value

    # -- names -------------------------------------------------------------------------------

    def name_candidates(self, poles: bool) -> list[str]:
        names = list(self.points)
        if self.arena is not None:
            names += list(self.arena.points)
            if poles:
                names += [p.name for p in self.arena.poles]
        return names

    def unknown_name(self, ref: ast.NameRef, poles: bool) -> None:
        candidates = self.name_candidates(poles)
        guess = did_you_mean(ref.name, candidates)
        kind = "point or pole" if poles else "point"
        if guess is not None:
            hint = f"did you mean {guess}?"
        elif self.arena is None and not self.header_arena_ok:
            hint = "pole and arena point names are checked once the arena is found"
        elif candidates:
            shown = ", ".join(sorted(candidates)[:12])
            hint = f"known names: {shown}; define new points with `point NAME = (x, y)`"
        else:
            hint = "define it first with `point NAME = (x, y)`"
        self.report("E104", f"unknown {kind} '{ref.name}'", ref.span, hint)

    def resolve_point(
        self, target: ast.Target
    ) -> tuple[tuple[float, float, float | None] | None, str | None]:
        """Coordinates (z None = mission altitude) and the point's name, or None on error."""
        if isinstance(target, ast.PointLit):
            ok = self.finite(target.x, "coordinate") & self.finite(target.y, "coordinate")
            z = None
            if target.z is not None:
                z = self.altitude(target.z, "the point's altitude")
                if z is None:
                    return None, None
            if not ok:
                return None, None
            return (target.x.value, target.y.value, z), None
        name = target.name
        if name in self.points:
            return self.points[name][1], name
        if self.arena is not None and name in self.arena.points:
            x, y = self.arena.points[name]
            return (x, y, None), name
        if self.arena is not None and name in self.arena.pole_by_name:
            pole = self.arena.pole_by_name[name]
            self.report(
                "E106",
                f"'{name}' is a pole: the drone cannot fly to its centre",
                target.span,
                f"fly to a point beside it and look at it, e.g. `goto ({_fmt(pole.center[0] - 1.5)}, "
                f"{_fmt(pole.center[1] - 1.5)}) looking at {name}`",
            )
            return None, None
        if self.arena is None and not self.header_arena_ok:
            return None, None  # names of an unknown arena cannot be checked
        self.unknown_name(target, poles=False)
        return None, None

    def resolve_look(self, look: ast.Look | None) -> LookAt | None:
        if look is None:
            return LookAt(kind="keep")
        if isinstance(look, ast.Facing):
            if not self.finite(look.yaw, "yaw"):
                return None
            yaw = (look.yaw.value + 180.0) % 360.0 - 180.0
            if yaw == -180.0:
                yaw = 180.0
            return LookAt(kind="direction", yaw_deg=yaw)
        target = look.target
        if (
            isinstance(target, ast.NameRef)
            and self.arena is not None
            and target.name in self.arena.pole_by_name
        ):
            pole = self.arena.pole_by_name[target.name]
            if not pole.known:
                self.report(
                    "W501",
                    f"pole '{pole.name}' is not known before flight",
                    target.span,
                    "allowed: the drones look at where the arena file puts it (simulator ground truth); "
                    "a real drone only knows it once it has mapped the pole's markers",
                )
            return LookAt(kind="point", point=pole.center, pole=pole.name, pole_known=pole.known)
        if (
            isinstance(target, ast.NameRef)
            and target.name not in self.points
            and (self.arena is None or target.name not in self.arena.points)
        ):
            if self.arena is None and not self.header_arena_ok:
                return None
            self.unknown_name(target, poles=True)
            return None
        xyz, _ = self.resolve_point(target)
        if xyz is None:
            return None
        return LookAt(kind="point", point=(xyz[0], xyz[1]))

    # -- the program -------------------------------------------------------------------------

    def line_label(self, span: ast.SrcSpan) -> str:
        if 1 <= span.line <= len(self.source_lines):
            text = self.source_lines[span.line - 1].split("#", 1)[0].strip()
            return text[:120]
        return ""

    def compile(self) -> TaskGraph | None:
        stmts = list(self.program.statements)
        if not stmts:
            self.report("E004", "the mission file is empty", ast.SrcSpan(1, 1, 1, 2), EXAMPLE_HINT)
            return None
        header = self.check_header(stmts)
        settings = self.collect_settings(stmts)
        self.collect_points(stmts)
        tasks, resolved = self.build_tasks(stmts)
        self.check_order(stmts)
        if self.arena is not None:
            self.check_geometry(resolved)
        if any(d.is_error for d in self.diags) or header is None or settings is None:
            return None
        try:
            return TaskGraph(
                mission=header.mission,
                arena=self.arena.name if self.arena else header.arena,
                source_file=self.file,
                settings=settings,
                tasks=tasks,
            )
        except ValidationError as exc:  # defensive: the checks above should have caught it
            first = exc.errors()[0]
            self.report("E201", f"invalid value: {first['msg']}", None)
            return None

    def check_header(self, stmts: list[ast.Statement]) -> ast.Header | None:
        headers = [s for s in stmts if isinstance(s, ast.Header)]
        if not headers:
            self.report(
                "E101",
                "the mission has no header",
                stmts[0].span if stmts else ast.SrcSpan(1, 1, 1, 2),
                'start the file with `mission "name" in arena "imav2013"`',
            )
            return None
        first = headers[0]
        if stmts[0] is not first:
            self.report(
                "E102",
                "the mission header must be the first statement",
                first.span,
                "move this line to the top of the file",
            )
        for extra in headers[1:]:
            self.report(
                "E102",
                "a second mission header",
                extra.span,
                "a file holds one mission: remove this line",
            )
        if self.arena is not None and first.arena != self.arena.name:
            self.report(
                "E103",
                f"the mission is for arena '{first.arena}' but the arena file is '{self.arena.name}'",
                first.arena_span,
                f'write `in arena "{self.arena.name}"` or pass the right --arena file',
            )
        return first

    def collect_settings(self, stmts: list[ast.Statement]) -> MissionSettings | None:
        values: dict[str, object] = {}
        seen: dict[str, ast.Setting] = {}
        tolerance = Tolerance()
        first_task = next((i for i, s in enumerate(stmts) if _is_task(s)), len(stmts))
        ok = True
        for index, s in enumerate(stmts):
            if not isinstance(s, ast.Setting):
                continue
            if s.name in seen:
                self.report(
                    "W502",
                    f"'{_setting_words(s.name)}' is set again (line {seen[s.name].span.line}); the last one wins",
                    s.span,
                )
            seen[s.name] = s
            if index > first_task:
                self.report(
                    "W503",
                    f"'{_setting_words(s.name)}' comes after the first task; it applies to the whole mission anyway",
                    s.span,
                    "put settings at the top, under the mission header",
                )
            if s.name == "altitude":
                alt = self.altitude(s.values[0], "cruise altitude")
                if alt is None:
                    ok = False
                else:
                    values["altitude_m"] = alt
                    self.altitude_m = alt
            elif s.name == "tolerance":
                dist = s.values[0]
                good = self.finite(dist, "tolerance")
                if good and not TOLERANCE_RANGE_M[0] <= dist.value <= TOLERANCE_RANGE_M[1]:
                    self.report(
                        "E204",
                        f"position tolerance {_fmt(dist.value)} m is outside {TOLERANCE_RANGE_M[0]}..{_fmt(TOLERANCE_RANGE_M[1])} m",
                        dist.span,
                        "the original used 0.4 m",
                    )
                    good = False
                yaw = tolerance.yaw_deg
                if len(s.values) > 1:
                    ang = s.values[1]
                    if not self.finite(ang, "yaw tolerance"):
                        good = False
                    elif not TOLERANCE_RANGE_DEG[0] <= ang.value <= TOLERANCE_RANGE_DEG[1]:
                        self.report(
                            "E204",
                            f"yaw tolerance {_fmt(ang.value)} deg is outside {TOLERANCE_RANGE_DEG[0]}..{_fmt(TOLERANCE_RANGE_DEG[1])} deg",
                            ang.span,
                            "the original used 20 deg",
                        )
                        good = False
                    else:
                        yaw = ang.value
                if good:
                    tolerance = Tolerance(
                        x_m=dist.value, y_m=dist.value, z_m=dist.value, yaw_deg=yaw
                    )
                    values["tolerance"] = tolerance
                else:
                    ok = False
            else:
                key, lo, hi, code, unit = {
                    "offline_timeout": (
                        "neighbour_timeout_s",
                        *OFFLINE_TIMEOUT_RANGE_S,
                        "E205",
                        "s",
                    ),
                    "offline_grace": ("offline_grace_s", *OFFLINE_GRACE_RANGE_S, "E205", "s"),
                    "cruise_speed": ("cruise_speed_mps", *CRUISE_SPEED_RANGE_MPS, "E206", "m/s"),
                }[s.name]
                q = s.values[0]
                if not self.finite(q, _setting_words(s.name)):
                    ok = False
                    continue
                if not lo <= q.value <= hi:
                    self.report(
                        code,
                        f"{_setting_words(s.name)} {_fmt(q.value)} {unit} is outside {_fmt(lo)}..{_fmt(hi)} {unit}",
                        q.span,
                        {
                            "E205": "the paper drops a neighbour after 5 s without its pose (`offline timeout 5 s`)",
                            "E206": "the original flew at up to 0.7 m/s (`cruise speed 0.5 m/s`)",
                        }[code],
                    )
                    ok = False
                else:
                    values[key] = q.value
        if not ok:
            return None
        return MissionSettings(**values)  # type: ignore[arg-type]

    def collect_points(self, stmts: list[ast.Statement]) -> None:
        poles = {p.name for p in self.arena.poles} if self.arena else set()
        for s in stmts:
            if not isinstance(s, ast.PointDef):
                continue
            if s.name in self.points:
                prev = self.points[s.name][0]
                self.report(
                    "E105",
                    f"point '{s.name}' is defined twice (first on line {prev.span.line})",
                    s.name_span,
                    "give each point its own name",
                )
                continue
            if s.name in poles:
                self.report(
                    "E105",
                    f"'{s.name}' is already the name of a pole",
                    s.name_span,
                    "choose another name for the point",
                )
                continue
            p = s.point
            ok = self.finite(p.x, "coordinate") & self.finite(p.y, "coordinate")
            z = None
            if p.z is not None:
                z = self.altitude(p.z, "the point's altitude")
                ok = ok and z is not None
            if ok:
                self.points[s.name] = (s, (p.x.value, p.y.value, z))
            else:
                self.points[s.name] = (s, (0.0, 0.0, None))
                self.bad_points.add(s.name)

    def goto_task(self, s: ast.Goto, task_id: int, resolved: list[_Resolved]) -> GotoTask | None:
        xyz, name = self.resolve_point(s.target)
        if name is not None and name in self.bad_points:
            xyz = None
        look = self.resolve_look(s.look)
        if xyz is None or look is None:
            return None
        z = xyz[2] if xyz[2] is not None else self.altitude_m
        target_span = s.target.span
        resolved.append(_Resolved((xyz[0], xyz[1], z), target_span))
        return GotoTask(
            id=task_id,
            span=_span(s.span),
            label=self.line_label(s.span),
            target=(xyz[0], xyz[1], z),
            point_name=name,
            look_at=look,
        )

    def build_tasks(self, stmts: list[ast.Statement]) -> tuple[list, list[_Resolved | str]]:
        tasks: list = []
        resolved: list[_Resolved | str] = []  # "laps-start"/"laps-end" markers delimit lap bodies
        next_id = 1
        for s in stmts:
            if not _is_task(s):
                continue
            label = self.line_label(s.span)
            if isinstance(s, ast.TakeOff):
                tasks.append(TakeOffTask(id=next_id, span=_span(s.span), label=label))
                resolved.append("take-off")
            elif isinstance(s, ast.Goto):
                task = self.goto_task(s, next_id, resolved)
                if task is not None:
                    tasks.append(task)
            elif isinstance(s, ast.Climb):
                alt = self.altitude(s.altitude, "climb altitude")
                look = self.resolve_look(s.look)
                if alt is not None and look is not None:
                    pad = self.arena.pads[0] if self.arena else None
                    xy = (pad.x, pad.y) if pad else (0.0, 0.0)
                    tasks.append(
                        GotoTask(
                            id=next_id,
                            span=_span(s.span),
                            label=label,
                            target=(xy[0], xy[1], alt),
                            look_at=look,
                            keep_xy=True,
                        )
                    )
                    resolved.append(
                        _Resolved((math.nan, math.nan, alt), s.altitude.span, keep_xy=True)
                    )
            elif isinstance(s, (ast.Hover, ast.Sleep)):
                verb = "hover" if isinstance(s, ast.Hover) else "sleep"
                d = self.duration(s.duration, f"{verb} time")
                if d is not None:
                    cls = HoverTask if verb == "hover" else SleepTask
                    tasks.append(cls(id=next_id, span=_span(s.span), label=label, duration_s=d))
            elif isinstance(s, ast.Laps):
                budget = self.duration(s.budget, "laps time budget")
                laps_id = next_id
                body: list[GotoTask] = []
                resolved.append("laps-start")
                ok = budget is not None
                for k, wp in enumerate(s.body):
                    task = self.goto_task(wp, laps_id * 1000 + k + 1, resolved)
                    if task is None:
                        ok = False
                    else:
                        body.append(task)
                resolved.append("laps-end")
                if ok and body:
                    tasks.append(
                        LapsTask(
                            id=laps_id,
                            span=_span(s.span),
                            label=self.line_label(s.head_span),
                            budget_s=budget,
                            body=body,
                        )
                    )
            elif isinstance(s, ast.Land):
                look = self.resolve_look(s.look)
                spots: list[tuple[float, float]] = []
                if s.in_zone:
                    if self.arena is not None and self.arena.landing_zone is None:
                        self.report(
                            "E305",
                            f"arena '{self.arena.name}' has no landing zone",
                            s.span,
                            "use plain `land` to land where the drone is",
                        )
                    elif self.arena is not None:
                        spots = list(self.arena.landing_zone.spots)
                        resolved.append(_Resolved((spots[0][0], spots[0][1], math.nan), s.span))
                hover_s = 0.0
                if s.hover_before is not None:
                    hover_s = self.duration(s.hover_before, "hover time before landing")
                if look is not None and hover_s is not None:
                    tasks.append(
                        LandTask(
                            id=next_id,
                            span=_span(s.span),
                            label=label,
                            in_zone=s.in_zone,
                            spots=spots,
                            look_at=look,
                            hover_before_s=hover_s,
                        )
                    )
            next_id += 1
        return tasks, resolved

    def check_order(self, stmts: list[ast.Statement]) -> None:
        tasks = [s for s in stmts if _is_task(s)]
        if not tasks:
            last = stmts[-1].span
            self.report(
                "E402",
                "the mission has no tasks",
                last,
                "add `take-off`, some `goto` lines and `land`",
            )
            return
        takeoffs = [t for t in tasks if isinstance(t, ast.TakeOff)]
        first_land_index = next(
            (i for i, t in enumerate(tasks) if isinstance(t, ast.Land)), len(tasks)
        )
        before_land = {id(t) for t in tasks[:first_land_index]}
        if not takeoffs:
            self.report(
                "E402",
                "the mission never takes off",
                tasks[0].span,
                "put `take-off` before the first move",
            )
        elif tasks[0] is not takeoffs[0]:
            self.report(
                "E401",
                "take-off must be the first task",
                takeoffs[0].span,
                f"move `take-off` before line {tasks[0].span.line}: the drone cannot do anything on the ground",
            )
        for extra in takeoffs[1:]:
            if id(extra) in before_land:
                self.report(
                    "E401",
                    "a second take-off: the drone is already flying",
                    extra.span,
                    "a mission takes off once, at its start",
                )
        lands = [i for i, t in enumerate(tasks) if isinstance(t, ast.Land)]
        if not lands:
            end = tasks[-1].span
            self.report(
                "E403",
                "the mission does not land at the end",
                end,
                "add `land` (or `land in landing zone`) as the last line",
            )
            return
        first_land = lands[0]
        for t in tasks[first_land + 1 :]:
            self.report(
                "E404",
                f"nothing may follow land (line {tasks[first_land].span.line})",
                t.span if not isinstance(t, ast.Laps) else t.head_span,
                "land must be the last task: remove this line or move the land after it",
            )

    def check_geometry(self, resolved: list[_Resolved | str]) -> None:
        arena = self.arena
        assert arena is not None
        checker = PointChecker(arena)
        pad = arena.pads[0]
        pos = (pad.x, pad.y, arena.drone.take_off_height_m)
        reported: set[tuple[int, int]] = set()
        lap_first: _Resolved | None = None
        lap_last: _Resolved | None = None
        in_lap = False
        first_move = True
        for item in resolved:
            if item == "laps-start":
                lap_first, lap_last = None, None
                in_lap = True
                continue
            if item == "laps-end":
                if lap_first is not None and lap_last is not None and lap_first is not lap_last:
                    self.leg(lap_last.xyz, lap_first, reported, closing=True)
                    self.lap_spacing(lap_last, lap_first)
                lap_first, lap_last = None, None
                in_lap = False
                continue
            if isinstance(item, str):
                continue
            if item.keep_xy:
                pos = (pos[0], pos[1], item.xyz[2])
                continue
            xy = (item.xyz[0], item.xyz[1])
            z = item.xyz[2] if math.isfinite(item.xyz[2]) else pos[2]
            problem = checker.check(xy)
            key = (item.span.line, item.span.col)
            if problem is not None and key not in reported:
                reported.add(key)
                self.report(problem.code, problem.message, item.span, problem.hint)
            elif problem is None:
                self.leg(pos, item, reported)
                if first_move:  # every drone flies its first leg from its own pad
                    for k, other in enumerate(arena.pads[1:], start=2):
                        self.leg(
                            (other.x, other.y, pos[2]),
                            item,
                            reported,
                            origin=f"pad {k} ({other.name})",
                        )
            first_move = False
            if in_lap and lap_last is not None:
                self.lap_spacing(lap_last, item)
            pos = (xy[0], xy[1], z)
            if lap_first is None:
                lap_first = item
            lap_last = item

    def lap_spacing(self, previous: _Resolved, item: _Resolved) -> None:
        """W504: lap waypoints nearer than the drone keep-out block each other in a swarm."""
        from imavctl.planning import PlannerConfig

        drone = self.arena.drone
        keep_out = PlannerConfig().keepout_m(drone.inflation_radius_m, drone.neighbour_radius_m)
        gap = math.dist(previous.xyz[:2], item.xyz[:2])
        if 1e-6 < gap < keep_out:
            self.report(
                "W504",
                f"this lap waypoint is {_fmt_m(gap)} m from the previous one, nearer than the {_fmt_m(keep_out)} m "
                "the planner keeps between drones: with several drones, a drone on one waypoint makes the next "
                "drone wait",
                item.span,
                f"space lap waypoints more than {_fmt_m(keep_out)} m apart (fine for a single drone)",
            )

    def leg(
        self,
        start: tuple[float, float, float],
        end: _Resolved,
        reported: set,
        closing: bool = False,
        origin: str | None = None,
    ) -> None:
        z = end.xyz[2] if math.isfinite(end.xyz[2]) else start[2]
        problem = self.leg_check(
            self.arena, (start[0], start[1]), (end.xyz[0], end.xyz[1]), altitude_m=z
        )
        if problem is None:
            return
        key = (end.span.line, end.span.col, problem.code)
        if key in reported:
            return
        reported.add(key)
        origin = origin or ("the end of the lap" if closing else "the previous position")
        message = f"{problem.message} (leg from {origin} {fmt_xy((start[0], start[1]))} to {fmt_xy((end.xyz[0], end.xyz[1]))})"
        self.report(problem.code, message, end.span, problem.hint)


EXAMPLE_HINT = (
    'a mission starts like: mission "demo" in arena "imav2013", then take-off, goto ..., land'
)


def _is_task(s: ast.Statement) -> bool:
    return isinstance(
        s, (ast.TakeOff, ast.Goto, ast.Climb, ast.Hover, ast.Sleep, ast.Laps, ast.Land)
    )


def _setting_words(name: str) -> str:
    return name.replace("_", " ")


# ---------------------------------------------------------------------------------------------
# Entry points


def _read_source(path: Path) -> tuple[str | None, Diagnostic | None]:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UsageError(
            f"cannot read mission file: {exc.strerror or exc}", SourceLocation(str(path))
        ) from None
    try:
        return data.decode("utf-8"), None
    except UnicodeDecodeError as exc:
        prefix = data[: exc.start]
        line = prefix.count(b"\n") + 1
        col = exc.start - (prefix.rfind(b"\n") + 1) + 1
        return None, Diagnostic(
            "E003",
            f"byte 0x{data[exc.start]:02x} is not UTF-8 text: this does not look like a mission file",
            ast.SrcSpan(line, col, line, col + 1),
            "save the mission as plain UTF-8 text",
            str(path),
        )


def compile_mission(
    path_or_text: str | Path,
    arena: Arena | None = None,
    arena_path: str | Path | None = None,
    *,
    file_name: str | None = None,
    leg_check: Callable[..., LegProblem | None] = check_leg_reachable,
) -> CompileResult:
    """Parse, resolve and check a mission. ``path_or_text``: a Path is read as a file, a str is
    always the mission text. The arena is ``arena``, else loaded from
    ``arena_path``, else found from the header's arena name (see ``find_arena_file``).

    Raises UsageError for an unreadable mission/arena file and ConfigError for a malformed arena
    file; everything wrong inside the mission is a Diagnostic. ``leg_check(arena, start_xy, end_xy,
    altitude_m=...) -> LegProblem | None`` decides whether a leg is flyable (default: the wall and
    window rule of checks.check_leg; a roadmap reachability check can be passed instead).
    """
    mission_path: Path | None = None
    if isinstance(path_or_text, Path):  # a str is always mission text ('.imav' is a valid text too)
        mission_path = Path(path_or_text)
        file = file_name or str(path_or_text)
        text, bad = _read_source(mission_path)
        if text is None:
            return CompileResult(None, [bad] if bad else [], arena, "", file)
    else:
        text = str(path_or_text)
        file = file_name or "<mission>"
    arena_file: Path | None = None
    if arena is None and arena_path is not None:
        arena_file = Path(arena_path)
        if not arena_file.is_file():
            raise UsageError(
                "arena file not found", SourceLocation(str(arena_file)), "check the --arena path"
            )
        arena = load_arena(arena_file)

    if "\x00" in text:
        pos = text.index("\x00")
        line = text.count("\n", 0, pos) + 1
        col = pos - (text.rfind("\n", 0, pos) + 1) + 1
        diag = Diagnostic(
            "E003",
            "the file contains NUL bytes: this does not look like a mission file",
            ast.SrcSpan(line, col, line, col + 1),
            "save the mission as plain UTF-8 text",
            file,
        )
        return CompileResult(None, [diag], arena, text, file, arena_file)

    program, syntax = parse(text, file)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if program is None:
        return CompileResult(None, sorted(syntax, key=sort_key), arena, text, file, arena_file)

    header = next((s for s in program.statements if isinstance(s, ast.Header)), None)
    early: list[Diagnostic] = []
    header_ok = arena is not None or header is not None  # without an arena, names cannot be checked
    if arena is None and header is not None:
        found = find_arena_file(header.arena, mission_path)
        if found is None:
            header_ok = False
            known = _known_arena_names(mission_path)
            guess = did_you_mean(header.arena, known)
            hint = (
                f"did you mean {guess}?"
                if guess
                else (
                    f"known arenas: {', '.join(known)}; or pass --arena PATH"
                    if known
                    else "pass --arena PATH to the arena file"
                )
            )
            early.append(
                Diagnostic(
                    "E103",
                    f"unknown arena '{header.arena}' (no arenas/{header.arena}.toml found)",
                    header.arena_span,
                    hint,
                    file,
                )
            )
        else:
            arena_file = found
            try:
                arena = load_arena(found)
            except ConfigError:
                raise
    compiler = _Compiler(
        program, lines, file, arena, header_arena_ok=header_ok, leg_check=leg_check
    )
    compiler.diags.extend(early)
    graph = compiler.compile()
    diags = sorted(compiler.diags, key=sort_key)
    if any(d.is_error for d in diags):
        graph = None
    return CompileResult(graph, diags, arena, text, file, arena_file)


def load_mission(path: str | Path, arena_path: str | Path | None = None) -> tuple[TaskGraph, Arena]:
    """Compile a mission file; raise an ImavError at the first error's location if it is invalid."""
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


def _fmt_m(value: float) -> str:
    return f"{value:.2f}"
