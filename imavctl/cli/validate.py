"""`imavctl validate MISSION`: compile a mission, print diagnostics like a compiler and a summary.

Exit 0 valid (warnings allowed), 1 findings (errors), 2 usage or unreadable file.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table
from rich.text import Text

from imavctl.cli.common import cli_errors, stderr, stdout
from imavctl.dsl.compiler import CompileResult, compile_mission
from imavctl.dsl.diagnostics import render
from imavctl.dsl.summary import MissionSummary, format_duration, summarize
from imavctl.errors import UsageError


def _print_diagnostics(result: CompileResult) -> None:
    lines = (
        result.source.replace("\r\n", "\n").replace("\r", "\n").split("\n")
        if result.source
        else None
    )
    for d in result.diagnostics:
        _head, _, rest = render(d, lines).partition("\n")
        styled = Text()
        styled.append(f"{d.location()}: ", style="bold")
        styled.append(f"{d.severity}[{d.code}]", style="bold red" if d.is_error else "bold yellow")
        styled.append(f": {d.message}", style="bold")
        stderr.print(styled)
        for line in rest.split("\n") if rest else []:
            if line.lstrip().startswith("help:"):
                style = "cyan"
            elif "^" in line and line.strip().startswith("|"):
                style = "bold red" if d.is_error else "bold yellow"
            else:
                style = ""
            stderr.print(Text(line, style=style))
        stderr.print()


def _print_summary(summary: MissionSummary, result: CompileResult) -> None:
    n_warn = len(result.warnings)
    title = Text()
    title.append("valid", style="bold green")
    title.append(f": mission '{summary.mission}' in arena '{summary.arena}'")
    if n_warn:
        title.append(f" ({n_warn} warning{'s' if n_warn > 1 else ''})", style="yellow")
    stdout.print(title)
    table = Table(show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    table.add_row("tasks", str(summary.tasks))
    table.add_row("waypoints", f"{summary.waypoints} ({summary.laps_waypoints} in laps)")
    laps_note = (
        f" (one lap of {summary.lap_length_m:.1f} m counted once)" if summary.laps_budget_s else ""
    )
    table.add_row("path length", f"{summary.path_length_m:.1f} m{laps_note}")
    if summary.laps_budget_s:
        table.add_row(
            "laps", f"{summary.laps} in a {format_duration(summary.laps_budget_s)} budget"
        )
    table.add_row(
        "estimated duration",
        f"{format_duration(summary.estimated_duration_s)} at {summary.cruise_speed_mps:g} m/s cruise speed",
    )
    stdout.print(table)


@cli_errors
def validate(
    mission: Path = typer.Argument(..., help="the .imav mission file", show_default=False),
    arena: Path | None = typer.Option(
        None,
        "--arena",
        help="arena TOML file (default: arenas/<name>.toml found from the mission header)",
    ),
    as_json: bool = typer.Option(
        False, "--json", help="print one JSON document (diagnostics, valid, summary)"
    ),
    emit: str | None = typer.Option(
        None, "--emit", help="'graph': print the compiled TaskGraph as JSON"
    ),
) -> None:
    """Check a mission: syntax, names, arena geometry, task order. Exit 0 valid, 1 findings, 2 usage."""
    if emit is not None and emit != "graph":
        raise UsageError(f"unknown --emit value {emit!r}", hint="the only value is --emit graph")
    result = compile_mission(mission, arena_path=arena)
    summary = (
        summarize(result.graph, result.arena)
        if result.valid and result.graph is not None and result.arena is not None
        else None
    )
    if as_json:
        doc = {
            "file": result.file,
            "arena_file": str(result.arena_file) if result.arena_file else None,
            "valid": result.valid,
            "diagnostics": [d.to_dict() for d in result.diagnostics],
            "summary": summary.to_dict() if summary else None,
        }
        if emit == "graph":
            doc["graph"] = result.graph.model_dump(mode="json") if result.graph else None
        typer.echo(json.dumps(doc, indent=2, allow_nan=False))
    else:
        _print_diagnostics(result)
        if emit == "graph":
            if result.graph is not None:
                typer.echo(result.graph.model_dump_json(indent=2))
        elif summary is not None:
            _print_summary(summary, result)
        if not result.valid:
            n = len(result.errors)
            stderr.print(
                Text(
                    f"{result.file}: {n} error{'s' if n != 1 else ''}, {len(result.warnings)} warning{'s' if len(result.warnings) != 1 else ''}",
                    style="bold red",
                )
            )
    raise typer.Exit(0 if result.valid else 1)
