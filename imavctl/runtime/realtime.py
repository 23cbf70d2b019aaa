"""The realtime runtime: one agent process on the wall clock, talking Zenoh (``imavctl agent``).

The clock is the world's, followed from its heartbeats (runtime/world_clock.py).
The agent is the same ``Agent`` as in ``sim``; it steps when ``now >= agent.next_due_s``.

Publishes its status at 5 Hz on ``imav/<swarm>/<id>/status`` (before the start too: that is how
the launcher sees it is ready), obeys ``land``/``emergency`` on ``<id>/operator`` and
``all/operator``. SIGTERM/SIGINT: land, then exit once landed (a second signal exits at once).
At the end it publishes its summary (``<id>/summary``) and closes the session.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from imavctl.agent.status import agent_status, agent_summary
from imavctl.analysis.metrics import FlightPhases, tracking_sample, unknown_pole_errors
from imavctl.comms import codec
from imavctl.comms.codec import AgentStatusMessage, AgentSummaryMessage, OperatorCommand
from imavctl.comms.security import BusCredentials
from imavctl.comms.zenoh_bus import (
    DEFAULT_PORT,
    RejectCounter,
    ZenohBus,
    key,
    merge_counts,
    open_client,
    open_session,
    subscribe_decoded,
)
from imavctl.messages import AIRBORNE_MODES, FlightMode
from imavctl.runtime.agent_watchdog import DriverGuard, landing_here_is_safe
from imavctl.runtime.faults import (
    FaultyPublisher,
    agent_link_quality,
    freeze_windows,
    parse_faults,
    silent_from_s,
)
from imavctl.runtime.sim_record import RecordState, record_extras
from imavctl.runtime.world_clock import WorldClockFollower

log = logging.getLogger("imavctl.agent")

STATUS_HZ = 5.0
WORLD_SILENT_S = 10.0  # world heartbeat lost this long (after the start): land and leave
LAND_TIMEOUT_S = 30.0  # after a signal: give up waiting for the landing
MAX_SLEEP_S = 0.02
FROZEN_GAP_S = 1.0  # the loop did not run this long: this process was stopped (or starved)


@dataclass
class AgentProcessOptions:
    drone_id: int
    mission: Path
    arena: Path | None = None
    swarm: str = "swarm"
    connect: list[str] = field(default_factory=lambda: [f"tcp/127.0.0.1:{DEFAULT_PORT}"])
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    launch_s: float = 0.0  # mission time at which this agent starts (the stagger)
    parent_pid: int | None = None  # exit if this process (the launcher) goes away
    use_localization: bool = True
    # --fault specs; this process applies silent/loss/latency
    faults: list[str] = field(default_factory=list)
    seed: int = 0  # of the injected pose loss and jitter
    controller: Path | None = None  # controller profile TOML (imavctl tune); None: default
    credentials: BusCredentials | None = None  # None: an unauthenticated peer (loopback only)
    fleet: Path | None = None  # fleet file: fly this id's real drone through its driver


class AgentProcess:
    """One agent's loop; ``run()`` returns the exit code. Separate from ``main`` for tests."""

    def __init__(self, options: AgentProcessOptions):
        self.options = options
        self.clock = WorldClockFollower()
        self._operator: deque[str] = deque()
        self._signals = 0
        self.rejects = RejectCounter(f"drone {options.drone_id} control")
        self.exit_reason = ""
        self._launched = False
        self._events_sent = 0
        self._record = RecordState()  # what this agent's record already holds
        self.silent_from_s: float | None = None  # --fault silent:D@T for this drone
        self.freezes: list[tuple[float, float]] = []  # --fault freeze:D@T0-T1 for this drone
        self.silenced = False
        self._grounded_logged = False
        self.guard = DriverGuard(None, options.drone_id)  # replaced once the driver is open
        self._guard_logged = False

    def _on_operator(self, _key: str, message: OperatorCommand) -> None:
        self._operator.append(message.command)

    def request_stop(self, *_args: Any) -> None:
        self._signals += 1

    def run(self) -> int:
        from imavctl.agent.agent import Agent
        from imavctl.agent.agent_config import AgentConfig
        from imavctl.agent.marker_detector import FrameDetectorSource, MarkerDetector
        from imavctl.dsl.compiler import load_mission
        from imavctl.runtime.zenoh_driver import ZenohDriver

        o = self.options
        graph, arena = load_mission(o.mission, o.arena)
        # the launcher checked the drone numbers against the run
        faults = parse_faults(o.faults, 999)
        self.silent_from_s = silent_from_s(faults, o.drone_id)
        self.freezes = freeze_windows(faults, o.drone_id)
        loss, latency_s, jitter_s = agent_link_quality(faults, o.drone_id)
        from imavctl.jit import warm_up

        # kernels loaded before the first status (the launcher's sign that this agent is ready),
        # not inside the first steps after the start, where a load or compile would stall it
        warm_up()
        if o.credentials is not None:
            opened = open_client(o.connect, o.credentials)
        else:
            opened = open_session(connect=o.connect, listen=o.listen)
        with opened as session:
            bus: Any = ZenohBus(
                session,
                o.swarm,
                o.drone_id,
                now_s=lambda: self.clock.now(time.monotonic()),
                swarm_size=lambda: self.clock.n_drones,
            )
            if loss > 0.0 or latency_s > 0.0 or jitter_s > 0.0:
                import numpy as np

                rng = np.random.default_rng(np.random.SeedSequence([o.seed, 0x10557, o.drone_id]))
                bus = FaultyPublisher(bus, loss, latency_s, jitter_s, rng)
            pad_index: int | None = None
            agent_config = AgentConfig(use_localization=o.use_localization)
            if o.fleet is not None:  # a real drone: its platform's driver, its own calibration
                from imavctl.platform.registry import platform_info
                from imavctl.runtime.fleet_agent import open_fleet_link

                clock = self.clock
                link = open_fleet_link(
                    o.fleet, o.drone_id, arena, lambda: clock.now(time.monotonic()) or 0.0
                )
                driver: Any = link.driver
                self.driver_rejects: Any = link.rejects
                observation_source: Any = link.source
                pad_index = link.entry.pad_index
                # what the real drone does on a link lost for good (its platform's failsafe),
                # and how late its video is (the marker views the agent moves to the present)
                info = platform_info(link.entry.platform)
                agent_config = agent_config.model_copy(
                    update={"link_loss_failsafe": info.link_loss, "video_lag_s": info.video_lag_s}
                )
            else:
                driver = ZenohDriver(session, o.swarm, o.drone_id)
                self.driver_rejects = driver.rejects
                # the world's detections (geometric camera), else the agent's detector on frames
                driver.detections.fallback = FrameDetectorSource(
                    driver, MarkerDetector.for_arena(arena)
                )
                observation_source = driver.detections
            from imavctl.agent.controller_profile import load_controller_profile

            profile = load_controller_profile(o.controller) if o.controller is not None else None
            self._phases = FlightPhases(graph)  # this drone's flight phases (tracking errors)
            agent = Agent(
                o.drone_id,
                arena,
                graph,
                driver,
                bus,
                agent_config,
                controller_profile=profile,
                observation_source=observation_source,
                pad_index=pad_index,
            )
            inputs: list[tuple[int | str, str, Callable[[str, Any], None]]] = [
                ("world", "clock", self.clock.on_clock),
                (o.drone_id, "operator", self._on_operator),
                ("all", "operator", self._on_operator),
            ]
            subs = [
                subscribe_decoded(session, key(o.swarm, leaf, kind), kind, handler, self.rejects)
                for leaf, kind, handler in inputs
            ]
            status_pub = session.declare_publisher(key(o.swarm, o.drone_id, "status"))
            summary_pub = session.declare_publisher(key(o.swarm, o.drone_id, "summary"))
            # the driver outlives a dead or hung agent: it lands the drone (runtime/agent_watchdog.py)
            self.guard = DriverGuard(driver, o.drone_id).start()
            try:
                self._loop(agent, bus, driver, status_pub)
            finally:
                self.guard.stop()
                summary = agent_summary(agent)
                # received over the bus (accepted), not what the supervisor consumed of them
                summary["neighbour_poses_consumed"] = summary.get("neighbour_poses_received")
                summary["neighbour_poses_received"] = bus.received
                summary["bus_poses_received"] = bus.received
                summary["bus_poses_published"] = bus.published
                summary["pose_messages_dropped_by_fault"] = getattr(bus, "dropped", 0)
                summary["silenced"] = self.silenced
                summary["driver_landed_lost_agent_s"] = self.guard.watchdog.fired_s
                rejects = (bus.rejects, self.driver_rejects, self.rejects)
                summary["messages_rejected"] = sum(r.count for r in rejects)
                summary["rejected_messages"] = merge_counts(*(r.counts() for r in rejects))
                summary["launched"] = self._launched
                summary["exit_reason"] = self.exit_reason
                summary["unknown_poles"] = unknown_pole_errors(arena, agent.obstacles)
                message = AgentSummaryMessage(o.drone_id, os.getpid(), summary)
                try:
                    codec.encode(message)
                except codec.MessageError as err:  # never lose the whole summary to one field
                    log.warning("summary not encodable (%s); sending the essentials", err)
                    keep = (
                        "id",
                        "mission_completed",
                        "completion_time_s",
                        "neighbour_poses_received",
                        "exit_reason",
                    )
                    message = AgentSummaryMessage(
                        o.drone_id, os.getpid(), {k: summary.get(k) for k in keep}
                    )
                for _ in range(3):  # best effort, no acks: repeat (each its own sequence number)
                    summary_pub.put(codec.encode_seq(message))
                    time.sleep(0.05)
                for entity in [*subs, status_pub, summary_pub]:
                    with contextlib.suppress(Exception):
                        entity.undeclare()
                bus.close()
                driver.close()
        return 0

    def _status(
        self, agent: Any, bus: ZenohBus, driver: Any, now_s: float | None
    ) -> AgentStatusMessage:
        status = agent_status(agent).to_dict()
        if self.silenced:
            # the agent no longer flies its drone (fault): done once the drone has landed on its own
            navdata = driver.navdata()
            landed = navdata is not None and navdata.mode in (
                FlightMode.LANDED,
                FlightMode.EMERGENCY,
            )
            status["finished"] = status["finished"] or landed
            status["supervisor_state"] = "silenced (fault)"
        status["silenced"] = self.silenced
        status["time_s"] = now_s if now_s is not None else 0.0
        status["pid"] = os.getpid()
        status["launched"] = self._launched
        status["launch_s"] = self.options.launch_s
        status["poses_received"] = bus.received
        rejects = (bus.rejects, self.driver_rejects, self.rejects)
        status["rejected"] = sum(r.count for r in rejects)
        status["rejected_by_reason"] = merge_counts(*(r.counts() for r in rejects))
        events = agent.events[self._events_sent :][-20:]
        self._events_sent = len(agent.events)
        for t_s, text in events:  # in this agent's log too: a status message may be dropped
            log.info("%.2f %s", t_s, text)
        grounded = getattr(getattr(agent, "supervisor", None), "grounded", None)
        if grounded is not None and not self._grounded_logged:
            self._grounded_logged = True  # the flight ended before the mission: always said
            log.warning("grounded: %s", grounded)
        status["events"] = [[round(t, 3), str(text)[:200]] for t, text in events]
        status["record"] = record_extras(
            agent, self._record, status["time_s"], tracking_sample(agent, self._phases)
        )
        return AgentStatusMessage(status)

    def _loop(self, agent: Any, bus: ZenohBus, driver: Any, status_pub: Any) -> None:
        o = self.options
        self._launched = False
        self._events_sent = 0
        landing_since: float | None = None
        next_status = 0.0
        signals_seen = 0
        last_mono = time.monotonic()
        while True:
            mono = time.monotonic()
            if mono - last_mono > FROZEN_GAP_S:
                # stopped (SIGSTOP) or starved: the world may well be alive; wait for its clock
                self.clock.mark_resumed(mono)
                log.warning(
                    "loop did not run for %.1f s (frozen?): waiting for the world", mono - last_mono
                )
            last_mono = mono
            if o.parent_pid is not None and os.getppid() != o.parent_pid:
                self.exit_reason = "launcher gone"
                break
            if self._signals > signals_seen:
                signals_seen = self._signals
                if (
                    signals_seen >= 2
                    or not self._launched
                    or self.silenced
                    or self.clock.silent_s(mono) > 2.0
                ):
                    self.exit_reason = "signal"
                    break
                agent.operator("land")
                landing_since = mono
            while self._operator:
                command = self._operator.popleft()
                if self._launched:
                    agent.operator(command)
            now = self.clock.now(mono)
            if self.clock.stopping:
                self.exit_reason = "world stopped"
                break
            if self.clock.running and self.clock.silent_s(mono) > WORLD_SILENT_S:
                self.exit_reason = "world silent"
                if self._launched and landing_since is None:
                    agent.operator("land")
                break
            if landing_since is not None and (
                agent.finished or mono - landing_since > LAND_TIMEOUT_S
            ):
                self.exit_reason = (
                    "landed after signal" if agent.finished else "land timeout after signal"
                )
                break
            if (
                now is not None
                and self.silent_from_s is not None
                and not self.silenced
                and now >= self.silent_from_s
            ):
                # from now on: no pose messages, no commands (the guard lands the drone)
                self.silenced = True
                agent.log_event(now, "fault: agent silent")
            if now is not None and self.freezes and now >= self.freezes[0][0]:
                t0_s, t1_s = self.freezes.pop(0)
                log.warning("fault: agent frozen for %.1f s", t1_s - t0_s)
                self.guard.watchdog.pause()  # a stopped process: its driver stands still too
                time.sleep(max(0.0, t1_s - now))  # the loop stops; Zenoh's threads do not
                continue
            if self.guard.landed_lost_agent.is_set() and not self._guard_logged:
                self._guard_logged = True
                agent.log_event(now or 0.0, "driver: agent lost, lands the drone")
            flush = getattr(bus, "flush", None)
            if flush is not None:
                flush()
            if now is not None and now >= o.launch_s and not self.silenced:
                self._launched = True
                if now + 1e-9 >= agent.next_due_s:
                    watchdog = self.guard.watchdog
                    watchdog.step_started(mono)
                    agent.step(now)
                    mode = agent.navdata.mode if agent.navdata is not None else None
                    airborne = mode in AIRBORNE_MODES
                    land_ok = not airborne or landing_here_is_safe(agent)
                    watchdog.step_ended(time.monotonic(), airborne, land_ok)
            if mono >= next_status:
                next_status = mono + 1.0 / STATUS_HZ
                try:
                    status_pub.put(codec.encode_seq(self._status(agent, bus, driver, now)))
                except codec.MessageError as err:  # a status is for display: log, never stop flying
                    self.rejects.reject("own status", f"not encodable: {err}")
            now = self.clock.now(time.monotonic())
            if now is not None and self._launched:
                wait = min(max(agent.next_due_s - now, 0.0), MAX_SLEEP_S)
            else:
                wait = MAX_SLEEP_S
            time.sleep(max(wait, 0.0005))


def run_agent_process(options: AgentProcessOptions) -> int:
    process = AgentProcess(options)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, process.request_stop)
    return process.run()
