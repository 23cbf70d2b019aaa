"""Simulator configuration: the identified AR Drone 2.0 model, driver limits, sensor noise, rates.

Every default is documented with its origin: "[ref §N.M]" is a section of docs/reference.md
(the original cvg_quadrotor_swarm code and the AR Drone's figures, with sources); "chosen" marks
values the original did not have (its simulator had no noise, no drift, no battery model).
"""

from __future__ import annotations

import math

from pydantic import Field

from imavctl.config import FiniteFloat, StrictModel
from imavctl.platform.ardrone import DriverLimits, VehicleModel


class SensorNoise(StrictModel):
    """Navdata noise (chosen: the original simulator had none, [ref §4.8]). Standard deviations."""

    attitude_std_rad: FiniteFloat = Field(
        0.005, ge=0, description="chosen ~0.3 deg, the EKF's 0.333 deg [ref §4.4]"
    )
    yaw_std_rad: FiniteFloat = Field(
        0.01, ge=0, description="chosen ~0.6 deg white noise on the magnetometer yaw"
    )
    yaw_drift_rw_rad_per_sqrt_s: FiniteFloat = Field(
        0.003,
        ge=0,
        description="chosen: random-walk yaw drift, ~1.4 deg after 1 min, ~2.8 deg after 4 min",
    )
    yaw_offset_max_rad: FiniteFloat = Field(
        math.pi,
        ge=0,
        le=math.pi,
        description="chosen: magnetometer-frame offset drawn uniform in +-max per drone",
    )
    altitude_std_m: FiniteFloat = Field(0.015, ge=0, description="chosen: ultrasonic ~1.5 cm")
    flow_std_mps: FiniteFloat = Field(0.03, ge=0, description="chosen: optical-flow speed noise")
    flow_scale_std: FiniteFloat = Field(
        0.02, ge=0, description="chosen: flow scale error 1 + N(0, 0.02) per drone"
    )
    battery_drain_flying_pct_per_min: FiniteFloat = Field(
        8.0, ge=0, description="chosen: ~12 min flight on the 1000 mAh AR Drone 2.0 pack"
    )
    battery_drain_idle_pct_per_min: FiniteFloat = Field(
        0.3, ge=0, description="chosen: powered on the ground"
    )


class SimConfig(StrictModel):
    """Rates, flight-mode profile, hover drift (plus the vehicle, limits and noise models)."""

    physics_hz: FiniteFloat = Field(200.0, gt=0, description="200 Hz [ref §4.8]")
    navdata_hz: FiniteFloat = Field(
        30.0, gt=0, description="30 Hz (the AR Drone sends 15-200 Hz) [ref §2.2]"
    )
    takeoff_height_m: FiniteFloat = Field(0.7, gt=0, description="linear climb to 0.7 m [ref §4.8]")
    takeoff_duration_s: FiniteFloat = Field(3.0, gt=0, description="in 3.0 s [ref §4.8]")
    landing_speed_mps: FiniteFloat = Field(0.5, gt=0, description="descends at 0.5 m/s [ref §4.8]")
    hover_brake_time_s: FiniteFloat = Field(
        0.5,
        gt=0,
        description="chosen: the on-board hover's velocity loop (tilt ref = dv / (T ktr g))",
    )
    hover_altitude_gain_per_s: FiniteFloat = Field(
        1.0, gt=0, description="chosen: hover altitude hold P gain"
    )
    hover_drift_speed_std_mps: FiniteFloat = Field(
        0.02,
        ge=0,
        description="chosen: hover velocity set-point random process (Ornstein-Uhlenbeck) std",
    )
    hover_drift_tau_s: FiniteFloat = Field(2.0, gt=0, description="chosen: its correlation time")
    hover_yaw_drift_std_radps: FiniteFloat = Field(
        0.005, ge=0, description="chosen: hover yaw-rate wander std"
    )
    battery_initial_pct: FiniteFloat = Field(100.0, ge=0, le=100)
    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    limits: DriverLimits = Field(default_factory=DriverLimits)
    noise: SensorNoise = Field(default_factory=SensorNoise)

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz
