"""Start-up benchmark: how long everyday commands take in a fresh process, and the first command
after an install.

- ``cli_help_s``: ``imavctl --help``; ``cli_validate_s``: ``imavctl validate
  missions/imav2013.imav``. Each a fresh interpreter (``python -c "from imavctl.cli.main import
  app; app()"``, what the ``imavctl`` entry point runs), warm OS caches and warm imavctl caches
  (one untimed run first), the minimum wall time over ``REPEATS`` runs (the least disturbed run
  on a shared machine); the process's CPU time (user + sys, from ``wait4``) next to it.
- ``first_run_s``: the first command after a fresh install, as a user gets it: a clean copy of
  the tree (its git-listed files, no caches), a fresh venv (``python -m venv``), ``pip install -e
  COPY`` (the build backend compiles the kernels: build_backend/imavctl_build.py), then the time
  from the first command's start to its useful work (``warm_up()``: every kernel of the agent
  and the simulator, what ``sim`` and ``run`` load before they start) in a fresh interpreter of
  that venv; ``first_run_cached_s`` the same command once more.
- ``install_s``: that ``pip install -e`` (wall, its CPU next to it), and ``install_kernels_s``
  what it adds: the same install with ``IMAVCTL_BUILD_KERNELS=0`` is measured too (not with
  ``--quick``), and the backend's own compile time is read from pip's log. The installs use
  pip as configured on the machine (its index, network, its cache if it has one): the number of
  downloaded packages is reported next to them (``install_downloads``).
- ``first_run_cold_s``: every kernel compiled (a kernel source edited since the install, another
  numba or numpy, an install with ``IMAVCTL_BUILD_KERNELS=0``): a fresh interpreter of this
  environment with an empty ``NUMBA_CACHE_DIR`` runs ``warm_up()``.

``tree`` selects the source tree measured (its directory goes first on PYTHONPATH): this
repository, or an older checkout for an A/B comparison (``python -m benchmarks --baseline DIR``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 7
ENTRY = "import sys; sys.argv[0] = 'imavctl'; from imavctl.cli.main import app; app()"


def _env(tree: Path, **extra: str) -> dict[str, str]:
    """The child's environment: ``tree`` first on the path, and bytecode written (without
    ``PYTHONDONTWRITEBYTECODE``: pip compiles an installed package's bytecode, so a user's warm
    run never recompiles the sources; the untimed first run writes it here)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPATH": str(tree), **extra}


def timed(argv: list[str], env: dict[str, str], cwd: Path, timeout_s: float = 1800) -> dict:
    """Wall and CPU seconds of one child process (CPU: its rusage from ``wait4``)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = t0 + timeout_s
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() > deadline:
            proc.kill()
            pid, status, usage = os.wait4(proc.pid, 0)
            break
        time.sleep(0.002)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    return {
        "wall_s": round(wall, 4),
        "cpu_s": round(usage.ru_utime + usage.ru_stime, 4),
        "rc": proc.returncode,
        "stderr": err[-500:],
    }


def best_of(argv: list[str], env: dict[str, str], cwd: Path, repeats: int) -> dict:
    timed(argv, env, cwd)  # warm: OS caches, parser/roadmap/analysis caches, kernels
    runs = [timed(argv, env, cwd) for _ in range(repeats)]
    return {
        "wall_s": min(r["wall_s"] for r in runs),
        "cpu_s": min(r["cpu_s"] for r in runs),
        "rc": max(r["rc"] for r in runs),
        "runs": [r["wall_s"] for r in runs],
    }


def run(quick: bool = False, tree: Path = ROOT, first_run: bool = True) -> dict:
    repeats = min(3, REPEATS) if quick else REPEATS
    env = _env(tree)
    py = sys.executable
    out: dict = {}
    help_ = best_of([py, "-c", ENTRY, "--help"], env, tree, repeats)
    validate = best_of(
        [py, "-c", ENTRY, "validate", str(tree / "missions" / "imav2013.imav")], env, tree, repeats
    )
    out["cli_help_s"], out["cli_help_cpu_s"] = help_["wall_s"], help_["cpu_s"]
    out["cli_validate_s"], out["cli_validate_cpu_s"] = validate["wall_s"], validate["cpu_s"]
    out["startup_runs"] = {"help": help_, "validate": validate}
    if first_run:
        with tempfile.TemporaryDirectory(prefix="imavctl-numba-") as cache:
            cold = timed([py, "-c", WARM_UP], _env(tree, NUMBA_CACHE_DIR=cache), tree)
        out["first_run_cold_s"], out["first_run_cold_cpu_s"] = cold["wall_s"], cold["cpu_s"]
        out["startup_runs"]["first_run_cold"] = cold
        out.update(after_install(tree, quick, out["startup_runs"]))
    return out


WARM_UP = "from imavctl.jit import warm_up; warm_up()"
# the backend's line in pip's log (pip -v): how long its compile took
COMPILED = re.compile(r"imavctl build: kernels compiled in ([0-9.]+) s")


def clean_copy(tree: Path, target: Path) -> Path:
    """The tree's files as a fresh clone of its working tree would have them (git's tracked and
    untracked-but-not-ignored files: no __pycache__, no kernel cache, no venv, no runs)."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=tree, capture_output=True, check=True, timeout=60,
    ).stdout.decode().split("\0")  # fmt: skip
    for name in filter(None, listed):
        source = tree / name
        if source.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)
    return target


