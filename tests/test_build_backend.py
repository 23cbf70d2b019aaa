"""The build backend (build_backend/imavctl_build.py): what it asks pip for, that its compile step
fills a kernel cache that a fresh interpreter loads without compiling, and what it adds to a
wheel. One module's kernels (``imavctl.geometry``, a few seconds) stand for all of them; the
whole compile through pip is ``tests/test_wheel_install.py`` and the start-up benchmark."""

from __future__ import annotations

import base64
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location(
    "imavctl_build", ROOT / "build_backend" / "imavctl_build.py"
)
assert _SPEC is not None and _SPEC.loader is not None
backend = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(backend)

HANG_S = 600  # a hang catcher only


def test_the_build_requires_what_the_kernels_import_with_the_projects_bounds():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    bounds = {backend._name(d): d for d in project["dependencies"]}
    fresh = backend.kernel_requirements(ROOT, installed={})
    assert sorted(fresh) == sorted(bounds[name] for name in backend.KERNEL_REQUIRES)
    # a target environment that has them already: the cache is built with those versions
    have = {"numba": "0.68.1", "numpy": "2.4.6", "pydantic": "2.14.4", "rich": "13.0"}
    pinned = backend.kernel_requirements(ROOT, installed=have)
    assert sorted(pinned) == ["numba==0.68.1", "numpy==2.4.6", "pydantic==2.14.4"]
    # one that the bounds reject is upgraded by pip: not pinned
    old = backend.kernel_requirements(ROOT, installed={**have, "numba": "0.50.0"})
    assert bounds["numba"] in old and "numba==0.50.0" not in old


def test_the_switch_turns_the_compile_and_its_requirements_off(monkeypatch):
    monkeypatch.chdir(ROOT)  # where pip runs the hooks
    # setuptools' own answer (it runs setup.py egg_info in the tree): stands for "setuptools"
    for hook in ("get_requires_for_build_editable", "get_requires_for_build_wheel"):
        monkeypatch.setattr(backend._setuptools, hook, lambda config_settings=None: ["wheel"])
    monkeypatch.delenv(backend.SWITCH, raising=False)
    assert backend.kernels_wanted()
    for hook in (backend.get_requires_for_build_editable, backend.get_requires_for_build_wheel):
        assert hook() == ["wheel", *backend.kernel_requirements(ROOT)]
    for off in ("0", "no", "false", "OFF"):
        monkeypatch.setenv(backend.SWITCH, off)
        assert not backend.kernels_wanted()
    assert backend.get_requires_for_build_editable() == ["wheel"]
    assert backend.get_requires_for_build_wheel() == ["wheel"]
    assert backend._build_kernel_cache(ROOT) is None  # nothing compiled, nothing to pack


# in a fresh interpreter: geometry's kernels, called by its warm-up, and where they came from
PROBE = """
import json, imavctl.geometry as g, imavctl.jit as jit
jit._load_numba()
for f in jit._WARMUPS:
    f()
stats = {name: (sum(d.stats.cache_hits.values()), sum(d.stats.cache_misses.values()))
         for name, d in vars(g).items() if hasattr(d, "stats") and d.signatures}
print(json.dumps({"stats": stats, "stale": jit._stale_reason}))
"""


@pytest.mark.process
def test_the_compile_step_fills_a_cache_that_a_fresh_interpreter_loads(tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(
        ROOT / "imavctl", tree / "imavctl", ignore=shutil.ignore_patterns("__pycache__")
    )
    built = backend.compile_kernels(tree, ["imavctl.geometry"])
    import numba
    import numpy

    assert (built["numba"], built["numpy"]) == (numba.__version__, numpy.__version__)
    files = backend.cache_files(tree)
    assert "imavctl/__pycache__/kernel-cache.json" in files
    assert any(a.startswith("imavctl/__pycache__/geometry.") and a.endswith(".nbc") for a in files)
    recorded = json.loads(files["imavctl/__pycache__/kernel-cache.json"].read_text())
    assert recorded == {k: v for k, v in built.items() if k != "seconds"}

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["PYTHONPATH"] = str(tree)
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=HANG_S, check=True,
    )  # fmt: skip
    probe = json.loads(out.stdout)
    assert probe["stale"] == ""  # the record matched: nothing dropped
    assert probe["stats"], "geometry's warm-up compiled no kernel"
    for name, (hits, misses) in probe["stats"].items():
        assert hits >= 1 and misses == 0, (name, hits, misses)  # loaded, not compiled

    # a kernel source edited after the build: the cache is dropped, the kernels compile
    path = tree / "imavctl" / "geometry.py"
    path.write_text(path.read_text() + "# edited\n")
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=HANG_S, check=True,
    )  # fmt: skip
    probe = json.loads(out.stdout)
    assert probe["stale"] == "kernel sources changed"
    assert all(misses >= 1 for _, misses in probe["stats"].values()), probe


