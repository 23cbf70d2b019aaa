"""Trajectory-controller profile: saturations, cascade gains, filters and trajectory-planning limits.

One pydantic model with plain float/bool/str fields, so a tuner (imavctl/tuning, casadi) can write
profiles with ``tomli_w`` from ``model_dump()``. The defaults here are the original IMAV 2013 values
(config Set B) [ref §4.3] and equal the packaged ``imavctl/profiles/default_controller.toml``.
Effective gains are DeltaKp x K of the original; altitude signs are converted from its z-down frame
to our z-up frame (the original Kp -0.665 /m in z-down is +0.665 /m here).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from imavctl.config import FiniteFloat, StrictModel, parse_model, read_toml
from imavctl.errors import ConfigError, SourceLocation
from imavctl.platform.driver import ControlLevel

DEFAULT_PROFILE_RESOURCE = "default_controller.toml"


class Saturations(StrictModel):
    """Speed-reference and command limits (cmd = normalized [-1, 1]) [ref §4.3]."""

    v_at_max_mps: FiniteFloat = Field(
        default=0.525,
        gt=0,
        description="along-track feed-forward 2-D limit: vxy_at_ratio 0.75 x 0.70 [ref §4.3]",
    )
    v_ct_max_mps: FiniteFloat = Field(
        default=0.175,
        gt=0,
        description="cross/along-track correction 2-D limit: 0.25 x 0.70 [ref §4.3]",
    )
    vxy_max_mps: FiniteFloat = Field(
        default=0.70, gt=0, description="speed reference limit in position mode (Set B) [ref §4.3]"
    )
    dz_at_max_cmd: FiniteFloat = Field(
        default=0.75,
        gt=0,
        le=1,
        description="vertical feed-forward limit: dz_at_ratio 0.75 [ref §4.3]",
    )
    dz_ct_max_cmd: FiniteFloat = Field(
        default=0.25,
        gt=0,
        le=1,
        description="altitude-correction limit in trajectory mode [ref §4.3]",
    )
    pitch_max_cmd: FiniteFloat = Field(
        default=0.30, gt=0, le=1, description="Set B [master 0.50] [ref §4.3]"
    )
    roll_max_cmd: FiniteFloat = Field(
        default=0.30, gt=0, le=1, description="Set B [master 0.50] [ref §4.3]"
    )
    yaw_rate_max_cmd: FiniteFloat = Field(
        default=0.75, gt=0, le=1, description="dyaw_max [ref §4.3]"
    )
    climb_max_cmd: FiniteFloat = Field(default=1.0, gt=0, le=1, description="dz_max [ref §4.3]")


class PidGains(StrictModel):
    """Effective PID gains (DeltaKp x K of the original). ki 0 makes it a PD."""

    kp: FiniteFloat = Field(ge=0)
    ki: FiniteFloat = Field(default=0.0, ge=0)
    kd: FiniteFloat = Field(default=0.0, ge=0)


class Filters(StrictModel):
    """Low-pass filters alpha = exp(-3 dt / tr): tr is the ~95 % rise time (LowPassFilter.cpp) [ref §4.3]."""

    tilt_tr_s: FiniteFloat = Field(
        default=0.30, gt=0, description="pitch/roll output filter [ref §4.3]"
    )
    speed_derivative_tr_s: FiniteFloat = Field(
        default=0.15, gt=0, description="tr_v of the filtered x/y derivatives [ref §4.3]"
    )
    yaw_rate_derivative_tr_s: FiniteFloat = Field(
        default=0.20, gt=0, description="tr_dyaw [ref §4.3]"
    )
    climb_derivative_tr_s: FiniteFloat = Field(default=0.30, gt=0, description="tr_dz [ref §4.3]")
    speed_derivative_max_mps: FiniteFloat = Field(
        default=2.0, gt=0, description="feedback speed saturation [ref §4.3]"
    )
    yaw_rate_derivative_max_radps: FiniteFloat = Field(default=3.5, gt=0, description="[ref §4.3]")
    climb_derivative_max_mps: FiniteFloat = Field(default=2.0, gt=0, description="[ref §4.3]")


class TrajectoryLimits(StrictModel):
    """State machine, turn and speed-plan parameters (Set B) [ref §4.3]."""

    checkpoint_clearance_m: FiniteFloat = Field(
        default=0.5,
        gt=0,
        description="checkpoint reached at this 3-D distance; Set B 0.5 [A/master 0.35]",
    )
    chk_radius_m: FiniteFloat = Field(
        default=0.25, gt=0, description="planning radius chk_R; Set B 0.25 [0.35]"
    )
    a_max_mps2: FiniteFloat = Field(
        default=0.50, gt=0, description="speed-plan acceleration [ref §4.3]"
    )
    speed_tr_s: FiniteFloat = Field(
        default=1.70, ge=0, description="speed-plan reaction distance term speed_tr*|v| [ref §4.3]"
    )
    stall_speed_mps: FiniteFloat = Field(
        default=0.25, gt=0, description="speed at corners sharper than the arc range [ref §4.3]"
    )
    safety_zone_m: FiniteFloat = Field(
        default=1.0,
        gt=0,
        description="off-line / behind-start / radius / altitude limit before HOVER [ref §4.3]",
    )
    turn_safety_angle_deg: FiniteFloat = Field(
        default=-5.0, le=0, description="TURN aborts when the arc angle falls below this [ref §4.3]"
    )
    turn_alpha_min_deg: FiniteFloat = Field(
        default=75.0, gt=0, lt=180, description="arcs only for alpha >= this [ref §4.3]"
    )
    turn_alpha_max_deg: FiniteFloat = Field(
        default=171.0, gt=0, lt=180, description="arcs only for alpha <= this [ref §4.3]"
    )
    lookahead_checkpoints: int = Field(
        default=5, ge=1, description="speed plan looks this many checkpoints ahead [ref §4.3]"
    )
    tilt_feedforward_enabled: bool = Field(
        default=False,
        description="Set B sets activate_tiltfo 1, but old-dev read it from the wrong tag [ref §4.3]: off",
    )
    tilt_feedforward_cmd_per_rad: FiniteFloat = Field(
        default=2.3873, ge=0, description="1/24 cmd per degree [ref §4.3]"
    )
    tilt_feedforward_tr_s: FiniteFloat = Field(
        default=0.30, gt=0, description="filter of the velocity-reference derivative [ref §4.3]"
    )
    climb_rate_per_cmd_mps: FiniteFloat = Field(
        default=1.0,
        gt=0,
        description="vertical speed at climb cmd 1.0: control_vz_max 1000 mm/s [ref §4.3, §5.1]",
    )
    yaw_rate_per_cmd_radps: FiniteFloat = Field(
        default=1.75,
        gt=0,
        description="yaw rate at yaw cmd 1.0 for velocity-level platforms: the AR Drone's "
        "control_yaw 1.75 rad/s [ref §5.2]",
    )

    @model_validator(mode="after")
    def _arc_range(self) -> TrajectoryLimits:
        if self.turn_alpha_min_deg >= self.turn_alpha_max_deg:
            raise ValueError("turn_alpha_min_deg must be below turn_alpha_max_deg")
        return self


CONTROLLER_LOOPS: dict[ControlLevel, tuple[str, ...]] = {
    ControlLevel.ATTITUDE: ("position", "speed", "yaw", "altitude"),
    ControlLevel.VELOCITY: ("position", "yaw", "altitude"),
}
"""The gain sections the controller runs for a platform of each control level: a platform that
closes its own velocity loop (PX4, ArduPilot) leaves the speed loop (and the tilt filter and
feed-forward) to its autopilot."""


class ControllerProfile(StrictModel):
    """Everything the trajectory controller needs; defaults = the original IMAV 2013 values."""

    name: str = "imav2013"
    source: str = "cvg_quadrotor_swarm Set B trajectory_controller_config.xml [ref §4.3]"
    control_level: Literal["attitude", "velocity"] = Field(
        default="attitude",
        description="the platform control level these gains were tuned for: attitude (the "
        "whole cascade, AR Drone / Tello) or velocity (position, yaw and altitude loops only)",
    )
    rate_hz: FiniteFloat = Field(
        default=30.0, gt=0, description="controller rate (Ts 0.033) [ref §4.3]"
    )
    saturations: Saturations = Saturations()
    position: PidGains = Field(
        default=PidGains(kp=0.255, ki=0.0, kd=0.124), description="(m/s)/m; 0.125 x (2.04, 0, 0.99)"
    )
    speed: PidGains = Field(
        default=PidGains(kp=0.322, ki=0.322, kd=0.0699),
        description="cmd per m/s; 0.045 x (7.1521, 7.1521, 1.5534)",
    )
    yaw: PidGains = Field(
        default=PidGains(kp=1.68, ki=0.0, kd=0.201),
        description="cmd per rad; 0.3 x (5.60, 0, 0.67)",
    )
    altitude: PidGains = Field(
        default=PidGains(kp=0.665, ki=0.0, kd=0.175),
        description="cmd per m, z-up; 0.5 x (1.33, 0, 0.35)",
    )
    filters: Filters = Filters()
    trajectory: TrajectoryLimits = TrajectoryLimits()

    @property
    def tuned_loops(self) -> tuple[str, ...]:
        """The gain sections this profile's tuning is for (``CONTROLLER_LOOPS``)."""
        return CONTROLLER_LOOPS[ControlLevel(self.control_level)]


def load_controller_profile(path: Path | str | None = None) -> ControllerProfile:
    """Load a profile TOML (key-path errors as ConfigError); None loads the packaged default."""
    if path is None:
        resource = resources.files("imavctl.profiles").joinpath(DEFAULT_PROFILE_RESOURCE)
        with resources.as_file(resource) as real_path:
            data = read_toml(Path(real_path))
            return parse_model(
                ControllerProfile, data, f"<package>/imavctl/profiles/{DEFAULT_PROFILE_RESOURCE}"
            )
    data = read_toml(Path(path))
    sections = set(ControllerProfile.model_fields) - {"name", "source"}
    if {"walls", "poles", "bounds", "markers"} & set(data) and not sections & set(data):
        raise ConfigError(
            "this is an arena file, not a controller profile",
            SourceLocation(str(path)),
            hint="give it as --arena; a profile has [position], [yaw] ... (see `imavctl tune`)",
        )
    return parse_model(ControllerProfile, data, str(path))
