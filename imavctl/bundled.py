"""The arenas and missions shipped with imavctl: the one home of where bundled files live.

In a wheel they are package data (``imavctl/arenas/*.toml``, ``imavctl/missions/*.imav``,
copied there at build time by setup.py from the repository's ``arenas/`` and ``missions/``);
in a source checkout they are those repository folders, so the paths users type
(``missions/imav2013.imav``) and the names (``imav2013``) both work, in both layouts.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

#: Folder name -> the file suffix of what it holds.
KINDS = {"arenas": ".toml", "missions": ".imav"}


def bundled_dir(kind: str) -> Path | None:
    """The folder of bundled ``"arenas"`` or ``"missions"``, or None when there is none.

    The package's own folder (a wheel install) wins; else the source checkout's folder next
    to the package (a checkout has ``pyproject.toml`` beside ``imavctl/``).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}: one of {sorted(KINDS)}")
    root = Path(__file__).resolve().parent
    candidates = [root / kind]
    if (root.parent / "pyproject.toml").is_file():
        candidates.append(root.parent / kind)
    for folder in candidates:
        with contextlib.suppress(OSError):
            if folder.is_dir():
                return folder
    return None


def bundled_files(kind: str) -> list[Path]:
    """The bundled files of a kind (``"arenas"`` or ``"missions"``), sorted by name."""
    folder = bundled_dir(kind)
    if folder is None:
        return []
    with contextlib.suppress(OSError):
        return sorted(p for p in folder.glob(f"*{KINDS[kind]}") if p.is_file())
    return []


def name_variants(name: str) -> list[str]:
    """The spellings of a bundled file's name: ``-`` and ``_`` are interchangeable. Empty for a
    name with a path separator, a leading dot or a NUL (a path, never looked up)."""
    if not name or "/" in name or "\\" in name or name.startswith(".") or "\x00" in name:
        return []
    return list(dict.fromkeys((name, name.replace("-", "_"), name.replace("_", "-"))))


def find_bundled_mission(name: str) -> Path | None:
    """The bundled mission file called ``name`` (``imav2013`` or ``imav2013.imav``), or None
    (spellings: :func:`name_variants`)."""
    wanted = name_variants(name.removesuffix(KINDS["missions"]))
    for path in bundled_files("missions"):
        if path.stem in wanted:
            return path
    return None


def resolve_mission_path(path: Path) -> Path:
    """``path`` itself when it exists, else the bundled mission of that name, else ``path``.

    So ``imavctl validate imav2013`` works from any directory, while a file of that name in the
    working directory still wins.
    """
    with contextlib.suppress(OSError):
        if path.exists():
            return path
    if path.parent != Path(""):
        return path
    return find_bundled_mission(path.name) or path
