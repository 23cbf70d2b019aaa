"""What an agent reports about itself: its live status and its end-of-run summary.

Read from the agent's state by the runtimes (``sim`` records the status and writes the summary
into report.json; ``run`` sends both over the bus); nothing here changes the agent. The agent
knows no ground truth, so neither holds a truth metric (those are analysis/metrics.py's).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

from imavctl.agent.safety_relocalize import position_std_m
from imavctl.agent.stuck_watch import WAITING_STATUSES

if TYPE_CHECKING:
    from imavctl.agent.agent import Agent


@dataclass(frozen=True)
class AgentStatus:
    """One agent's status for the live view and the recording (positions in m, yaw in rad)."""

    drone_id: int
    time_s: float
    flight_mode: str
    supervisor_state: str
    task_label: str
    task_index: int
    task_count: int
    lap_index: int
    x: float
    y: float
    z: float
    yaw_rad: float
    localization_sigma_m: float
    battery_pct: float
    link_ok: bool
    neighbours: list[dict]
    planner_status: str
    waiting: bool
    conflicts: int
    replans: int
    mission_completed: bool
    finished: bool

    def to_dict(self) -> dict:
        """``dataclasses.asdict`` without its recursive deep copy (1/3 of recording a sim): the only
        nested field is the neighbour table, a list of flat dicts, copied one level."""
        out = {name: getattr(self, name) for name in _STATUS_FIELDS}
        out["neighbours"] = [dict(row) for row in self.neighbours]
        return out


_STATUS_FIELDS = tuple(f.name for f in fields(AgentStatus))


def agent_status(agent: Agent) -> AgentStatus:
    """The agent's status at its last step (``localization_sigma_m``: the position std, NaN
    before localization starts)."""
    pose = agent.pose()
    out = agent.scheduler_output
    sigma = float("nan") if agent.estimate is None else position_std_m(agent.estimate)
    planner_status = agent.planner.last_status
    return AgentStatus(
        drone_id=agent.drone_id,
        time_s=agent.now_s,
        flight_mode=agent.navdata.mode.value if agent.navdata else "unknown",
        supervisor_state=agent.supervisor.state.value,
        task_label=out.task_label if out else "",
        task_index=out.task_index if out else 0,  # 0-based, of graph.tasks (task_count)
        task_count=len(agent.graph.tasks),
        lap_index=out.lap_index if out else 0,
        x=pose[0],
        y=pose[1],
        z=pose[2],
        yaw_rad=pose[3],
        localization_sigma_m=sigma,
        battery_pct=agent.navdata.battery_pct if agent.navdata else float("nan"),
        link_ok=agent.driver.link_ok(),
        neighbours=agent.supervisor.neighbour_table(agent.now_s),
        planner_status=planner_status,
        waiting=planner_status in WAITING_STATUSES,
        conflicts=agent.planner.conflicts,
        replans=agent.planner.replans,
        mission_completed=agent.mission_completed,
        finished=agent.finished,
    )


def agent_summary(agent: Agent) -> dict:
    """Per-drone report entries the agent itself can compute (no ground truth here)."""
    supervisor = agent.supervisor
    mission_completed = agent.mission_completed
    return {
        "id": agent.drone_id,
        "mission_completed": mission_completed,
        # a drone landed on request (Ctrl-C, battery) finished without completing its mission
        "completion_time_s": agent.completion_time_s if mission_completed else None,
        "time_waiting_s": agent.stuck_watch.time_waiting_s,
        "stuck": agent.stuck_watch.report,  # the stuck report (safety net), None: never fired
        "conflicts": agent.planner.conflicts,
        "replans": agent.planner.replans,
        "neighbour_poses_received": supervisor.neighbour_poses_received,
        "markers_detected": len(agent.markers_seen),
        "offline_detections": [
            {
                "drone": d.drone_id,
                "last_heard_s": d.last_heard_s,
                "detected_s": d.detected_s,
                "delay_s": d.delay_s,
            }
            for d in supervisor.offline_detections
        ],
        "final_state": supervisor.state.value,
        # gaps in the agent's own steps (frozen, starved, suspended), each handled as a fault
        "step_gaps": [{"t_s": t, "gap_s": g} for t, g in agent.step_gap.gaps],
        # the flight ended before the mission (landed on its own, link lost, no pose): why
        "grounded": supervisor.grounded,
        "link_losses": [{"lost_s": a, "recovered_s": b} for a, b in supervisor.link_losses],
        "controller_profile": agent.controller.profile.name,
    }
