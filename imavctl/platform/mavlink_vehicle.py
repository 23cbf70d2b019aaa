"""What the MAVLink driver knows of its vehicle, and what it counts.

``VehicleState`` is the autopilot as its telemetry describes it (kind, ids, mode, armed, sensor
health, battery, landed state, estimator flags), updated from HEARTBEAT and the status messages;
``MavlinkCounters`` the driver's counters; ``TELEMETRY_REQUEST_HZ`` the rates the driver asks
for after the first heartbeat. Used by ``platform/mavlink_driver.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from imavctl.platform import mavlink as mav
from imavctl.platform.link import DriverCounters

TELEMETRY_REQUEST_HZ = {  # asked with MAV_CMD_SET_MESSAGE_INTERVAL after the first heartbeat
    30: 30.0,  # ATTITUDE
    32: 30.0,  # LOCAL_POSITION_NED
    132: 10.0,  # DISTANCE_SENSOR
    106: 10.0,  # OPTICAL_FLOW_RAD
    147: 1.0,  # BATTERY_STATUS
    245: 5.0,  # EXTENDED_SYS_STATE
    mav.MSG_ESTIMATOR_STATUS: 1.0,  # PX4
    mav.MSG_EKF_STATUS_REPORT: 1.0,  # ArduPilot
}


@dataclass
class MavlinkCounters(DriverCounters):
    """The MAVLink driver's counters (``navdata_packets``: one per LOCAL_POSITION_NED;
    ``navdata_malformed``: bytes pymavlink could not parse; ``decode_errors``: frames the
    companion camera could not read)."""

    vision_sent: int = 0
    optical_flow_received: int = 0
    commands_rejected: int = 0
    """Non-finite velocity commands (sent as zero)."""
    command_acks: dict[str, int] = field(default_factory=dict)
    """COMMAND_ACK results by command and result ('400:0' ...)."""
    mode_commands_failed: int = 0


@dataclass
class VehicleState:
    """The autopilot's state from its heartbeat, SYS_STATUS and EXTENDED_SYS_STATE."""

    autopilot: str = ""
    system_id: int = 0
    component_id: int = 0
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    landed_state: int = mav.MAV_LANDED_STATE_UNDEFINED
    sensors_present: int = 0
    sensors_enabled: int = 0
    sensors_health: int = 0
    battery_pct: float = math.nan
    estimator_flags: int | None = None
    """ESTIMATOR_STATUS (PX4) / EKF_STATUS_REPORT (ArduPilot) flags; None before the first."""

    @property
    def estimator_ok(self) -> bool | None:
        """A local position estimate (attitude, horizontal velocity, relative horizontal position);
        None when the autopilot has not reported its estimator."""
        if self.estimator_flags is None:
            return None
        return (self.estimator_flags & mav.LOCAL_POSITION_FLAGS) == mav.LOCAL_POSITION_FLAGS

    @property
    def sensors_healthy(self) -> bool:
        """Every enabled sensor reports healthy (SYS_STATUS)."""
        return (self.sensors_enabled & ~self.sensors_health) == 0

    @property
    def mode(self) -> str:
        return mav.mode_name(self.autopilot, self.custom_mode) if self.autopilot else "unknown"

    def on_heartbeat(self, msg: Any) -> None:
        """An autopilot's HEARTBEAT: its kind and ids (from the first), mode, armed, status."""
        if not self.autopilot:
            self.autopilot = mav.AUTOPILOT_IDS.get(msg.autopilot, "")
            self.system_id, self.component_id = msg.get_srcSystem(), msg.get_srcComponent()
        self.custom_mode = int(msg.custom_mode)
        self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        self.system_status = int(msg.system_status)

    STATUS_MESSAGES: ClassVar[frozenset[str]] = frozenset(
        {
            "BATTERY_STATUS",
            "SYS_STATUS",
            "EXTENDED_SYS_STATE",
            "ESTIMATOR_STATUS",
            "EKF_STATUS_REPORT",
        }
    )

    def on_status(self, kind: str, msg: Any) -> None:
        """One of ``STATUS_MESSAGES``: battery, sensor health, landed state, estimator flags."""
        if kind == "BATTERY_STATUS":
            if msg.battery_remaining >= 0:
                self.battery_pct = float(msg.battery_remaining)
        elif kind == "SYS_STATUS":
            self.sensors_present = int(msg.onboard_control_sensors_present)
            self.sensors_enabled = int(msg.onboard_control_sensors_enabled)
            self.sensors_health = int(msg.onboard_control_sensors_health)
            if msg.battery_remaining >= 0 and math.isnan(self.battery_pct):
                self.battery_pct = float(msg.battery_remaining)
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        else:  # ESTIMATOR_STATUS (PX4) / EKF_STATUS_REPORT (ArduPilot)
            self.estimator_flags = int(msg.flags)

    def prearm(self) -> dict[str, Any]:
        """What the autopilot says before arming: mode, armed, system status, sensor health,
        battery, landed state, its estimator's flags."""
        return {
            "autopilot": self.autopilot,
            "mode": self.mode,
            "armed": self.armed,
            "system_status": self.system_status,
            "sensors_healthy": self.sensors_healthy,
            "unhealthy_sensors": self.sensors_enabled & ~self.sensors_health,
            "battery_pct": self.battery_pct,
            "landed_state": self.landed_state,
            "estimator_ok": self.estimator_ok,
            "estimator_flags": self.estimator_flags,
        }
