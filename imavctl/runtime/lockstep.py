"""The lockstep runtime of ``imavctl sim``: one process, a virtual clock, World + N Agents.

Physics steps at 200 Hz for every drone at once; each agent runs its modules when they are due
(the same Agent code as ``imavctl run``, with a SimDriver and the in-process bus). Deterministic:
the same seed and inputs give the same report apart from wall time.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from imavctl.agent.agent import Agent
from imavctl.agent.agent_config import AgentConfig
from imavctl.agent.controller_profile import ControllerProfile
from imavctl.agent.status import agent_summary
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.analysis.metrics import (
    FlightPhases,
    SwarmMetrics,
    airborne_mask,
    tracking_sample,
    unknown_pole_errors,
)
from imavctl.arena.model import Arena
from imavctl.comms.bus import InProcessNetwork, LinkQuality
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.jsonsafe import jsonable
from imavctl.messages import AIRBORNE_MODES, FlightMode, MarkerObservations, ModeCommand
from imavctl.planning import PlannerConfig
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE
from imavctl.platform.driver import ObservationSource
from imavctl.runtime.agent_watchdog import AGENT_LOST_S, UNSAFE_HOLD_S, landing_here_is_safe
from imavctl.runtime.faults import SILENT_LAND_AFTER_S, Fault, agent_link_quality
from imavctl.runtime.run_report import report_head, report_times
from imavctl.runtime.sim_record import RecordState, open_recorder, record_tick
from imavctl.sim.camera import CameraMode, GeometricMarkerSource, RenderedCamera
from imavctl.sim.driver import SimDriver, sim_drone
from imavctl.sim.realism import RealismProfile, ideal_profile
from imavctl.sim.world import World


@dataclass
class SimOptions:
    drones: int = 1
    seed: int = 0
    duration_s: float | None = None
    stagger_s: float = 15.0
    camera: CameraMode = "geometric"
    faults: list[Fault] = field(default_factory=list)
    controller_profile: ControllerProfile | None = None
    use_localization: bool = True
    # None: the defaults (with use_localization); set by sweeps over config values
    agent_config: AgentConfig | None = None
    planner_config: PlannerConfig | None = None
    physics_hz: float = 200.0
    metrics_hz: float = 20.0
    timeout_s: float | None = None
    record_path: Path | None = None
    record_hz: float = 10.0  # also the rate of the tracking samples (scored and recorded)
    mission_text: str | None = None
    # Live viewing (sim --live): the recorder's live sinks (record/live.py), and the pace: None as
    # fast as possible, else simulated seconds per wall second (1.0: real time)
    live_sinks: tuple[Any, ...] = ()
    pace_speed: float | None = None
    # Step the physics of the ticks where nothing else happens in one call (same results; False:
    # one call a tick, the plain loop, kept to test that equivalence).
    batch_ticks: bool = True
    # The real-flight effects (sim/realism.py): None is "ideal" (none); `imavctl sim` gives "real"
    realism: RealismProfile | None = None


def safety_timeout_s(graph: TaskGraph, options: SimOptions) -> float:
    """Stop a run that cannot finish: generous against the mission's own estimate."""
    if options.timeout_s is not None:
        return options.timeout_s
    moves = graph.flat_moves()
    length = 0.0
    for a, b in itertools.pairwise(moves):
        length += math.dist(a.target, b.target)
    budget = sum(getattr(t, "budget_s", 0.0) + getattr(t, "duration_s", 0.0) for t in graph.tasks)
    per_drone = 3.0 * length / graph.settings.cruise_speed_mps + 1.5 * budget + 120.0
    return (
        per_drone
        + options.stagger_s * max(0, options.drones - 1)
        + 60.0 * max(0, options.drones - 3)
    )


@dataclass
class SimResult:
    report: dict
    agents: list[Agent]
    world: World


class _HeldOver:
    """A resumed agent's observation source: first ``held`` (what its transport still held from
    before the freeze: a process stopped and resumed is handed at least the last message from
    before the stop, stamped then), then ``source``'s detections."""

    def __init__(self, source: ObservationSource, held: MarkerObservations | None):
        self.source = source
        self.held = held

    def observe(self, now_s: float) -> MarkerObservations | None:
        held, self.held = self.held, None
        return held if held is not None else self.source.observe(now_s)


