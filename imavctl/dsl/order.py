"""The mission's shape: one header first; take-off first, land last, nothing after land."""

from __future__ import annotations

from imavctl.dsl import ast
from imavctl.dsl.context import Context
from imavctl.dsl.diagnostics import excerpt
from imavctl.dsl.settings import is_task


def check_header(ctx: Context, stmts: list[ast.Statement]) -> ast.Header | None:
    """The header (E101 missing, E102 not first or repeated, E103 other arena than the file's)."""
    headers = [s for s in stmts if isinstance(s, ast.Header)]
    if not headers:
        ctx.report(
            "E101",
            "the mission has no header",
            stmts[0].span if stmts else ast.SrcSpan(1, 1, 1, 2),
            'start the file with `mission "name" in arena "imav2013"`',
        )
        return None
    first = headers[0]
    if stmts[0] is not first:
        ctx.report(
            "E102",
            "the mission header must be the first statement",
            first.span,
            "move this line to the top of the file",
        )
    for extra in headers[1:]:
        ctx.report(
            "E102",
            "a second mission header",
            extra.span,
            "a file holds one mission: remove this line",
        )
    if ctx.arena is not None and first.arena != ctx.arena.name:
        ctx.report(
            "E103",
            f"the mission is for arena '{excerpt(first.arena)}' but the arena file is "
            f"'{excerpt(ctx.arena.name)}'",
            first.arena_span,
            f'write `in arena "{excerpt(ctx.arena.name)}"` or pass the right --arena file',
        )
    return first


def check_order(ctx: Context, stmts: list[ast.Statement]) -> None:
    """E401 take-off not first or repeated, E402 no take-off/tasks, E403 no land, E404 after land."""
    tasks = [s for s in stmts if is_task(s)]
    if not tasks:
        ctx.report(
            "E402",
            "the mission has no tasks",
            stmts[-1].span,
            "add `take-off`, some `goto` lines and `land`",
        )
        return
    takeoffs = [t for t in tasks if isinstance(t, ast.TakeOff)]
    first_land_index = next((i for i, t in enumerate(tasks) if isinstance(t, ast.Land)), len(tasks))
    before_land = {id(t) for t in tasks[:first_land_index]}
    if not takeoffs:
        ctx.report(
            "E402",
            "the mission never takes off",
            tasks[0].span,
            "put `take-off` before the first move",
        )
    elif tasks[0] is not takeoffs[0]:
        ctx.report(
            "E401",
            "take-off must be the first task",
            takeoffs[0].span,
            f"move `take-off` before line {tasks[0].span.line}: the drone cannot do anything on "
            "the ground",
        )
    for extra in takeoffs[1:]:
        if id(extra) in before_land:
            ctx.report(
                "E401",
                "a second take-off: the drone is already flying",
                extra.span,
                "a mission takes off once, at its start",
            )
    if first_land_index == len(tasks):
        ctx.report(
            "E403",
            "the mission does not land at the end",
            tasks[-1].span,
            "add `land` (or `land in landing zone`) as the last line",
        )
        return
    land_line = tasks[first_land_index].span.line
    for t in tasks[first_land_index + 1 :]:
        ctx.report(
            "E404",
            f"nothing may follow land (line {land_line})",
            t.head_span if isinstance(t, ast.Laps) else t.span,
            "land must be the last task: remove this line or move the land after it",
        )
