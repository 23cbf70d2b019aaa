"""Simulator configuration: the identified AR Drone 2.0 model, driver limits, sensor noise, rates.

Every default is documented with its origin. "ref 6.2" etc. are sections of
shared/reference/original_code_facts.md (the original cvg_quadrotor_swarm code); "chosen" marks
values the original did not have (its simulator had no noise, no drift, no battery model).
"""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from imavctl.config import FiniteFloat, StrictModel


class VehicleModel(StrictModel):
    """Identified AR Drone 2.0 response to normalized commands (ref 6.2; same model as the EKF).

    pitch/roll: first order ``tilt' = (K*u - tilt) * pole`` with K = input gain x identified gain.
    yaw rate and vertical speed: second order ``y'' + a1 y' + a0 y = a0 K u``.
    Horizontal: ``a = ktr * (g * R(yaw) [sin(pitch), -sin(roll)] - ki (|v| + ci) v)`` (FLU).
    """

    pitch_pole_per_s: FiniteFloat = Field(24.607, gt=0, description="ref 6.2: pitch pole (tau 0.040639 s)")
    roll_pole_per_s: FiniteFloat = Field(15.317, gt=0, description="ref 6.2: roll pole (tau 0.065288 s)")
    tilt_input_gain_deg: FiniteFloat = Field(10.0, gt=0, description="ref 6.1: 10 deg per unit pitch/roll")
    pitch_gain: FiniteFloat = Field(2.3663, gt=0, description="ref 6.2: identified pitch gain (1 cmd = 23.7 deg)")
    roll_gain: FiniteFloat = Field(2.5185, gt=0, description="ref 6.2: identified roll gain (1 cmd = 25.2 deg)")
    yaw_rate_input_gain_degps: FiniteFloat = Field(100.0, gt=0, description="ref 6.1: 100 deg/s per unit")
    yaw_rate_gain: FiniteFloat = Field(0.92985, gt=0, description="ref 6.2: identified yaw-rate gain (93 deg/s)")
    yaw_rate_a1: FiniteFloat = Field(12.821, gt=0, description="ref 6.2: s^2 + 12.821 s + 72.283")
    yaw_rate_a0: FiniteFloat = Field(72.283, gt=0, description="ref 6.2 (Tw 0.11762 s, zeta 0.754)")
    climb_gain_mps: FiniteFloat = Field(0.97201, gt=0, description="ref 6.2: identified vz gain, m/s per unit")
    climb_a1: FiniteFloat = Field(3.3651, gt=0, description="ref 6.2: s^2 + 3.3651 s + 14.598")
    climb_a0: FiniteFloat = Field(14.598, gt=0, description="ref 6.2 (Tw 0.26173 s, zeta 0.44037)")
    ktr: FiniteFloat = Field(2.0, gt=0, description="ref 6.2: horizontal acceleration gain")
    ki: FiniteFloat = Field(0.12152, gt=0, description="ref 6.2: drag 0.0496 x 2.45")
    ci: FiniteFloat = Field(4.0, ge=0, description="ref 6.2: drag offset, m/s")
    g_mps2: FiniteFloat = Field(9.81, gt=0, description="ref 6.2")

    @model_validator(mode="after")
    def _underdamped(self) -> "VehicleModel":
        for name in ("yaw_rate", "climb"):
            zeta = getattr(self, f"{name}_a1") / (2.0 * math.sqrt(getattr(self, f"{name}_a0")))
            if not zeta < 1.0:
                raise ValueError(f"{name} channel must be underdamped (zeta {zeta:.3f} >= 1 is not supported)")
        return self

    @property
    def pitch_rad_per_cmd(self) -> float:
        return math.radians(self.tilt_input_gain_deg) * self.pitch_gain

    @property
    def roll_rad_per_cmd(self) -> float:
        return math.radians(self.tilt_input_gain_deg) * self.roll_gain

    @property
    def yaw_rate_radps_per_cmd(self) -> float:
        return math.radians(self.yaw_rate_input_gain_degps) * self.yaw_rate_gain

    @property
    def yaw_rate_wn_zeta(self) -> tuple[float, float]:
        wn = math.sqrt(self.yaw_rate_a0)
        return wn, self.yaw_rate_a1 / (2.0 * wn)

    @property
    def climb_wn_zeta(self) -> tuple[float, float]:
        wn = math.sqrt(self.climb_a0)
        return wn, self.climb_a1 / (2.0 * wn)

    def steady_speed_mps(self, tilt_rad: float) -> float:
        """Speed where drag balances tilt: g sin(tilt) = ki (v + ci) v."""
        thrust = self.g_mps2 * math.sin(abs(tilt_rad)) / self.ki
        return (-self.ci + math.sqrt(self.ci * self.ci + 4.0 * thrust)) / 2.0


