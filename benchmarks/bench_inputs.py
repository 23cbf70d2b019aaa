"""Big-input benchmark: ``imavctl validate`` of a machine-made mission of about 5 MB.

A mission of alternating ``goto`` lines (two points of the small lab arena,
``examples/lab_small.toml``) is written to a temporary directory and validated in a fresh
process, with warm imavctl caches (a small mission in the same arena validates first, untimed:
the arena's roadmap and the imports are the same for any mission; missions this large skip the
on-disk AST cache), copied afresh for each run (validate would replay the big mission's output).
The mission is far too long for one battery, so validate ends with its battery error (exit 1):
the whole pipeline (read, parse, compile, leg checks, battery estimate) has run. Reported: the
wall and CPU seconds of the best of ``REPEATS`` runs (1 with ``--quick``), the exit code and
validate's closing line.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from benchmarks.bench_startup import ENTRY, ROOT, timed

REPEATS = 3
MISSION_BYTES = 5_000_000
HEAD = 'mission "big" in arena "lab-small"\naltitude 1.2 m\ntake-off\n'
LEGS = "goto (2.1, 1.2) facing 90 deg\ngoto (3.0, 1.0) facing 90 deg\n"


def big_mission() -> str:
    """A mission of about ``MISSION_BYTES`` bytes of gotos."""
    return HEAD + LEGS * ((MISSION_BYTES - len(HEAD)) // len(LEGS)) + "land\n"


def run(quick: bool = False, tree: Path = ROOT) -> dict:
    with tempfile.TemporaryDirectory(prefix="imavctl-big-") as tmp:
        mission = Path(tmp) / "big.imav"
        mission.write_text(big_mission(), encoding="utf-8")
        argv = [
            sys.executable,
            "-c",
            ENTRY,
            "validate",
            mission.name,  # relative to the child's directory: the closing line names it so
            "--arena",
            str(tree / "examples" / "lab_small.toml"),
        ]
        small = Path(tmp) / "small.imav"
        small.write_text(HEAD + LEGS + "land\n", encoding="utf-8")
        warm_cache = Path(tmp) / "cache"
        env = dict(os.environ, PYTHONPATH=str(tree), IMAVCTL_CACHE_DIR=str(warm_cache))
        warm = timed([*argv[:4], small.name, *argv[5:]], env, cwd=Path(tmp))
        if warm["rc"] != 0:
            raise RuntimeError(f"the small mission does not validate: {warm['stderr']}")
        runs = []
        for i in range(1 if quick else REPEATS):
            # a copy of the warm cache each time: validate replays an unchanged mission's output
            # from its cache, so a second run in the same cache would time the replay
            cache = Path(tmp) / f"cache{i}"
            shutil.copytree(warm_cache, cache)
            runs.append(timed(argv, {**env, "IMAVCTL_CACHE_DIR": str(cache)}, cwd=Path(tmp)))
    return {
        "validate_5mb_s": min(r["wall_s"] for r in runs),
        "validate_5mb_cpu_s": min(r["cpu_s"] for r in runs),
        "validate_5mb_rc": max(r["rc"] for r in runs),
        "validate_5mb_bytes": len(big_mission()),
        # validate's closing line ("big.imav: 1 error, 0 warnings"), not a traceback's
        "validate_5mb_outcome": (runs[-1]["stderr"].strip().splitlines() or [""])[-1],
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