def run_simulation(
    graph: TaskGraph,
    arena: Arena,
    options: SimOptions,
    progress: Callable[[float, float], None] | None = None,
) -> SimResult:
    """Fly ``graph`` with ``options.drones`` agents in one process on a virtual clock.

    Deterministic: the same graph, arena and options (seed included) give the same report apart
    from the wall-clock figures.

    Parameters
    ----------
    graph : TaskGraph
        The compiled mission every drone flies.
    arena : Arena
        The arena: ground truth for the simulator, a-priori map for the agents.
    options : SimOptions
        Number of drones, seed, duration limit (s), launch stagger (s), camera mode, faults,
        controller profile, physics and metrics rates (Hz), recording.
    progress : callable, optional
        ``progress(now_s, done)`` is called once a simulated second with the share of the
        mission's tasks done (0..1, averaged over the drones; 1 when every drone finished).

    Returns
    -------
    SimResult
        ``report`` (the report.json dict: per-drone tracking and localization errors in m and
        deg, completion times in s, separations, collisions), the agents and the world.
    """
    wall_start = time.perf_counter()
    n = options.drones
    realism = options.realism or ideal_profile()
    world = World(arena, n, options.seed, realism=realism)
    seeds = np.random.SeedSequence([options.seed, 0x1A3A]).spawn(n + 1)
    network = InProcessNetwork(list(range(1, n + 1)), np.random.default_rng(seeds[-1]))
    _apply_network_faults(network, options.faults, realism.delay_s("pose"))

    agent_config = options.agent_config or AgentConfig(use_localization=options.use_localization)
    if realism.video_lag_s() > 0.0 and "video_lag_s" not in agent_config.model_fields_set:
        # the agent knows its platform's video lag, as a real one is configured with it
        agent_config = agent_config.model_copy(update={"video_lag_s": realism.video_lag_s()})
    planner_template = TrajectoryPlanner(arena, drone_id=1, config=options.planner_config)
    roadmap = planner_template.roadmap
    agents: list[Agent] = []
    cameras: list[RenderedCamera | GeometricMarkerSource] = []
    drivers: list[SimDriver] = []
    for i in range(n):
        drone = sim_drone(world, i, options.camera, seeds[i], camera_realism=realism.camera)
        cameras.append(drone.camera)
        drivers.append(drone.driver)
        planner = (
            planner_template
            if i == 0
            else TrajectoryPlanner(
                arena, roadmap=roadmap, drone_id=i + 1, config=options.planner_config
            )
        )
        agents.append(
            Agent(
                i + 1,
                arena,
                graph,
                drone.driver,
                network.endpoint(i + 1),
                agent_config,
                controller_profile=options.controller_profile,
                planner=planner,
                observation_source=drone.observation_source,
            )
        )
    for fault in options.faults:
        if fault.kind == "blind":
            cameras[_index(fault)].set_blind(fault.t0_s, fault.t1_s)
        elif fault.kind == "battery":
            world.set_battery_drain_factor(_index(fault), fault.value)

    launch_s = [i * options.stagger_s for i in range(n)]
    silent_at = {_index(f): f.t0_s for f in options.faults if f.kind == "silent"}
    frozen = {_index(f): (f.t0_s, f.t1_s) for f in options.faults if f.kind == "freeze"}
    held_over: dict[int, MarkerObservations | None] = {}  # a frozen agent's unread detection
    link_faults = [f for f in options.faults if f.kind == "link"]
    silenced: set[int] = set()
    landed_after_silence: set[int] = set()
    hovered_after_silence: set[int] = set()
    land_hold_s: dict[int, float] = {}  # a silent agent's drone: when (s after) its driver lands it

    metrics = SwarmMetrics(arena, n, sample_period_s=1.0 / options.metrics_hz)
    dt = 1.0 / options.physics_hz
    limit_s = (
        options.duration_s if options.duration_s is not None else safety_timeout_s(graph, options)
    )
    metrics_every = max(1, round(options.physics_hz / options.metrics_hz))
    recorder = open_recorder(options, arena, graph)
    record_state = RecordState()
    record_every = max(1, round(options.physics_hz / options.record_hz))
    progress_every = max(1, round(options.physics_hz))  # once per simulated second

    tick = 0
    timed_out = False
    stop_reason = ""
    # Ticks where nothing but physics happens can be batched only when no fault acts per tick.
    batch = options.batch_ticks and not link_faults and not silent_at and not frozen
    periods = [metrics_every, record_every] + ([progress_every] if progress is not None else [])
    phases = [FlightPhases(graph) for _ in range(n)]
    try:
        while True:
            ticks = (
                _quiet_ticks(world.time_s, dt, tick, periods, agents, launch_s, limit_s)
                if batch
                else 1
            )
            world.step(dt, ticks)
            tick += ticks
            now = world.time_s
            network.now_s = now
            for fault in link_faults:
                drivers[_index(fault)].set_link(not (fault.t0_s <= now < fault.t1_s))
            for i, agent in enumerate(agents):
                if now < launch_s[i]:
                    continue
                window = frozen.get(i)
                if window is not None and now >= window[1] and i in silenced:
                    # the frozen agent runs again (its drone as the failsafe left it), handed
                    # first what its transport held from before the freeze, as in `run`
                    silenced.discard(i)
                    network.silenced.discard(i + 1)
                    hovered_after_silence.discard(i)
                    del frozen[i]
                    window = None
                    agent.observation_source = _HeldOver(
                        agent.observation_source, held_over.pop(i, None)
                    )
                quiet_from_s = silent_at.get(i, window[0] if window is not None else None)
                if quiet_from_s is not None and now >= quiet_from_s:
                    if i not in silenced:
                        silenced.add(i)
                        network.silenced.add(i + 1)
                        agent.log_event(now, "fault: agent " + ("frozen" if window else "silent"))
                        if window is not None:  # the detection it had not read yet
                            held_over[i] = agent.observation_source.observe(now)
                    if window is None:
                        # silent: the agent is dead, its driver is not: the driver lands the
                        # drone once the agent has missed AGENT_LOST_S of steps (UNSAFE_HOLD_S
                        # later where its last step found landing in place unsafe), as in `run`
                        if i not in land_hold_s:
                            safe = landing_here_is_safe(agent)
                            land_hold_s[i] = AGENT_LOST_S + (0.0 if safe else UNSAFE_HOLD_S)
                        if i not in landed_after_silence and now >= quiet_from_s + land_hold_s[i]:
                            landed_after_silence.add(i)
                            if world.flight_mode(i) in AIRBORNE_MODES:
                                world.mode(i, ModeCommand.LAND)
                                agent.log_event(now, "driver: agent lost, lands the drone")
                        continue
                    # frozen: the whole process stands still, driver included, so the
                    # platform's link-loss failsafe acts, as the world of `run` applies it: the
                    # last command holds until the link timeout, then hover, then land
                    hover_at_s = quiet_from_s + LINK_LOSS_FAILSAFE.hover_after_s
                    if i not in hovered_after_silence and now >= hover_at_s:
                        hovered_after_silence.add(i)
                        if world.flight_mode(i) in (FlightMode.FLYING, FlightMode.HOVERING):
                            world.mode(i, ModeCommand.HOVER)
                    if i not in landed_after_silence and now >= hover_at_s + SILENT_LAND_AFTER_S:
                        landed_after_silence.add(i)
                        world.mode(i, ModeCommand.LAND)
                    continue
                if now + 1e-9 >= agent.next_due_s:
                    agent.step(now)
            if tick % metrics_every == 0:
                _sample_metrics(metrics, world, agents, now, silenced)
            if tick % record_every == 0:
                tracking = _sample_tracking(metrics, agents, now, silenced, launch_s, phases)
                if recorder is not None:
                    record_tick(recorder, world, agents, now, record_state, tracking)
                if options.pace_speed is not None:  # a person watches: wait for the wall clock
                    ahead_s = now / options.pace_speed - (time.perf_counter() - wall_start)
                    if ahead_s > 0:
                        time.sleep(ahead_s)
            if progress is not None and tick % progress_every == 0:
                progress(now, _mission_progress(agents, world, silenced))
            if _all_done(agents, world, silenced):
                stop_reason = "all landed"
                break
            if now >= limit_s:
                timed_out = options.duration_s is None
                stop_reason = "timeout" if timed_out else "duration"
                break
    finally:
        if recorder is not None:
            for agent in agents:
                for t_s, text in agent.events:
                    recorder.event(agent.drone_id, t_s, text)
            recorder.close()

    wall_s = time.perf_counter() - wall_start
    report = build_report(
        graph, arena, options, agents, metrics, world, wall_s, timed_out, silenced, network
    )
    report["stop_reason"] = stop_reason
    if progress is not None:
        progress(world.time_s, _mission_progress(agents, world, silenced))
    return SimResult(report, agents, world)