class DriverLimits(StrictModel):
    """AR Drone driver settings (ref 6.5, ardrone_indoors.launch): the references are clamped here."""

    euler_angle_max_rad: FiniteFloat = Field(0.21, gt=0, description="ref 6.5: 0.21 rad (12 deg)")
    control_vz_max_mps: FiniteFloat = Field(1.0, gt=0, description="ref 6.5: 1000 mm/s")
    control_yaw_radps: FiniteFloat = Field(1.75, gt=0, description="ref 6.5: 1.75 rad/s")
    altitude_max_m: FiniteFloat = Field(7.0, gt=0, description="ref 6.5: 7000 mm")


class SensorNoise(StrictModel):
    """Navdata noise (chosen: the original simulator had none, ref 8.1). Standard deviations."""

    attitude_std_rad: FiniteFloat = Field(0.005, ge=0, description="chosen ~0.3 deg, the EKF's 0.333 deg (ref 6.3)")
    yaw_std_rad: FiniteFloat = Field(0.01, ge=0, description="chosen ~0.6 deg white noise on the magnetometer yaw")
    yaw_drift_rw_rad_per_sqrt_s: FiniteFloat = Field(
        0.003, ge=0, description="chosen: random-walk yaw drift, ~1.4 deg after 1 min, ~2.8 deg after 4 min"
    )
    yaw_offset_max_rad: FiniteFloat = Field(
        math.pi, ge=0, le=math.pi, description="chosen: magnetometer-frame offset drawn uniform in +-max per drone"
    )
    altitude_std_m: FiniteFloat = Field(0.015, ge=0, description="chosen: ultrasonic ~1.5 cm")
    flow_std_mps: FiniteFloat = Field(0.03, ge=0, description="chosen: optical-flow speed noise")
    flow_scale_std: FiniteFloat = Field(0.02, ge=0, description="chosen: flow scale error 1 + N(0, 0.02) per drone")
    battery_drain_flying_pct_per_min: FiniteFloat = Field(
        8.0, ge=0, description="chosen: ~12 min flight on the 1000 mAh AR Drone 2.0 pack"
    )
    battery_drain_idle_pct_per_min: FiniteFloat = Field(0.3, ge=0, description="chosen: powered on the ground")


class SimConfig(StrictModel):
    """Rates, flight-mode profile, hover drift (plus the vehicle, limits and noise models)."""

    physics_hz: FiniteFloat = Field(200.0, gt=0, description="ref 8.1: 200 Hz")
    navdata_hz: FiniteFloat = Field(30.0, gt=0, description="DESIGN rates: 30 Hz (the AR Drone sends 15-200 Hz)")
    takeoff_height_m: FiniteFloat = Field(0.7, gt=0, description="ref 8.1: linear climb to 0.7 m")
    takeoff_duration_s: FiniteFloat = Field(3.0, gt=0, description="ref 8.1: in 3.0 s")
    landing_speed_mps: FiniteFloat = Field(0.5, gt=0, description="ref 8.1: descends at 0.5 m/s")
    hover_brake_time_s: FiniteFloat = Field(
        0.5, gt=0, description="chosen: the on-board hover's velocity loop (tilt ref = dv / (T ktr g))"
    )
    hover_altitude_gain_per_s: FiniteFloat = Field(1.0, gt=0, description="chosen: hover altitude hold P gain")
    hover_drift_speed_std_mps: FiniteFloat = Field(
        0.02, ge=0, description="chosen: hover velocity set-point random process (Ornstein-Uhlenbeck) std"
    )
    hover_drift_tau_s: FiniteFloat = Field(2.0, gt=0, description="chosen: its correlation time")
    hover_yaw_drift_std_radps: FiniteFloat = Field(0.005, ge=0, description="chosen: hover yaw-rate wander std")
    battery_initial_pct: FiniteFloat = Field(100.0, ge=0, le=100)
    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    limits: DriverLimits = Field(default_factory=DriverLimits)
    noise: SensorNoise = Field(default_factory=SensorNoise)

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz
