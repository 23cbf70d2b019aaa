"""The in-flight safety net: a drone that makes no progress says why and lands.

Waiting for other drones or without a path for longer than the mission's ``stuck timeout``, the
drone reports why (which task, from where to where, what blocks it) and the agent lands it at a
safe spot (the scheduler's abort landing) instead of hovering until its battery runs out; once
per flight. The same watch adds up the time spent waiting, for the report.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from imavctl.messages import MissionGoal
    from imavctl.planning.search import PlanResult

# the planner's statuses of a drone that wants to move and cannot
WAITING_STATUSES = ("waiting", "no_path")


class StuckWatch:
    """Watches the planner's status at the planner's rate.

    Parameters
    ----------
    timeout_s : float
        How long (s) without progress is stuck (the mission's ``stuck timeout``).
    """

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self.time_waiting_s = 0.0  # waiting or without a path while there is somewhere to go
        self.report: str | None = None  # the stuck report, once the timeout has passed
        self._since_s: float | None = None  # no progress since then
        self._last_check_s: float | None = None

    def step(
        self,
        now_s: float,
        status: str,
        goal: MissionGoal | None,
        pose: tuple[float, ...],
        plan: PlanResult | None,
    ) -> str | None:
        """One check after a planner step; the stuck report when it fires (once), else None.

        ``status`` is the planner's last status, ``goal`` the scheduler's goal, ``pose`` the
        drone's (m, rad), ``plan`` the planner's last plan (says what blocks it).
        """
        point = goal.point if goal is not None else None
        no_progress = status in WAITING_STATUSES and point is not None
        if no_progress and self._last_check_s is not None:
            self.time_waiting_s += now_s - self._last_check_s
        self._last_check_s = now_s
        if not no_progress or goal is None or point is None:
            self._since_s = None
            return None
        if self._since_s is None:
            self._since_s = now_s
            return None
        if self.report is not None or now_s - self._since_s < self.timeout_s:
            return None
        if status == "waiting":
            because = "it is waiting for other drones on its way (right of way)"
        elif plan is not None and plan.blocking:
            because = f"{plan.reason.replace('_', ' ')}: blocked by {plan.blocking}"
        else:
            because = (
                "its planner finds none on the map the drone knows (a window whose markers it "
                "has not seen yet?)"
            )
        self.report = (
            f"stuck at task {goal.task_id}: no path from ({pose[0]:.2f}, {pose[1]:.2f}) to "
            f"({point[0]:.2f}, {point[1]:.2f}) because {because}; "
            f"{now_s - self._since_s:.0f} s without progress: landing at a safe spot"
        )
        return self.report
