"""Yaw commander: the yaw reference that keeps the camera on the markers (paper Sec. 3.3.7).

[ref §4.11] Looking at a point (a pole centre) recomputes yaw = atan2(yt - y, xt - x) from
the current pose every cycle; a fixed direction passes through; otherwise the last reference is
held. If a goal has both, the point wins [ref §4.1].

Beyond the paper: a drone that *holds* (waits for another drone, or holds a yield spot) has no
direction of travel to watch, so it turns its camera to the heading that sees the most markers of
its a-priori map (:func:`imavctl.planning.visibility.best_view_yaw`, the visibility model of the
simulator's marker sensor and the validator), and back to the mission's yaw when it moves on.
Without it a waiting drone hovers on odometry alone wherever the mission's yaw sees no marker,
and its estimate drifts for the whole wait (the warehouse example: 0.8 m).

The turn waits until the drone has held for ``HOLD_VIEW_AFTER_S`` without a break: a planner
whose status flaps between "waiting" and "planned" (a contested goal, drones closing in) made
the camera swing to the markers and back every half second. Each swing turned the drone at up to
1.4 rad/s, and a marker view fused in such a turn (100 ms old) left the localization's yaw 3-6
degrees off; on the blind leg after it, along the window wall with only unmapped wall markers in
view, that yaw error grew into 0.5 m of position error, and the drone touched the big window's
edge (the IMAV mission, 7 drones, seed 2 of the real profile).
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.geometry import wrap_angle
from imavctl.messages import MissionGoal, Pose6
from imavctl.planning.visibility import MarkerVisibility, best_view_yaw

# Closer than this to the look-at point the bearing is meaningless: keep the previous reference.
MIN_LOOK_DISTANCE_M = 0.10
# A holding drone turns its camera to the markers once it has held this long without a break (s).
HOLD_VIEW_AFTER_S = 2.0


class YawCommander:
    """Holds the current yaw reference; ``step`` returns it (None until anything set one).

    Parameters
    ----------
    visibility : MarkerVisibility, optional
        The camera's visibility model over the arena; None: a holding drone keeps the mission's
        yaw.
    """

    def __init__(self, visibility: MarkerVisibility | None = None) -> None:
        self._yaw_ref: float | None = None
        self._mission_ref: float | None = None  # the mission's rules alone
        self._visibility = visibility
        self._usable = (
            np.array([m.known for m in visibility.arena.markers], dtype=bool)
            if visibility is not None
            else np.zeros(0, dtype=bool)
        )
        self.holding_view = False  # the reference is a holding drone's marker heading
        self._holding_since_s: float | None = None  # start of the current hold (s)

    @property
    def yaw_ref_rad(self) -> float | None:
        """The last yaw reference in rad (world frame, wrapped to [-pi, pi)), None before any."""
        return self._yaw_ref

    def step(
        self, now_s: float, pose: Pose6, goal: MissionGoal | None, hold: bool = False
    ) -> float | None:
        """Yaw reference for the scheduler's current goal.

        Parameters
        ----------
        now_s : float
            Agent time in s (times the hold: the holding view starts ``HOLD_VIEW_AFTER_S`` into
            it).
        pose : Pose6
            The drone's estimated pose ``[x_m, y_m, z_m, yaw_rad, pitch_rad, roll_rad]``, world
            frame.
        goal : MissionGoal or None
            The current goal; its ``look_at_point`` (x_m, y_m) wins over ``look_at_yaw_rad``.
        hold : bool
            The drone holds its place for other drones (waiting, or at a yield spot), or it is
            lost (its position std past ``safety_relocalize.LOST_SIGMA_M``): look at the
            markers instead once it has held for ``HOLD_VIEW_AFTER_S`` (see the module
            docstring).

        Returns
        -------
        float or None
            Yaw reference in rad, world frame: while holding (after the first
            ``HOLD_VIEW_AFTER_S``), the heading that sees the most
            known markers (when any is in view from some heading); else the bearing to the
            look-at point (kept when the drone is within ``MIN_LOOK_DISTANCE_M`` of it), the
            goal's fixed yaw, or the previous reference when the goal sets neither; None until
            some goal has set one.
        """
        if goal is not None and goal.look_at_point is not None:
            dx = goal.look_at_point[0] - pose[0]
            dy = goal.look_at_point[1] - pose[1]
            if math.hypot(dx, dy) >= MIN_LOOK_DISTANCE_M:
                self._mission_ref = math.atan2(dy, dx)
            elif self._mission_ref is None:
                self._mission_ref = wrap_angle(float(pose[3]))
        elif goal is not None and goal.look_at_yaw_rad is not None:
            self._mission_ref = wrap_angle(float(goal.look_at_yaw_rad))
        if not hold:
            self._holding_since_s = None
        elif self._holding_since_s is None:
            self._holding_since_s = now_s
        held_s = now_s - self._holding_since_s if self._holding_since_s is not None else 0.0
        if (
            hold
            and held_s >= HOLD_VIEW_AFTER_S - 1e-9
            and self._visibility is not None
            and self._usable.any()
        ):
            prefer = self._yaw_ref if self.holding_view else self._mission_ref
            yaw, seen = best_view_yaw(
                self._visibility,
                float(pose[0]),
                float(pose[1]),
                float(pose[2]),
                self._usable,
                float(pose[3]) if prefer is None else prefer,
            )
            if seen:
                self._yaw_ref, self.holding_view = yaw, True
                return self._yaw_ref
        self.holding_view = False
        self._yaw_ref = self._mission_ref
        return self._yaw_ref
