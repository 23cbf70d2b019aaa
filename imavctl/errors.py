"""User-facing errors. Every failure a user can cause is an ImavError saying where and why.

The CLI prints them like a compiler (``file:line:col: error: message``) and exits 1; usage
errors and unreadable files exit 2.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class SourceLocation:
    """Where something is: a file and optionally a line/column (1-based) or a config key path."""

    file: str
    line: int | None = None
    col: int | None = None
    key: str | None = None

    def __str__(self) -> str:
        text = self.file
        if self.line is not None:
            text += f":{self.line}"
            if self.col is not None:
                text += f":{self.col}"
        if self.key:
            text += f": {self.key}"
        return text


class ImavError(Exception):
    """An error the user can fix: carries a location and a reason, optionally a hint."""

    exit_code = 1

    def __init__(self, message: str, where: SourceLocation | None = None, hint: str | None = None):
        super().__init__(message)
        self.message = message
        self.where = where
        self.hint = hint

    def __str__(self) -> str:
        prefix = f"{self.where}: " if self.where else ""
        text = f"{prefix}error: {self.message}"
        if self.hint:
            text += f"\n  help: {self.hint}"
        return text


class ConfigError(ImavError):
    """A config/arena/profile file is malformed: names the key path and the reason."""


class UsageError(ImavError):
    """Bad command-line usage or an unreadable file (exit 2)."""

    exit_code = 2


class MessageError(ImavError):
    """A malformed message arrived on the bus; agents count and drop these."""


def exit_code_of(serve: Callable[[], int]) -> int:
    """``serve()``'s exit code, or, when it fails with an ImavError, that error printed (its text
    includes the hint) and its exit code: the ``main()`` of a process that ``imavctl run``
    starts."""
    try:
        return serve()
    except ImavError as error:
        print(error, flush=True)
        return error.exit_code
