"""Gaps in the agent's own steps: a frozen (SIGSTOP) or starved process, a GC pause, a suspended
laptop. Nothing was estimated or commanded meanwhile, and the drone did what its platform does
without commands (the last command for up to its link timeout, then its own hover, drifting).

Integrating the last command over the gap would put the estimate metres off, and a localization
whose covariance never grew would then gate out the very markers that could correct it (a
resumed agent flew its mission 9 m off). Instead, once a step comes more than
``step_gap_fault_s`` after the previous one:

- the odometry jumps the gap without integrating (``PoseEstimator.coast``), its position
  uncertain by how far the drone may have gone; on the first navdata measured after the gap
  its directly measured states (yaw, altitude, tilt) are set to the measurement
  (``PoseEstimator.resync``) and the localization composes its increments from there
  (``Localization.rebase``), so that jump is not taken for motion;
- the localization's drone pose gets the same uncertainty (``Localization.inflate``);
- data stamped before the gap's end (less ``RESYNC_MARGIN_S``) is dropped (``fresh``): it shows
  where the drone was, not where it is. A process stopped and resumed is handed what its
  transport still held: at least the last message from before the stop, delivered first (measured
  with Zenoh over TCP after SIGSTOP/SIGCONT), and an unread sample may still wait in a driver's
  buffer. Corrected on such a detection, the inflated localization snapped back to the pose
  before the freeze, the markers it then saw were gated out against the collapsed covariance and
  the resumed drone flew its mission 1.3 m off;
- the pose is not trusted until ``CONFIRM_FRAMES`` marker frames with every innovation inside
  the localization's gate have followed the gap (``corrected``) and the localization's position
  std is under ``relocalized_sigma_m``: the first frame after the gap is taken whatever it says
  (the covariance is wide), the next ones test where it put the drone. A frame whose every marker
  is gated out says the estimate is somewhere else: the count restarts and the pose's covariance
  is inflated again, so the next markers can pull it. A frame with some markers in and some out
  counts neither way (a far marker's planar flip is gated out now and then in normal flight).
  Meanwhile the supervisor keeps the drone in its own hover
  (RELOCALIZING) and the mission clock stops; it still shares its pose, so the others keep it as
  an obstacle, with its uncertainty (``Agent.pose_uncertainty_m``, the localization's position
  std): the others widen its keep-out by it, since the pose is where the drone was before the gap
  and the firmware's hover has moved it since (shared as if trusted, it led a neighbour within
  0.24 m of it). Without re-localization in ``SupervisorConfig.relocalize_timeout_s`` it lands in
  place.

The same code runs in ``sim`` (fault ``freeze:D@T0-T1``) and ``run``.
"""

from __future__ import annotations

import math
from typing import TypeVar

from imavctl.agent.localization import Localization
from imavctl.agent.pose_estimator import PoseEstimator
from imavctl.agent.safety_relocalize import position_std_m
from imavctl.messages import (
    DroneCommand,
    LocalizationEstimate,
    MarkerObservations,
    Navdata,
    OdometryEstimate,
)

# How far the drone may have gone in a gap: the speed it had plus what it could gain, while its
# last command may have held (the platform's link timeout, plus a second to brake), then a hover
# drift. Chosen, generous: the markers decide where it really is.
GAP_SPEED_MARGIN_MPS = 0.5
GAP_DRIFT_MPS = 0.1
RESYNC_MARGIN_S = 0.5  # data stamped this long before the gap's end was measured before it
# marker frames after a gap with every innovation in the gate before the pose is trusted (at the
# camera's 30 Hz, a sixth of a second of views: a handful of independent checks, not one)
CONFIRM_FRAMES = 5

Stamped = TypeVar("Stamped", Navdata, MarkerObservations)