def _install_env(**extra: str) -> dict[str, str]:
    """A user's shell: none of this process's paths, caches or kernel switch."""
    drop = {"PYTHONPATH", "VIRTUAL_ENV", "NUMBA_CACHE_DIR", "IMAVCTL_BUILD_KERNELS"}
    return {**{k: v for k, v in os.environ.items() if k not in drop}, **extra}


def install(tree: Path, work: Path, **extra: str) -> dict:
    """A fresh venv in ``work`` and ``pip install -e`` of a clean copy of ``tree`` into it."""
    copy = clean_copy(tree, work / "tree")
    env = _install_env(**extra)
    start = time.perf_counter()
    venv.EnvBuilder(with_pip=True).create(work / "venv")
    venv_s = time.perf_counter() - start
    bin_dir = work / "venv" / "bin"
    log = work / "pip.log"
    with log.open("w") as sink:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [str(bin_dir / "pip"), "install", "-v", "-e", str(copy)],
            cwd=work, env=env, stdout=sink, stderr=subprocess.STDOUT,
        )  # fmt: skip
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
    text = log.read_text(errors="replace")
    compiled = COMPILED.search(text)
    return {
        "venv_s": round(venv_s, 2),
        "wall_s": round(wall, 2),
        "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),  # pip and its children (the build)
        "rc": os.waitstatus_to_exitcode(status),
        "downloads": len(re.findall(r"^\s*Downloading ", text, re.MULTILINE)),
        "cached": len(re.findall(r"^\s*Using cached ", text, re.MULTILINE)),
        "kernels_compile_s": float(compiled.group(1)) if compiled else None,
        "python": str(bin_dir / "python"),
        "tree": str(copy),
        "tail": text[-500:],
    }


def after_install(tree: Path, quick: bool, runs: dict) -> dict:
    """The rows of a fresh ``pip install -e`` (see the module docstring)."""
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="imavctl-install-") as tmp:
        work = Path(tmp)
        if not quick:  # what the install costs without the compile
            (work / "off").mkdir()
            off = install(tree, work / "off", IMAVCTL_BUILD_KERNELS="0")
            runs["install_no_kernels"] = off
            shutil.rmtree(work / "off", ignore_errors=True)
        (work / "on").mkdir()
        on = install(tree, work / "on")
        runs["install"] = on
        if on["rc"] != 0:
            raise RuntimeError(f"pip install -e failed: {on['tail']}")
        env, empty = _install_env(), work / "on" / "cwd"
        empty.mkdir()
        first = timed([on["python"], "-c", WARM_UP], env, empty)
        again = timed([on["python"], "-c", WARM_UP], env, empty)
        runs["first_run"], runs["first_run_cached"] = first, again
    out["first_run_s"], out["first_run_cpu_s"] = first["wall_s"], first["cpu_s"]
    out["first_run_cached_s"] = again["wall_s"]
    out["install_s"], out["install_cpu_s"] = on["wall_s"], on["cpu_s"]
    out["install_downloads"] = on["downloads"]
    out["install_kernels_compile_s"] = on["kernels_compile_s"]
    if not quick:
        out["install_no_kernels_s"] = runs["install_no_kernels"]["wall_s"]
        out["install_kernels_s"] = round(on["wall_s"] - runs["install_no_kernels"]["wall_s"], 2)
        out["install_kernels_cpu_s"] = round(on["cpu_s"] - runs["install_no_kernels"]["cpu_s"], 2)
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
