"""imavctl benchmarks (not tests): rates and ratios of the simulator, planner, estimators, camera
loop and middleware. Run ``python -m benchmarks [--quick] [--json] [--only NAME]``; see README.md.

Each ``bench_*`` module has ``run(quick: bool) -> dict``; this package holds the shared helpers.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable


def machine_info() -> dict:
    """CPU model, core counts, Python and numpy versions, load: the context of every number."""
    import numpy as np

    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        usable: int | None = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = os.cpu_count()
    return {
        "cpu_model": model,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def percentile(values: list[float], q: float) -> float:
    """Linear-interpolated percentile (numpy's default method), without numpy."""
    if not values:
        return float("nan")
    xs = sorted(values)
    pos = (len(xs) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def time_per_call_us(fn: Callable[[], object], min_time_s: float, repeats: int = 5) -> dict:
    """Median over ``repeats`` batches of the mean µs per call (CPU time of the process, all threads, and wall).

    The batch size is chosen so a batch takes about ``min_time_s / repeats``. CPU time
    (``process_time``) is robust on a busy shared machine; wall time is what a user sees."""
    fn()  # warm caches and lazy imports
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    batch = max(1, int(min_time_s / repeats / one))
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(batch):
            fn()
        wall.append((time.perf_counter() - w0) / batch * 1e6)
        cpu.append((time.process_time() - c0) / batch * 1e6)
    return {
        "cpu_us": statistics.median(cpu),
        "wall_us": statistics.median(wall),
        "calls": batch * repeats,
    }