class StepGapGuard:
    """Detects gaps between an agent's steps and re-localizes before the pose is trusted again.

    Parameters
    ----------
    fault_gap_s : float
        A gap (s) between two steps longer than this is a fault.
    relocalized_sigma_m : float
        The pose is trusted again once the localization's position std (m) is below this.
    hold_s : float
        How long (s) the drone may have kept flying its last command (the platform's link
        timeout).

    Attributes
    ----------
    gaps : list of (float, float)
        (end time s, length s) of every gap.
    untrusted_since_s : float or None
        Since when (s) the pose is not trusted; None while it is.
    stale_dropped : int
        Messages (navdata, marker frames) dropped as stamped before a gap's end.
    """

    def __init__(self, fault_gap_s: float, relocalized_sigma_m: float, hold_s: float):
        self.fault_gap_s = fault_gap_s
        self.relocalized_sigma_m = relocalized_sigma_m
        self.hold_s = hold_s
        self.gaps: list[tuple[float, float]] = []
        self.untrusted_since_s: float | None = None
        self._last_step_s: float | None = None
        self._resync_after_s: float | None = None
        self._stale_before_s = -math.inf  # data stamped before this (s) is dropped
        self.stale_dropped = 0
        self._stale_at_gap = 0  # stale_dropped at the last gap
        self._confirmed = 0  # consistent marker frames since the last gap
        self._inflation = (0.0, 0.0)  # (xy m, yaw rad) std added at the last gap

    @property
    def gap_std_m(self) -> float:
        """The position std (m) the last gap added: how far the drone may have gone in it."""
        return self._inflation[0]

    def gap(self, now_s: float) -> float | None:
        """The gap (s) before this step if it is a fault, else None (call once per step)."""
        last_s, self._last_step_s = self._last_step_s, now_s
        if last_s is None or not now_s - last_s > self.fault_gap_s:
            return None
        return now_s - last_s

    def after_gap(
        self,
        now_s: float,
        gap_s: float,
        speed_mps: float,
        pose_estimator: PoseEstimator,
        localization: Localization | None,
    ) -> tuple[OdometryEstimate, str]:
        """Jump the estimators over the gap (module docstring); returns the odometry after it
        and the event line."""
        std_m = (speed_mps + GAP_SPEED_MARGIN_MPS) * min(gap_s, self.hold_s + 1.0)
        std_m += GAP_DRIFT_MPS * gap_s
        odometry = pose_estimator.coast(now_s, std_m)
        self._inflation = (std_m, min(0.5, 0.1 + 0.01 * gap_s))
        if localization is not None:
            localization.predict(odometry)
            localization.inflate(*self._inflation)
        self.gaps.append((now_s, gap_s))
        self._resync_after_s = now_s - RESYNC_MARGIN_S
        self._stale_before_s = now_s - RESYNC_MARGIN_S
        self._stale_at_gap = self.stale_dropped
        self._confirmed = 0
        if self.untrusted_since_s is None:
            self.untrusted_since_s = now_s
        return odometry, (
            f"no step for {gap_s:.1f} s (frozen, starved or suspended): the pose is not trusted "
            f"(may be {std_m:.1f} m off) until re-localized on markers"
        )

    def fresh(self, message: Stamped | None) -> Stamped | None:
        """``message`` (navdata or a marker frame), or None when it is stamped before the last
        gap's end less ``RESYNC_MARGIN_S`` (data from before or during the gap: module
        docstring). Without a gap every message passes."""
        if message is None or message.time_s >= self._stale_before_s:
            return message
        self.stale_dropped += 1
        return None

    def corrected(self, localization: Localization) -> None:
        """After the localization's correction with a marker frame: while the pose is not
        trusted, counts the frames whose every innovation passed the gate; a frame with every
        marker gated out restarts the count and inflates the pose's covariance again (the
        estimate is elsewhere: let the next markers pull it); a mixed frame counts neither way."""
        if self.untrusted_since_s is None:
            return
        nis = localization.last_nis
        if not nis:  # only markers seen for the first time (mapped, nothing tested)
            return
        gate = localization.config.gate_chi2
        rejected = sum(1 for n in nis if n > gate)
        if not rejected:
            self._confirmed += 1
            return
        if rejected == len(nis):
            self._confirmed = 0
            localization.inflate(*self._inflation)

    def resync(
        self,
        now_s: float,
        navdata: Navdata | None,
        last_command: DroneCommand,
        pose_estimator: PoseEstimator,
        localization: Localization | None,
    ) -> OdometryEstimate | None:
        """On the first navdata measured after a gap: the odometry step with the resync (and the
        localization rebased on it); None otherwise (the caller steps as usual)."""
        after_s = self._resync_after_s
        if after_s is None or navdata is None or navdata.time_s < after_s:
            return None
        self._resync_after_s = None
        odometry = pose_estimator.resync(now_s, navdata, last_command)
        if localization is not None:
            localization.rebase(odometry)
        return odometry

    def trusted(self, now_s: float, estimate: LocalizationEstimate | None) -> tuple[bool, str]:
        """Whether the pose may be flown on; the event line when it just became so (else "")."""
        since = self.untrusted_since_s
        if since is None:
            return True, ""
        if (
            self._resync_after_s is not None
            or self._confirmed < CONFIRM_FRAMES
            or estimate is None
            or estimate.time_s <= since
            or position_std_m(estimate) > self.relocalized_sigma_m
        ):
            return False, ""
        self.untrusted_since_s = None
        stale = self.stale_dropped - self._stale_at_gap
        return True, (
            f"re-localized on markers {now_s - since:.1f} s after the gap ({self._confirmed} "
            f"consistent marker frames; {stale} messages stamped before the gap's end dropped)"
        )
