"""What a tuning solve depends on: the tunable parameters, the constraints, the weights, the legs.

``TuneSpec`` is hashed for the cache (``cache.spec_key``); ``profile_params`` / ``apply_params``
move values between a controller-profile dump and the flat parameter names of ``model.py``.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from imavctl.config import FiniteFloat, StrictModel
from imavctl.tuning import model as M
from imavctl.tuning.legs import Leg

# Decision variables: name -> (profile section, profile key, lower bound, upper bound).
TUNABLE: dict[str, tuple[str, str, float, float]] = {
    "v_at_max_mps": ("saturations", "v_at_max_mps", 0.30, 2.5),
    "v_ct_max_mps": ("saturations", "v_ct_max_mps", 0.10, 1.0),
    "yaw_rate_max_cmd": ("saturations", "yaw_rate_max_cmd", 0.05, 1.0),
    "position_kp": ("position", "kp", 0.10, 0.75),  # <= 3x the original: noise in the real loop
    "speed_kp": ("speed", "kp", 0.10, 1.0),
    "speed_ki": ("speed", "ki", 0.05, 1.0),
}
DEFAULT_FREE = ("v_at_max_mps", "v_ct_max_mps", "yaw_rate_max_cmd", "position_kp")


class TuneConstraints(StrictModel):
    """Limits the tuned controller must respect (defaults and their origins in each description)."""

    camera_fx_px: FiniteFloat = Field(
        default=564.4, gt=0, description="AR Drone front camera focal length (task brief)"
    )
    exposure_s: FiniteFloat = Field(
        default=0.010, gt=0, description="assumed exposure, 10 ms (brief: 10-20 ms)"
    )
    max_blur_px: FiniteFloat = Field(
        default=3.0, gt=0, description="blur the ArUco detector tolerates (brief: 2-3 px)"
    )
    max_yaw_rate_radps: FiniteFloat | None = Field(
        default=None, gt=0, description="overrides the blur-derived limit"
    )
    flow_max_speed_mps: FiniteFloat = Field(
        default=2.0, gt=0, description="optical-flow validity limit (2.0 m/s; [ref §4.4])"
    )
    marker_range_min_m: FiniteFloat | None = Field(
        default=1.5,
        gt=0,
        description="closest marker range in flight (the IMAV lap is 1.5 m outside the poles, [ref §3.7]); "
        "bounds the translational blur fx*v*exposure/range; None = not constrained",
    )
    tilt_max_rad: FiniteFloat = Field(
        default=M.DRIVER.euler_angle_max_rad, gt=0, description="driver euler_angle_max [ref §5.2]"
    )
    cross_track_max_m: FiniteFloat = Field(
        default=0.24, gt=0, description="arena drone safety_margin_m (IMAV 0.24 m)"
    )
    initial_offset_m: FiniteFloat = Field(
        default=0.15, ge=0, description="lateral offset of the offset-leg scenario"
    )
    tolerance_m: FiniteFloat = Field(
        default=0.4, gt=0, description="move accepted within this per axis [ref §3.7]"
    )
    yaw_tolerance_deg: FiniteFloat = Field(
        default=20.0, gt=0, description="yaw accepted within this [ref §3.7]"
    )

    @property
    def yaw_rate_limit_radps(self) -> float:
        if self.max_yaw_rate_radps is not None:
            return self.max_yaw_rate_radps
        return self.max_blur_px / (self.camera_fx_px * self.exposure_s)

    @property
    def blur_speed_limit_mps(self) -> float | None:
        """Speed across the line of sight that blurs a marker at ``marker_range_min_m`` by max_blur_px."""
        if self.marker_range_min_m is None:
            return None
        return self.max_blur_px * self.marker_range_min_m / (self.camera_fx_px * self.exposure_s)

    @property
    def speed_limit_mps(self) -> float:
        blur = self.blur_speed_limit_mps
        return self.flow_max_speed_mps if blur is None else min(self.flow_max_speed_mps, blur)


class TuneWeights(StrictModel):
    time_per_s: FiniteFloat = Field(default=1.0, ge=0)
    rms_cross_track_per_m: FiniteFloat = Field(
        default=10.0, ge=0, description="1 cm RMS costs as much as 0.1 s"
    )
    regularization: FiniteFloat = Field(default=0.01, ge=0)


class TuneSpec(StrictModel):
    """Everything a solve depends on (hashed for the cache)."""

    base: dict[str, Any] = Field(description="base controller profile, model_dump()")
    legs: list[Leg] = Field(min_length=1)
    constraints: TuneConstraints = TuneConstraints()
    weights: TuneWeights = TuneWeights()
    free: list[str] = Field(default_factory=lambda: list(DEFAULT_FREE))
    dt_s: FiniteFloat = Field(default=0.05, gt=0, le=0.1)
    legs_source: str = "representative IMAV 2013 lap [ref §3.7]"


def profile_params(profile_dump: dict[str, Any]) -> dict[str, float]:
    """The model's parameter dict from a profile dump (nested dict)."""
    sat, pos, spd, yaw = (profile_dump[k] for k in ("saturations", "position", "speed", "yaw"))
    return {
        "v_at_max_mps": sat["v_at_max_mps"],
        "v_ct_max_mps": sat["v_ct_max_mps"],
        "pitch_max_cmd": sat["pitch_max_cmd"],
        "roll_max_cmd": sat["roll_max_cmd"],
        "yaw_rate_max_cmd": sat["yaw_rate_max_cmd"],
        "position_kp": pos["kp"],
        "position_kd": pos["kd"],
        "speed_kp": spd["kp"],
        "speed_ki": spd["ki"],
        "yaw_kp": yaw["kp"],
        "yaw_kd": yaw["kd"],
        "tilt_tr_s": profile_dump["filters"]["tilt_tr_s"],
        "a_max_mps2": profile_dump["trajectory"]["a_max_mps2"],
        "speed_tr_s": profile_dump["trajectory"]["speed_tr_s"],
    }


def apply_params(profile_dump: dict[str, Any], values: dict[str, float]) -> dict[str, Any]:
    """A copy of the profile dump with the tuned values written in (vxy_max = v_at + v_ct, [ref §4.3] ratios)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in profile_dump.items()}
    for name, value in values.items():
        section, key, _, _ = TUNABLE[name]
        out[section][key] = float(value)
    sat = out["saturations"]
    sat["vxy_max_mps"] = float(sat["v_at_max_mps"] + sat["v_ct_max_mps"])
    return out


# ----------------------------------------------------------------------------- scenarios
