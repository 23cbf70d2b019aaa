"""The kernel convention of imavctl.jit: numpy semantics inside kernels, a working warm-up."""

import math

import numpy as np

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
    monkeypatch.setattr(jit, "_KERNEL_MODULES", ["imavctl.errors"])  # a module without kernels
    assert jit.warm_up() == 2
    assert calls == ["a", "b"]
    steps: list[str] = []
    assert jit.warm_up(steps.append) == 2  # what a spinner shows: numba, then each module
    assert steps[0] == "loading numba" and steps[1].endswith("(1/2)") and len(steps) == 3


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


def test_stale_kernel_caches_are_dropped_when_a_source_changes(tmp_path):
    package = tmp_path / "pkg"
    (package / "__pycache__").mkdir(parents=True)
    (package / "a.py").write_text("from imavctl.jit import njit\n")
    (package / "b.py").write_text("y = 1\n")  # no kernels
    fingerprint = package / "__pycache__" / "numba-sources.sha256"
    cached = [
        package / "__pycache__" / "a.f-1.py311.nbi",
        package / "__pycache__" / "a.f-1.py311.1.nbc",
    ]
    for path in cached:
        path.write_bytes(b"old machine code")
    assert jit._drop_stale_kernel_cache(package, fingerprint) == 2  # no fingerprint yet: dropped
    for path in cached:
        path.write_bytes(b"machine code")
    assert jit._drop_stale_kernel_cache(package, fingerprint) == 0  # unchanged sources: kept
    assert all(path.exists() for path in cached)
    (package / "b.py").write_text("y = 2\n")  # a module without kernels
    assert jit._drop_stale_kernel_cache(package, fingerprint) == 0
    (package / "a.py").write_text("from imavctl.jit import njit  # edited\n")
    assert jit._drop_stale_kernel_cache(package, fingerprint) == 2
    assert not any(path.exists() for path in cached)
