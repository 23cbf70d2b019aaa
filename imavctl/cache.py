"""On-disk caches of derived data (roadmaps, the mission parser, validate's analyses).

Location: ``$IMAVCTL_CACHE_DIR/<kind>`` when that variable is set, else
``$XDG_CACHE_HOME/imavctl/<kind>`` (``~/.cache/imavctl/<kind>``), the platformdirs convention on
Linux. Every entry is named by a SHA-256 key of everything it is derived from, including
:func:`code_digest` of the code that derives it, so an edited arena, setting or source file is a
new key (old entries are simply never read again). A cache is only ever a shortcut: an entry that
cannot be read, parsed or checked is a miss, and a directory that cannot be written is silently
skipped (the caller recomputes; never an error).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from imavctl import __version__

_PACKAGE = Path(__file__).resolve().parent


def cache_dir(kind: str) -> Path:
    """The directory of one kind of cache entry (not created here)."""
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
    none given: the whole package. A few ms for the whole package."""
    digest = hashlib.sha256(__version__.encode())
    paths: list[Path] = []
    for rel in relative or ("",):
        path = _PACKAGE / rel
        if path.is_dir():
            paths.extend(p for p in path.rglob("*") if p.suffix in (".py", ".lark"))
        else:
            paths.append(path)
    for path in sorted(paths):
        digest.update(str(path.relative_to(_PACKAGE)).encode() + b"\n")
        try:
            digest.update(hashlib.sha256(path.read_bytes()).digest())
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
        return True
    except OSError:
        return False


def read_json(kind: str, key: str) -> Any | None:
    """The JSON entry stored under ``key`` (None when missing, unreadable or not this key's)."""
    try:
        doc = json.loads((cache_dir(kind) / f"{key}.json").read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != key:
        return None
    return doc.get("value")


def write_json(kind: str, key: str, value: Any) -> bool:
    """Store ``value`` (JSON-serializable) under ``key``; False when the cache is unwritable."""
    data = json.dumps({"key": key, "value": value}, allow_nan=True).encode()
    return write_atomic(cache_dir(kind) / f"{key}.json", data)
