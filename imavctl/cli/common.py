"""Shared CLI plumbing: consoles, compiler-style error printing, exit codes.

Exit codes of every command: 0 success (for ``sim``/``run``: every mission completed without a
collision), 1 a failed outcome or an invalid input file, 2 a usage error (bad option, conflicting
options, unreadable file), 130 interrupted before a result.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from imavctl.errors import ImavError, UsageError

stdout = Console(highlight=False, soft_wrap=True)
stderr = Console(stderr=True, highlight=False, soft_wrap=True)

F = TypeVar("F", bound=Callable[..., Any])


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


def add_verdict(report: dict) -> None:
    """Store the verdict of a sim/run report in it (``passed``, ``verdict``)."""
    from imavctl.analysis.verdict import verdict

    result = verdict(report)
    report["passed"] = result.passed
    report["verdict"] = result.line


def finish_with_verdict(report: dict, json_out: bool) -> None:
    """Print the report's one-line verdict (stderr under --json) and exit 1 when it failed."""
    from imavctl.analysis.verdict import verdict

    result = verdict(report)
    colour = "green" if result.passed else "red"
    console = stderr if json_out else stdout
    console.print(f"[bold {colour}]{escape(result.line)}[/bold {colour}]")
    if not result.passed:
        raise typer.Exit(result.exit_code)
