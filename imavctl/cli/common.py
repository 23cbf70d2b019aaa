"""Shared CLI plumbing: consoles, compiler-style error printing, exit codes.

Exit codes of every command: 0 success (for ``sim``/``run``: every mission completed without a
collision), 1 a failed outcome or an invalid input file, 2 a usage error (bad option, conflicting
options, unreadable file), 130 interrupted before a result.
"""

from __future__ import annotations

import functools
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from imavctl.errors import ImavError, UsageError

stdout = Console(highlight=False, soft_wrap=True)
stderr = Console(stderr=True, highlight=False, soft_wrap=True)

F = TypeVar("F", bound=Callable[..., Any])

# The options several commands take: one definition (and one help text) each.
ArenaOption = Annotated[
    Path | None, typer.Option("--arena", help="Arena TOML (default: the mission header's arena).")
]
DurationOption = Annotated[
    float | None,
    typer.Option(
        "--duration",
        min=0.1,
        help="Stop after this many mission seconds (default: until all landed or a safety timeout).",
    ),
]
StaggerOption = Annotated[
    float,
    typer.Option(
        "--stagger", min=0.0, help="Seconds between launches (the paper launched every ~15 s)."
    ),
]
ControllerOption = Annotated[
    Path | None,
    typer.Option(
        "--controller",
        help="Controller profile TOML (default: the original IMAV 2013 values; see `imavctl tune`).",
    ),
]
OdometryOnlyOption = Annotated[
    bool,
    typer.Option("--odometry-only", help="Fly on the odometry EKF alone (no marker localization)."),
]
RealismOption = Annotated[
    str,
    typer.Option(
        "--realism",
        help="The simulator's realism: real (delays, air, battery sag: what a real flight has), "
        "ideal (none: the bare identified model) or a profile TOML (see imavctl/sim/realism.py).",
    ),
]


def fmt_value(value: Any, digits: int = 3) -> str:
    """A table cell: "-" for None and non-finite floats, yes/no for booleans, floats to
    ``digits`` decimals."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else "-"
    return str(value)


def print_error(error: ImavError) -> None:
    where = escape(f"{error.where}: ") if error.where else ""
    stderr.print(
        f"[bold]{where}[/bold][bold red]error[/bold red]: {escape(error.message)}", highlight=False
    )
    if error.hint:
        stderr.print(f"  [cyan]help[/cyan]: {escape(error.hint)}", highlight=False)


def cli_errors(func: F) -> F:
    """Print ImavErrors like a compiler and exit with their code (1, or 2 for usage/unreadable)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except ImavError as error:
            print_error(error)
            raise typer.Exit(error.exit_code) from None
        except KeyboardInterrupt:
            stderr.print("interrupted")
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def check_run_dir(out: Path | None) -> None:
    """Refuse an --out that cannot be a run directory, before anything runs."""
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(
            f"--out {out}: exists and is not a directory",
            hint="give a new or an existing directory for the run's files",
        )


def save_report(report: dict, run_dir: Path) -> str:
    """Store the run directory and the verdict (``passed``, ``verdict``) in a sim/run report and
    write it to ``run_dir/report.json``; returns that file's text."""
    from imavctl.analysis.verdict import verdict

    report["run_dir"] = str(run_dir)
    result = verdict(report)
    report["passed"] = result.passed
    report["verdict"] = result.line
    text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "report.json").write_text(text)
    return text


def finish_run(report: dict, text: str, json_out: bool, last_line: str, table: bool = True) -> None:
    """Print a sim/run report: its JSON ``text`` on stdout (``--json``), else Table 1 (unless
    ``table`` is False), its caption and ``last_line``; then the one-line verdict (stderr under
    --json), and exit 1 when it failed."""
    from imavctl.analysis.verdict import verdict

    if json_out:
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        from imavctl.analysis.report_md import table_from_report

        if table:
            stdout.print(table_from_report(report))
        # the line under Table 1 (keys a report lacks print as '-')
        stdout.print(
            f"sim {fmt_value(report.get('sim_time_s'), 1)} s in {fmt_value(report.get('wall_time_s'), 1)} s wall "
            f"({fmt_value(report.get('real_time_factor'), 1)}x real time) · collisions {fmt_value(report.get('collisions'))} · "
            f"min separation {fmt_value(report.get('min_separation_m'), 2)} m · makespan {fmt_value(report.get('makespan_s'), 1)} s"
            + (" · TIMED OUT" if report.get("timed_out") else "")
        )
        stdout.print(last_line)
    result = verdict(report)
    colour = "green" if result.passed else "red"
    console = stderr if json_out else stdout
    console.print(f"[bold {colour}]{escape(result.line)}[/bold {colour}]")
    if not result.passed:
        raise typer.Exit(result.exit_code)
