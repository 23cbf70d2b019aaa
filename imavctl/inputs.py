"""Read a user's input file safely: regular files only, bounded size, never blocking.

Missions, arenas and other TOML files come from users. A FIFO would block ``open`` forever, a
device such as ``/dev/zero`` never ends, and a directory is not text: each is refused with a
located :class:`~imavctl.errors.UsageError` (exit 2) before anything is read.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from imavctl.errors import SourceLocation, UsageError

MAX_INPUT_BYTES = 8 * 1024 * 1024
"""Default size limit (8 MiB): a hand-written mission or arena is a few kB; validation is linear,
so the limit only bounds memory and time for files that are not really inputs."""

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def read_input_file(path: Path | str, what: str, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` bytes.

    Parameters
    ----------
    path
        The file to read.
    what
        What the file is for the message, e.g. ``"mission file"``.
    max_bytes
        Size limit in bytes.

    Returns
    -------
    bytes
        The whole file.

    Raises
    ------
    UsageError
        The file is missing, unreadable, not a regular file (directory, FIFO, device, socket) or
        larger than ``max_bytes``. The type is checked with ``os.stat`` before opening, and the
        file is opened with ``O_NONBLOCK`` so that a FIFO swapped in between cannot block.
    """
    where = SourceLocation(str(path))
    try:
        info = os.stat(path)
    except OSError as exc:
        reason = "not found" if isinstance(exc, FileNotFoundError) else exc.strerror or str(exc)
        raise UsageError(f"cannot read {what}: {reason}", where) from None
    if not stat.S_ISREG(info.st_mode):
        kind = next((text for test, text in _KINDS if test(info.st_mode)), "not a regular file")
        raise UsageError(
            f"cannot read {what}: it is {kind}, not a regular file",
            where,
            hint=f"pass the path of the {what} itself (a regular file on disk)",
        )
    if info.st_size > max_bytes:
        raise UsageError(
            f"{what} is too large: {info.st_size} bytes, the limit is {max_bytes} bytes",
            where,
            hint=f"a {what} is usually a few kilobytes; check that this is the right file",
        )
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise UsageError(f"cannot read {what}: {exc.strerror or exc}", where) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # replaced between stat and open
            raise UsageError(f"cannot read {what}: not a regular file", where)
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(max_bytes + 1)
    except OSError as exc:
        raise UsageError(f"cannot read {what}: {exc.strerror or exc}", where) from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:  # grew after the stat
        raise UsageError(f"{what} is too large: the limit is {max_bytes} bytes", where)
    return data


def byte_position(data: bytes, offset: int) -> tuple[int, int]:
    """1-based (line, column) of byte ``offset`` in ``data`` (columns count bytes)."""
    prefix = data[:offset]
    line = prefix.count(b"\n") + 1
    return line, offset - (prefix.rfind(b"\n") + 1) + 1
