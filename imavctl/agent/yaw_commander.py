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
        """The last yaw reference in rad (world frame, wrapped to [-pi, pi)), None before any."""
        return self._yaw_ref

    def step(self, now_s: float, pose: Pose6, goal: MissionGoal | None) -> float | None:
        """Yaw reference for the scheduler's current goal.

        Parameters
        ----------
        now_s : float
            Agent time in s (unused: the reference depends on the pose only).
        pose : Pose6
            The drone's estimated pose ``[x_m, y_m, z_m, yaw_rad, pitch_rad, roll_rad]``, world
            frame.
        goal : MissionGoal or None
            The current goal; its ``look_at_point`` (x_m, y_m) wins over ``look_at_yaw_rad``.

        Returns
        -------
        float or None
            Yaw reference in rad, world frame: the bearing to the look-at point (kept when the
            drone is within ``MIN_LOOK_DISTANCE_M`` of it), the goal's fixed yaw, or the previous
            reference when the goal sets neither; None until some goal has set one.
        """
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
