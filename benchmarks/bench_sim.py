"""Simulator benchmark: real-time factor of the lockstep sim (``imavctl sim``) for N drones.

Workload: the IMAV 2013 mission (missions/imav2013.imav), seed 1, a fixed simulated duration
(60 s, 20 s with --quick), take-offs staggered by ``STAGGER_S`` (1 s, not the CLI's 15 s, so
that every drone is flying for most of the run: with 15 s, 30 drones in 60 s would mean 4
airborne and 26 idle agents). For N > 8 the arena is an in-memory variant of arenas/imav2013.toml
whose pads are a grid (1.7 m pitch) over the take-off side, then the landing side (the file has
8 pads). Each run is a fresh subprocess pinned to ONE core (``os.sched_setaffinity``); the
roadmap is built (and cached in-process) before timing and reported separately. Per run:
real-time factor from wall time (``rtf``) and from the process's CPU time (``rtf_cpu``, robust
when the machine is shared), and the run's peak RSS (``getrusage(RUSAGE_CHILDREN).ru_maxrss`` in
a bare launcher process; ``vm_hwm_mb``, the run's own VmHWM, agrees).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "imav2013.imav"
COUNTS = (1, 3, 5, 7, 15, 30)
STAGGER_S = 1.0
SEED = 1
PAD_PITCH_M = 1.7
TAKEOFF_ROWS_Y = (
    -0.9,
    -2.6,
    -4.3,
)  # take-off side, between the bounds (y -5) and the wall face (y 0)
LANDING_ROWS_Y = (12.4, 14.1)  # landing side, between the last poles (y 8.8) and the bounds (y 15)


def default_core() -> int:
    """The last core this process may use (core 0 takes most interrupts)."""
    return max(os.sched_getaffinity(0))


def arena_with_pads(arena, n: int):
    """``arena`` itself when it has pads for ``n`` drones, else a copy with a grid of pads.

    Every pad is >= PAD_PITCH_M from the others and clear of obstacles by more than the
    inflation radius (checked against the ground-truth obstacles, bounds included)."""
    import numpy as np

    from imavctl.arena.geometry import obstacles_from_arena
    from imavctl.arena.model import Pad

    if n <= len(arena.pads):
        return arena
    b = arena.bounds
    xs, x = [], b.x_min + 0.8
    while x <= b.x_max - 0.8 + 1e-9:
        xs.append(round(x, 3))
        x += PAD_PITCH_M
    points = [(x, y) for y in TAKEOFF_ROWS_Y for x in xs] + [
        (x, y) for y in LANDING_ROWS_Y for x in xs
    ]
    clearance = obstacles_from_arena(arena).clearance(np.array(points))
    free = [p for p, c in zip(points, clearance) if c > arena.drone.inflation_radius_m + 0.1]
    if len(free) < n:
        raise ValueError(f"only {len(free)} free pad positions for {n} drones")
    pads = [
        Pad(name=f"bench_pad{i + 1}", x=x, y=y, yaw_deg=90.0) for i, (x, y) in enumerate(free[:n])
    ]
    return arena.model_copy(update={"pads": pads, "name": arena.name})


def child_main(args: dict) -> dict:
    """One measured run (in the pinned subprocess)."""
    if args.get("core") is not None:
        os.sched_setaffinity(0, {int(args["core"])})
    t0 = time.perf_counter()
    from imavctl.dsl.compiler import load_mission
    from imavctl.planning import PlannerConfig
    from imavctl.planning.roadmap import build_roadmap, get_roadmap
    from imavctl.runtime.lockstep import SimOptions, run_simulation
    from imavctl.sim.realism import load_realism

    graph, arena = load_mission(Path(args.get("mission", MISSION)))
    arena = arena_with_pads(arena, args["drones"])
    import_s = time.perf_counter() - t0
    config = PlannerConfig().roadmap
    t0 = time.perf_counter()
    build_roadmap(arena, config)  # timed fresh (load_mission's leg checks may have cached one)
    roadmap_s = time.perf_counter() - t0
    get_roadmap(arena, config)  # into the process cache the TrajectoryPlanners use, before timing
    from imavctl.jit import warm_up

    t0 = time.perf_counter()
    warm_up()  # numba kernels loaded (or compiled) before timing, like the roadmap
    jit_warmup_s = time.perf_counter() - t0
    options = SimOptions(
        drones=args["drones"],
        seed=args.get("seed", SEED),
        duration_s=args["duration_s"],
        camera=args.get("camera", "geometric"),
        stagger_s=args.get("stagger_s", STAGGER_S),
        record_path=None,
        realism=load_realism(args["realism"]) if args.get("realism") else None,
    )
    c0, w0 = time.process_time(), time.perf_counter()
    result = run_simulation(graph, arena, options)
    wall_s, cpu_s = time.perf_counter() - w0, time.process_time() - c0
    report = result.report
    sim_s = report["sim_time_s"]
    launched = sum(1 for d in report["per_drone"] if d["launch_time_s"] <= sim_s)
    return {
        "drones": args["drones"],
        "camera": options.camera,
        "pads": "arena file" if args["drones"] <= 8 else f"bench grid of {len(arena.pads)} pads",
        "sim_time_s": round(sim_s, 3),
        "wall_s": round(wall_s, 3),
        "cpu_s": round(cpu_s, 3),
        "rtf": round(sim_s / wall_s, 3),
        "rtf_cpu": round(sim_s / cpu_s, 3) if cpu_s > 0 else None,
        "roadmap_build_s": round(roadmap_s, 3),
        "startup_s": round(import_s, 3),
        "jit_warmup_s": round(jit_warmup_s, 3),
        "launched": launched,
        "collisions": report["collisions"],
        "pose_messages_sent": report["pose_messages_sent"],
        "core": args.get("core"),
        "vm_hwm_mb": vm_hwm_mb(),
    }


# A bare interpreter between the harness and the measured run: on Linux a child's ru_maxrss starts
# at its parent's RSS (kept across fork/vfork + exec), so the rusage of a child of the harness
# (numpy, OpenCV... loaded) would never be below the harness's own size.
LAUNCHER = (
    "import json, resource, subprocess, sys\n"
    "rc = subprocess.run(sys.argv[1:]).returncode\n"
    "sys.stdout.flush()\n"
    "print('LAUNCHER ' + json.dumps({'rc': rc, 'maxrss_kb': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))\n"
)


def vm_hwm_mb() -> float | None:
    """This process's peak RSS (VmHWM, Linux) in MB."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        pass
    return None


