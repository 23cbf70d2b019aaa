"""Realism profiles of the simulator: what a real flight has that the identified model lacks.

A ``RealismProfile`` switches on, one by one, the effects between the agent and the air it
flies in: transport delays on every link (``delays``), indoor air (``air``: drafts, gusts, the
downwash under a neighbour, ground effect), the battery's voltage sag and load-dependent drain
(``battery``), the ultrasonic altimeter's floor clutter and crosstalk (``sonar``) and the camera
model (``camera``). Two profiles are built in:

- ``ideal``: every effect off. The simulator is then exactly what it was before the effects
  existed (same seed, same numbers).
- ``real`` (the default of ``imavctl sim``): every effect on with the figures below.

Each figure cites its source in docs/reference.md as ``[ref §N.M]``; a figure no source gives
is marked "our estimate" there and here. A TOML file can start from either profile and change
any key (``base = "real"`` then e.g. ``[air.gusts] enabled = false``): see ``load_realism``.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field

from imavctl.config import FiniteFloat, StrictModel, load_model, merge_dicts, parse_model, read_toml
from imavctl.errors import ConfigError, SourceLocation, UsageError

Platform = Literal["ardrone2", "tello"]
E = TypeVar("E", bound="Effect")


class Effect(StrictModel):
    """One of the effects a profile switches on or off (``enabled = false``: the ideal model's)."""

    enabled: bool = True


class DelayConfig(Effect):
    """The links' timing: one-way transport delays (s) on each link of a drone, applied on the
    virtual clock, and the navdata rate the platform really sends.

    What the agent receives stands for the world that long ago (stamped at its arrival, as a
    real driver stamps it); what it sends acts that long later.
    """

    navdata_hz: FiniteFloat = Field(
        15.0,
        gt=0,
        le=1000.0,
        description="[ref §5.2] AR Drone: the IMAV 2013 launch file's demo-mode navdata, about "
        "15 Hz (the ideal simulator sends 30 Hz)",
    )
    command_uplink_s: FiniteFloat = Field(
        0.075,
        ge=0,
        le=2.0,
        description="[ref §8.4] AR Drone: command sent -> acted on (100 ms control delay of "
        "[TUM] less the 25 ms navdata leg)",
    )
    navdata_s: FiniteFloat = Field(
        0.025,
        ge=0,
        le=2.0,
        description="[ref §8.4] AR Drone: measured -> received (half of [TUM]'s 25 ms navdata "
        "ping plus its 20 ms allowance for ROS)",
    )
    video_s: FiniteFloat = Field(
        0.100,
        ge=0,
        le=5.0,
        description="[ref §8.4] AR Drone: capture + encode + WiFi + decode ([TUM]: video 75 ms "
        "behind the navdata attitude, which is itself 25 ms late)",
    )
    pose_sharing_s: FiniteFloat = Field(
        0.030,
        ge=0,
        le=2.0,
        description="[ref §8.4] agent -> agent pose message over the ground network (our "
        "estimate: one ROS hop between the ground computers)",
    )


PLATFORM_DELAYS: dict[str, DelayConfig] = {
    "ardrone2": DelayConfig(),
    # [ref §8.4] Tello: no published measurement; video at the low end of the users' reports
    # [ref §8.2], command and state legs our estimate (one WiFi hop with the SDK's text protocol)
    "tello": DelayConfig(
        navdata_hz=10.0,  # [ref §6.2] the state datagrams, about 10 Hz
        command_uplink_s=0.050,
        navdata_s=0.050,
        video_s=0.300,
        pose_sharing_s=0.030,
    ),
}
"""Delays per platform ([ref §8.4]); ``RealismProfile.platform`` picks one for ``real``."""


class DraftConfig(Effect):
    """Indoor drafts: a smooth random air velocity field of position and time (a sum of a few
    travelling plane waves, phases and directions drawn from the sim seed)."""

    speed_std_mps: FiniteFloat = Field(
        0.25,
        ge=0,
        le=3.0,
        description="[ref §8.4] per horizontal axis. THE CALIBRATION KNOB: no published figure; "
        "chosen in the plausible 0.1-0.3 m/s so that the IMAV mission reproduces the paper's "
        "horizontal tracking error (Table 1, [ref §2.5]; docs/results.md)",
    )
    vertical_fraction: FiniteFloat = Field(
        0.3, ge=0, le=1.0, description="[ref §8.4] vertical std / horizontal std (our estimate)"
    )
    length_scale_m: FiniteFloat = Field(
        6.0, gt=0, description="[ref §8.4] wavelength of the field (our estimate: hall-sized)"
    )
    time_scale_s: FiniteFloat = Field(
        20.0, gt=0, description="[ref §8.4] period of the field's changes (our estimate)"
    )
    modes: int = Field(4, ge=1, le=16, description="plane waves per axis (bounded field)")


class GustConfig(Effect):
    """Gust events: the whole hall's air moves at once (a door, the ventilation), each gust a
    1-cosine pulse in a random horizontal direction at Poisson-distributed times."""

    rate_per_min: FiniteFloat = Field(0.5, ge=0, le=60.0, description="[ref §8.4] our estimate")
    peak_speed_mps: FiniteFloat = Field(
        0.4, ge=0, le=5.0, description="[ref §8.4] our estimate (a door opening)"
    )
    duration_s: FiniteFloat = Field(4.0, gt=0, le=60.0, description="[ref §8.4] our estimate")


class DownwashConfig(Effect):
    """The disturbed air under a flying drone: a cylinder of downward flow of the drone's
    radius below its rotors, weakening with the distance below it."""

    induced_speed_mps: FiniteFloat = Field(
        3.7,
        ge=0,
        le=20.0,
        description="[ref §8.4] momentum theory at hover: sqrt(m g / (2 rho A)) with m 0.42 kg, "
        "four 0.1 m rotors, rho 1.2 kg/m^3",
    )
    decay_length_m: FiniteFloat = Field(
        0.8, gt=0, description="[ref §8.4] e-folding distance below the drone (our estimate)"
    )
    depth_m: FiniteFloat = Field(
        3.0, gt=0, description="[ref §8.4] no effect further below (our estimate)"
    )
    radius_m: FiniteFloat | None = Field(
        None, gt=0, description="cylinder radius (None: the arena's drone radius)"
    )


class GroundEffectConfig(Effect):
    """More thrust near the floor (Cheeseman-Bennett: T / T_free = 1 / (1 - (R / 4 h)^2))."""

    rotor_radius_m: FiniteFloat = Field(
        0.1, gt=0, le=1.0, description="[ref §8.4] AR Drone rotor radius (our estimate)"
    )


class AirConfig(Effect):
    """The air the drones fly in; each part can be switched off on its own."""

    drag_rate_per_s: FiniteFloat = Field(
        0.97,
        ge=0,
        description="[ref §8.4] acceleration per m/s of vertical air speed: the identified "
        "horizontal drag ktr ki ci [ref §5.1] (horizontally the model's own drag acts)",
    )
    draft: DraftConfig = Field(default_factory=DraftConfig)
    gusts: GustConfig = Field(default_factory=GustConfig)
    downwash: DownwashConfig = Field(default_factory=DownwashConfig)
    ground_effect: GroundEffectConfig = Field(default_factory=GroundEffectConfig)


class BatteryConfig(Effect):
    """A 3-cell LiPo pack: open-circuit voltage by charge, sag under load, thrust ~ voltage^2."""

    cells: int = Field(3, ge=1, le=12, description="[ref §5.7] AR Drone 2.0: 3S LiPo")
    capacity_mah: FiniteFloat = Field(
        1000.0, gt=0, description="[ref §5.7] the AR Drone 2.0's stock pack"
    )
    hover_current_a: FiniteFloat = Field(
        4.1,
        gt=0,
        description="[ref §8.4] at full charge: hovering until the low-battery landing then "
        "takes 11 min, the middle of the published 10-12 min",
    )
    internal_resistance_ohm: FiniteFloat = Field(
        0.10, ge=0, description="[ref §8.4] pack resistance (our estimate)"
    )
    thrust_to_weight_full: FiniteFloat = Field(
        1.7, gt=1.0, description="[ref §8.4] at full charge (our estimate)"
    )
    low_battery_land_pct: FiniteFloat = Field(
        20.0,
        ge=0,
        le=100,
        description="[ref §5.7] the firmware lands at its low-battery flag (VBAT_LOW); 20 % is "
        "the level our AR Drone emulator uses (unverified)",
    )


class SonarConfig(Effect):
    """The ultrasonic altimeter's errors beyond its white noise (sim/sonar.py): the floor's
    clutter under the beam, the neighbours' pings, the firmware's filtering."""

    floor_std_m: FiniteFloat = Field(
        0.05,
        ge=0,
        le=0.5,
        description="[ref §8.4] relief of the floor under the beam (mats, cables, pads). THE "
        "VERTICAL CALIBRATION KNOB: no published figure; chosen so that the IMAV mission's "
        "vertical error approaches the paper's (Table 1, [ref §2.5]; docs/results.md)",
    )
    floor_length_m: FiniteFloat = Field(
        1.0, gt=0, description="[ref §8.4] wavelength of the relief (our estimate)"
    )
    crosstalk_range_m: FiniteFloat = Field(
        4.0,
        ge=0,
        description="[ref §8.4] a neighbour's pings are heard within this horizontal distance "
        "(our estimate: off the floor, a ping at 4 m travels about 5 m at 1.5 m altitude, "
        "within the altimeter's range)",
    )
    crosstalk_prob: FiniteFloat = Field(
        0.1, ge=0, le=1, description="[ref §8.4] per sample and neighbour in range (our estimate)"
    )
    min_range_m: FiniteFloat = Field(
        0.25, ge=0, description="[ref §8.4] the shortest range the altimeter reports (our estimate)"
    )
    firmware_time_constant_s: FiniteFloat = Field(
        0.3,
        ge=0,
        description="[ref §8.4] the firmware's altitude filter (our estimate; it also fuses the "
        "accelerometers, so single echoes reach the navdata smoothed)",
    )


PLATFORM_LOW_BATTERY_PCT: dict[str, float] = {"ardrone2": 20.0, "tello": 10.0}
"""Charge (%) at which the firmware lands by itself ([ref §8.4]; both unverified)."""


# --- camera: the geometric sensor's corner model (sim/marker_sensor.py) and the rendered
# camera's effects (sim/camera_render.py)

CAMERA_FIT_FILE = Path(__file__).with_name("camera_fit.toml")
"""The fitted corner model written by ``python -m imavctl.runtime.fit_camera``."""


class FitProvenance(StrictModel):
    """How a corner model was fitted (enough to re-run it: no date, no machine)."""

    command: str = Field(description="the command that wrote the file")
    seed: int
    samples: int = Field(ge=0, description="rendered views")
    corners: int = Field(ge=0, description="detected corners the fit used")
    artefacts: str = Field(description="what the frames had")
    marker_size_m: FiniteFloat = Field(gt=0.0)


class CornerModel(StrictModel):
    """Detected-corner error (px) against the true outline, by range r (m, camera to marker
    centre) and viewing angle theta (off the marker's normal):

    sigma_px = sigma_px_at_0 + sigma_px_per_m * r + sigma_px_per_tan2 * tan(theta)^2
    (per image axis, after the bias), and an inward shift towards the marker's image centre
    bias_px = bias_px_at_0 + bias_px_per_m * r (clipped at 0).
    """

    sigma_px_at_0: FiniteFloat = Field(ge=0.0, description="fitted, see provenance")
    sigma_px_per_m: FiniteFloat = Field(description="fitted")
    sigma_px_per_tan2: FiniteFloat = Field(description="fitted")
    bias_px_at_0: FiniteFloat = Field(description="fitted")
    bias_px_per_m: FiniteFloat = Field(description="fitted")
    sigma_px_min: FiniteFloat = Field(default=0.05, gt=0.0, description="floor of sigma")
    provenance: FitProvenance | None = None

    def sigma_px(self, range_m: ArrayLike, cos_facing: ArrayLike) -> NDArray[np.float64]:
        """Corner noise std (px) per image axis."""
        cos2 = np.maximum(np.asarray(cos_facing) ** 2, 1e-6)
        tan2 = (1.0 - cos2) / cos2
        sigma = self.sigma_px_at_0 + self.sigma_px_per_m * np.asarray(range_m)
        return np.maximum(sigma + self.sigma_px_per_tan2 * tan2, self.sigma_px_min)

    def bias_px(self, range_m: ArrayLike) -> NDArray[np.float64]:
        """Inward shift (px) of every corner towards its marker's image centre."""
        return np.maximum(self.bias_px_at_0 + self.bias_px_per_m * np.asarray(range_m), 0.0)


@cache
def fitted_corner_model(path: Path = CAMERA_FIT_FILE) -> CornerModel:
    """The corner model of ``imavctl/sim/camera_fit.toml`` (what ``fit_camera`` wrote)."""
    return load_model(CornerModel, path, "camera fit file")


class RenderEffects(StrictModel):
    """The real-frame effects of the rendered camera, each switchable (all off: today's frames)."""

    lens_blur_sigma_px: FiniteFloat = Field(
        default=0.0, ge=0.0, description="Gaussian blur of the optics (px std; 0: off)"
    )
    velocity_blur: bool = Field(
        default=False,
        description="motion blur from the angular rates and the velocity (else yaw rate only)",
    )
    exposure_changes: bool = Field(default=False, description="auto-exposure gain random walk")
    exposure_log_std: FiniteFloat = Field(
        default=0.15, ge=0.0, description="stationary std of log(gain) (our choice)"
    )
    exposure_time_constant_s: FiniteFloat = Field(
        default=2.0, gt=0.0, description="correlation time of the gain (our choice)"
    )
    h264: bool = Field(default=False, description="H.264 encode + decode of every frame")
    h264_bitrate_kbps: FiniteFloat = Field(
        default=1000.0, gt=0.0, description="[ref §5.2] the IMAV launch file's video bitrate"
    )
    h264_fps: int = Field(default=30, gt=0, description="[ref §5.6] 30 fps; one IDR a second")


REAL_RENDER_EFFECTS = RenderEffects(
    lens_blur_sigma_px=0.5, velocity_blur=True, exposure_changes=True, h264=False
)
"""The rendered camera's effects under ``real`` ([ref §8.4]); H.264 is off by default for its CPU
cost (about 4 ms a frame) and switched on with ``[camera.render] h264 = true``."""


class CameraRealism(Effect):
    """The camera's realism (its models live in sim/marker_sensor.py and sim/camera_render.py).

    ``corner_model``: the geometric sensor's corner noise growing with range and viewing angle
    plus the detector's inward bias, fitted by ``python -m imavctl.runtime.fit_camera``
    ([ref §8.4]); ``corners = false`` keeps the ideal sensor's constant 0.7 px and no bias.
    ``render``: what ``--camera render`` frames get (lens and motion blur, exposure, H.264), each
    switchable in ``[camera.render]``. ``enabled = false`` is the ideal camera whatever the rest.
    """

    corners: bool = Field(
        default=True, description="the corner model in the geometric sensor (else 0.7 px, no bias)"
    )
    corner_model: CornerModel = Field(
        default_factory=fitted_corner_model,
        description="[ref §8.4] fitted to detection on rendered frames (imavctl/sim/camera_fit.toml)",
    )
    render: RenderEffects = Field(
        default_factory=lambda: REAL_RENDER_EFFECTS, description="[ref §8.4]"
    )

    def active_corner_model(self) -> CornerModel | None:
        """The geometric sensor's corner model under this profile (None: the ideal sensor)."""
        return self.corner_model if self.enabled and self.corners else None

    def render_effects(self) -> RenderEffects:
        """The rendered camera's effects under this profile (none when disabled)."""
        return self.render if self.enabled else RenderEffects()


class RealismProfile(StrictModel):
    """Which real-flight effects the simulator adds, with their figures ([ref §8.4])."""

    name: str = Field("real", min_length=1, max_length=64)
    platform: Platform = Field(
        "ardrone2", description="the platform whose delays and low-battery level apply"
    )
    delays: DelayConfig = Field(default_factory=DelayConfig)
    air: AirConfig = Field(default_factory=AirConfig)
    battery: BatteryConfig = Field(default_factory=BatteryConfig)
    sonar: SonarConfig = Field(default_factory=SonarConfig)
    camera: CameraRealism = Field(default_factory=CameraRealism)

    def navdata_hz(self, default_hz: float) -> float:
        """The navdata rate (Hz): the platform's with delays on, else ``default_hz``."""
        return self.delays.navdata_hz if self.delays.enabled else default_hz

    def video_lag_s(self) -> float:
        """How much older a marker view is than the navdata arriving with it (s, >= 0): what
        the agent's ``AgentConfig.video_lag_s`` compensates ([TUM]'s 75 ms for the AR Drone)."""
        return max(0.0, self.delay_s("video") - self.delay_s("navdata"))

    def delay_s(self, path: Literal["command", "navdata", "video", "pose"]) -> float:
        """One link's delay in s (0 when delays are off)."""
        d = self.delays
        if not d.enabled:
            return 0.0
        return {
            "command": d.command_uplink_s,
            "navdata": d.navdata_s,
            "video": d.video_s,
            "pose": d.pose_sharing_s,
        }[path]


def _off(model: E) -> E:
    return model.model_copy(update={"enabled": False})


def ideal_profile() -> RealismProfile:
    """Every effect off: the simulator as it was before the realism effects."""
    real = RealismProfile()
    return RealismProfile(
        name="ideal",
        delays=_off(real.delays),
        air=_off(real.air),
        battery=_off(real.battery),
        sonar=_off(real.sonar),
        camera=_off(real.camera),
    )


def real_profile(platform: Platform = "ardrone2") -> RealismProfile:
    """Every effect on, with ``platform``'s delays and low-battery level."""
    battery = BatteryConfig(low_battery_land_pct=PLATFORM_LOW_BATTERY_PCT[platform])
    return RealismProfile(
        name="real", platform=platform, delays=PLATFORM_DELAYS[platform], battery=battery
    )


PROFILE_NAMES = ("ideal", "real")


def load_realism(spec: str | Path) -> RealismProfile:
    """The profile named ``spec`` ("ideal", "real") or read from the TOML file ``spec``.

    A file may name its starting profile (``base = "real"``, the default, or "ideal") and then
    set any key of the profile; unknown keys and bad values are ConfigErrors naming the key
    path (``air.gusts.rate_per_min``). Without ``name`` the file's stem names the profile.
    """
    text = str(spec)
    if text in PROFILE_NAMES:
        return ideal_profile() if text == "ideal" else real_profile()
    path = Path(text)
    if not path.exists():
        raise UsageError(
            f"--realism must be one of {', '.join(PROFILE_NAMES)} or a TOML file, not {text!r}",
            hint="use --realism ideal, --realism real or --realism my-profile.toml",
        )
    data = read_toml(path, "realism profile")
    base = data.pop("base", "real")
    if base not in PROFILE_NAMES:
        raise ConfigError(
            f"base must be one of {', '.join(PROFILE_NAMES)}, not {base!r}",
            SourceLocation(str(path), key="base"),
        )
    platform = data.get("platform", "ardrone2")
    if base == "ideal":
        start = ideal_profile()
    else:
        start = real_profile(platform if platform in PLATFORM_DELAYS else "ardrone2")
    merged = merge_dicts(start.model_dump(), {"name": path.stem, **data})
    return parse_model(RealismProfile, merged, str(path))
