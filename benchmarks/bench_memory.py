"""Memory benchmark: peak resident set size of a 7-drone simulation.

The same run as ``bench_sim`` for 7 drones (IMAV mission, seed 1, geometric sensor, fresh
subprocess pinned to one core); the peak RSS is ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``
read by a bare launcher process whose only child is the run (on Linux a child's ru_maxrss starts
at its parent's RSS, so the harness itself must not be the parent). Includes the interpreter,
numpy/OpenCV imports, the roadmap and the run's logs. ``python -m benchmarks`` reuses the
7-drone run of ``bench_sim`` when both run.
"""

from __future__ import annotations

from pathlib import Path

from benchmarks.bench_sim import ROOT, default_core, run_child


def run(
    quick: bool = False,
    duration_s: float | None = None,
    core: int | None = None,
    tree: Path = ROOT,
) -> dict:
    duration = duration_s if duration_s is not None else (20.0 if quick else 60.0)
    r = run_child(
        {"drones": 7, "duration_s": duration, "core": default_core() if core is None else core},
        tree=tree,
    )
    return {"sim7_peak_rss_mb": r.get("peak_rss_mb"), "sim7_memory_run": r}


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