def run_child(args: dict, timeout_s: float | None = None, tree: Path = ROOT) -> dict:
    """Run ``child_main(args)`` in a fresh interpreter (under a bare launcher); adds the run's
    peak RSS in MB (``getrusage(RUSAGE_CHILDREN).ru_maxrss`` in the launcher). ``tree``: the
    source tree whose imavctl the run imports (first on PYTHONPATH; this file runs as a script,
    so an older checkout is measured with this harness)."""
    args = {"mission": str(tree / "missions" / "imav2013.imav"), **args}
    child = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(args)]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-S", "-c", LAUNCHER, *child],
            cwd=tree,
            env=env,
            stdout=out,
            stderr=err,
            start_new_session=True,
        )
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            proc.wait()
            return {"drones": args["drones"], "error": f"timed out after {timeout_s} s"}
        out.seek(0)
        err.seek(0)
        lines = out.read().strip().splitlines()
        launcher = [json.loads(x[9:]) for x in lines if x.startswith("LAUNCHER ")]
        results = [x for x in lines if x.startswith("{")]
        if proc.returncode != 0 or not launcher or launcher[-1]["rc"] != 0 or not results:
            return {
                "drones": args["drones"],
                "error": f"exit {proc.returncode}: {err.read()[-2000:]}",
            }
        result = json.loads(results[-1])
        result["peak_rss_mb"] = round(launcher[-1]["maxrss_kb"] / 1024.0, 1)  # Linux: kB
        return result


def run(
    quick: bool = False,
    counts: tuple[int, ...] = COUNTS,
    duration_s: float | None = None,
    camera_duration_s: float | None = None,
    core: int | None = None,
    camera: bool = True,
    tree: Path = ROOT,
) -> dict:
    duration = duration_s if duration_s is not None else (20.0 if quick else 60.0)
    cam_duration = camera_duration_s if camera_duration_s is not None else (8.0 if quick else 20.0)
    core = default_core() if core is None else core
    # fill the tree's kernel cache first, in a process of its own: a run whose own warm-up
    # compiled them is slower after it (a cold tree's 1-drone run took 2.7x the CPU; not gc)
    subprocess.run(
        [sys.executable, "-m", "imavctl.jit"],
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree)},
        capture_output=True,
        check=False,
    )
    runs = {}
    for n in counts:
        runs[str(n)] = run_child({"drones": n, "duration_s": duration, "core": core}, tree=tree)
    out = {
        "sim_duration_s": duration,
        "sim_stagger_s": STAGGER_S,
        "sim_seed": SEED,
        "sim_core": core,
        "sim_pads": {k: r.get("pads") for k, r in runs.items()},
        "sim_launched": {k: r.get("launched") for k, r in runs.items()},
        "sim_rtf": {k: r.get("rtf") for k, r in runs.items()},
        "sim_rtf_cpu": {k: r.get("rtf_cpu") for k, r in runs.items()},
        "sim_runs": runs,
    }
    builds = [r["roadmap_build_s"] for r in runs.values() if "roadmap_build_s" in r]
    if builds:
        out["sim_roadmap_build_s"] = sorted(builds)[len(builds) // 2]
    if "7" in runs and "peak_rss_mb" in runs["7"]:
        out["sim7_peak_rss_mb"] = runs["7"]["peak_rss_mb"]
    if camera:
        cam = run_child(
            {"drones": 3, "duration_s": cam_duration, "core": core, "camera": "render"}, tree=tree
        )
        out["sim_camera_duration_s"] = cam_duration
        out["sim_rtf_camera"] = {"3": cam.get("rtf")}
        out["sim_rtf_camera_cpu"] = {"3": cam.get("rtf_cpu")}
        out["sim_camera_run"] = cam
    return out


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--child":
        print(json.dumps(child_main(json.loads(sys.argv[2]))))
    else:
        print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
