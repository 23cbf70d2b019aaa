"""Compiled kernels: one convention for every hot loop of imavctl (numba).

Why numba: the profile of ``imavctl sim`` is flat and made of numpy calls on tiny arrays (6x6 to
12x12 EKF blocks, ~40 markers a frame), where numpy's per-call overhead (~1 us) is the cost, not the
arithmetic. A kernel that does one component's whole step in one call removes that overhead.
Rules for a kernel:

- it is a plain function of arrays and floats (no objects), next to the numpy/Python code it
  replaces, in the component's own module, and a test checks it against that reference;
- it is coarse: one call per component step (a call costs ~1 us plus ~0.2 us per array argument);
- float64 C-contiguous arrays in, so each kernel compiles once (``cache=True``: the machine code is
  kept in ``__pycache__`` and loaded in ~ms by later processes);
- IEEE semantics: no fastmath, numpy's error model (x/0 gives inf/nan like numpy, never raises).
- cheap to compile (a cold first run compiles every kernel): each distinct argument type is a
  full compile, so a kernel gets one signature (contiguous arrays, flags passed to a kernel as
  ``np.bool_(...)`` values: a literal True/False compiles it once per value); and element loops,
  not array-to-slice assignments (``x[:6] = pose``), which pull numba's broadcasting and error
  message code into the process (seconds of compile CPU per process and array kind).

``NUMBA_DISABLE_JIT=1`` runs a kernel as plain Python, for debugging it in its own tests; the
whole simulator does not run that way (the odometry kernel reads its parameters as record
attributes, which numba supports and a plain numpy record does not).
numba itself is imported by the first kernel call (``LazyKernel``): importing a module with kernels
costs nothing until one runs. numba's cache checks only the source file of the kernel it loads, not the files of the kernels
it calls (a kernel in localization.py that calls one in geometry.py would keep the old geometry
code after an edit): so before numba loads anything this module drops every cached kernel of the package when a
module with kernels changed, or numba, llvmlite or numpy did (``_drop_stale_kernel_cache``: a few
ms; ``__pycache__/kernel-cache.json`` records what the cache was built from).
``warm_up()`` compiles (or loads) every registered kernel; ``imavctl run`` calls it once before it
starts the agent processes, so N processes do not all compile the same kernels at once. With an
empty cache it compiles in one worker process per core (``_COMPILE_GROUPS``). ``pip install``
fills the cache at install time (build_backend/imavctl_build.py), so the first command loads it.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

_WARMUPS: list[Callable[[], None]] = []
_PACKAGE = Path(__file__).resolve().parent
_FINGERPRINT = _PACKAGE / "__pycache__" / "kernel-cache.json"
# why the cache was dropped by this process (the spinner says it), "" when it was kept
_stale_reason = ""


def _sources_fingerprint(package: Path) -> str:
    """Of the modules with kernels (those that use this module), by content."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        text = path.read_bytes()
        if b"imavctl.jit" in text or path.name == "jit.py":
            digest.update(f"{path.relative_to(package)}\n".encode())
            digest.update(hashlib.sha256(text).digest())
    return digest.hexdigest()


def _cache_key(package: Path) -> dict[str, str]:
    """What the cached machine code depends on: the kernel sources, Python, and the numba,
    llvmlite and numpy it was compiled with (numba checks only its own version; code compiled
    against one numpy can differ from another's, e.g. in type promotion). Imports numba."""
    import llvmlite
    import numba
    import numpy

    return {
        "sources": _sources_fingerprint(package),
        "python": f"{sys.version_info.major}.{sys.version_info.minor}",
        "numba": numba.__version__,
        "llvmlite": llvmlite.__version__,
        "numpy": numpy.__version__,
    }


def _why_stale(old: dict[str, str], new: dict[str, str]) -> str:
    if not old:
        return "no kernel cache yet"
    changed = [
        f"{k} {old.get(k)} -> {new[k]}" for k in new if k != "sources" and old.get(k) != new[k]
    ]
    if old.get("sources") != new["sources"]:
        changed.insert(0, "kernel sources changed")
    return ", ".join(changed) or "kernel sources changed"


def _drop_stale_kernel_cache(
    package: Path = _PACKAGE, fingerprint_file: Path = _FINGERPRINT
) -> int:
    """Delete the package's cached kernels (*.nbi, *.nbc) if any source, or numba, llvmlite or
    numpy, changed since they were written (an install-time cache built in pip's build
    environment with other versions than the runtime's is dropped here, not used half-way);
    returns how many files were deleted. A read-only install is left alone."""
    global _stale_reason
    try:
        current = _cache_key(package)
        try:
            old = json.loads(fingerprint_file.read_text())
        except (OSError, ValueError):
            old = {}
        if old == current:
            return 0
        _stale_reason = _why_stale(old if isinstance(old, dict) else {}, current)
        removed = 0
        for pattern in ("*.nbi", "*.nbc"):
            for path in package.rglob(pattern):
                path.unlink(missing_ok=True)
                removed += 1
        fingerprint_file.parent.mkdir(exist_ok=True)
        tmp = fingerprint_file.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(current, indent=1) + "\n")
        tmp.replace(fingerprint_file)
        return removed
    except OSError:
        return 0


