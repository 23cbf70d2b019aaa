"""The launcher of ``imavctl run``: a World process and one agent process per drone, over Zenoh.

Children run in their own process groups (the terminal's Ctrl-C reaches only the launcher,
which lands the swarm in order) and watch the launcher's pid, so they leave if it dies. Every
exit path (normal end, Ctrl-C, exception, interpreter exit) ends them: terminate, wait, kill.

The run's bus (``imavctl.comms.router``: a process that only routes) is the one Zenoh router and
the only listener (loopback, a port the OS picks, unless ``--listen``); the launcher creates
fresh credentials for every identity of the run (bus, world, operator, agent<N>;
``imavctl.comms.security``), hands each child its own in a 0600 file named by an environment
variable, and starts the world and the agents only once the bus listens (it reads the bound
endpoint back from a file the bus writes), so a busy port fails before anything flies.

The launcher is a client too (identity ``operator``): it hears every status (for the live view),
sends ``start`` and ``stop`` to the world and operator commands to agents, and assembles the
report from the agents' summaries and the world's ground truth, with the same schema as
``sim``'s report.json.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from imavctl.comms import codec
from imavctl.comms.codec import OperatorCommand, WorldControl
from imavctl.comms.security import (
    BUS_USER,
    OPERATOR_USER,
    WORLD_USER,
    RunCredentials,
    agent_user,
)
from imavctl.comms.zenoh_bus import (
    RejectCounter,
    RejectedMessage,
    check_swarm,
    drone_of_key,
    key,
    open_client,
    subscribe_decoded,
)
from imavctl.errors import ImavError, UsageError
from imavctl.runtime.children import Child, end_children, endpoints, spawn_child, wait_listening
from imavctl.runtime.run_options import RunOptions, agent_argv, require_pads, world_server_argv
from imavctl.runtime.run_report import run_report
from imavctl.runtime.world_clock import WorldClockFollower

# Start-up deadlines only catch hangs: the world and the agents say they are ready (the world's
# first clock, each agent's first status) once their imports and kernels are loaded, which on a
# loaded machine after a kernel change (a cold numba compile) can take minutes.
READY_TIMEOUT_S = 600.0
START_TIMEOUT_S = 120.0  # the world is up and polls its control key: only a hang takes this long
STOP_TIMEOUT_S = 5.0
LAND_ALL_TIMEOUT_S = 30.0
LAND_ALL_REPEAT_S = 1.0  # Ctrl-C's land is sent again this often until every drone is down
EXIT_DEADLINE_S = 15.0  # after their summaries, children exit on their own; this only catches hangs
WORLD_LISTEN_TIMEOUT_S = 120.0  # the bus imports only zenoh: this only catches a hang


_LIVE: list[SwarmLauncher] = []


def _cleanup_all() -> None:
    for launcher in list(_LIVE):
        end_children(launcher.children)


atexit.register(_cleanup_all)


class SwarmLauncher:
    """Start, watch and stop one run. Use as a context manager: leaving it ends every child."""

    def __init__(self, options: RunOptions):
        from imavctl.dsl.compiler import load_mission

        self.options = options
        check_swarm(options.swarm)
        self.graph, self.arena = load_mission(options.mission, options.arena)
        require_pads(self.arena, options.drones)
        from imavctl.runtime.faults import AGENT_FAULTS, WORLD_FAULTS, parse_faults

        self.faults = parse_faults(options.faults, options.drones)
        if options.camera not in ("geometric", "render"):
            raise UsageError(f"--camera must be 'geometric' or 'render', not {options.camera!r}")
        if options.controller is not None:
            from imavctl.agent.controller_profile import load_controller_profile

            # a bad profile fails here, with its key path
            load_controller_profile(options.controller)
        self._world_faults = [f.spec for f in self.faults if f.kind in WORLD_FAULTS]
        self._agent_faults = [f.spec for f in self.faults if f.kind in AGENT_FAULTS]
        if options.fleet is not None and self._world_faults:
            raise UsageError(
                f"--fault {self._world_faults[0]} acts on the simulated World; a --fleet run has none",
                hint="fleet runs take the agents' faults (silent, loss, latency) only",
            )
        if options.foxglove is not None and not (options.record and options.out_dir is not None):
            raise UsageError(
                "--foxglove serves what is recorded: --no-record and --foxglove conflict"
            )
        bad = sorted(i for i in options.external if not 1 <= i <= options.drones)
        if bad:
            raise UsageError(
                f"--external {bad[0]} is not a drone of this run (1..{options.drones})"
            )
        # the world binds this (port 0: the OS picks a free one, read back once it listens)
        self.listen_endpoint = options.listen or "tcp/127.0.0.1:0"
        self.world_endpoint = self.listen_endpoint
        self.connect_endpoint = self.listen_endpoint
        self.credentials: RunCredentials | None = None
        self.external_credentials: dict[int, Path] = {}
        self.children: list[Child] = []
        self.session: Any = None
        self._lock = threading.Lock()
        self.statuses: dict[int, dict] = {}
        self.status_mono: dict[int, float] = {}
        self.drone_reports: dict[int, dict] = {}  # each drone's own mode and altitude (navdata)
        self.summaries: dict[int, dict] = {}
        self.summary_pids: dict[int, int] = {}
        self.world_report: dict | None = None
        self.clock: codec.WorldClock | None = None
        self._clock_follower = WorldClockFollower()
        self.rejects = RejectCounter("launcher")
        self.started_mono: float | None = None
        self.wall_start = time.perf_counter()
        self.timed_out = False
        self.stop_reason = ""
        self.landing_all = False
        self._subs: list[Any] = []
        self._foxglove_ready: Path | None = None
        self._operator_pubs: dict[str, Any] = {}

    # ---- children ---------------------------------------------------------------------------
    def _spawn(self, name: str, drone_id: int | None, argv: list[str], credentials: Path) -> Child:
        child = spawn_child(name, drone_id, argv, self.options.out_dir, credentials)
        self.children.append(child)
        return child

    def start(self) -> None:
        o = self.options
        _LIVE.append(self)
        if o.out_dir is not None:
            o.out_dir.mkdir(parents=True, exist_ok=True)
        py = sys.executable
        parent = str(os.getpid())
        self.credentials = creds = RunCredentials(o.drones)
        ready_file = creds.dir / "bus.ready"
        bus_argv = [py, "-m", "imavctl.comms.router", "--listen", self.listen_endpoint]
        bus_argv += ["--swarm", o.swarm, "--drones", str(o.drones), "--ready-file", str(ready_file)]
        bus = self._spawn("bus", None, [*bus_argv, "--parent-pid", parent], creds.path(BUS_USER))
        # until the bus has bound its endpoint (it writes the locators it listens on)
        locators = wait_listening(bus, ready_file, self.listen_endpoint, WORLD_LISTEN_TIMEOUT_S)
        self.connect_endpoint, self.world_endpoint = endpoints(self.listen_endpoint, locators)
        from imavctl.jit import warm_up

        # compile (or load) every kernel once here: the world and N agents then load them from
        # the cache instead of all compiling the same kernels at once (minutes on a loaded machine)
        warm_up()
        world_argv = world_server_argv(py, o, self.connect_endpoint, parent, self._world_faults)
        if o.foxglove is not None:  # the recording process serves its channels live
            self._foxglove_ready = creds.dir / "foxglove.ready"
            world_argv += ["--foxglove", f"{o.foxglove[0]}:{o.foxglove[1]}"]
            world_argv += ["--foxglove-ready", str(self._foxglove_ready)]
        self._spawn("world", None, world_argv, creds.path(WORLD_USER))
        for i in range(1, o.drones + 1):
            if i in o.external:
                where = (o.out_dir or Path.cwd()) / "credentials"
                self.external_credentials[i] = creds.export(agent_user(i), where)
                print(
                    f"agent {i} runs elsewhere: give it --connect {self.world_endpoint} and "
                    f"--credentials {self.external_credentials[i]} (copy that file privately)",
                    file=sys.stderr,
                )
                continue
            argv = agent_argv(py, o, i, self.connect_endpoint, parent, self._agent_faults)
            self._spawn(f"agent{i}", i, argv, creds.path(agent_user(i)))
        self.session = open_client([self.connect_endpoint], creds.credentials(OPERATOR_USER))
        s = self.session
        inputs: list[tuple[str, str, str, Callable[[str, Any], None]]] = [
            ("*", "status", "status", self._on_status),
            ("*", "summary", "summary", self._on_summary),
            ("world", "clock", "clock", self._on_clock),
            ("*", "navdata", "navdata", self._on_navdata),  # each drone's own report (live view)
            ("world", "report", "world_report", self._on_report),
        ]
        self._subs = [
            subscribe_decoded(s, key(o.swarm, leaf, topic), kind, handler, self.rejects)
            for leaf, topic, kind, handler in inputs
        ]
        self._control_pub = s.declare_publisher(key(o.swarm, "world", "control"))

    def foxglove_url(self) -> str | None:
        """``ws://host:port`` of the live Foxglove view once the world serves it (``foxglove``)."""
        if self._foxglove_ready is None:
            return None
        from imavctl.record.live import read_live_url

        return read_live_url(self._foxglove_ready)

    # ---- inputs -------------------------------------------------------------------------------
    def _on_status(self, key_expr: str, message: codec.AgentStatusMessage) -> None:
        drone = drone_of_key(key_expr)
        if drone is None or drone != message.status.get("drone_id"):
            raise RejectedMessage(
                "wrong_key", f"status on {key_expr} names drone {message.status.get('drone_id')}"
            )
        if not 1 <= drone <= self.options.drones:
            raise RejectedMessage("unknown_drone", f"status of drone {drone}")
        with self._lock:
            self.statuses[drone] = message.status
            self.status_mono[drone] = time.monotonic()

    def _on_navdata(self, key_expr: str, message: Any) -> None:
        drone = drone_of_key(key_expr)
        if drone is not None and 1 <= drone <= self.options.drones:
            with self._lock:
                self.drone_reports[drone] = {
                    "drone_mode": message.mode.value,
                    "drone_altitude_m": float(message.altitude_m),
                }

    def _on_summary(self, key_expr: str, message: codec.AgentSummaryMessage) -> None:
        if drone_of_key(key_expr) != message.drone_id:
            raise RejectedMessage("wrong_key", f"summary of drone {message.drone_id} on {key_expr}")
        if not 1 <= message.drone_id <= self.options.drones:
            raise RejectedMessage("unknown_drone", f"summary of drone {message.drone_id}")
        with self._lock:
            self.summaries[message.drone_id] = message.summary
            self.summary_pids[message.drone_id] = message.pid

    def _on_clock(self, key_expr: str, message: codec.WorldClock) -> None:
        self._clock_follower.on_clock(key_expr, message)  # a forged jump (time 1000) raises
        self.clock = message

    def _on_report(self, _key: str, message: codec.WorldReportMessage) -> None:
        self.world_report = message.report

    # ---- control ------------------------------------------------------------------------------
    def snapshot(self) -> tuple[dict[int, dict], dict[int, float]]:
        """Latest status per drone and its age in seconds (for the live view)."""
        now = time.monotonic()
        with self._lock:
            statuses = {
                i: {**st, **self.drone_reports.get(i, {})} for i, st in self.statuses.items()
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
                    f"the {child.name} process exited (code {child.process.returncode})",
                    hint=child.log_hint(),
                )

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S, tick: Any = None) -> None:
        """Until the world has sent its clock and every agent (local and external) a status: each
        sends them only once its kernels are loaded. The deadline only catches a hang."""
        end = time.monotonic() + timeout_s
        want = set(range(1, self.options.drones + 1))
        while time.monotonic() < end:
            self.check_children()
            for child in self.children:
                if child.drone_id is not None and not child.alive():
                    raise ImavError(
                        f"agent {child.drone_id} exited before the start (code {child.process.returncode})",
                        hint=child.log_hint(),
                    )
            with self._lock:
                have = set(self.statuses)
            if want <= have and self.clock is not None:
                return
            if tick is not None:
                tick()
            time.sleep(0.05)
        if self.clock is None:
            world = next(c for c in self.children if c.name == "world")
            raise ImavError(
                f"the world did not come up within {timeout_s:.0f} s (no clock heard)",
                hint=world.log_hint(),
            )
        missing = sorted(want - set(self.statuses))
        raise ImavError(
            f"agents {missing} did not report within {timeout_s:.0f} s",
            hint=f"external agents must connect to {self.connect_endpoint} with --swarm {self.options.swarm}",
        )

    def start_clock(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Send ``start`` until the world's clock runs (call after ``wait_ready``)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self._control_pub.put(codec.encode_seq(WorldControl("start")))
            time.sleep(0.1)
            clock = self.clock
            if clock is not None and clock.running:
                self.started_mono = time.monotonic()
                self.wall_start = time.perf_counter()
                return
            self.check_children()
        world = next(c for c in self.children if c.name == "world")
        raise ImavError(
            f"the world did not start its clock within {timeout_s:.0f} s of the start command",
            hint=world.log_hint(),
        )

    def operator(self, target: int | None, command: str) -> None:
        """land | emergency to one drone (1-based) or to all (target None)."""
        leaf = "all" if target is None else str(target)
        pub = self._operator_pubs.get(leaf)
        if pub is None:
            pub = self._operator_pubs[leaf] = self.session.declare_publisher(
                key(self.options.swarm, leaf, "operator")
            )
        pub.put(codec.encode_seq(OperatorCommand(command)))  # reliable transport: once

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
            self._control_pub.put(codec.encode_seq(WorldControl("stop")))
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
        # the children have said goodbye: let them exit 0 on their own; the deadline catches hangs
        end = time.monotonic() + EXIT_DEADLINE_S
        for child in self.children:
            if child.alive() and (child.name == "world" or child.drone_id in have):
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.process.wait(timeout=max(0.05, end - time.monotonic()))
        end_children(self.children)

    def close(self) -> None:
        end_children(self.children)
        if self.credentials is not None:
            self.credentials.close()  # the external agents' copies stay in DIR/credentials
            self.credentials = None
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
        return run_report(self)
