"""The runs of ``imavctl sweep``: N drones x K seeds of the lockstep sim on every core.

Each worker reports its progress (share of the tasks done, as ``sim``'s bar) through a queue, so
the sweep can show how far each running simulation is, not only how many runs are done.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from imavctl.analysis.sweep import run_row

# progress(done_runs, total_runs, running): running maps "N drones seed S" to its share done.
SweepProgress = Callable[[int, int, dict[str, float]], None]


@dataclass(frozen=True)
class SweepJob:
    mission_path: str
    arena_path: str | None
    drones: int
    seed: int
    stagger_s: float

    @property
    def name(self) -> str:
        return f"{self.drones} drones seed {self.seed}"


def run_job(job: SweepJob, updates: Any = None) -> dict:
    """One simulation (in a worker process); ``updates`` (a queue) receives (name, share done)."""
    from imavctl.dsl.compiler import load_mission
    from imavctl.runtime.lockstep import SimOptions, run_simulation

    graph, arena = load_mission(
        Path(job.mission_path), Path(job.arena_path) if job.arena_path else None
    )

    def progress(_now_s: float, done: float) -> None:
        if updates is not None:
            updates.put((job.name, done))

    result = run_simulation(
        graph,
        arena,
        SimOptions(drones=job.drones, seed=job.seed, stagger_s=job.stagger_s),
        progress,
    )
    return run_row(job.drones, job.seed, result.report)


def run_sweep(
    mission: Path,
    arena: Path | None,
    drone_counts: list[int],
    seeds: int,
    jobs: int | None,
    stagger_s: float,
    progress: SweepProgress | None = None,
    every_s: float = 5.0,
) -> list[dict]:
    """Every (N, seed) run, largest swarms first; ``progress`` is called every ``every_s``
    seconds and after each finished run."""
    work = [
        SweepJob(str(mission), str(arena) if arena else None, n, seed, stagger_s)
        for n in drone_counts
        for seed in range(1, seeds + 1)
    ]
    # largest first: the longest jobs start early, so the pool finishes together
    work.sort(key=lambda j: -j.drones)
    jobs = jobs or os.cpu_count() or 1
    from imavctl.jit import warm_up

    warm_up()  # compile once here: the workers then load the kernels from the cache
    results: list[dict] = []
    running: dict[str, float] = {}

    def report() -> None:
        if progress is not None:
            progress(len(results), len(work), dict(running))

    if jobs == 1:
        direct = _Direct(running, report, every_s)
        for job in work:
            results.append(run_job(job, direct))
            running.pop(job.name, None)
            report()
        return sorted(results, key=lambda r: (r["drones"], r["seed"]))
    with multiprocessing.Manager() as manager, ProcessPoolExecutor(max_workers=jobs) as pool:
        updates = manager.Queue()
        pending = {pool.submit(run_job, job, updates): job for job in work}
        done_names: set[str] = set()
        while pending:
            finished, _ = wait(pending, timeout=every_s, return_when=FIRST_COMPLETED)
            while True:
                try:
                    name, done = updates.get_nowait()
                except queue.Empty:
                    break
                if name not in done_names:
                    running[name] = done
            for future in finished:
                job = pending.pop(future)
                results.append(future.result())
                done_names.add(job.name)
                running.pop(job.name, None)
            report()
    return sorted(results, key=lambda r: (r["drones"], r["seed"]))


class _Direct:
    """The progress queue of a sweep without workers: updates the table, reports now and then."""

    def __init__(self, running: dict[str, float], report: Callable[[], None], every_s: float):
        self.running, self.report, self.every_s = running, report, every_s
        self.next_mono = time.monotonic() + every_s

    def put(self, item: tuple[str, float]) -> None:
        name, done = item
        self.running[name] = done
        if time.monotonic() >= self.next_mono:
            self.next_mono = time.monotonic() + self.every_s
            self.report()