# numba is imported when the first kernel is called, not when a module defining kernels is
# imported: `imavctl --help`, `validate` with its analysis cached, `report`... never pay for it.
_LAZY: list[LazyKernel] = []
_numba: Any = None


def _load_numba() -> Any:
    """Import numba (once), drop stale cached kernels, turn every lazy kernel into its numba
    dispatcher and put the dispatchers where the lazy kernels were (module globals), so that
    kernels calling kernels, and every later call, see plain numba dispatchers."""
    global _numba
    if _numba is None:
        _drop_stale_kernel_cache()
        import numba

        _numba = numba
        for kernel in _LAZY:
            kernel._materialize()
        _rebind_module_globals()
    return _numba


def _rebind_module_globals() -> None:
    lazy = {id(k): k for k in _LAZY}
    for module in list(sys.modules.values()):
        namespace = getattr(module, "__dict__", None)
        if not isinstance(namespace, dict):
            continue
        for name, value in list(namespace.items()):
            if id(value) in lazy and type(value) is LazyKernel:
                namespace[name] = value._dispatcher


class LazyKernel:
    """A kernel before numba is imported: the first call (or attribute access) imports numba and
    compiles or loads every kernel defined so far (see :func:`_load_numba`)."""

    def __init__(self, function: Callable[..., Any], options: dict[str, Any]):
        self.py_func = function
        self._options = options
        self._dispatcher: Any = None
        self.__name__ = function.__name__
        self.__qualname__ = function.__qualname__
        self.__doc__ = function.__doc__
        self.__module__ = function.__module__
        self.__wrapped__ = function

    def _materialize(self) -> Any:
        if self._dispatcher is None:
            self._dispatcher = _numba.njit(**self._options)(self.py_func)
        return self._dispatcher

    def dispatcher(self) -> Any:
        """The numba dispatcher (imports numba)."""
        _load_numba()
        return self._materialize()

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.dispatcher()(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("_dispatcher", "_options", "py_func"):
            raise AttributeError(name)
        return getattr(self.dispatcher(), name)

    def __repr__(self) -> str:
        return f"<imavctl.jit.LazyKernel {self.__module__}.{self.__qualname__}>"


def njit(function=None, **options):
    """``numba.njit`` with imavctl's defaults (cache, numpy error model, no fastmath), imported
    on the first call of any kernel (before that, the kernel is a :class:`LazyKernel`)."""
    options.setdefault("cache", True)
    options.setdefault("error_model", "numpy")
    options.setdefault("fastmath", False)

    def wrap(f):
        if _numba is not None:
            return _numba.njit(**options)(f)
        kernel = LazyKernel(f, dict(options))
        _LAZY.append(kernel)
        return kernel

    if function is None:
        return wrap
    return wrap(function)


def warmup(function: Callable[[], None]) -> Callable[[], None]:
    """Register a function that calls a module's kernels once with representative arguments."""
    _WARMUPS.append(function)
    return function


def warm_up(progress: Callable[[str], None] | None = None, jobs: int | None = None) -> int:
    """Compile or load every kernel of the modules the agent and the simulator use; returns how
    many warm-up functions ran. ``progress`` is told what is being done before each step.

    ``pip install`` fills the cache (build_backend/imavctl_build.py runs this function in the
    build). With an empty or stale cache (a kernel source edited, another numba or numpy, an
    install that skipped that step) the kernels are compiled in
    ``jobs`` worker processes at once (default: ``IMAVCTL_COMPILE_JOBS``, else the usable cores,
    at most ``len(_COMPILE_GROUPS)``), each writing the on-disk cache; this process then loads
    them. The CPU time is the same (a little more: each worker imports numba), the wall time is
    about halved on two idle cores. With a filled cache nothing is compiled."""
    import importlib

    for group in _COMPILE_GROUPS:
        for name in group:
            importlib.import_module(name)
    if progress is not None:
        progress("loading numba")
    _load_numba()
    cold = _cold_kernels()
    jobs = _compile_jobs() if jobs is None else jobs
    # a cold cache (an install, or any kernel source edited: _drop_stale_kernel_cache drops all);
    # a few kernels no warm-up calls stay uncached for good and must not start workers each run
    verb = "loading" if cold == 0 else "compiling or loading"
    if jobs > 1 and 4 * cold >= len(_LAZY):
        _compile_in_workers(jobs, cold, progress)
        verb = "loading"
    for k, function in enumerate(_WARMUPS):
        if progress is not None:
            module = function.__module__.removeprefix("imavctl.")
            progress(f"{verb} {module} ({k + 1}/{len(_WARMUPS)})")
        function()
    return len(_WARMUPS)


def _cold_kernels() -> int:
    """How many kernels have nothing in numba's on-disk cache (their index is missing or stale);
    ``inline="always"`` helpers are compiled into their callers, never cached on their own."""
    cold = 0
    for kernel in _LAZY:
        if kernel._options.get("inline") == "always":
            continue
        try:
            cold += _is_cold(kernel)
        except Exception:  # numba's cache internals moved: assume warm (compile here, serially)
            return 0
    return cold


def _is_cold(kernel: LazyKernel) -> bool:
    """Nothing in numba's on-disk cache for this kernel (its index is missing or stale)."""
    return not kernel._materialize()._cache._cache_file._load_index()


def _compile_jobs() -> int:
    try:
        return max(1, int(os.environ["IMAVCTL_COMPILE_JOBS"]))
    except (KeyError, ValueError):
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, len(_COMPILE_GROUPS)))