def _quiet_ticks(
    now_s: float,
    dt: float,
    tick: int,
    periods: list[int],
    agents: list[Agent],
    launch_s: list[float],
    limit_s: float,
) -> int:
    """Ticks until (and including) the next one where the loop has more to do than physics: an
    agent due or launched, a periodic sample (metrics, record, progress) or the time limit.

    The clock is advanced here exactly as World.step does (t += dt a tick), so the tick found is
    the one the tick-by-tick loop would act on. Being done (_all_done) changes only when agents
    step, so it needs no check in between.
    """
    k_max = min(p - tick % p for p in periods)
    due_s = math.inf  # earliest next_due_s of the launched agents
    launch_next_s = math.inf
    for i, agent in enumerate(agents):
        if now_s < launch_s[i]:
            launch_next_s = min(launch_next_s, launch_s[i])
        else:
            due_s = min(due_s, agent.next_due_s)
    t = now_s
    for k in range(1, k_max):
        t += dt
        if t + 1e-9 >= due_s or t >= launch_next_s or t >= limit_s:
            return k
    return k_max


def _index(fault: Fault) -> int:
    """0-based index of the drone a per-drone fault acts on (parse_fault sets it for these)."""
    assert fault.drone is not None, fault.spec
    return fault.drone - 1


def _apply_network_faults(
    network: InProcessNetwork, faults: list[Fault], base_latency_s: float = 0.0
) -> None:
    """The senders' link qualities by the same rule as ``imavctl run`` (faults.agent_link_quality),
    on top of the realism profile's pose-sharing delay ``base_latency_s`` (s)."""
    quality = network.default_quality
    quality.loss, quality.latency_s, quality.jitter_s = agent_link_quality(faults, None)
    quality.latency_s += base_latency_s
    for drone in {f.drone for f in faults if f.kind == "loss" and f.drone is not None}:
        loss, latency_s, jitter_s = agent_link_quality(faults, drone)
        network.sender_quality[drone] = LinkQuality(loss, latency_s + base_latency_s, jitter_s)


