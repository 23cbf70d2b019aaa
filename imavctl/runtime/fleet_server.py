"""The fleet's counterpart of the World process in ``imavctl run --fleet``: clock, log, report.

With real (or emulated) drones there is no simulator: each agent talks to its drone through the
platform's driver. What the World did besides physics still has to be done by someone, and this
process does it, with the world's identity on the run's bus:

- **the clock** (``imav/<swarm>/world/clock``, 5 Hz): the mission time every agent follows, started
  by the launcher's ``start`` and ended by ``stop`` (as the World's);
- **the run log** (``run.mcap``, RunRecorder): what the agents know, from their statuses (status,
  events, odometry, reference, tracking, trajectories) and shared poses (``localization``); there
  is no ``truth`` channel;
- **the report**: per drone its platform, address and pad, tracking errors (the agent's estimate
  against its reference, as in sim), final battery and flight mode from its last status; every
  figure that needs the ground truth (localization and odometry errors, obstacle clearance,
  collisions, separation) is ``null``, not estimated.

The drones' own failsafes replace the World's watchdog: each platform's firmware hovers and lands
without its ground station (``imavctl.platform.registry``, ``PlatformInfo.failsafe``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import time
from pathlib import Path
from typing import Any

from imavctl.analysis.metrics import SwarmMetrics
from imavctl.comms import codec
from imavctl.comms.zenoh_bus import (
    drone_of_key,
)
from imavctl.messages import PoseShare
from imavctl.platform.fleet import Fleet, load_fleet
from imavctl.runtime.sim_record import record_status_extras
from imavctl.runtime.world_process import (
    run_server,
    serve_until_stopped,
    server_parser,
    server_session,
    stop_on_signals,
)
from imavctl.runtime.world_server import BusServer

log = logging.getLogger("imavctl.fleet")

CLOCK_HZ = 5.0
RECORD_HZ = 10.0
TRUTH_ONLY_KEYS = (
    "localization_rms_m",
    "localization_max_m",
    "localization_yaw_rms_deg",
    "localization_samples",
    "odometry_rms_m",
    "min_obstacle_clearance_m",
    "obstacle_collisions",
    "flight_time_s",
    "collisions",
)
"""per_drone keys that only the ground truth gives: null in a fleet run."""


class FleetServer(BusServer):
    """Clock, recorder and report of a fleet run over one Zenoh ``session`` (see module doc)."""

    def __init__(self, session: Any, swarm: str, arena: Any, fleet: Fleet, recorder: Any = None):
        super().__init__(session, swarm, arena, len(fleet.drones), recorder, "fleet")
        self.fleet = fleet
        self.metrics = SwarmMetrics(arena, self.n)
        self._recorded_seq = [-1] * self.n
        self.last_status: list[dict | None] = [None] * self.n
        self._next_record_mono = 0.0
        self._subscribe([("*", "pose", self._on_pose), ("*", "status", self._on_status)])

    # ---- inputs (Zenoh threads: only queue) ------------------------------------------------
    def _drone(self, key_expr: str, claimed: int | None = None) -> int:
        drone = drone_of_key(key_expr)
        if drone is None or not 1 <= drone <= self.n or (claimed is not None and claimed != drone):
            raise codec.MessageError(f"message on {key_expr} is not of a drone of this fleet")
        return drone

    def _on_pose(self, key_expr: str, message: PoseShare) -> None:
        drone = self._drone(key_expr, message.drone_id)
        with self._lock:
            self.latest_pose[drone - 1] = message
            self.poses_heard[drone - 1] += 1

    def _on_status(self, key_expr: str, message: codec.AgentStatusMessage) -> None:
        drone = self._drone(key_expr, message.status.get("drone_id"))
        with self._lock:
            self._inbox.append(("status", drone - 1, message))

    # ---- the loop -------------------------------------------------------------------------
    def time_s(self, mono_s: float) -> float:
        return 0.0 if self.t0_mono is None else mono_s - self.t0_mono

    def clock_time_s(self) -> float:
        return self.time_s(time.monotonic())

    def poll(self, mono_s: float) -> float:
        """Handle what arrived, publish the clock and record what is due; poll again in 10 ms."""
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
        now = self.time_s(mono_s)
        for kind, i, message in items:
            if kind == "control":
                if message.command == "start" and not self.running:
                    self.running = True
                    self.t0_mono = mono_s
                    log.info("fleet clock started")
                elif message.command == "stop":
                    self.stopping = True
            else:
                self._status(i, now, dict(message.status))
        if mono_s >= self._next_clock_mono:
            self._next_clock_mono = mono_s + 1.0 / CLOCK_HZ
            self.publish_clock()
        if self.recorder is not None and self.running and mono_s >= self._next_record_mono:
            self._next_record_mono = mono_s + 1.0 / RECORD_HZ
            self._record_poses()
        return 0.01

    def _status(self, i: int, now: float, status: dict) -> None:
        extras = status.pop("record", None) or {}
        events = status.pop("events", None) or []
        self.last_status[i] = status
        if isinstance(extras.get("tracking"), dict):
            self.metrics.add_tracking(i, extras["tracking"])
        if self.recorder is None:
            return
        t_s = status.get("time_s")
        t_s = float(t_s) if isinstance(t_s, (int, float)) else now
        self.recorder.status(i + 1, now, status)
        record_status_extras(self.recorder, self.rejects, i + 1, t_s, extras)
        for event in events:
            with contextlib.suppress(TypeError, ValueError):
                self.recorder.event(i + 1, float(event[0]), str(event[1]))

    def _record_poses(self) -> None:
        with self._lock:
            poses = list(self.latest_pose)
        for i, p in enumerate(poses):
            if p is None or p.seq == self._recorded_seq[i]:
                continue
            self._recorded_seq[i] = p.seq
            self.recorder.pose(i + 1, "localization", p.stamp_s, (p.x, p.y, p.z, p.yaw_rad, 0, 0))

    def report(self) -> dict:
        """The world-report part of report.json: what the agents know; truth-only keys null."""
        per_drone = []
        for i, drone in enumerate(sorted(self.fleet.drones, key=lambda d: d.id)):
            entry: dict[str, Any] = dict(self.metrics.per_drone(i))
            entry.update(dict.fromkeys(TRUTH_ONLY_KEYS))
            status = self.last_status[i] or {}
            battery = status.get("battery_pct")
            entry.update(
                {
                    "id": drone.id,
                    "platform": drone.platform,
                    "address": drone.address,
                    "pad": drone.pad,
                    "battery_final_pct": battery if isinstance(battery, (int, float)) else None,
                    "final_flight_mode": status.get("flight_mode"),
                    "pose_messages_heard_by_world": self.poses_heard[i],
                }
            )
            per_drone.append(entry)
        return {
            "sim_time_s": self.clock_time_s(),
            "collisions": None,
            "drone_drone_collisions": None,
            "collision_events": [],
            "min_separation_m": None,
            "ground_truth": False,
            "platforms": self.fleet.platforms,
            "messages_rejected": self.rejects.count,
            "recorded": self.recorder is not None,
            "per_drone": per_drone,
        }


def serve(args: argparse.Namespace) -> int:
    """Run until ``stop`` (or SIGTERM/SIGINT, or the launcher's exit)."""
    from imavctl.dsl.compiler import load_mission

    graph, arena = load_mission(Path(args.mission), Path(args.arena) if args.arena else None)
    fleet = load_fleet(Path(args.fleet), arena_pads=len(arena.pads))
    stop = stop_on_signals()
    meta = {"drones": len(fleet.drones), "mission": graph.mission, "runtime": "run"}
    meta["platforms"] = ",".join(fleet.platforms)
    listen = args.listen or ["tcp/127.0.0.1:0"]
    with server_session(args, arena, meta, listen) as (session, recorder):
        serve_until_stopped(FleetServer(session, args.swarm, arena, fleet, recorder), args, stop)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = server_parser(
        "python -m imavctl.runtime.fleet_server",
        "Clock, run log and report of `imavctl run --fleet` (started by it).",
    )
    parser.add_argument("--fleet", required=True)
    return run_server(serve, parser.parse_args(argv), "fleet")


if __name__ == "__main__":
    raise SystemExit(main())
