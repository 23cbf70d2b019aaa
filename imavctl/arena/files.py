"""Where arena files are found: the one home of arena-file discovery.

A mission names its arena (``mission "m" in arena "lab-small"``); the file is
``arenas/<name>.toml`` searched in the mission's directory and each of its parents, then the
current directory, then the arenas shipped inside the package (``imavctl/arenas``, if the
installation has one). ``<name>.toml`` next to the mission also counts, and ``-`` and ``_`` are
interchangeable in the file name (arena ``lab-small`` is ``examples/lab_small.toml``).
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from imavctl.bundled import bundled_dir, name_variants


def _search_dirs(mission_path: Path | None) -> list[Path]:
    """Directories whose ``arenas/`` subdirectory is searched, in order."""
    dirs: list[Path] = []
    if mission_path is not None:
        here = mission_path.resolve().parent
        dirs += [here, *here.parents]
    with contextlib.suppress(OSError):  # the working directory was removed
        dirs.append(Path.cwd())
    return list(dict.fromkeys(dirs))


def _arena_folders(mission_path: Path | None) -> list[Path]:
    folders = [d / "arenas" for d in _search_dirs(mission_path)]
    packaged = bundled_dir("arenas")  # the wheel's or the checkout's (imavctl/bundled.py)
    if packaged is not None:
        folders.append(packaged)
    return list(dict.fromkeys(folders))


def find_arena_file(name: str, mission_path: Path | None) -> Path | None:
    """The arena file for an arena name, or None when none is found.

    Parameters
    ----------
    name
        The arena's name as written in the mission header. Names with a path separator, a
        leading dot or a NUL are never looked up.
    mission_path
        The mission file (its directory and parents are searched first), or None for text.

    Returns
    -------
    Path | None
        The first existing regular file in the search order of this module's docstring.
    """
    mission_dir = mission_path.resolve().parent if mission_path is not None else None
    for folder in _arena_folders(mission_path):
        for variant in name_variants(name):
            candidates = [folder / f"{variant}.toml"]
            if folder.parent == mission_dir:
                candidates.append(folder.parent / f"{variant}.toml")
            for candidate in candidates:
                with contextlib.suppress(OSError):
                    if candidate.is_file():
                        return candidate
    return None


def known_arena_names(mission_path: Path | None) -> list[str]:
    """Names of the arena files a mission at ``mission_path`` could use (for did-you-mean)."""
    names: list[str] = []
    for folder in _arena_folders(mission_path):
        with contextlib.suppress(OSError):
            if folder.is_dir():
                names += [p.stem for p in sorted(folder.glob("*.toml"))]
    return list(dict.fromkeys(names))
