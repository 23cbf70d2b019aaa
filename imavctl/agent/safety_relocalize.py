"""Lost on a blind stretch: a drone whose own position uncertainty has grown looks for markers.

The localization corrects the odometry only with markers in view; along a stretch where the
mission's yaw shows none (validate's W507), the estimate drifts and the planner's safety margin
(0.24 m on IMAV: what tracking and localization errors may use) is spent. The EKF knows it: its
position covariance grows with the distance flown blind. Above ``LOST_SIGMA_M`` of position std
(``sqrt(var_x + var_y)``) the drone turns its camera to the heading that sees the most known
markers, as a drone holding its place does (the yaw commander's holding view: the visibility
model of the marker sensor and the validator), and keeps flying its path; once the std is below
``RELOCALIZED_SIGMA_M`` again the mission's yaw rules are back. That is well below the threshold:
the EKF is confident again sooner than it is right (``no_marker_in_view`` 3 drones seed 1: drone
2 was still 0.43 m off at a std of 0.11 m), so the drone keeps looking until the markers have had
the time to pull the estimate in (with 0.10 m, drone 3 of that flight touched the north bound
again).

Inert while the localization is good: the threshold is above what a flight that sees markers
reaches (the IMAV mission's 1-drone flights peak at 0.13 m of std, before the first markers
after take-off). Found in ``examples/broken/no_marker_in_view.imav`` with 3 drones, seed 1: drone
3 flew the 12 m east side facing the net, its std grew to 0.42 m and its error to 0.7 m, and it
squeezed between a landed drone's keep-out and the arena's north bound with its hull 7 cm past
the bound.
"""

from __future__ import annotations

import math

from imavctl.messages import LocalizationEstimate

LOST_SIGMA_M = 0.20  # position std (m) above which the camera looks for markers
RELOCALIZED_SIGMA_M = 0.05  # ... and below which the mission's yaw is back (hysteresis)


def position_std_m(estimate: LocalizationEstimate) -> float:
    """The estimate's horizontal position std ``sqrt(var_x + var_y)`` (m; inf if not finite)."""
    cov = estimate.covariance
    std_m = math.sqrt(max(0.0, float(cov[0][0]) + float(cov[1][1])))
    return std_m if math.isfinite(std_m) else math.inf


class RelocalizeWatch:
    """Whether the drone should look for markers now (see the module docstring).

    Parameters
    ----------
    lost_sigma_m : float
        Position std (m) above which it should.
    relocalized_sigma_m : float
        Position std (m) below which it no longer should (< ``lost_sigma_m``).
    """

    def __init__(
        self,
        lost_sigma_m: float = LOST_SIGMA_M,
        relocalized_sigma_m: float = RELOCALIZED_SIGMA_M,
    ) -> None:
        if not 0.0 < relocalized_sigma_m < lost_sigma_m:
            raise ValueError("need 0 < relocalized_sigma_m < lost_sigma_m")
        self.lost_sigma_m = lost_sigma_m
        self.relocalized_sigma_m = relocalized_sigma_m
        self.active = False

    def step(self, estimate: LocalizationEstimate | None) -> tuple[bool, str | None]:
        """(look for markers, the event to log when that changed, else None).

        Parameters
        ----------
        estimate : LocalizationEstimate or None
            The localization's latest estimate; None (no localization, or the drone is not
            flying under the agent's control): no.
        """
        if estimate is None:
            self.active = False
            return False, None
        std_m = position_std_m(estimate)
        if not self.active and std_m > self.lost_sigma_m:
            self.active = True
            return True, (
                f"position std {std_m:.2f} m > {self.lost_sigma_m:.2f} m: "
                "camera on the known markers until re-localized"
            )
        if self.active and std_m < self.relocalized_sigma_m:
            self.active = False
            return False, f"re-localized (position std {std_m:.2f} m): mission yaw again"
        return self.active, None
