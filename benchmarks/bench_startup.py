"""Start-up benchmark: how long everyday commands take in a fresh process, and the first command
after an install.

- ``cli_help_s``: ``imavctl --help``; ``cli_validate_s``: ``imavctl validate
  missions/imav2013.imav``. Each a fresh interpreter (``python -c "from imavctl.cli.main import
  app; app()"``, what the ``imavctl`` entry point runs), warm OS caches and warm imavctl caches
  (one untimed run first), the minimum wall time over ``REPEATS`` runs (the least disturbed run
  on a shared machine); the process's CPU time (user + sys, from ``wait4``) next to it.
- ``first_run_s``: the first command after a fresh install is dominated by compiling the numba
  kernels: a fresh interpreter with an empty ``NUMBA_CACHE_DIR`` runs ``imavctl.jit.warm_up()``
  (every kernel the simulator and the agent use); ``first_run_cached_s`` is the same process
  once the cache is filled (every later run).

``tree`` selects the source tree measured (its directory goes first on PYTHONPATH): this
repository, or an older checkout for an A/B comparison (``python -m benchmarks --baseline DIR``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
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
            code = "from imavctl.jit import warm_up; warm_up()"
            cold = timed([py, "-c", code], _env(tree, NUMBA_CACHE_DIR=cache), tree)
            warm = timed([py, "-c", code], _env(tree, NUMBA_CACHE_DIR=cache), tree)
        out["first_run_s"], out["first_run_cpu_s"] = cold["wall_s"], cold["cpu_s"]
        out["first_run_cached_s"] = warm["wall_s"]
        out["startup_runs"]["first_run"] = {"cold": cold, "cached": warm}
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
