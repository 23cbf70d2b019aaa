"""Planner benchmark (not a test): roadmap build time and replan latency with 0-6 other drones.

Workload, IMAV 2013 arena, ground truth (both windows open, all poles):
- ``random``: start/goal pairs uniform over the free space (clearance > inflation + 0.15 m), the
  hard case (many cross the window wall, up to ~22 m);
- ``mission``: the legs of the IMAV Set A mission [ref §3.7].
Each query places n other drones uniformly within the 5 m neighbourhood of the start, in free space,
not covering the start or the goal (a covered goal is a 'wait', which costs nothing).
A replan is one ``plan_path`` call (connections, drone re-cost, A*, shortcuts), what
TrajectoryPlanner does on a trigger. Times are per call: CPU time of the thread (``*_ms_*``, robust
on a shared machine) and wall time (``*_wall_ms_*``). Target: replan p99 <= 5 ms.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from imavctl.arena import load_arena
from imavctl.planning import PlannerConfig, ground_truth_elements
from imavctl.planning.costs import DroneDisc, static_costs
from imavctl.planning.roadmap import build_roadmap
from imavctl.planning.search import plan_path

ROOT = Path(__file__).resolve().parents[1]
MISSION_A = [
    (6.8, -3.5),
    (1.2, -3.0),
    (-0.3, 1.7),
    (-0.3, 6.0),
    (-0.3, 10.3),
    (4.0, 10.3),
    (8.3, 10.3),
    (8.3, 6.0),
    (8.3, 1.7),
    (4.0, 1.7),
    (-0.3, 1.7),
    (8.3, 13.3),
    (5.3, 14.0),
]


def _free(obs, xy, limit):
    return obs.clearance(np.array([xy]))[0] > limit


def _queries(rng, obs, infl, count, kind):
    out = []
    legs = list(itertools.pairwise(MISSION_A))
    while len(out) < count:
        if kind == "mission":
            s, g = legs[len(out) % len(legs)]
        else:
            s = (float(rng.uniform(-2, 10)), float(rng.uniform(-5, 15)))
            g = (float(rng.uniform(-2, 10)), float(rng.uniform(-5, 15)))
            if not (_free(obs, s, infl + 0.15) and _free(obs, g, infl + 0.15)):
                continue
        out.append((s, g))
    return out


def _drones(rng, obs, start, goal, n, keepout):
    drones = []
    tries = 0
    while len(drones) < n and tries < 10_000:
        tries += 1
        r, a = 5.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        p = (start[0] + r * math.cos(a), start[1] + r * math.sin(a))
        if math.dist(p, start) < keepout + 0.1 or math.dist(p, goal) < keepout + 0.1:
            continue
        if not _free(obs, p, 0.3):
            continue
        drones.append(DroneDisc(len(drones) + 2, p[0], p[1], keepout))
    return drones


def run(quick: bool = False) -> dict:
    arena = load_arena(ROOT / "arenas" / "imav2013.toml")
    config = PlannerConfig()
    builds = []
    roadmap = None
    for _ in range(1 if quick else 3):
        t0 = time.perf_counter()
        roadmap = build_roadmap(arena, config.roadmap)
        builds.append(time.perf_counter() - t0)
    assert roadmap is not None  # the loop runs at least once
    w, k = config.potential_weight, config.potential_sharpness_per_m
    t0 = time.perf_counter()
    static = static_costs(roadmap, ground_truth_elements(arena), w, k)
    static_s = time.perf_counter() - t0
    keepout = config.keepout_m(roadmap.inflation_m)
    rng = np.random.default_rng(2013)
    per_n = 30 if quick else 200
    out: dict = {
        "arena": arena.name,
        "nodes": roadmap.n_nodes,
        "edges": roadmap.n_edges,
        "roadmap_build_s": round(float(np.median(builds)), 4),
        "static_costs_s": round(static_s, 4),
        "queries_per_case": per_n,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    # compile or load the planner's kernels before timing (imavctl run does it via jit.warm_up)
    plan_path(
        roadmap,
        static,
        MISSION_A[0],
        MISSION_A[1],
        [DroneDisc(2, 5.0, -3.0, keepout)],
        weight=w,
        sharpness_per_m=k,
        k_connect=config.k_connect,
    )
    for kind in ("random", "mission"):
        queries = _queries(rng, static.obstacles, roadmap.inflation_m, per_n, kind)
        p50, p99, wp50, wp99, fails = {}, {}, {}, {}, {}
        for n in range(7):
            cpu, wall, failed = [], [], 0
            for s, g in queries:
                drones = _drones(rng, static.obstacles, s, g, n, keepout)
                c0, w0 = time.thread_time(), time.perf_counter()
                r = plan_path(
                    roadmap,
                    static,
                    s,
                    g,
                    drones,
                    weight=w,
                    sharpness_per_m=k,
                    k_connect=config.k_connect,
                )
                wall.append(time.perf_counter() - w0)
                cpu.append(time.thread_time() - c0)
                failed += not r.ok
            cpu_ms, wall_ms = np.array(cpu) * 1e3, np.array(wall) * 1e3
            p50[n], p99[n] = (
                round(float(np.percentile(cpu_ms, 50)), 3),
                round(float(np.percentile(cpu_ms, 99)), 3),
            )
            wp50[n], wp99[n] = (
                round(float(np.percentile(wall_ms, 50)), 3),
                round(float(np.percentile(wall_ms, 99)), 3),
            )
            fails[n] = failed
        prefix = "replan" if kind == "random" else "mission_replan"
        out[f"{prefix}_ms_p50"] = p50
        out[f"{prefix}_ms_p99"] = p99
        out[f"{prefix}_wall_ms_p50"] = wp50
        out[f"{prefix}_wall_ms_p99"] = wp99
        out[f"{prefix}_no_path"] = fails
    return out


if __name__ == "__main__":
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
