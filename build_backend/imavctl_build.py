"""imavctl's build backend (PEP 517): setuptools', plus the numba kernel cache built at install.

pip runs nothing of a package after installing it, but it runs the package's build backend, so
that is where the kernels are compiled, once, instead of by the first command:

- ``build_editable`` (``pip install -e .``): every kernel is compiled into the checkout's
  ``imavctl/**/__pycache__``, which is what the editable install imports.
- ``build_wheel`` (``pip install .``, ``pip wheel .``): the same, and the cache files go into the
  wheel next to their modules. numba keys a cached kernel on its source file's content (SHA-256)
  and the machine (target triple, CPU name and features), not on the path, so the installed copy
  of the same sources loads them, on the machine that built the wheel.

The compile runs ``imavctl.jit.warm_up()`` in a child of pip's build environment, so the build
requires what the kernel modules import (numba, numpy, pydantic), with the bounds of
``[project] dependencies``: pinned to the versions the target environment has already, when it
has them, else resolved by pip as the runtime's will be (the newest that fits, from the same
index, seconds later). A cache built with another numba, llvmlite or numpy than the runtime's is
dropped by ``imavctl.jit`` (it records what it was built from) and the first command compiles,
saying why. A failed compile does not fail the install: it says why and the first command
compiles.

``IMAVCTL_BUILD_KERNELS=0`` skips the compile (and its build requirements): for a wheel meant for
other machines (the cache is machine-specific) or a build that must be quick.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import subprocess
import sys
import sysconfig
import time
import tomllib
import zipfile
from pathlib import Path
from typing import Any

from setuptools import build_meta as _setuptools
from setuptools.build_meta import (
    build_sdist,
    get_requires_for_build_sdist,
    prepare_metadata_for_build_editable,
    prepare_metadata_for_build_wheel,
)

__all__ = [
    "build_editable",
    "build_sdist",
    "build_wheel",
    "get_requires_for_build_editable",
    "get_requires_for_build_sdist",
    "get_requires_for_build_wheel",
    "prepare_metadata_for_build_editable",
    "prepare_metadata_for_build_wheel",
]

SWITCH = "IMAVCTL_BUILD_KERNELS"
# what importing the kernel modules and compiling them needs (llvmlite comes with numba)
KERNEL_REQUIRES = ("numba", "numpy", "pydantic")
# what the cache depends on, beyond the sources (imavctl.jit._cache_key)
CACHE_VERSIONS = ("numba", "llvmlite", "numpy")
HANG_S = 1800  # a hang catcher: a cold compile on a loaded 2-core machine takes a minute or two
CACHE_PATTERNS = ("*.nbi", "*.nbc", "kernel-cache.json")

_COMPILE = """
import json, sys
import imavctl.jit as jit
modules = json.loads(sys.argv[1])
if modules is None:
    jit.warm_up()
else:
    jit._compile_group(modules)
