"""Shared CLI plumbing: consoles, compiler-style error printing, exit codes."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from imavctl.errors import ImavError

stdout = Console(highlight=False, soft_wrap=True)
stderr = Console(stderr=True, highlight=False, soft_wrap=True)

F = TypeVar("F", bound=Callable[..., Any])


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


def fail_usage(message: str) -> None:
    stderr.print(f"[bold red]error[/bold red]: {escape(message)}")
    sys.exit(2)
