"""A built wheel works anywhere: build it, install it in a fresh venv, and from an empty
directory validate and fly the bundled mission by name.

The fresh venv (without a pip of its own: this environment's pip installs into it with
``--python``) gets the wheel alone (``--no-deps``); its dependencies come from the test's own
environment through a ``.pth`` path entry (a plain directory on ``sys.path``, so the checkout's
editable install there is not activated, and the venv's own site-packages, holding the wheel,
comes first). That keeps the test to what the wheel itself must get right (package data, entry
point, kernels compiling from the installed location) without installing every dependency
again from the package index. One test: the install is the expensive part.

Kernels: ``pip wheel`` would compile every kernel into the wheel (build_backend/imavctl_build.py)
in a build environment of its own (numba, llvmlite and numpy installed again: 15-20 s); here it
is built without (``IMAVCTL_BUILD_KERNELS=0``: that such a wheel carries no cache is checked), and
the backend's own steps then compile (load, when the checkout's cache is filled) the checkout's
kernels and add their cache to the wheel, as ``build_wheel`` does. numba's cache is keyed by the
source's content (not its path or time) and the machine, so the cache the wheel carries is valid
for the installed copy of the same sources. It carries all of it but one module's
(``geometry``), which the sim then compiles cold in the installed location: that proves the
kernels compile and are cached there, and that packed kernels load there, without compiling all
of them a second time (about 70 s of CPU).

Slow and a subprocess test; the default test command runs it.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "imavctl_build", Path(__file__).resolve().parents[1] / "build_backend" / "imavctl_build.py"
)
assert _SPEC is not None and _SPEC.loader is not None
backend = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(backend)

pytestmark = [pytest.mark.slow, pytest.mark.process]

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 1800  # a hang catcher only: a cold install and numba compile take minutes
COLD_MODULE = "geometry"  # its kernels compile in the installed package (imavctl/geometry.py)


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        args, cwd=cwd, env=env, capture_output=True, text=True, timeout=HANG_S, check=False
    )


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """(the venv's bin directory, an environment without PYTHONPATH) after installing the wheel."""
    work = tmp_path_factory.mktemp("wheel")
    # without NUMBA_CACHE_DIR: the kernels are cached in the packages' own __pycache__
    unset = {"PYTHONPATH", "VIRTUAL_ENV", "NUMBA_CACHE_DIR"}
    env = {k: v for k, v in os.environ.items() if k not in unset}
    build = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(work / "dist"), str(ROOT)],
        work,
        {**env, backend.SWITCH: "0"},
    )
    assert build.returncode == 0, build.stdout + build.stderr
    wheels = sorted((work / "dist").glob("imavctl-*.whl"))
    assert len(wheels) == 1, wheels
    with zipfile.ZipFile(wheels[0]) as wheel:
        assert not [n for n in wheel.namelist() if "__pycache__" in n]  # switched off: no cache
    _pack_the_checkouts_kernel_cache(wheels[0], env)
    # no pip of its own (bootstrapping one is much of the set-up): this pip installs into it
    venv.EnvBuilder(with_pip=False, system_site_packages=False).create(work / "venv")
    bin_dir = work / "venv" / ("Scripts" if os.name == "nt" else "bin")
    site_dir = _run(
        [str(bin_dir / "python"), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        work,
        env,
    ).stdout.strip()
    # the dependencies, from this environment (see the module docstring)
    (Path(site_dir) / "test-dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    pip = [sys.executable, "-m", "pip", "--python", str(bin_dir / "python")]
    install = _run([*pip, "install", "--no-deps", str(wheels[0])], work, env)
    assert install.returncode == 0, install.stdout + install.stderr
    return bin_dir, env


def _pack_the_checkouts_kernel_cache(wheel: Path, env: dict[str, str]) -> None:
    """What ``build_wheel`` does after setuptools' build, in this environment: fill (or load) the
    checkout's kernel cache, then add it to the wheel, but for COLD_MODULE's kernels (with the
    record of what it was built from: without it the installed package would drop every cached
    kernel as stale)."""
    built = backend.compile_kernels(ROOT)
    assert built["sources"], built
    files = {
        arcname: path.read_bytes()
        for arcname, path in backend.cache_files(ROOT).items()
        if not arcname.startswith(f"imavctl/__pycache__/{COLD_MODULE}.")
    }
    assert "imavctl/__pycache__/kernel-cache.json" in files
    assert len(files) > 50, sorted(files)
    backend.add_to_wheel(wheel, files)


def test_the_installed_wheel_works_from_an_empty_directory(installed, tmp_path):
    bin_dir, env = installed
    _the_wheel_ships_the_bundled_files_and_not_the_checkout(bin_dir, env, tmp_path)
    _the_packed_kernels_load_and_only_the_cold_module_compiles(bin_dir, env, tmp_path)
    _validate_and_sim_the_bundled_mission_by_name(bin_dir, env, tmp_path)
    _the_cold_kernels_were_compiled_and_cached_in_the_installed_package(bin_dir, env, tmp_path)


def _the_wheel_ships_the_bundled_files_and_not_the_checkout(bin_dir, env, tmp_path):
    out = _run([str(bin_dir / "imavctl"), "arenas", "--json"], tmp_path, env)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    site = _run(
        [
            str(bin_dir / "python"),
            "-c",
            "import imavctl, pathlib; print(pathlib.Path(imavctl.__file__).parent)",
        ],
        tmp_path,
        env,
    ).stdout.strip()
    arenas = {a["name"]: a["file"] for a in doc["arenas"]}
    missions = {m["name"]: m for m in doc["missions"]}
    assert {p.stem for p in (ROOT / "arenas").glob("*.toml")} <= set(arenas)
    assert missions["imav2013"]["arena"] == "imav2013"
    for file in [*arenas.values(), missions["imav2013"]["file"]]:
        assert file.startswith(site), (file, site)  # the package's copy, not the repository's


def _validate_and_sim_the_bundled_mission_by_name(bin_dir, env, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    valid = _run([str(bin_dir / "imavctl"), "validate", "imav2013", "--json"], empty, env)
    assert valid.returncode == 0, valid.stdout + valid.stderr
    doc = json.loads(valid.stdout)
    assert doc["valid"] is True
    assert doc["summary"]["arena"] == "imav2013"

    run_dir = tmp_path / "run"
    sim = _run(
        [
            str(bin_dir / "imavctl"),
            "sim",
            "imav2013",
            "--drones",
            "1",
            "--seed",
            "1",
            "--duration",
            "5",
            "--json",
            "--out",
            str(run_dir),
        ],
        empty,
        env,
    )
    # --duration cuts the mission short: the verdict is exit 1, not a crash (2 or a traceback)
    assert sim.returncode in (0, 1), sim.stdout + sim.stderr
    assert "Traceback" not in sim.stderr
    report = json.loads(sim.stdout)
    assert report["mission"] == "imav2013-indoor"
    assert (run_dir / "run.mcap").is_file()


# the modules with a kernel that has nothing in the on-disk cache (after numba's stale check)
COLD_PROBE = """
import importlib, json, imavctl, imavctl.jit as jit
for group in jit._COMPILE_GROUPS:
    for name in group:
        importlib.import_module(name)
jit._load_numba()
kernels = [k for k in jit._LAZY if k._options.get("inline") != "always"]
print(json.dumps({"package": imavctl.__path__[0], "cold": sorted({k.__module__ for k in kernels if jit._is_cold(k)})}))
"""


def _probe(python: str, cwd: Path, env: dict[str, str]) -> dict:
    out = _run([python, "-c", COLD_PROBE], cwd, env)
    assert out.returncode == 0, out.stdout + out.stderr
    return json.loads(out.stdout)


def _the_packed_kernels_load_and_only_the_cold_module_compiles(bin_dir, env, tmp_path):
    checkout_env = {**env, "PYTHONPATH": str(ROOT)}
    checkout = _probe(sys.executable, ROOT, checkout_env)
    installed = _probe(str(bin_dir / "python"), tmp_path, env)
    assert installed["package"] != checkout["package"]
    assert set(installed["cold"]) == {*checkout["cold"], f"imavctl.{COLD_MODULE}"}, installed


def _the_cold_kernels_were_compiled_and_cached_in_the_installed_package(bin_dir, env, tmp_path):
    after = _probe(str(bin_dir / "python"), tmp_path, env)
    assert f"imavctl.{COLD_MODULE}" not in after["cold"], after
    cache = Path(after["package"]) / "__pycache__"  # in the package, not a user-wide cache
    assert list(cache.glob(f"{COLD_MODULE}.*.nbi")), sorted(p.name for p in cache.iterdir())
    assert list(cache.glob(f"{COLD_MODULE}.*.nbc"))