def _sample_metrics(
    metrics: SwarmMetrics, world: World, agents: list[Agent], now: float, silenced: set[int]
) -> None:
    truth = world.truth_array()
    # a silenced agent no longer estimates anything: its frozen estimate is not scored
    localized = [
        a.estimate.pose if a.estimate is not None and i not in silenced else None
        for i, a in enumerate(agents)
    ]
    odometry = [
        a.odometry.pose if a.odometry is not None and i not in silenced else None
        for i, a in enumerate(agents)
    ]
    metrics.sample(now, truth, airborne_mask(world), localized, odometry)


def _sample_tracking(
    metrics: SwarmMetrics,
    agents: list[Agent],
    now: float,
    silenced: set[int],
    launch_s: list[float],
    phases: list[FlightPhases],
) -> list[dict | None]:
    """Each agent's tracking sample now (None: controller off, not launched or silenced); the
    mission-phase ones are scored. The same list is what the recorder writes."""
    samples: list[dict | None] = []
    for i, agent in enumerate(agents):
        sample = None
        if i not in silenced and now >= launch_s[i]:
            sample = tracking_sample(agent, phases[i])
        if sample is not None:
            metrics.add_tracking(i, sample)
        samples.append(sample)
    return samples


def _mission_progress(agents: list[Agent], world: World, silenced: set[int]) -> float:
    """Share of the tasks done, averaged over the drones (a finished or silenced and landed drone
    counts as done; a laps task counts as one task)."""
    total = 0.0
    for i, agent in enumerate(agents):
        out = agent.scheduler_output
        if agent.finished or (i in silenced and world.flight_mode(i) not in AIRBORNE_MODES):
            total += 1.0
        elif out is not None:
            total += out.task_index / max(1, len(agent.graph.tasks))
    return total / max(1, len(agents))


def _all_done(agents: list[Agent], world: World, silenced: set[int]) -> bool:
    for i, agent in enumerate(agents):
        if i in silenced:
            if world.flight_mode(i) in AIRBORNE_MODES:
                return False
            continue
        if not agent.finished:
            return False
    return True


def build_report(
    graph, arena, options, agents, metrics, world, wall_s, timed_out, silenced, network
) -> dict:
    sim_time = world.time_s
    per_drone = []
    for i, agent in enumerate(agents):
        entry = agent_summary(agent)
        truth = metrics.per_drone(i)
        entry.update(truth)
        entry["collisions"] = metrics.collisions_of(i)
        entry["silenced"] = i in silenced
        entry["launch_time_s"] = i * options.stagger_s
        entry["battery_final_pct"] = world.battery_pct(i)
        entry["final_flight_mode"] = FlightMode(
            world.flight_mode(i)
        ).value  # as run's world reports
        entry["unknown_poles"] = unknown_pole_errors(arena, agent.obstacles)
        entry["events"] = [[round(t_s, 2), text] for t_s, text in agent.events[:300]]
        per_drone.append(entry)
    report = {
        **report_head(
            graph.mission,
            arena.name,
            options.seed,
            options.drones,
            camera=options.camera,
            realism=(options.realism or ideal_profile()).name,
            localization=options.use_localization,
            faults=[f.spec for f in options.faults],
        ),
        **report_times(per_drone, sim_time, wall_s, timed_out),
        **metrics.swarm_summary(),
        "pose_messages_sent": network.sent,
        "pose_messages_dropped": network.dropped,
        "per_drone": per_drone,
    }
    return jsonable(report)