print(json.dumps(jit._cache_key(jit._PACKAGE)))
"""


def kernels_wanted() -> bool:
    """Whether this build compiles the kernels (``IMAVCTL_BUILD_KERNELS``, default yes)."""
    return os.environ.get(SWITCH, "1").strip().lower() not in ("0", "no", "false", "off")


def _name(requirement: str) -> str:
    return re.split(r"[\s<>=!~;\[(]", requirement.strip(), maxsplit=1)[0].lower()


def target_versions() -> dict[str, str]:
    """The distributions already in the environment being installed into (pip's isolated build
    hides its site-packages from ``sys.path``, not from ``sysconfig``), by lower-case name."""
    from importlib import metadata

    paths = sorted({sysconfig.get_path("purelib"), sysconfig.get_path("platlib")})
    found: dict[str, str] = {}
    for dist in metadata.distributions(path=paths):
        name = dist.metadata["Name"]
        if name:
            found.setdefault(name.lower(), dist.version)
    return found


def _satisfies(requirement: str, version: str) -> bool:
    try:
        from packaging.requirements import Requirement
    except ImportError:  # no packaging to check with: do not pin
        return False
    return Requirement(requirement).specifier.contains(version, prereleases=True)


def kernel_requirements(root: Path, installed: dict[str, str] | None = None) -> list[str]:
    """The build requirements of the compile: ``KERNEL_REQUIRES`` as ``[project] dependencies``
    bound them, each pinned to the version the target environment has if that fits the bound
    (pip keeps it there, so the cache is built with what the runtime will import)."""
    installed = target_versions() if installed is None else installed
    project = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    out = []
    for requirement in project["dependencies"]:
        name = _name(requirement)
        if name not in KERNEL_REQUIRES:
            continue
        have = installed.get(name)
        out.append(f"{name}=={have}" if have and _satisfies(requirement, have) else requirement)
    return out


def compile_kernels(root: Path, modules: list[str] | None = None) -> dict[str, Any]:
    """Compile the kernels of the source tree ``root`` into its ``__pycache__`` directories, in a
    child of this environment (pip's build environment during a build): every kernel
    ``warm_up`` knows, or only those of ``modules``. Returns what the cache was built from
    (``imavctl.jit._cache_key``) and the seconds it took; raises ``RuntimeError`` on failure."""
    # in the tree, where the installed package finds it (a NUMBA_CACHE_DIR would take it away)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH")) if p)
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _COMPILE, json.dumps(modules)],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=HANG_S,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip()[-2000:] or f"exit status {proc.returncode}")
    built = json.loads(proc.stdout.strip().splitlines()[-1])
    return {**built, "seconds": round(time.perf_counter() - start, 1)}


def cache_files(root: Path) -> dict[str, Path]:
    """The kernel cache of the tree ``root``, by its path in a wheel."""
    package = root / "imavctl"
    files = {}
    for pattern in CACHE_PATTERNS:
        for path in package.rglob(pattern):
            if path.parent.name == "__pycache__":
                files[path.relative_to(root).as_posix()] = path
    return dict(sorted(files.items()))


def _say(text: str) -> None:
    print(f"imavctl build: {text}", file=sys.stderr, flush=True)


def _build_kernel_cache(root: Path) -> dict[str, Any] | None:
    if not kernels_wanted():
        _say(f"{SWITCH}=0: kernels not compiled (the first command compiles them)")
        return None
    _say(f"compiling the numba kernels (set {SWITCH}=0 to skip)")
    try:
        built = compile_kernels(root)
    except (OSError, RuntimeError, ValueError, subprocess.SubprocessError) as exc:
        _say(f"the kernels did not compile, the first command will compile them: {exc}")
        return None
    versions = ", ".join(f"{k} {built[k]}" for k in CACHE_VERSIONS)
    _say(f"kernels compiled in {built['seconds']} s ({versions})")
    have = target_versions()
    differ = [f"{k} {have[k]}" for k in CACHE_VERSIONS if k in have and have[k] != built[k]]
    if differ:
        _say(
            f"this environment has {', '.join(differ)}: unless the install changes that, the"
            " first command drops this cache and compiles the kernels again"
        )
    return built


def get_requires_for_build_wheel(config_settings: Any = None) -> list[str]:
    base = _setuptools.get_requires_for_build_wheel(config_settings)
    return [*base, *(kernel_requirements(Path.cwd()) if kernels_wanted() else [])]


def get_requires_for_build_editable(config_settings: Any = None) -> list[str]:
    base = _setuptools.get_requires_for_build_editable(config_settings)
    return [*base, *(kernel_requirements(Path.cwd()) if kernels_wanted() else [])]


def build_editable(
    wheel_directory: str, config_settings: Any = None, metadata_directory: str | None = None
) -> str:
    _build_kernel_cache(Path.cwd())
    return _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)


def build_wheel(
    wheel_directory: str, config_settings: Any = None, metadata_directory: str | None = None
) -> str:
    root = Path.cwd()
    built = _build_kernel_cache(root)
    name = _setuptools.build_wheel(wheel_directory, config_settings, metadata_directory)
    if built is not None:
        files = cache_files(root)
        add_to_wheel(Path(wheel_directory) / name, {a: p.read_bytes() for a, p in files.items()})
        _say(f"{len(files)} kernel cache files added to {name}")
    return name


def add_to_wheel(wheel: Path, files: dict[str, bytes]) -> None:
    """Add ``files`` (path in the wheel: content) to a built wheel and to its RECORD."""
    tmp = wheel.with_name(wheel.name + ".tmp")
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        record = next(n for n in src.namelist() if n.endswith(".dist-info/RECORD"))
        for info in src.infolist():
            if info.filename != record and info.filename not in files:
                dst.writestr(info, src.read(info))
        lines = [
            line
            for line in src.read(record).decode().splitlines()
            if line and line.split(",", 1)[0] not in (record, *files)
        ]
        for arcname, data in files.items():
            dst.writestr(arcname, data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
            lines.append(f"{arcname},sha256={digest.decode()},{len(data)}")
        dst.writestr(record, "\n".join([*lines, f"{record},,"]) + "\n")
    tmp.replace(wheel)
