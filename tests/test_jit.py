"""The kernel convention of imavctl.jit: numpy semantics inside kernels, a working warm-up."""

import json
import math
import sys
import types

import numpy as np
import pytest

from imavctl import jit


@jit.njit
def _ratio(a: np.ndarray, b: float) -> np.ndarray:
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = a[i] / b
    return out


def test_kernels_follow_numpy_division_semantics():
    # error_model="numpy": x / 0 is inf or nan as in numpy, never a ZeroDivisionError mid-run
    out = _ratio(np.array([1.0, -2.0, 0.0]), 0.0)
    assert out[0] == math.inf and out[1] == -math.inf and math.isnan(out[2])
    assert _ratio(np.array([3.0]), 2.0)[0] == 1.5


def test_warm_up_runs_every_registered_function(monkeypatch):
    calls = []
    monkeypatch.setattr(jit, "_WARMUPS", [lambda: calls.append("a"), lambda: calls.append("b")])
    monkeypatch.setattr(jit, "_COMPILE_GROUPS", (("imavctl.errors",),))  # a module without kernels
    monkeypatch.setattr(jit, "_cold_kernels", lambda: 0)  # a filled cache: no worker processes
    assert jit.warm_up() == 2
    assert calls == ["a", "b"]
    steps: list[str] = []
    assert jit.warm_up(steps.append) == 2  # what a spinner shows: numba, then each module
    assert (
        steps[0] == "loading numba"
        and steps[1].startswith("loading ")
        and steps[1].endswith("(1/2)")
        and len(steps) == 3
    )


def test_every_warm_up_module_is_in_one_compile_group():
    """A new kernel module must be given to a worker of the parallel cold compile (else this
    process compiles it alone, after the workers)."""
    import importlib

    grouped = [m for group in jit._COMPILE_GROUPS for m in group]
    for name in grouped:
        importlib.import_module(name)
    assert len(grouped) == len(set(grouped))
    assert {f.__module__ for f in jit._WARMUPS} <= set(grouped)


def test_compile_jobs_follow_the_environment_and_the_cores(monkeypatch):
    monkeypatch.setenv("IMAVCTL_COMPILE_JOBS", "1")
    assert jit._compile_jobs() == 1
    monkeypatch.delenv("IMAVCTL_COMPILE_JOBS")
    assert 1 <= jit._compile_jobs() <= len(jit._COMPILE_GROUPS)


@pytest.mark.process
def test_a_cold_cache_is_compiled_in_worker_processes_then_loaded(monkeypatch):
    """The worker path end to end on modules without kernels (cheap): one process per group,
    the spinner told, then every warm-up runs here (loading what the workers cached)."""
    calls: list[str] = []
    monkeypatch.setattr(jit, "_WARMUPS", [lambda: calls.append("a")])
    # a module this process has (imported) but a worker cannot find: that worker fails
    monkeypatch.setitem(sys.modules, "imavctl.no_such", types.ModuleType("imavctl.no_such"))
    monkeypatch.setattr(jit, "_COMPILE_GROUPS", (("imavctl.errors",), ("imavctl.no_such",)))
    monkeypatch.setattr(jit, "_cold_kernels", lambda: 5)
    # the registry as if only these modules were loaded (in a full run, every kernel module is)
    monkeypatch.setattr(jit, "_LAZY", [])
    monkeypatch.setattr(jit, "_stale_reason", "")  # the cache was not dropped: no reason known
    steps: list[str] = []
    assert jit.warm_up(steps.append, jobs=2) == 1  # a failing worker (no such module) is no error
    assert calls == ["a"]
    assert steps[1] == "compiling 5 kernels in 2 processes"
    assert steps[-2] == "compiling 5 kernels in 2 processes, 2 done"
    assert steps[-1].startswith("loading ")  # the workers compiled: this process loads
    # what the spinner says when _load_numba dropped a stale cache
    monkeypatch.setattr(jit, "_stale_reason", "kernel sources changed")
    steps.clear()
    assert jit.warm_up(steps.append, jobs=2) == 1
    assert steps[1] == "compiling 5 kernels (kernel sources changed) in 2 processes"


def test_every_kernel_module_imports_and_warms_up():
    """The real registry: every listed module imports, its warm-up functions run, and each one
    leaves a compiled kernel of its module behind (a warm-up that compiles nothing fails)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    assert jit.warm_up() == len(jit._WARMUPS) > 0
    for module_name in sorted({f.__module__ for f in jit._WARMUPS}):
        module = importlib.import_module(module_name)
        compiled = [
            name
            for name, value in vars(module).items()
            if isinstance(value, CPUDispatcher) and value.signatures
        ]
        assert compiled, f"{module_name}: its warm-up compiled no kernel"


def test_stale_kernel_caches_are_dropped_when_a_source_or_numba_changes(tmp_path, monkeypatch):
    package = tmp_path / "pkg"
    (package / "__pycache__").mkdir(parents=True)
    (package / "a.py").write_text("from imavctl.jit import njit\n")
    (package / "b.py").write_text("y = 1\n")  # no kernels
    fingerprint = package / "__pycache__" / "kernel-cache.json"
    cached = [
        package / "__pycache__" / "a.f-1.py311.nbi",
        package / "__pycache__" / "a.f-1.py311.1.nbc",
    ]

    def fill() -> None:
        for path in cached:
            path.write_bytes(b"machine code")

    def drop() -> tuple[int, str]:
        monkeypatch.setattr(jit, "_stale_reason", "")
        return jit._drop_stale_kernel_cache(package, fingerprint), jit._stale_reason

    fill()
    assert drop() == (2, "no kernel cache yet")  # no fingerprint: dropped
    fill()
    assert drop() == (0, "")  # unchanged sources: kept
    assert all(path.exists() for path in cached)
    (package / "b.py").write_text("y = 2\n")  # a module without kernels
    assert drop() == (0, "")
    (package / "a.py").write_text("from imavctl.jit import njit  # edited\n")
    assert drop() == (2, "kernel sources changed")
    assert not any(path.exists() for path in cached)
    # built by another numba (an install-time cache from a build environment of its own)
    fill()
    recorded = json.loads(fingerprint.read_text())
    import numba

    assert recorded["numba"] == numba.__version__ and recorded["python"].startswith("3.")
    fingerprint.write_text(json.dumps({**recorded, "numba": "0.1.0"}))
    assert drop() == (2, f"numba 0.1.0 -> {numba.__version__}")
    assert not any(path.exists() for path in cached)
    fingerprint.write_text("not json")  # a damaged record is no record
    fill()
    assert drop() == (2, "no kernel cache yet")
