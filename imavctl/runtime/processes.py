"""The launcher of ``imavctl run``: a World process and one agent process per drone, over Zenoh.

Children run in their own process groups (the terminal's Ctrl-C reaches only the launcher,
which lands the swarm in order) and watch the launcher's pid, so they leave if it dies. Every
exit path (normal end, Ctrl-C, exception, interpreter exit) ends them: terminate, wait, kill.

The launcher is a Zenoh peer too: it hears every status (for the live view), sends ``start``
and ``stop`` to the world and operator commands to agents, and assembles the report from the
agents' summaries and the world's ground truth, with the same schema as ``sim``'s report.json.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from imavctl.comms import codec
from imavctl.comms.codec import OperatorCommand, WorldControl
from imavctl.comms.zenoh_bus import (
    RejectCounter,
    check_swarm,
    drone_of_key,
    free_port,
    key,
    open_session,
    subscribe_decoded,
)
from imavctl.errors import ImavError, UsageError

READY_TIMEOUT_S = 60.0  # agents import numpy/opencv/casadi and build the roadmap: slow on 2 cores
STOP_TIMEOUT_S = 5.0
TERMINATE_GRACE_S = 5.0
LAND_ALL_TIMEOUT_S = 30.0


def wait_port(host: str, port: int, timeout_s: float, alive: Any = None) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if alive is not None and not alive():
            return False
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


@dataclass
class RunOptions:
    mission: Path
    arena: Path | None = None
    drones: int = 1
    duration_s: float | None = None
    seed: int = 0
    stagger_s: float = 15.0
    swarm: str = "swarm"
    listen: str | None = None  # world endpoint; default tcp/127.0.0.1:<free port>
    out_dir: Path | None = None
    record: bool = True
    external: set[int] = field(default_factory=set)  # drone ids whose agents run elsewhere
    timeout_s: float | None = None
    faults: list[str] = field(
        default_factory=list
    )  # --fault specs (checked against the run's drones)
    camera: str = "geometric"  # or "render": frames over Zenoh, ArUco in the agents
    controller: Path | None = None  # controller profile TOML for every agent


@dataclass
class Child:
    name: str
    drone_id: int | None
    process: subprocess.Popen
    log_path: Path | None

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None


_LIVE: list[SwarmLauncher] = []


def _cleanup_all() -> None:
    for launcher in list(_LIVE):
        launcher.kill_children()


atexit.register(_cleanup_all)


class SwarmLauncher:
    """Start, watch and stop one run. Use as a context manager: leaving it ends every child."""

    def __init__(self, options: RunOptions):
        from imavctl.dsl.compiler import load_mission

        self.options = options
        check_swarm(options.swarm)
        self.graph, self.arena = load_mission(options.mission, options.arena)
        if options.drones > len(self.arena.pads):
            raise UsageError(
                f"arena {self.arena.name!r} has {len(self.arena.pads)} take-off pads, --drones {options.drones} needs more",
                hint="add take-off pads to the arena file (one pads table per drone) or fly fewer drones",
            )
        from imavctl.runtime.faults import AGENT_FAULTS, WORLD_FAULTS, parse_faults

        self.faults = parse_faults(options.faults, options.drones)
        if options.camera not in ("geometric", "render"):
            raise UsageError(f"--camera must be 'geometric' or 'render', not {options.camera!r}")
        if options.controller is not None:
            from imavctl.agent.controller_profile import load_controller_profile

            load_controller_profile(
                options.controller
            )  # a bad profile fails here, with its key path
        self._world_faults = [f.spec for f in self.faults if f.kind in WORLD_FAULTS]
        self._agent_faults = [f.spec for f in self.faults if f.kind in AGENT_FAULTS]
        bad = sorted(i for i in options.external if not 1 <= i <= options.drones)
        if bad:
            raise UsageError(
                f"--external {bad[0]} is not a drone of this run (1..{options.drones})"
            )
        if options.listen is None:
            self.port = free_port()
            self.world_endpoint = f"tcp/127.0.0.1:{self.port}"
        else:
            self.world_endpoint = options.listen
            self.port = int(options.listen.rsplit(":", 1)[1])
        host = self.world_endpoint.split("/", 1)[1].rsplit(":", 1)[0]
        self.connect_endpoint = (
            f"tcp/127.0.0.1:{self.port}" if host in ("0.0.0.0", "[::]") else self.world_endpoint
        )
        self.children: list[Child] = []
        self.session: Any = None
        self._lock = threading.Lock()
        self.statuses: dict[int, dict] = {}
        self.status_mono: dict[int, float] = {}
        self.drone_reports: dict[int, tuple[str, float]] = {}  # navdata: (mode, altitude_m)
        self.summaries: dict[int, dict] = {}
        self.summary_pids: dict[int, int] = {}
        self.world_report: dict | None = None
        self.clock: codec.WorldClock | None = None
        self.rejects = RejectCounter("launcher")
        self.started_mono: float | None = None
        self.wall_start = time.perf_counter()
        self.timed_out = False
        self.stop_reason = ""
        self.landing_all = False
        self._subs: list[Any] = []
        self._operator_pubs: dict[str, Any] = {}

    # ---- children ---------------------------------------------------------------------------
    def _spawn(self, name: str, drone_id: int | None, argv: list[str]) -> Child:
        log_path = None
        out = subprocess.DEVNULL
        if self.options.out_dir is not None:
            log_path = self.options.out_dir / f"{name}.log"
            out = open(log_path, "wb")
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        process = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
        )
        if out is not subprocess.DEVNULL:
            out.close()
        child = Child(name, drone_id, process, log_path)
        self.children.append(child)
        return child

    def start(self) -> None:
        o = self.options
        _LIVE.append(self)
        if o.out_dir is not None:
            o.out_dir.mkdir(parents=True, exist_ok=True)
        py = sys.executable
        parent = str(os.getpid())
        world_argv = [
            py,
            "-m",
            "imavctl.runtime.world_server",
            "--mission",
            str(o.mission),
            "--drones",
            str(o.drones),
            "--seed",
            str(o.seed),
            "--swarm",
            o.swarm,
            "--listen",
            self.world_endpoint,
            "--parent-pid",
            parent,
        ]
        if o.arena is not None:
            world_argv += ["--arena", str(o.arena)]
        if o.record and o.out_dir is not None:
            world_argv += ["--record", str(o.out_dir / "run.mcap")]
        for spec in self._world_faults:
            world_argv += ["--fault", spec]
        world_argv += ["--camera", o.camera]
        world = self._spawn("world", None, world_argv)
        for i in range(1, o.drones + 1):
            if i in o.external:
                continue
            argv = [
                py,
                "-m",
                "imavctl.cli.main",
                "agent",
                "--id",
                str(i),
                "--mission",
                str(o.mission),
                "--swarm",
                o.swarm,
                "--connect",
                self.connect_endpoint,
                "--launch-at",
                repr(self.launch_s(i)),
                "--parent-pid",
                parent,
            ]
            if o.arena is not None:
                argv += ["--arena", str(o.arena)]
            for spec in self._agent_faults:
                argv += ["--fault", spec]
            argv += ["--seed", str(o.seed)]
            if o.controller is not None:
                argv += ["--controller", str(o.controller)]
            self._spawn(f"agent{i}", i, argv)
        host = self.connect_endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
        if not wait_port(host, self.port, 30.0, world.alive):
            raise ImavError(
                f"the world process did not start listening on {self.world_endpoint}",
                hint=self._log_hint(world),
            )
        self.session = open_session(connect=[self.connect_endpoint], listen=["tcp/127.0.0.1:0"])
        s = self.session
        self._subs = [
            subscribe_decoded(
                s, key(o.swarm, "*", "status"), "status", self._on_status, self.rejects
            ),
            subscribe_decoded(
                s, key(o.swarm, "*", "summary"), "summary", self._on_summary, self.rejects
            ),
            subscribe_decoded(
                s, key(o.swarm, "world", "clock"), "clock", self._on_clock, self.rejects
            ),
            # what each drone itself reports, for the live view (its agent may be silent)
            subscribe_decoded(
                s, key(o.swarm, "*", "navdata"), "navdata", self._on_navdata, self.rejects
            ),
            subscribe_decoded(
                s, key(o.swarm, "world", "report"), "world_report", self._on_report, self.rejects
            ),
        ]
        self._control_pub = s.declare_publisher(key(o.swarm, "world", "control"))

    def launch_s(self, drone_id: int) -> float:
        return (drone_id - 1) * self.options.stagger_s

    def _log_hint(self, child: Child) -> str:
        if child.log_path is not None and child.log_path.exists():
            tail = child.log_path.read_text(errors="replace").strip().splitlines()[-3:]
            return f"see {child.log_path}: " + " | ".join(tail)
        return "run with --out DIR to keep the child processes' logs"

    # ---- inputs -------------------------------------------------------------------------------
    def _on_status(self, key_expr: str, message: codec.AgentStatusMessage) -> None:
        drone = drone_of_key(key_expr)
        if drone is None or drone != message.status.get("drone_id"):
            raise codec.MessageError(
                f"status on {key_expr} names drone {message.status.get('drone_id')}"
            )
        with self._lock:
            self.statuses[drone] = message.status
            self.status_mono[drone] = time.monotonic()

    def _on_navdata(self, key_expr: str, message: Any) -> None:
        drone = drone_of_key(key_expr)
        if drone is not None and 1 <= drone <= self.options.drones:
            with self._lock:
                self.drone_reports[drone] = (message.mode.value, float(message.altitude_m))

    def _on_summary(self, key_expr: str, message: codec.AgentSummaryMessage) -> None:
        with self._lock:
            self.summaries[message.drone_id] = message.summary
            self.summary_pids[message.drone_id] = message.pid

    def _on_clock(self, _key: str, message: codec.WorldClock) -> None:
        self.clock = message

    def _on_report(self, _key: str, message: codec.WorldReportMessage) -> None:
        self.world_report = message.report

    # ---- control ------------------------------------------------------------------------------
    def snapshot(self) -> tuple[dict[int, dict], dict[int, float]]:
        """Latest status per drone and its age in seconds (for the live view)."""
        now = time.monotonic()
        with self._lock:
            statuses = {
                i: {
                    **st,
                    "drone_mode": self.drone_reports[i][0],
                    "drone_altitude_m": self.drone_reports[i][1],
                }
                if i in self.drone_reports
                else st
                for i, st in self.statuses.items()
            }
            return statuses, {i: now - t for i, t in self.status_mono.items()}

    def check_children(self) -> None:
        for child in self.children:
            if child.drone_id is None and not child.alive() and self.stop_reason == "":
                if self.started_mono is not None:
                    # mid-run: stop and still write report.json (run.mcap keeps what was synced)
                    self.stop_reason = f"world died (exit code {child.process.returncode})"
                    return
                raise ImavError(
                    f"the world process exited (code {child.process.returncode})",
                    hint=self._log_hint(child),
                )

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S, tick: Any = None) -> None:
        """Until every agent (local and external) has sent a status."""
        end = time.monotonic() + timeout_s
        want = set(range(1, self.options.drones + 1))
        while time.monotonic() < end:
            self.check_children()
            for child in self.children:
                if child.drone_id is not None and not child.alive():
                    raise ImavError(
                        f"agent {child.drone_id} exited before the start (code {child.process.returncode})",
                        hint=self._log_hint(child),
                    )
            with self._lock:
                have = set(self.statuses)
            if want <= have:
                return
            if tick is not None:
                tick()
            time.sleep(0.05)
        missing = sorted(want - set(self.statuses))
        raise ImavError(
            f"agents {missing} did not report within {timeout_s:.0f} s",
            hint=f"external agents must connect to {self.connect_endpoint} with --swarm {self.options.swarm}",
        )

    def start_clock(self, timeout_s: float = 10.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self._control_pub.put(codec.encode(WorldControl("start")))
            time.sleep(0.1)
            clock = self.clock
            if clock is not None and clock.running:
                self.started_mono = time.monotonic()
                self.wall_start = time.perf_counter()
                return
            self.check_children()
        raise ImavError("the world did not start its clock")

    def operator(self, target: int | None, command: str) -> None:
        """land | emergency to one drone (1-based) or to all (target None)."""
        leaf = "all" if target is None else str(target)
        pub = self._operator_pubs.get(leaf)
        if pub is None:
            pub = self._operator_pubs[leaf] = self.session.declare_publisher(
                key(self.options.swarm, leaf, "operator")
            )
        pub.put(codec.encode(OperatorCommand(command)))  # reliable transport: once

    def land_all(self) -> None:
        self.landing_all = True
        self.operator(None, "land")

    def mission_time_s(self) -> float:
        clock = self.clock
        if clock is None or not clock.running or self.started_mono is None:
            return 0.0
        return clock.time_s

    def limit_s(self) -> float:
        if self.options.duration_s is not None:
            return self.options.duration_s
        if self.options.timeout_s is not None:
            return self.options.timeout_s
        from imavctl.runtime.lockstep import SimOptions, safety_timeout_s

        return safety_timeout_s(
            self.graph, SimOptions(drones=self.options.drones, stagger_s=self.options.stagger_s)
        )

    def done(self) -> bool:
        """True once the run should stop: duration/timeout, every agent finished or gone."""
        self.check_children()
        if self.stop_reason.startswith("world died"):
            return True
        t = self.mission_time_s()
        if t >= self.limit_s():
            self.timed_out = self.options.duration_s is None
            self.stop_reason = "duration" if self.options.duration_s is not None else "timeout"
            return True
        statuses, ages = self.snapshot()
        finished = 0
        for i in range(1, self.options.drones + 1):
            st = statuses.get(i)
            gone = self._agent_gone(i, ages.get(i, math.inf))
            if gone or (st is not None and st.get("finished")):
                finished += 1
        if finished == self.options.drones:
            self.stop_reason = (
                "all landed" if not self.landing_all else "landed on operator request"
            )
            return True
        return False

    def _agent_gone(self, drone_id: int, status_age_s: float) -> bool:
        for child in self.children:
            if child.drone_id == drone_id:
                return not child.alive()
        return status_age_s > 10.0  # an external agent silent for 10 s

    def stop(self) -> None:
        """Stop the world, collect the summaries and the world's report, end the processes."""
        if not self.stop_reason:
            self.stop_reason = "stopped"
        end = time.monotonic() + STOP_TIMEOUT_S
        while time.monotonic() < end:
            self._control_pub.put(codec.encode(WorldControl("stop")))
            time.sleep(0.1)
            with self._lock:
                have = set(self.summaries)
            _statuses, ages = self.snapshot()
            # summaries to wait for: agents alive and heard lately (a frozen one will not answer)
            expected = {
                c.drone_id
                for c in self.children
                if c.drone_id is not None and c.alive() and ages.get(c.drone_id, math.inf) < 2.0
            }
            expected |= {i for i in self.options.external if ages.get(i, math.inf) < 2.0}
            if self.world_report is not None and expected <= have:
                break
        self.wall_time_s = time.perf_counter() - self.wall_start
        self.kill_children()

    def kill_children(self) -> None:
        """Terminate every child's process group, wait, then kill what is left."""
        for child in self.children:
            if child.alive():
                _signal_group(child.process, signal.SIGTERM)
                _signal_group(child.process, signal.SIGCONT)  # a frozen (SIGSTOP) child must see it
        end = time.monotonic() + TERMINATE_GRACE_S
        for child in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=max(0.05, end - time.monotonic()))
        for child in self.children:
            if child.alive():
                _signal_group(child.process, signal.SIGKILL)
                _signal_group(child.process, signal.SIGCONT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.process.wait(timeout=2.0)
            else:
                _signal_group(child.process, signal.SIGKILL)  # stragglers of a dead leader

    def close(self) -> None:
        self.kill_children()
        if self.session is not None:
            for entity in self._subs:
                with contextlib.suppress(Exception):
                    entity.undeclare()
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None
        if self in _LIVE:
            _LIVE.remove(self)

    def __enter__(self) -> SwarmLauncher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- report -------------------------------------------------------------------------------
    def report(self) -> dict:
        """The same schema as sim's report.json, plus per_drone[].pid (and runtime: run)."""
        from imavctl import __version__
        from imavctl.runtime.lockstep import REPORT_SCHEMA_VERSION

        world = self.world_report or {}
        world_drones = {d.get("id"): d for d in world.get("per_drone", [])}
        statuses, _ages = self.snapshot()
        per_drone = []
        for i in range(1, self.options.drones + 1):
            summary = dict(self.summaries.get(i) or {})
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
            entry["launch_time_s"] = self.launch_s(i)
            entry.setdefault("unknown_poles", [])
            child = next((c for c in self.children if c.drone_id == i), None)
            entry["pid"] = self.summary_pids.get(
                i, child.pid if child is not None else status.get("pid")
            )
            entry["summary_received"] = i in self.summaries
            entry["exit_code"] = child.process.returncode if child is not None else None
            per_drone.append(entry)
        completion = [
            d["completion_time_s"] for d in per_drone if d.get("completion_time_s") is not None
        ]
        sim_time = world.get("sim_time_s", self.mission_time_s())
        wall = getattr(self, "wall_time_s", time.perf_counter() - self.wall_start)
        sent = sum(d.get("bus_poses_published", 0) for d in per_drone)
        return {
            "schema_version": REPORT_SCHEMA_VERSION,
            "imavctl_version": __version__,
            "mission": self.graph.mission,
            "arena": self.arena.name,
            "seed": self.options.seed,
            "drones": self.options.drones,
            "camera": self.options.camera,
            "localization": True,
            "faults": [f.spec for f in self.faults],
            "sim_time_s": sim_time,
            "wall_time_s": wall,
            "real_time_factor": sim_time / wall if wall > 0 else None,
            "timed_out": self.timed_out,
            "all_missions_completed": all(d["mission_completed"] for d in per_drone),
            "makespan_s": max(completion) if completion else None,
            "collisions": world.get("collisions"),
            "drone_drone_collisions": world.get("drone_drone_collisions"),
            "collision_events": world.get("collision_events", []),
            "min_separation_m": world.get("min_separation_m"),
            "pose_messages_sent": sent,
            "pose_messages_dropped": None,  # not observable over a real network
            "per_drone": per_drone,
            "runtime": "run",
            "transport": "zenoh",
            "world_endpoint": self.world_endpoint,
            "world_pid": next((c.pid for c in self.children if c.drone_id is None), None),
            "stop_reason": self.stop_reason,
            "world": {k: v for k, v in world.items() if k != "per_drone"},
            "launcher_messages_rejected": self.rejects.count,
        }


def _signal_group(process: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(process.pid, sig)  # start_new_session: the child leads its own group
    except (ProcessLookupError, PermissionError):
        pass
