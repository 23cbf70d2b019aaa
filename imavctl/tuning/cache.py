"""Content-addressed cache of tuning results: SHA-256 of the canonical JSON of the inputs.

Location: ``--cache-dir`` > ``$IMAVCTL_CACHE_DIR`` > ``~/.cache/imavctl/tune``. One JSON file per
key; writes are atomic (temp file + rename); an unreadable entry is treated as a miss.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from imavctl.cache import code_digest

# Bump when the meaning of a result changes; the key also hashes the tuner's own source files, so an
# edited model or NLP never reuses old results.
MODEL_VERSION = "tune-model-1"
_SOURCES = tuple(
    f"tuning/{name}" for name in ("model.py", "spec.py", "problem.py", "legs.py", "api.py")
)


def default_cache_dir(override: Path | str | None = None) -> Path:
    if override is not None:
        return Path(override).expanduser()
    env = os.environ.get("IMAVCTL_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    return Path("~/.cache/imavctl/tune").expanduser()


def spec_key(spec_dump: dict[str, Any]) -> str:
    """SHA-256 hex of the inputs (sorted keys, no whitespace) plus the model version."""
    text = json.dumps(
        {"model": MODEL_VERSION, "sources": code_digest(*_SOURCES), "spec": spec_dump},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def load(cache_dir: Path, key: str) -> dict[str, Any] | None:
    path = cache_dir / f"{key}.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("key") != key:
        return None
    return data


def store(cache_dir: Path, key: str, data: dict[str, Any]) -> Path | None:
    """Write atomically; a cache that cannot be written is not an error (returns None)."""
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=cache_dir)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(dict(data, key=key), fh, indent=1, sort_keys=True)
        path = cache_dir / f"{key}.json"
        os.replace(tmp, path)
        return path
    except OSError:
        return None
