"""report.json: the head every report starts with (``sim``'s, ``run``'s, and the one the World
writes when the launcher died), and the report of ``imavctl run``.

``run``'s report has the same schema as ``sim``'s, from what the launcher heard (the agents'
statuses and summaries, the world's ground truth), plus the run's processes (pids, exit codes),
endpoint and rejected messages. Used by ``runtime/processes.py``.
"""

from __future__ import annotations

import time
from typing import Any

from imavctl import __version__
from imavctl.runtime.run_options import launch_s

REPORT_SCHEMA_VERSION = 1


def report_head(mission: str, arena: str, seed: int, drones: int, **settings: Any) -> dict:
    """The keys every report.json starts with: its schema and imavctl's version, what was flown,
    then ``settings`` (the runtime's own: camera, faults, ...) in the order given."""
    return {
        "schema_version": REPORT_SCHEMA_VERSION,
        "imavctl_version": __version__,
        "mission": mission,
        "arena": arena,
        "seed": seed,
        "drones": drones,
        **settings,
    }


def report_times(
    per_drone: list[dict], sim_time_s: float, wall_time_s: float, timed_out: bool
) -> dict:
    """The run's mission and wall time (s), whether it timed out, and its completion: every
    mission completed, and the makespan (the last completion time, s; None: none completed)."""
    completion = [
        d["completion_time_s"] for d in per_drone if d.get("completion_time_s") is not None
    ]
    return {
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "real_time_factor": sim_time_s / wall_time_s if wall_time_s > 0 else None,
        "timed_out": timed_out,
        "all_missions_completed": all(d["mission_completed"] for d in per_drone),
        "makespan_s": max(completion) if completion else None,
    }


def run_report(launcher: Any) -> dict:
    """The run's report.json: sim's schema, plus per_drone[].pid and the runtime's own keys.

    From what ``launcher`` (a ``runtime.processes.SwarmLauncher``) heard: the latest status and
    the final summary per drone (1-based), the world's ground truth (``world_report``, None if
    it never came), its children, the run's mission clock and wall duration (s).
    """
    # here, not at the top: ``sim`` imports this module for report_head and never needs zenoh
    from imavctl.comms.zenoh_bus import merge_counts

    o = launcher.options
    statuses = launcher.snapshot()[0]
    summaries, children, rejects = launcher.summaries, launcher.children, launcher.rejects
    mission_time_s = launcher.mission_time_s()
    wall_time_s = getattr(launcher, "wall_time_s", time.perf_counter() - launcher.wall_start)
    world = launcher.world_report or {}
    world_drones = {d.get("id"): d for d in world.get("per_drone", [])}
    per_drone = []
    for i in range(1, o.drones + 1):
        summary = dict(summaries.get(i) or {})
        status = statuses.get(i, {})
        entry: dict[str, Any] = {
            "id": i,
            "mission_completed": bool(status.get("mission_completed", False)),
            "completion_time_s": None,
            "time_waiting_s": None,
            "conflicts": status.get("conflicts"),
            "replans": status.get("replans"),
            "neighbour_poses_received": status.get("poses_received", 0),
        }
        entry.update(summary)
        truth = world_drones.get(i, {})
        entry.update({k: v for k, v in truth.items() if k != "id"})
        entry["silenced"] = bool(summary.get("silenced", status.get("silenced", False)))
        entry.setdefault("rejected_messages", status.get("rejected_by_reason") or {})
        entry["launch_time_s"] = launch_s(o, i)
        entry.setdefault("unknown_poles", [])
        child = next((c for c in children if c.drone_id == i), None)
        pid = child.pid if child is not None else status.get("pid")
        entry["pid"] = launcher.summary_pids.get(i, pid)
        entry["summary_received"] = i in summaries
        entry["exit_code"] = child.process.returncode if child is not None else None
        per_drone.append(entry)
    sim_time = world.get("sim_time_s", mission_time_s)
    sent = sum(d.get("bus_poses_published", 0) for d in per_drone)
    return {
        **report_head(
            launcher.graph.mission,
            launcher.arena.name,
            o.seed,
            o.drones,
            camera=o.camera if o.fleet is None else "fleet",
            fleet=str(o.fleet) if o.fleet is not None else None,
            localization=True,
            faults=[f.spec for f in launcher.faults],
        ),
        **report_times(per_drone, sim_time, wall_time_s, launcher.timed_out),
        "collisions": world.get("collisions"),
        "drone_drone_collisions": world.get("drone_drone_collisions"),
        "collision_events": world.get("collision_events", []),
        "min_separation_m": world.get("min_separation_m"),
        "pose_messages_sent": sent,
        "pose_messages_dropped": None,  # not observable over a real network
        "per_drone": per_drone,
        "runtime": "run",
        "transport": "zenoh",
        "world_endpoint": launcher.world_endpoint,
        "world_pid": next((c.pid for c in children if c.name == "world"), None),
        "stop_reason": launcher.stop_reason,
        "world": {k: v for k, v in world.items() if k != "per_drone"},
        "launcher_messages_rejected": rejects.count,
        "bus_security": {
            "authentication": "zenoh usrpwd, per-run credentials",
            "access_control": "zenoh ACL in the world's router, deny by default",
        },
        "rejected_messages": {
            "total": merge_counts(
                rejects.counts(),
                world.get("rejected_messages") or {},
                *[d.get("rejected_messages") or {} for d in per_drone],
            ),
            "launcher": rejects.counts(),
            "world": world.get("rejected_messages") or {},
            "per_drone": {str(d["id"]): d.get("rejected_messages") or {} for d in per_drone},
        },
    }
