"""`imavctl arenas`: the arenas and missions shipped with imavctl, by name, with their files.

Names work anywhere: ``imavctl validate imav2013`` and ``mission "m" in arena "imav2013"`` find
the bundled files from any directory (imavctl/bundled.py).
"""

from __future__ import annotations

import json

import typer
from rich.table import Table

from imavctl.arena.model import load_arena
from imavctl.bundled import bundled_files
from imavctl.cli.common import cli_errors, stdout
from imavctl.dsl import ast
from imavctl.dsl.parser import parse
from imavctl.errors import ImavError


def _arena_rows() -> list[dict[str, str]]:
    rows = []
    for path in bundled_files("arenas"):
        try:
            arena = load_arena(path)
            name, description = arena.name, arena.description
        except ImavError as error:  # a broken bundled file is listed, not fatal
            name, description = path.stem, f"(unreadable: {error.message})"
        rows.append({"name": name, "description": description, "file": str(path)})
    return rows


def _mission_rows() -> list[dict[str, str]]:
    rows = []
    for path in bundled_files("missions"):
        program, _ = parse(path.read_text(encoding="utf-8"), str(path))
        header = (
            next((s for s in program.statements if isinstance(s, ast.Header)), None)
            if program is not None
            else None
        )
        rows.append(
            {
                "name": path.stem,
                "mission": header.mission if header else "",
                "arena": header.arena if header else "",
                "file": str(path),
            }
        )
    return rows


@cli_errors
def arenas(
    as_json: bool = typer.Option(False, "--json", help="print one JSON document"),
) -> None:
    """List the bundled arenas and missions with their files (usable by name from any directory)."""
    arena_rows, mission_rows = _arena_rows(), _mission_rows()
    if as_json:
        typer.echo(json.dumps({"arenas": arena_rows, "missions": mission_rows}, indent=2))
        return
    tables = (
        ("arenas", arena_rows, ("name", "description")),
        ("missions", mission_rows, ("name", "mission", "arena")),
    )
    for k, (title, rows, columns) in enumerate(tables):
        if k:
            stdout.print()
        table = Table(title=title, title_justify="left", box=None, pad_edge=False)
        for column in columns:
            table.add_column(column, overflow="fold")
        table.add_column("file", no_wrap=True, overflow="fold")  # a path kept whole where it fits
        for row in rows:
            table.add_row(*(row[column] for column in (*columns, "file")))
        stdout.print(table)
    stdout.print("use a name where a file is expected: imavctl validate imav2013")
