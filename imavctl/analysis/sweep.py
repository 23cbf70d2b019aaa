"""The paper's Sec. 4 study: how many drones fit the arena? Runs N = a..b drones over K seeds.

For each N: completion rate, median makespan, fraction of drone flight time spent waiting,
conflicts per drone-minute, minimum separation and collisions. The recommended N is the largest
whose runs all complete without a collision and whose waiting fraction stays under a threshold
(the paper: "the robotic agents tend to execute their individual missions almost with no
interruptions"; optimum 5).
"""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from imavctl.errors import UsageError


@dataclass(frozen=True)
class SweepJob:
    mission_path: str
    arena_path: str | None
    drones: int
    seed: int
    stagger_s: float


def parse_range(text: str) -> list[int]:
    """'2..7' -> [2, 3, 4, 5, 6, 7]; '3' -> [3]; '2,4,6' -> [2, 4, 6]."""
    try:
        if ".." in text:
            a, b = (int(v) for v in text.split("..", 1))
            values = list(range(a, b + 1))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(
            f"--drones {text!r}: expected a range like 2..7 or a list like 2,4,6"
        ) from None
    if not values or min(values) < 1:
        raise UsageError(f"--drones {text!r}: drone counts must be >= 1 and the range not empty")
    return values


def run_job(job: SweepJob) -> dict:
    """One simulation, in a worker process (each builds its own roadmap once, cached per process)."""
    from imavctl.dsl.compiler import load_mission
    from imavctl.runtime.lockstep import SimOptions, run_simulation

    graph, arena = load_mission(
        Path(job.mission_path), Path(job.arena_path) if job.arena_path else None
    )
    result = run_simulation(
        graph, arena, SimOptions(drones=job.drones, seed=job.seed, stagger_s=job.stagger_s)
    )
    r = result.report
    flight_time = sum(d.get("flight_time_s") or 0.0 for d in r["per_drone"])
    waiting = sum(d.get("time_waiting_s") or 0.0 for d in r["per_drone"])
    conflicts = sum(d.get("conflicts") or 0 for d in r["per_drone"])
    return {
        "drones": job.drones,
        "seed": job.seed,
        "completed": sum(1 for d in r["per_drone"] if d["mission_completed"]),
        "all_completed": r["all_missions_completed"],
        "makespan_s": r["makespan_s"],
        "flight_time_s": flight_time,
        "waiting_s": waiting,
        "conflicts": conflicts,
        "min_separation_m": r["min_separation_m"],
        "collisions": r["collisions"],
        "timed_out": r["timed_out"],
        "sim_time_s": r["sim_time_s"],
        "wall_time_s": r["wall_time_s"],
    }


def summarize(runs: list[dict], max_waiting_fraction: float) -> tuple[list[dict], dict]:
    rows = []
    for n in sorted({r["drones"] for r in runs}):
        group = [r for r in runs if r["drones"] == n]
        flight = sum(r["flight_time_s"] for r in group)
        makespans = [r["makespan_s"] for r in group if r["makespan_s"] is not None]
        seps = [r["min_separation_m"] for r in group if r["min_separation_m"] is not None]
        rows.append(
            {
                "drones": n,
                "runs": len(group),
                "completion_rate": sum(r["completed"] for r in group) / (n * len(group)),
                "median_makespan_s": statistics.median(makespans) if makespans else None,
                "waiting_fraction": (sum(r["waiting_s"] for r in group) / flight)
                if flight > 0
                else None,
                "conflicts_per_drone_minute": (sum(r["conflicts"] for r in group) / (flight / 60.0))
                if flight > 0
                else None,
                "min_separation_m": min(seps) if seps else None,
                "collisions": sum(r["collisions"] for r in group),
                "timeouts": sum(1 for r in group if r["timed_out"]),
            }
        )
    ok = [
        row
        for row in rows
        if row["completion_rate"] == 1.0
        and row["collisions"] == 0
        and row["waiting_fraction"] is not None
        and row["waiting_fraction"] <= max_waiting_fraction
    ]
    if ok:
        best = max(ok, key=lambda row: row["drones"])
        reason = (
            f"{best['drones']} drones is the largest swarm whose runs all completed without a collision while "
            f"waiting {best['waiting_fraction'] * 100:.1f} % of their flight time (threshold {max_waiting_fraction * 100:.0f} %)"
        )
        bigger = [row for row in rows if row["drones"] > best["drones"]]
        if bigger:
            nxt = bigger[0]
            why = []
            if nxt["completion_rate"] < 1.0:
                why.append(f"completion {nxt['completion_rate'] * 100:.0f} %")
            if nxt["collisions"]:
                why.append(f"{nxt['collisions']} collisions")
            if (
                nxt["waiting_fraction"] is not None
                and nxt["waiting_fraction"] > max_waiting_fraction
            ):
                why.append(f"waiting {nxt['waiting_fraction'] * 100:.1f} %")
            reason += f"; with {nxt['drones']}: " + ", ".join(why)
        recommendation = {"drones": best["drones"], "reason": reason}
    else:
        recommendation = {
            "drones": None,
            "reason": "no swarm size met the criteria (all complete, no collision, waiting under the threshold)",
        }
    return rows, recommendation


def run_sweep(
    mission: Path,
    arena: Path | None,
    drone_counts: list[int],
    seeds: int,
    jobs: int | None,
    stagger_s: float,
    progress=None,
) -> list[dict]:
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
    results = []
    if jobs == 1:
        for job in work:
            results.append(run_job(job))
            if progress:
                progress(len(results), len(work))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for res in pool.map(run_job, work):
                results.append(res)
                if progress:
                    progress(len(results), len(work))
    return sorted(results, key=lambda r: (r["drones"], r["seed"]))


def write_outputs(
    out_dir: Path, runs: list[dict], rows: list[dict], recommendation: dict
) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in (("sweep_runs.csv", runs), ("sweep.csv", rows)):
        path = out_dir / name
        with path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(data[0].keys()))
            writer.writeheader()
            writer.writerows(data)
        paths.append(path)
    path = out_dir / "sweep.json"
    path.write_text(
        json.dumps(
            {"summary": rows, "runs": runs, "recommendation": recommendation},
            indent=2,
            allow_nan=False,
        )
        + "\n"
    )
    paths.append(path)
    paths.append(_plot(out_dir / "sweep.png", rows, recommendation))
    return paths


def _plot(path: Path, rows: list[dict], recommendation: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["drones"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    axes[0].plot(n, [100 * (r["waiting_fraction"] or 0) for r in rows], "o-")
    axes[0].set(xlabel="drones", ylabel="% of flight time waiting", title="time spent waiting")
    axes[1].plot(n, [r["conflicts_per_drone_minute"] or 0 for r in rows], "o-", color="tab:orange")
    axes[1].set(xlabel="drones", ylabel="conflicts / drone-minute", title="conflicts")
    axes[2].plot(n, [r["median_makespan_s"] or math.nan for r in rows], "o-", color="tab:green")
    axes[2].set(xlabel="drones", ylabel="s", title="median makespan")
    if recommendation.get("drones"):
        for ax in axes:
            ax.axvline(recommendation["drones"], color="grey", ls="--", lw=1)
    fig.suptitle(f"swarm size sweep; recommended: {recommendation.get('drones')}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
