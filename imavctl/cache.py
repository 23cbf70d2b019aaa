"""On-disk caches of derived data (roadmaps, the mission parser, validate's analyses).

Location: ``$IMAVCTL_CACHE_DIR/<kind>`` when that variable is set, else
``$XDG_CACHE_HOME/imavctl/<kind>`` (``~/.cache/imavctl/<kind>``), the platformdirs convention on
Linux. Every entry is named by a SHA-256 key of everything it is derived from, including
:func:`code_digest` of the code that derives it, so an edited arena, setting or source file is a
new key. Old entries are evicted: each kind keeps its ``MAX_ENTRIES`` most recently used entries
(a hit refreshes an entry's modification time; a write deletes the oldest beyond the bound). A
cache is only ever a shortcut: an entry that cannot be read, parsed or checked is a miss, and a
directory that cannot be written is silently skipped (the caller recomputes; never an error).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from imavctl import __version__

_PACKAGE = Path(__file__).resolve().parent

MAX_ENTRIES = 64
"""Entries kept per kind of cache (the most recently used): a few missions and arenas in use."""


def cache_dir(kind: str | Path) -> Path:
    """The directory of one kind of cache entry (not created here); a Path is that directory
    itself (``imavctl tune --cache-dir``)."""
    if isinstance(kind, Path):
        return kind
    root = os.environ.get("IMAVCTL_CACHE_DIR")
    if root:
        return Path(root).expanduser() / kind
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path("~/.cache").expanduser()
    return base / "imavctl" / kind


@functools.cache
def code_digest(*relative: str) -> str:
    """SHA-256 of imavctl's version and the content of the given package files or directories
    (relative to the package; a directory means every ``*.py`` and ``*.lark`` file under it);
    none given: the whole package. A few ms for the whole package (plain ``os`` calls: pathlib's
    ``rglob`` costs several times more)."""
    digest = hashlib.sha256(__version__.encode())
    root = str(_PACKAGE)
    paths: list[str] = []
    for rel in relative or ("",):
        path = os.path.join(root, rel) if rel else root
        if os.path.isdir(path):
            for folder, dirs, files in os.walk(path):
                dirs[:] = [d for d in dirs if d != "__pycache__"]
                paths.extend(os.path.join(folder, f) for f in files if f.endswith((".py", ".lark")))
        else:
            paths.append(path)
    for path in sorted(os.path.relpath(p, root) for p in paths):
        digest.update(Path(path).as_posix().encode() + b"\n")
        try:
            with open(os.path.join(root, path), "rb") as fh:
                digest.update(hashlib.sha256(fh.read()).digest())
        except OSError:
            digest.update(b"missing")
    return digest.hexdigest()


def key_of(parts: Iterable[str]) -> str:
    """SHA-256 hex of the parts (each length-prefixed, so no two lists collide)."""
    digest = hashlib.sha256()
    for part in parts:
        data = part.encode()
        digest.update(f"{len(data)}:".encode() + data)
    return digest.hexdigest()


def write_atomic(path: Path, data: bytes) -> bool:
    """Write ``data`` to ``path`` through a temporary file and a rename (a concurrent reader sees
    the old entry or the new one, never half of one); False when it cannot be written."""
    import tempfile  # only a miss writes: a warm run never pays for tempfile's imports

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        return False
    evict(path.parent)
    return True


def evict(directory: Path) -> int:
    """Delete the oldest entries (by modification time) of a cache directory beyond
    :data:`MAX_ENTRIES`; returns how many were deleted. Called after each write (writes are the
    misses: rare)."""
    try:
        entries = [e for e in os.scandir(directory) if e.is_file() and not e.name.startswith(".")]
        if len(entries) <= MAX_ENTRIES:
            return 0
        entries.sort(key=lambda e: e.stat().st_mtime_ns, reverse=True)
        removed = 0
        for entry in entries[MAX_ENTRIES:]:
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed += 1
        return removed
    except OSError:
        return 0


def touch(path: Path) -> None:
    """Mark an entry as just used (its modification time), so eviction keeps it."""
    with contextlib.suppress(OSError):
        os.utime(path)


def read_json(kind: str | Path, key: str) -> Any | None:
    """The JSON entry stored under ``key`` (None when missing, unreadable or not this key's)."""
    path = cache_dir(kind) / f"{key}.json"
    try:
        doc = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != key:
        return None
    touch(path)
    return doc.get("value")


def write_json(kind: str | Path, key: str, value: Any) -> bool:
    """Store ``value`` (JSON-serializable) under ``key``; False when the cache is unwritable."""
    data = json.dumps({"key": key, "value": value}, allow_nan=True).encode()
    return write_atomic(cache_dir(kind) / f"{key}.json", data)


def read_pickle(kind: str, key: str) -> Any | None:
    """The pickled entry stored under ``key`` (None when missing, unreadable or not this key's).
    Only for objects of imavctl's own classes written by :func:`write_pickle` into the user's own
    cache directory (the same trust as the ``__pycache__`` bytecode next to the sources)."""
    import pickle

    path = cache_dir(kind) / f"{key}.pickle"
    try:
        stored_key, value = pickle.loads(path.read_bytes())
    except Exception:  # any damage (truncated, a class that moved...) is a miss
        return None
    if stored_key != key:
        return None
    touch(path)
    return value


def write_pickle(kind: str, key: str, value: Any) -> bool:
    """Store ``value`` (picklable) under ``key``; False when the cache is unwritable."""
    import pickle

    try:
        data = pickle.dumps((key, value), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:
        return False
    return write_atomic(cache_dir(kind) / f"{key}.pickle", data)
