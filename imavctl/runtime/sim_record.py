"""What ``imavctl sim`` writes to its run log (record/recorder.py), tick by tick.

The lockstep loop (runtime/lockstep.py) opens the log and calls ``record_tick`` at the record
rate: the truth and each agent's estimates, reference, tracking, trajectory, status and map, as
``run``'s World logs them from the agents' statuses (runtime/world_server.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from imavctl import __version__
from imavctl.agent.agent import Agent
from imavctl.agent.status import agent_status
from imavctl.arena.model import Arena
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.messages import FlightMode
from imavctl.sim.world import World


def open_recorder(options: Any, arena: Arena, graph: TaskGraph) -> Any:
    """The run log (record/recorder.py) at ``options.record_path`` opened, with the seed, drone
    count, mission text and live sinks of ``options`` (a lockstep SimOptions); None without a
    path."""
    if options.record_path is None:
        return None
    from imavctl.record.recorder import RunRecorder

    meta = {"seed": options.seed, "drones": options.drones, "mission": graph.mission}
    meta["version"] = __version__
    return RunRecorder(
        options.record_path, arena, options.mission_text, meta, sinks=options.live_sinks
    ).__enter__()


@dataclass
class RecordState:
    """What the recorder already wrote, per drone: the last trajectory and the last map time."""

    trajectory: dict[int, object] = field(default_factory=dict)
    map_s: dict[int, float] = field(default_factory=dict)


def record_tick(
    recorder: Any,
    world: World,
    agents: list[Agent],
    now: float,
    state: RecordState,
    tracking: list[dict | None],
) -> None:
    """One record tick: each flying (or estimating) drone's truth, estimates, reference,
    tracking sample (``tracking``, as scored) and status; a new trajectory when it changed, the
    map once a second."""
    for i, agent in enumerate(agents):
        if world.flight_mode(i) == FlightMode.LANDED and agent.odometry is None:
            continue
        recorder.pose(agent.drone_id, "truth", now, world.truth_pose(i))
        if agent.odometry is not None:
            recorder.pose(agent.drone_id, "odometry", now, agent.odometry.pose)
        if agent.estimate is not None:
            recorder.pose(agent.drone_id, "localization", now, agent.estimate.pose)
        ref = agent.controller.reference if agent.controller_active else None
        if ref is not None:
            x, y, z = ref.position_ref
            recorder.pose(agent.drone_id, "reference", now, (x, y, z, ref.yaw_ref_rad, 0.0, 0.0))
        if tracking[i] is not None:
            recorder.tracking(agent.drone_id, now, tracking[i])
        if (
            agent.trajectory is not None
            and state.trajectory.get(agent.drone_id) is not agent.trajectory
        ):
            state.trajectory[agent.drone_id] = agent.trajectory
            recorder.trajectory(
                agent.drone_id, now, list(agent.trajectory.waypoints), agent.trajectory.status
            )
        recorder.status(agent.drone_id, now, agent_status(agent).to_dict())
        if agent.estimate is not None and now - state.map_s.get(agent.drone_id, -1e9) >= 1.0:
            state.map_s[agent.drone_id] = now  # the map as it is built, once a second
            recorder.landmarks(
                agent.drone_id, now, [lm for lm in agent.estimate.landmarks if not lm.known]
            )
            if agent.obstacles is not None:
                recorder.obstacles(agent.drone_id, now, list(agent.obstacles.poles))
