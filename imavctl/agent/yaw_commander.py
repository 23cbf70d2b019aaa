"""Yaw commander: the yaw reference that keeps the camera on the markers (paper Sec. 3.3.7).

[ref §4.11] Looking at a point (a pole centre) recomputes yaw = atan2(yt - y, xt - x) from
the current pose every cycle; a fixed direction passes through; otherwise the last reference is
held. If a goal has both, the point wins [ref §4.1].
"""

from __future__ import annotations

import math

from imavctl.geometry import wrap_angle
from imavctl.messages import MissionGoal, Pose6

# Closer than this to the look-at point the bearing is meaningless: keep the previous reference.
MIN_LOOK_DISTANCE_M = 0.10


class YawCommander:
    """Holds the current yaw reference; ``step`` returns it (None until anything set one)."""

    def __init__(self) -> None:
        self._yaw_ref: float | None = None

    @property
    def yaw_ref_rad(self) -> float | None:
        return self._yaw_ref

    def step(self, now_s: float, pose: Pose6, goal: MissionGoal | None) -> float | None:
        if goal is not None and goal.look_at_point is not None:
            dx = goal.look_at_point[0] - pose[0]
            dy = goal.look_at_point[1] - pose[1]
            if math.hypot(dx, dy) >= MIN_LOOK_DISTANCE_M:
                self._yaw_ref = math.atan2(dy, dx)
            elif self._yaw_ref is None:
                self._yaw_ref = wrap_angle(float(pose[3]))
        elif goal is not None and goal.look_at_yaw_rad is not None:
            self._yaw_ref = wrap_angle(float(goal.look_at_yaw_rad))
        return self._yaw_ref
