"""What the run log (record/recorder.py) holds of each agent, in ``sim`` and ``run`` alike.

Beyond the truth, the shared pose and the status, an agent's record is its odometry, reference,
tracking sample, each new trajectory and, once a second, its map (mapped markers, poles):
``record_extras`` gathers them as JSON and ``record_status_extras`` writes them. ``sim``'s
lockstep loop (runtime/lockstep.py) does both at its record rate (``record_tick``); in ``run``
each agent sends them in its status (runtime/realtime.py) to the process that records
(runtime/world_server.py, runtime/fleet_server.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from imavctl import __version__
from imavctl.agent.status import agent_status
from imavctl.messages import FlightMode

if TYPE_CHECKING:  # the World's processes (the fleet server too) import this without them
    from imavctl.agent.agent import Agent
    from imavctl.arena.model import Arena
    from imavctl.comms.zenoh_bus import RejectCounter
    from imavctl.dsl.taskgraph import TaskGraph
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
    """What the record already holds, per drone: the last trajectory and the last map time (s)."""

    trajectory: dict[int, object] = field(default_factory=dict)
    map_s: dict[int, float] = field(default_factory=dict)


def record_extras(agent: Agent, state: RecordState, now_s: float, tracking: dict | None) -> dict:
    """The agent's record beyond its truth, shared pose and status, as JSON (see the module
    docstring): a trajectory only when it changed, the map once a second; ``tracking`` is the
    sample scored now (None: none)."""
    extras: dict[str, Any] = {}
    if agent.odometry is not None:
        extras["odometry"] = [float(v) for v in agent.odometry.pose]
    ref = agent.controller.reference if agent.controller_active else None
    if ref is not None:
        x, y, z = ref.position_ref
        extras["reference"] = [float(x), float(y), float(z), float(ref.yaw_ref_rad)]
    if tracking is not None:
        extras["tracking"] = tracking
    trajectory = agent.trajectory
    if trajectory is not None and trajectory is not state.trajectory.get(agent.drone_id):
        state.trajectory[agent.drone_id] = trajectory
        extras["trajectory"] = {
            "status": trajectory.status,
            "waypoints": [[float(v) for v in p] for p in trajectory.waypoints][:200],
        }
    estimate = agent.estimate
    if estimate is not None and now_s - state.map_s.get(agent.drone_id, -1e9) >= 1.0:
        state.map_s[agent.drone_id] = now_s  # the map as it is built, once a second
        extras["landmarks"] = [
            {
                "marker_id": int(lm.marker_id),
                "pose": [float(v) for v in lm.pose],
                "known": False,
                "observations": int(lm.observations),
            }
            for lm in estimate.landmarks
            if not lm.known
        ][:128]
        if agent.obstacles is not None:
            extras["obstacles"] = [
                {
                    "name": str(pole.name),
                    "center_xy": [float(v) for v in pole.center_xy],
                    "radius_m": float(pole.radius_m),
                    "known": bool(pole.known),
                }
                for pole in agent.obstacles.poles
            ][:128]
    return extras


def record_status_extras(
    recorder: Any, rejects: RejectCounter | None, drone_id: int, t_s: float, extras: dict
) -> None:
    """Log ``record_extras``'s JSON (from an agent's status in ``run``); a malformed field is
    counted in ``rejects``, never raised (``rejects`` None: ``sim``'s own record, raised)."""
    try:
        if isinstance(extras.get("odometry"), list):
            recorder.pose(drone_id, "odometry", t_s, extras["odometry"][:6])
        ref = extras.get("reference")
        if isinstance(ref, list) and len(ref) == 4:
            recorder.pose(drone_id, "reference", t_s, (*ref, 0.0, 0.0))
        if isinstance(extras.get("tracking"), dict):
            recorder.tracking(drone_id, t_s, extras["tracking"])
        trajectory = extras.get("trajectory")
        if isinstance(trajectory, dict):
            recorder.trajectory(
                drone_id,
                t_s,
                trajectory.get("waypoints") or [],
                str(trajectory.get("status", "planned")),
            )
        if isinstance(extras.get("landmarks"), list):
            recorder.landmarks(drone_id, t_s, extras["landmarks"])
        if isinstance(extras.get("obstacles"), list):
            recorder.obstacles(drone_id, t_s, extras["obstacles"])
    except (TypeError, ValueError, IndexError, AttributeError) as exc:
        if rejects is None:
            raise
        rejects.reject(f"drone {drone_id} status", f"unrecordable status extras: {exc}")


def record_tick(
    recorder: Any,
    world: World,
    agents: list[Agent],
    now: float,
    state: RecordState,
    tracking: list[dict | None],
) -> None:
    """One record tick of ``sim``: each flying (or estimating) drone's truth, estimate, record
    (``tracking``: the samples as scored) and status."""
    for i, agent in enumerate(agents):
        if world.flight_mode(i) == FlightMode.LANDED and agent.odometry is None:
            continue
        recorder.pose(agent.drone_id, "truth", now, world.truth_pose(i))
        if agent.estimate is not None:
            recorder.pose(agent.drone_id, "localization", now, agent.estimate.pose)
        extras = record_extras(agent, state, now, tracking[i])
        record_status_extras(recorder, None, agent.drone_id, now, extras)
        recorder.status(agent.drone_id, now, agent_status(agent).to_dict())