def test_cache_files_go_into_the_wheel_and_its_record(tmp_path):
    wheel = tmp_path / "demo-1.0-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as z:
        z.writestr("demo/__init__.py", "x = 1\n")
        z.writestr("demo-1.0.dist-info/RECORD", "demo/__init__.py,sha256=abc,6\n")
    added = {"demo/__pycache__/k.py311.nbi": b"index", "demo/__pycache__/k.py311.1.nbc": b"code"}
    backend.add_to_wheel(wheel, added)
    with zipfile.ZipFile(wheel) as z:
        assert z.read("demo/__init__.py") == b"x = 1\n"
        record = z.read("demo-1.0.dist-info/RECORD").decode().splitlines()
        for name, data in added.items():
            assert z.read(name) == data
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
            assert f"{name},sha256={digest.decode()},{len(data)}" in record
    assert record[0] == "demo/__init__.py,sha256=abc,6"
    assert record[-1] == "demo-1.0.dist-info/RECORD,,"


def test_the_hooks_compile_then_build_and_pack_the_cache(tmp_path, monkeypatch):
    """The wiring of build_wheel and build_editable (setuptools' build and the compile stubbed:
    tests/test_wheel_install.py installs a wheel with the packed cache and loads it)."""
    tree = tmp_path / "tree"
    cache = tree / "imavctl" / "__pycache__"
    cache.mkdir(parents=True)
    monkeypatch.chdir(tree)
    monkeypatch.delenv(backend.SWITCH, raising=False)
    calls: list[str] = []

    def compiled(root: Path, modules: list[str] | None = None) -> dict[str, str]:
        calls.append("compile")
        (cache / "geometry.f-1.py311.nbi").write_bytes(b"index")
        (cache / "kernel-cache.json").write_text("{}")
        return {"numba": "1", "llvmlite": "1", "numpy": "1", "seconds": "0"}

    def built(wheel_directory, config_settings=None, metadata_directory=None) -> str:
        calls.append("setuptools")
        with zipfile.ZipFile(Path(wheel_directory) / "imavctl-1-py3-none-any.whl", "w") as z:
            z.writestr("imavctl-1.dist-info/RECORD", "")
        return "imavctl-1-py3-none-any.whl"

    monkeypatch.setattr(backend, "compile_kernels", compiled)
    monkeypatch.setattr(backend._setuptools, "build_wheel", built)
    monkeypatch.setattr(backend._setuptools, "build_editable", built)
    assert backend.build_editable(str(tmp_path)) == "imavctl-1-py3-none-any.whl"
    with zipfile.ZipFile(tmp_path / "imavctl-1-py3-none-any.whl") as z:
        assert not any("__pycache__" in n for n in z.namelist())  # editable: the cache stays put
    assert backend.build_wheel(str(tmp_path)) == "imavctl-1-py3-none-any.whl"
    with zipfile.ZipFile(tmp_path / "imavctl-1-py3-none-any.whl") as z:
        assert z.read("imavctl/__pycache__/geometry.f-1.py311.nbi") == b"index"
        assert "imavctl/__pycache__/kernel-cache.json" in z.namelist()
    assert calls == ["compile", "setuptools", "compile", "setuptools"]

    def broken(root: Path, modules: list[str] | None = None) -> dict[str, str]:
        raise RuntimeError("numba: no such CPU")

    monkeypatch.setattr(backend, "compile_kernels", broken)  # the install goes on without it
    assert backend.build_wheel(str(tmp_path)) == "imavctl-1-py3-none-any.whl"
    with zipfile.ZipFile(tmp_path / "imavctl-1-py3-none-any.whl") as z:
        assert z.namelist() == ["imavctl-1.dist-info/RECORD"]
