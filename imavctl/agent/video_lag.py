"""Marker views are older than the odometry they are fused with: move them to the present.

A real drone's video arrives later than its navdata: the AR Drone 2.0's picture is about 75 ms
behind the navdata attitude of the same moment ([ref §8.4], [TUM]). Fused as if current, a view
taken while the drone turns at 1 rad/s is 4° off in yaw; the localization then pulls its yaw
estimate back by that much, and the chi-square gate rejects the next, correct views, which now
disagree with the overconfident estimate by more than their noise: the estimate drifts on
odometry alone until it is far off (a simulated 5-drone IMAV flight drifted 0.3 m within 6 s
next to the window wall while two known markers were in view).

``VideoLag`` keeps the last second of odometry poses and re-expresses each observation
``T_drone(t_c)_marker`` (captured at ``t_c = stamp - lag_s``) in the body frame of the latest
odometry pose: ``inv(inv(O(t_c)) ⊕ O(now)) ⊕ z``, with ``O(t_c)`` interpolated between the two
odometry poses around ``t_c``. Only the odometry's motion over the lag enters, so its drift does
not (a few centimetres of flow error per second are a millimetre over 75 ms).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from imavctl.geometry import compose, inverse, wrap_angle
from imavctl.messages import MarkerObservation, MarkerObservations, OdometryEstimate


class VideoLag:
    """Odometry history and the compensation of marker views by a fixed video lag.

    Parameters
    ----------
    lag_s : float
        How much older a view is than the odometry of the same arrival time (s, > 0).
    history_s : float
        Odometry kept (s); views older than that are used as they are.
    """

    def __init__(self, lag_s: float, history_s: float = 1.0):
        if not lag_s > 0.0:
            raise ValueError(f"lag_s must be positive, not {lag_s}")
        self.lag_s = float(lag_s)
        self.history_s = max(float(history_s), 2.0 * self.lag_s)
        self._times: deque[float] = deque()
        self._poses: deque[tuple[float, ...]] = deque()

    def record(self, odometry: OdometryEstimate) -> None:
        """Append one odometry estimate (times must not decrease; an older one resets)."""
        t_s = float(odometry.time_s)
        if self._times and t_s < self._times[-1]:
            self.reset()
        self._times.append(t_s)
        self._poses.append(tuple(float(v) for v in odometry.pose))
        while self._times and self._times[0] < t_s - self.history_s:
            self._times.popleft()
            self._poses.popleft()

    def reset(self) -> None:
        """Forget the history (after a jump of the odometry, e.g. a re-synchronisation)."""
        self._times.clear()
        self._poses.clear()

    def pose_at(self, t_s: float) -> tuple[float, ...] | None:
        """The odometry pose at ``t_s`` (linear between samples, angles the short way round);
        None outside the history."""
        times = self._times
        if not times or t_s < times[0] or t_s > times[-1]:
            return None
        k = len(times) - 1
        while k > 0 and times[k - 1] > t_s:
            k -= 1
        if k == 0 or times[k] == t_s:
            return self._poses[k]
        t0, t1 = times[k - 1], times[k]
        w = (t_s - t0) / (t1 - t0)
        a, b = self._poses[k - 1], self._poses[k]
        lin = [a[j] + w * (b[j] - a[j]) for j in range(3)]
        ang = [wrap_angle(a[j] + w * wrap_angle(b[j] - a[j])) for j in range(3, 6)]
        return (*lin, *ang)

    def compensate(self, observations: MarkerObservations) -> MarkerObservations:
        """The views moved into the latest odometry pose's body frame (unchanged when the
        capture time is outside the history or the drone has not moved)."""
        if not observations.observations or not self._times:
            return observations
        then = self.pose_at(observations.time_s - self.lag_s)
        if then is None:
            return observations
        now = self._poses[-1]
        if all(math.isclose(p, q, rel_tol=0.0, abs_tol=1e-12) for p, q in zip(then, now)):
            return observations
        # the pose of the capture body frame in the current one
        back = compose(inverse(np.array(now)), np.array(then))
        moved = tuple(
            MarkerObservation(
                o.marker_id,
                tuple(compose(back, np.asarray(o.pose_in_drone)).tolist()),
                o.range_m,
            )
            for o in observations.observations
        )
        return MarkerObservations(observations.time_s, moved)