def _compile_in_workers(jobs: int, cold: int, progress: Callable[[str], None] | None) -> None:
    """Fill the kernel cache with ``jobs`` worker processes, one group of modules each. A worker
    that fails only costs its time: this process compiles whatever is still missing."""
    import subprocess

    groups = [list(g) for g in _COMPILE_GROUPS[:jobs]]
    for extra in _COMPILE_GROUPS[jobs:]:
        groups[-1].extend(extra)
    why = f" ({_stale_reason})" if _stale_reason else ""
    if progress is not None:
        progress(f"compiling {cold} kernels{why} in {len(groups)} processes")
    workers = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                f"from imavctl.jit import _compile_group; _compile_group({g!r})",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for g in groups
    ]
    for done, worker in enumerate(workers, 1):
        worker.wait()
        if progress is not None:
            progress(f"compiling {cold} kernels{why} in {len(groups)} processes, {done} done")


def _compile_group(modules: list[str]) -> None:
    """In a worker: import ``modules`` and run the warm-ups they define (numba caches each)."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    _load_numba()
    for function in _WARMUPS:
        if function.__module__ in modules:
            function()


# The modules with kernels of the agent and the simulator (imported by warm_up so that their
# @warmup functions are registered), split for a parallel cold compile: modules whose kernels
# call each other stay together (a kernel compiles its callees in its own process); the two
# groups cost about the same to compile (measured per module with an empty cache: the planner's
# search and the localization EKF are the two largest).
_COMPILE_GROUPS: tuple[tuple[str, ...], ...] = (
    (
        "imavctl.agent.localization",
        "imavctl.agent.pose_estimator",
        "imavctl.agent.trajectory_controller",
        "imavctl.agent.obstacle_detector",
        "imavctl.analysis.metrics",
        "imavctl.sim.dynamics",
        "imavctl.sim.camera_noise",
        "imavctl.sim.camera_geometry",
    ),
    (
        "imavctl.planning.search",
        "imavctl.planning.routes",
        "imavctl.planning.costs",
        "imavctl.planning.field",
        "imavctl.planning.visibility",
        "imavctl.platform.camera",
        "imavctl.agent.path_check",
        "imavctl.geometry",
        "imavctl.arena.geometry",
        "imavctl.sim.marker_sensor",
        "imavctl.platform.ippe_square",
    ),
)


def prepare_kernels(console=None) -> float:
    """``warm_up()`` behind a spinner on a terminal; returns the seconds it took. With the cache
    that ``pip install`` builds (build_backend/imavctl_build.py) the kernels load in about a
    second; when it is missing or stale (a kernel source edited, numba or numpy changed, an
    install with ``IMAVCTL_BUILD_KERNELS=0``) the spinner says so and what it compiles, tens of
    seconds, and ``python -m imavctl.jit`` is how to rebuild it ahead of time."""
    import time

    start = time.perf_counter()
    if console is not None and console.is_terminal:
        with console.status("kernels: loading") as status:

            def show(step: str) -> None:
                head = (
                    "kernels" if not step.startswith("compiling") else "kernels (cached afterwards)"
                )
                status.update(f"{head}: {step}")

            warm_up(show)
    else:
        warm_up()
    return time.perf_counter() - start


if __name__ == "__main__":  # `python -m imavctl.jit`: build (or check) the kernel cache now
    from rich.console import Console

    seconds = prepare_kernels(Console(stderr=True))
    print(f"imavctl kernels compiled or loaded in {seconds:.1f} s")
