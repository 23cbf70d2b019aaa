"""`imavctl report RUN_DIR`: plots (PNG + SVG), report.md and the Table 1 equivalent of a run."""

from __future__ import annotations

from pathlib import Path

import typer

from imavctl.cli.common import cli_errors, stdout
from imavctl.errors import UsageError


@cli_errors
def report_command(
    run_dir: Path = typer.Argument(
        ..., help="run directory (holds run.mcap and report.json) or a run.mcap"
    ),
    drone: int | None = typer.Option(
        None, "--drone", help="drone of the localization figure (default: first)"
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="only print the paths written"),
) -> None:
    """Plot a run (arena overview, localization, tracking time series) and print its Table 1."""
    from imavctl.analysis.report_md import make_report, report_table
    from imavctl.record.reader import read_run

    run = read_run(run_dir)
    if drone is not None and drone not in run.drones:
        raise UsageError(
            f"drone {drone} is not in this run (it has {', '.join(map(str, run.drone_ids)) or 'none'})",
            hint="pick one of the drones listed",
        )
    paths = make_report(run.path, drone_id=drone, run=run)
    if not quiet:
        stdout.print(report_table(run.path, run=run))
    for path in paths:
        stdout.print(str(path))
