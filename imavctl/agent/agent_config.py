"""What an agent is configured with: its modules' rates and its options (pydantic models), and
the keeper of one module's rate (``ModuleRate``).

Apart from the agent itself so that a config file (a sweep's ``agent.*`` parameters, a run's
options) is checked without loading the agent's modules and their compiled kernels.
"""

from __future__ import annotations

import math

from pydantic import Field

from imavctl.agent.supervisor import SupervisorConfig
from imavctl.config import FiniteFloat, StrictModel
from imavctl.platform.ardrone import LinkLossFailsafe


class AgentRates(StrictModel):
    """Module rates in Hz (the original system's values, [ref §2.2])."""

    odometry_hz: FiniteFloat = Field(default=30.0, gt=0)
    localization_hz: FiniteFloat = Field(default=30.0, gt=0)
    controller_hz: FiniteFloat = Field(default=30.0, gt=0)
    planner_hz: FiniteFloat = Field(default=20.0, gt=0)
    supervisor_hz: FiniteFloat = Field(default=20.0, gt=0)
    scheduler_hz: FiniteFloat = Field(default=10.0, gt=0)
    pose_share_hz: FiniteFloat = Field(default=20.0, gt=0)


class AgentConfig(StrictModel):
    """The agent's options: module rates, localization on or off, step-gap fault handling,
    the platform's link-loss failsafe and the video's lag."""

    rates: AgentRates = AgentRates()
    use_localization: bool = Field(default=True, description="false: fly on odometry alone")
    step_gap_fault_s: FiniteFloat = Field(
        default=1.0,
        gt=0,
        description="no step for longer than this (a frozen or starved process, a suspended "
        "machine) is a fault: the pose is not trusted until re-localized on markers",
    )
    relocalized_sigma_m: FiniteFloat = Field(
        default=0.3, gt=0, description="after a gap, the pose is trusted again below this std"
    )
    link_loss_failsafe: LinkLossFailsafe | None = Field(
        default=SupervisorConfig.model_fields["failsafe"].default,  # one home: the supervisor's
        description="what the drone does on its own when its link is lost (its platform's; "
        "the simulated drone's by default); None: not known to land it, so a drone whose link "
        "never comes back stays an obstacle at its last pose until the run ends",
    )
    video_lag_s: FiniteFloat = Field(
        default=0.0,
        ge=0.0,
        le=1.0,
        description="how much older a marker view is than the navdata arriving with it (s; "
        "the AR Drone's 75 ms, [ref §8.4]); views are moved to the present by the odometry's "
        "motion since (agent/video_lag.py); 0: fused as they are",
    )


class ModuleRate:
    """When one module is next due at its rate (``due(now_s)``: run it now?), keeping its phase."""

    __slots__ = ("next_s", "period_s")

    def __init__(self, hz: float):
        self.period_s = 1.0 / hz
        self.next_s = 0.0

    def due(self, now_s: float) -> bool:
        next_s = self.next_s
        if now_s + 1e-9 < next_s:
            return False
        # keep the phase; skip missed periods instead of bursting
        period_s = self.period_s
        periods = math.floor((now_s - next_s) / period_s) + 1
        self.next_s = next_s + period_s * (periods if periods > 1 else 1)
        return True
