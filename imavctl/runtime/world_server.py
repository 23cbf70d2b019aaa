"""The World of ``imavctl run``: the simulator on the wall clock, served over Zenoh
(``WorldServer``; its process is runtime/world_process.py).

Physics steps at 200 Hz and catches up after a slow iteration (a lag over ``MAX_CATCH_UP_S``
is dropped and counted instead of bursting). Per drone it publishes navdata and geometric marker
observations at 30 Hz (``imav/<swarm>/<id>/navdata``, ``/camera``) and obeys ``/cmd`` and
``/mode``. Its clock (``imav/<swarm>/world/clock``, 5 Hz) is the mission time every agent
follows; it starts when the launcher sends ``start`` on ``world/control`` and ends on ``stop``.

It also holds the ground truth: collisions, separation and estimate errors (SwarmMetrics, fed
with each agent's shared pose as its estimate), the run log (RunRecorder, if given a path), and
the AR Drone's own watchdog: a drone whose agent fell silent hovers after 2 s and lands after
``SILENT_LAND_AFTER_S``, as a real drone does without its ground station.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from imavctl.analysis.metrics import SwarmMetrics, airborne_mask
from imavctl.comms import codec
from imavctl.comms.codec import WorldClock, WorldControl, WorldReportMessage
from imavctl.comms.zenoh_bus import (
    RejectCounter,
    RejectedMessage,
    check_swarm,
    drone_of_key,
    key,
    subscribe_decoded,
)
from imavctl.geometry import wrap_angle
from imavctl.messages import AIRBORNE_MODES as AIRBORNE
from imavctl.messages import FlightMode, ModeCommand, PoseShare
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE
from imavctl.runtime.faults import WORLD_FAULTS
from imavctl.runtime.sim_record import record_status_extras

log = logging.getLogger("imavctl.world")

PHYSICS_HZ = 200.0  # the original simulator's rate [ref §2.2]
NAVDATA_HZ = 30.0
CAMERA_HZ = 30.0
CLOCK_HZ = 5.0
METRICS_HZ = 20.0
RECORD_HZ = 10.0
MAX_CATCH_UP_S = 0.25  # behind by more than this: skip ahead (counted in the report)
AGENT_SILENT_HOVER_S = LINK_LOSS_FAILSAFE.hover_after_s  # the platform's link-loss failsafe
TRUTH_HISTORY_S = 2.0  # shared poses older than this are not scored


class BusServer:
    """What the World's processes share (the simulated World, the fleet server): one Zenoh
    ``session``, the mission clock they publish (``world/clock``), the run log (``recorder``) and
    the bus inputs, which the Zenoh threads only queue for the caller's thread. A subclass sets
    up its own state, then subscribes (``_subscribe``)."""

    def __init__(
        self, session: Any, swarm: str, arena: Any, n_drones: int, recorder: Any, where: str
    ):
        self.session = session
        self.swarm = check_swarm(swarm)
        self.arena = arena
        self.n = n_drones
        self.recorder = recorder
        self.rejects = RejectCounter(where)
        self._inbox: deque[tuple[str, int, Any]] = deque()
        self._lock = threading.Lock()
        self.latest_pose: list[PoseShare | None] = [None] * n_drones
        self.poses_heard = [0] * n_drones
        self.running = False
        self.stopping = False
        self.t0_mono: float | None = None
        self._next_clock_mono = 0.0
        self._pubs = [session.declare_publisher(key(swarm, "world", "clock"))]

    def _subscribe(self, inputs: list[tuple[str, str, Callable[[str, Any], None]]]) -> None:
        """Subscribe to ``inputs`` (leaf, kind, handler) and to ``world/control``."""
        inputs = [*inputs, ("world", "control", self._on_control)]
        self._subs = [
            subscribe_decoded(self.session, key(self.swarm, leaf, kind), kind, h, self.rejects)
            for leaf, kind, h in inputs
        ]

    def _on_control(self, key_expr: str, message: WorldControl) -> None:
        with self._lock:
            self._inbox.append(("control", -1, message))

    def poll(self, mono_s: float) -> float:
        """Handle what arrived and publish what is due at ``mono_s``; returns the seconds until
        the next poll is due."""
        raise NotImplementedError

    def drain(self) -> None:
        """Handle what arrived (the last inputs once stopping)."""
        self.poll(time.monotonic())

    def clock_time_s(self) -> float:
        """The mission time the clock says (s)."""
        raise NotImplementedError

    def report(self) -> dict:
        """The world-report part of report.json."""
        raise NotImplementedError

    def publish_clock(self) -> None:
        clock = WorldClock(
            self.clock_time_s() if self.running else 0.0, self.running, self.stopping, self.n
        )
        self._pubs[0].put(codec.encode_seq(clock))

    def publish_report(self) -> None:
        raw = codec.encode_seq(WorldReportMessage(self.report()))
        pub = self.session.declare_publisher(key(self.swarm, "world", "report"))
        pub.put(raw)

    def close(self) -> None:
        for entity in self._subs + self._pubs:
            with contextlib.suppress(Exception):
                entity.undeclare()


class WorldServer(BusServer):
    """The simulator stepped on a wall clock; its I/O over one Zenoh session.

    ``poll(mono_s)`` advances physics to ``mono_s`` (after ``start``) and publishes what is due;
    every world mutation happens in the caller's thread (Zenoh callbacks only queue)."""

    def __init__(
        self,
        session: Any,
        swarm: str,
        arena: Any,
        n_drones: int,
        seed: int = 0,
        recorder: Any = None,
        camera_mode: str = "geometric",
        faults: list | None = None,
    ):
        from imavctl.sim.driver import sim_drone
        from imavctl.sim.world import World

        super().__init__(session, swarm, arena, n_drones, recorder, "world")
        self.world = World(arena, n_drones, seed)
        seeds = np.random.SeedSequence([seed, 0x1A3A]).spawn(n_drones + 1)
        self._sim_drones = [
            sim_drone(self.world, i, camera_mode, seeds[i])  # type: ignore[arg-type]
            for i in range(n_drones)
        ]
        self.drivers = [drone.driver for drone in self._sim_drones]
        self.cameras = [drone.camera for drone in self._sim_drones]
        self.metrics = SwarmMetrics(arena, n_drones, sample_period_s=1.0 / METRICS_HZ)
        # the drones' faults (--fault blind/battery/link; the agents carry out silent/loss/latency)
        self.faults = [f for f in (faults or []) if f.kind in WORLD_FAULTS]
        for fault in self.faults:
            if fault.kind == "blind":
                self.cameras[fault.drone - 1].set_blind(fault.t0_s, fault.t1_s)
            elif fault.kind == "battery":
                self.world.set_battery_drain_factor(fault.drone - 1, fault.value)
        self._link_faults = [f for f in self.faults if f.kind == "link"]
        self.pose_heard_mono: list[float | None] = [None] * n_drones
        self.commands_heard = [0] * n_drones
        self.silent_since: list[float | None] = [None] * n_drones
        self.watchdog_events: list[dict] = []
        # estimate errors: each shared pose against the truth at its own stamp, once localized
        self._truth_history: deque[tuple[float, np.ndarray]] = deque(
            maxlen=int(PHYSICS_HZ * TRUTH_HISTORY_S)
        )
        self.localized_since: list[float | None] = [None] * n_drones
        self._scored_seq: list[int] = [-1] * n_drones
        self.lag_dropped_s = 0.0
        self.late_iterations = 0
        self._dt = 1.0 / PHYSICS_HZ
        self._next_navdata_s = 0.0
        self._next_camera_s = 0.0
        self._next_metrics_s = 0.0
        self._next_record_s = 0.0

        self._nav_pubs = [
            session.declare_publisher(key(swarm, i + 1, "navdata")) for i in range(n_drones)
        ]
        self.camera_mode = camera_mode
        # frames are binary (codec.encode_frame)
        leaf = "frame" if camera_mode == "render" else "camera"
        self._cam_pubs = [
            session.declare_publisher(key(swarm, i + 1, leaf)) for i in range(n_drones)
        ]
        self._pubs += self._nav_pubs + self._cam_pubs
        self._subscribe(
            [
                ("*", "cmd", self._queue("cmd")),
                ("*", "mode", self._queue("mode")),
                ("*", "pose", self._on_pose),
                ("*", "status", self._queue("status")),
            ]
        )

    # ---- inputs (Zenoh threads) ------------------------------------------------------------
    def _queue(self, kind: str):
        def handler(key_expr: str, message: Any) -> None:
            drone = drone_of_key(key_expr)
            if drone is None or not 1 <= drone <= self.n:
                raise RejectedMessage(
                    "unknown_drone", f"{kind} for unknown drone {drone} (the world has {self.n})"
                )
            if kind == "status" and message.status.get("drone_id") != drone:
                raise RejectedMessage("wrong_key", f"status on {key_expr} names another drone")
            with self._lock:
                self._inbox.append((kind, drone - 1, message))

        return handler

    def _on_pose(self, key_expr: str, message: PoseShare) -> None:
        drone = drone_of_key(key_expr)
        if drone is None or drone != message.drone_id:
            raise RejectedMessage("wrong_key", f"pose of drone {message.drone_id} on {key_expr}")
        if not 1 <= drone <= self.n:
            raise RejectedMessage(
                "unknown_drone", f"pose of drone {drone} (the world has {self.n})"
            )
        with self._lock:
            last = self.latest_pose[drone - 1]
            if last is not None and message.seq <= last.seq:
                raise RejectedMessage(
                    "replay" if message.seq == last.seq else "out_of_order",
                    f"pose of drone {drone} with seq {message.seq}",
                )
            self.latest_pose[drone - 1] = message
            self.pose_heard_mono[drone - 1] = time.monotonic()
            self.poses_heard[drone - 1] += 1

    # ---- the loop ----------------------------------------------------------------------------
    def start(self, mono_s: float) -> None:
        if not self.running:
            self.running = True
            self.t0_mono = mono_s
            log.info("world clock started")

    def drain(self) -> None:
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
        now = self.world.time_s
        for kind, i, message in items:
            if kind == "control":
                if message.command == "start":
                    self.start(time.monotonic())
                else:
                    self.stopping = True
            elif kind == "cmd":
                self.commands_heard[i] += 1
                self.drivers[i].send_command(message)
            elif kind == "mode":
                self.commands_heard[i] += 1
                self.drivers[i].send_mode(message)
            elif kind == "status":
                status = dict(message.status)
                extras = status.pop("record", None) or {}
                self._score_odometry(i, status, extras)
                if isinstance(extras.get("tracking"), dict):
                    self.metrics.add_tracking(i, extras["tracking"])  # what is recorded below
                if (
                    self.localized_since[i] is None
                    and status.get("localization_sigma_m") is not None
                ):
                    self.localized_since[i] = float(status.get("time_s") or now)
                events = status.pop("events", None) or []
                if self.recorder is None:
                    continue
                self.recorder.status(i + 1, now, status)
                t_s = float(status.get("time_s") or now)
                record_status_extras(self.recorder, self.rejects, i + 1, t_s, extras)
                for t_s, text in events:
                    self.recorder.event(i + 1, float(t_s), str(text))

    def poll(self, mono_s: float) -> float:
        """Advance to ``mono_s``; returns the seconds until the next physics tick is due."""
        self.drain()
        if mono_s >= self._next_clock_mono:
            self._next_clock_mono = mono_s + 1.0 / CLOCK_HZ
            self.publish_clock()
        if not self.running or self.t0_mono is None:
            return 0.02
        target_s = mono_s - self.t0_mono
        behind_s = target_s - self.world.time_s
        if behind_s > MAX_CATCH_UP_S:
            skip = behind_s - self._dt
            self.t0_mono += skip  # the world's time runs slower than the wall for a moment
            self.lag_dropped_s += skip
            self.late_iterations += 1
            target_s = mono_s - self.t0_mono
        while self.world.time_s + self._dt <= target_s + 1e-9:
            self.drain()
            self.world.step(self._dt)
            for fault in self._link_faults:
                self.drivers[fault.drone - 1].set_link(
                    not (fault.t0_s <= self.world.time_s < fault.t1_s)
                )
            self._truth_history.append((self.world.time_s, self.world.truth_array().copy()))
            self._after_step()
        return max(0.0, self.t0_mono + self.world.time_s + self._dt - time.monotonic())

    def _after_step(self) -> None:
        now = self.world.time_s
        if now + 1e-9 >= self._next_navdata_s:
            self._next_navdata_s += 1.0 / NAVDATA_HZ
            for i, driver in enumerate(self.drivers):
                navdata = driver.navdata()
                if navdata is not None:
                    self._nav_pubs[i].put(codec.encode_seq(navdata))
            self._watchdog(now)
        if now + 1e-9 >= self._next_camera_s:
            self._next_camera_s += 1.0 / CAMERA_HZ
            for i, drone in enumerate(self._sim_drones):
                if self.world.flight_mode(i) in AIRBORNE and self.drivers[i].link_ok():
                    if drone.observation_source is not None:  # geometric: detections
                        observations = drone.observation_source.observe(now)
                        if observations is not None:
                            self._cam_pubs[i].put(codec.encode_seq(observations))
                    elif (frame := drone.driver.frame()) is not None:  # render: frames
                        self._cam_pubs[i].put(codec.encode_frame(frame.time_s, frame.image))
        if now + 1e-9 >= self._next_metrics_s:
            self._next_metrics_s += 1.0 / METRICS_HZ
            self._sample_metrics(now)
        if self.recorder is not None and now + 1e-9 >= self._next_record_s:
            self._next_record_s += 1.0 / RECORD_HZ
            self._record(now)

    def _sample_metrics(self, now: float) -> None:
        """Truth metrics as in sim; estimate errors scored separately (see ``_score_estimates``)."""
        airborne = airborne_mask(self.world)
        self.metrics.sample(
            now, self.world.truth_array(), airborne, [None] * self.n, [None] * self.n
        )
        self._score_estimates(airborne)

    def _truth_at(self, t_s: float) -> np.ndarray | None:
        history = self._truth_history
        if not history or t_s < history[0][0] - 1e-9 or t_s > history[-1][0] + 0.05:
            return None
        k = min(len(history) - 1, max(0, round((t_s - history[0][0]) * PHYSICS_HZ)))
        return history[k][1]

    def _score_estimates(self, airborne: np.ndarray) -> None:
        """A shared pose against the truth at its stamp (transport delay does not count as error),
        from the agent's first localized status on (before that the share is the pad/odometry)."""
        with self._lock:
            poses = list(self.latest_pose)
        for i, pose in enumerate(poses):
            since = self.localized_since[i]
            if pose is None or since is None or pose.seq == self._scored_seq[i] or not airborne[i]:
                continue
            if pose.stamp_s < since:
                continue
            truth = self._truth_at(pose.stamp_s)
            if truth is None:
                continue
            self._scored_seq[i] = pose.seq
            err = math.dist((pose.x, pose.y, pose.z), truth[i, :3])
            yaw_err = wrap_angle(pose.yaw_rad - float(truth[i, 3]))
            self.metrics.add_localization(i, err, yaw_err)

    def _score_odometry(self, i: int, status: dict, extras: dict) -> None:
        """The agent's odometry (5 Hz, in its status) against the truth at the status time."""
        pose = extras.get("odometry")
        t_s = status.get("time_s")
        if not isinstance(pose, list) or len(pose) < 3 or not isinstance(t_s, (int, float)):
            return
        if self.world.flight_mode(i) not in AIRBORNE:
            return
        truth = self._truth_at(float(t_s))
        if truth is None:
            return
        self.metrics.add_odometry(i, math.dist([float(v) for v in pose[:3]], truth[i, :3]))

    def _record(self, now: float) -> None:
        with self._lock:
            poses = list(self.latest_pose)
        for i, p in enumerate(poses):
            since = self.localized_since[i]
            estimate = p if p is not None and since is not None and p.stamp_s >= since else None
            if self.world.flight_mode(i) == FlightMode.LANDED and estimate is None:
                continue
            self.recorder.pose(i + 1, "truth", now, self.world.truth_pose(i))
            if estimate is not None:
                self.recorder.pose(
                    i + 1,
                    "localization",
                    estimate.stamp_s,
                    (estimate.x, estimate.y, estimate.z, estimate.yaw_rad, 0.0, 0.0),
                )

    def _watchdog(self, now: float) -> None:
        """The drone's own behaviour when its ground station goes quiet: hover, then land."""
        from imavctl.runtime.faults import SILENT_LAND_AFTER_S

        mono = time.monotonic()
        with self._lock:
            heard = list(self.pose_heard_mono)
        for i in range(self.n):
            heard_mono = heard[i]
            if heard_mono is None or self.world.flight_mode(i) not in AIRBORNE:
                self.silent_since[i] = None
                continue
            silent_s = mono - heard_mono
            if silent_s < AGENT_SILENT_HOVER_S:
                self.silent_since[i] = None
                continue
            since = self.silent_since[i]
            if since is None:
                self.silent_since[i] = now
                self.drivers[i].send_mode(ModeCommand.HOVER)
                self.watchdog_events.append(
                    {"t_s": round(now, 2), "drone": i + 1, "action": "hover (agent silent)"}
                )
                if self.recorder is not None:
                    self.recorder.event(i + 1, now, "world: agent silent, drone hovers", "warning")
            elif (
                now - since >= SILENT_LAND_AFTER_S
                and self.world.flight_mode(i) != FlightMode.LANDING
            ):
                self.drivers[i].send_mode(ModeCommand.LAND)
                self.watchdog_events.append(
                    {"t_s": round(now, 2), "drone": i + 1, "action": "land (agent silent)"}
                )
                self.silent_since[i] = now + 1e9  # once

    def clock_time_s(self) -> float:
        return self.world.time_s

    def report(self) -> dict:
        m = self.metrics
        per_drone = []
        for i in range(self.n):
            entry = dict(m.per_drone(i))
            entry["id"] = i + 1
            entry["collisions"] = m.collisions_of(i)
            entry["battery_final_pct"] = float(self.world.battery_pct(i))
            entry["final_flight_mode"] = FlightMode(self.world.flight_mode(i)).value
            entry["pose_messages_heard_by_world"] = self.poses_heard[i]
            entry["commands_heard_by_world"] = self.commands_heard[i]
            per_drone.append(entry)
        return {
            "sim_time_s": self.world.time_s,
            **m.swarm_summary(),
            "clock_lag_dropped_s": self.lag_dropped_s,
            "late_iterations": self.late_iterations,
            "messages_rejected": self.rejects.count,
            "rejected_messages": self.rejects.counts(),
            "watchdog_events": self.watchdog_events[:100],
            "faults": [f.spec for f in self.faults],
            "camera": self.camera_mode,
            "recorded": self.recorder is not None,
            "per_drone": per_drone,
        }
