"""Odometry pose estimator: the original's 12-state EKF fusing commands, attitude, altitude, flow.

State (EKF frame: origin at the take-off pad, axes aligned with the world; the platform's state
layout): x, y, z, yaw, pitch, roll, vz, vz_acc, yaw_rate, yaw_acc, vx, vy. This is the original's
12-state model in physical coordinates: its internal states Paux, Raux, dYaux, dYp, dZaux, dZp
are linear rescalings of pitch, roll, yaw rate / acceleration and vz / vz_acc (e.g. pitch =
58.227 Paux), so the model is the same but every state has a unit. The model and the compiled
step are in imavctl.agent.odometry_model.

Prediction: the identified model driven by the last command (clamped to the driver limits),
sub-stepped so no step exceeds integration_time_s (0.033 s). Commands only act while the navdata
says FLYING; otherwise the drone runs its own hover and the command is treated as unknown (zero
mean, hover_command_std). While LANDED nothing moves: no prediction, and the flow is replaced by
a zero-speed measurement.

Correction on each new navdata: pitch, roll, yaw (magnetometer, shifted into the pad-aligned
frame, innovation wrapped), ultrasonic altitude, optical flow (body-frame speeds, rejected above
flow_limit_mps). Yaw alignment (the original's setInitDroneYaw): the estimate starts at the pad
yaw, and until the first take-off the magnetometer offset is averaged over the landed samples.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from imavctl.agent.odometry_model import (
    NO_UPDATE,
    ODOMETRY_PARAMS,
    N,
    Prediction,
    step_coefficients,
)
from imavctl.agent.odometry_model import step as _step_k
from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import wrap_angle
from imavctl.jit import warmup
from imavctl.messages import DroneCommand, FlightMode, Navdata, OdometryEstimate, Pose6
from imavctl.platform.ardrone import (
    PITCH,
    ROLL,
    VX,
    VY,
    VZ,
    VZ_ACC,
    YAW,
    YAW_ACC,
    YAW_RATE,
    DriverLimits,
    VehicleModel,
    X,
    Y,
    Z,
)

_DEG = math.pi / 180.0
# the kernel takes a step's Prediction and NavUpdate as plain tuples, built as such
_NO_PREDICTION = tuple(Prediction(0, 0.0, (0.0, 0.0, 0.0, 0.0), False))
_NO_UPDATE = tuple(NO_UPDATE)
assert (X, Y, Z, YAW) == (0, 1, 2, 3)  # estimate() reports P[:4, :4] as the x, y, z, yaw block


class OdometryConfig(StrictModel):
    """EKF model and noise (Set A/master values unless marked; [ref §4.4]). Std devs; per-step values
    refer to a step of integration_time_s and scale with the square root of the actual step."""

    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    limits: DriverLimits = Field(default_factory=DriverLimits)
    integration_time_s: FiniteFloat = Field(
        0.033, gt=0, description="gaps longer are sub-stepped [ref §4.4]"
    )
    # process noise per step (states 5 and 8-12; [ref §4.4])
    process_yaw_std_rad: FiniteFloat = Field(0.333 * _DEG, ge=0, description="0.333 deg [ref §4.4]")
    process_z_std_m: FiniteFloat = Field(0.01666, ge=0, description="[ref §4.4]")
    process_xy_std_m: FiniteFloat = Field(0.01666, ge=0, description="[ref §4.4]")
    process_vxy_std_mps: FiniteFloat = Field(0.01666, ge=0, description="[ref §4.4]")
    # command noise (through the input Jacobian), in normalized command units
    command_tilt_std: FiniteFloat = Field(
        0.333 / 24.0, ge=0, description="0.333 deg / 24 [ref §4.4]"
    )
    command_yaw_rate_std: FiniteFloat = Field(
        0.666 / 100.0, ge=0, description="0.666 deg/s / 100 [ref §4.4]"
    )
    command_climb_std: FiniteFloat = Field(0.00033, ge=0, description="[ref §4.4]")
    hover_command_std: FiniteFloat = Field(
        0.1,
        ge=0,
        description="chosen: unknown on-board hover inputs when not FLYING (all four channels)",
    )
    # initial std ([ref §4.4] unless marked)
    initial_tilt_std_rad: FiniteFloat = Field(0.666 * _DEG, ge=0, description="[ref §4.4]")
    initial_yaw_rate_std_radps: FiniteFloat = Field(
        1.666 * _DEG, ge=0, description="[ref §4.4] (both internals)"
    )
    initial_vz_std_mps: FiniteFloat = Field(
        0.066, ge=0, description="[ref §4.4] (both dz internals)"
    )
    initial_z_std_m: FiniteFloat = Field(
        0.0666, gt=0, description="chosen = the altitude measurement std ([ref §4.4] had 1.666 m)"
    )
    initial_xy_std_m: FiniteFloat = Field(
        0.05,
        gt=0,
        description="chosen: drone set on the pad by hand ([ref §4.4] had 6.666 m, frame-less)",
    )
    initial_vxy_std_mps: FiniteFloat = Field(0.666, ge=0, description="[ref §4.4]")
    # measurements [ref §4.4]
    meas_tilt_std_rad: FiniteFloat = Field(0.3333 * _DEG, gt=0, description="[ref §4.4]")
    meas_yaw_std_rad: FiniteFloat = Field(
        6.6666 * _DEG, gt=0, description="yaw_odometry [ref §4.4]"
    )
    meas_z_std_m: FiniteFloat = Field(0.0666, gt=0, description="[ref §4.4]")
    meas_flow_std_mps: FiniteFloat = Field(0.0666, gt=0, description="[ref §4.4]")
    takeoff_climb_mps: FiniteFloat = Field(
        0.7 / 3.0, ge=0, description="take-off climbs 0.7 m in 3 s [ref §4.8]"
    )
    landing_descent_mps: FiniteFloat = Field(
        0.5, ge=0, description="landing descends at 0.5 m/s [ref §4.8]"
    )
    flow_limit_mps: FiniteFloat = Field(
        2.0, gt=0, description="flow above this is rejected [ref §4.4]"
    )
    landed_speed_std_mps: FiniteFloat = Field(
        0.005, gt=0, description="chosen: zero-speed update while LANDED"
    )


class PoseEstimator:
    """Odometry EKF of one drone: ``start`` once on the pad, then ``step`` at the navdata rate.

    Parameters
    ----------
    config : OdometryConfig, optional
        Model, driver limits and noise (defaults: the original's values).

    Attributes
    ----------
    x : numpy.ndarray, shape (12,)
        The state (m, rad, m/s, m/s^2, rad/s, rad/s^2) in the pad-aligned EKF frame.
    P : numpy.ndarray, shape (12, 12)
        Its covariance.
    rejected_flow : int
        Optical-flow samples rejected above ``flow_limit_mps``.
    """

    def __init__(self, config: OdometryConfig | None = None):
        self.config = c = config or OdometryConfig()
        m, lim = c.vehicle, c.limits
        self._climb_gain_mps = m.climb_gain_mps
        params = np.zeros(1, dtype=ODOMETRY_PARAMS)
        params["ref_gain"] = (
            m.pitch_rad_per_cmd,
            m.roll_rad_per_cmd,
            m.yaw_rate_radps_per_cmd,
            m.climb_gain_mps,
        )
        params["ref_limit"] = (
            lim.euler_angle_max_rad,
            lim.euler_angle_max_rad,
            lim.control_yaw_radps,
            lim.control_vz_max_mps,
        )
        params["g_mps2"], params["drag_ki"] = m.g_mps2, m.ki
        params["drag_ci_mps"], params["ktr"] = m.ci, m.ktr
        params["q_fly"] = np.square(
            [c.command_tilt_std, c.command_tilt_std, c.command_yaw_rate_std, c.command_climb_std]
        )
        params["q_hover"] = c.hover_command_std**2
        proc = np.zeros(N)
        proc[YAW], proc[Z] = c.process_yaw_std_rad**2, c.process_z_std_m**2
        proc[X] = proc[Y] = c.process_xy_std_m**2
        proc[VX] = proc[VY] = c.process_vxy_std_mps**2
        params["process_var"] = proc
        params["integration_time_s"] = c.integration_time_s
        self._params = params
        self._coeff_cache: dict[float, np.ndarray] = {}
        self._last_h, self._last_coef = -1.0, step_coefficients(m, c.integration_time_s)
        self._tilt_var, self._z_var = c.meas_tilt_std_rad**2, c.meas_z_std_m**2
        self._yaw_var = c.meas_yaw_std_rad**2
        self._flow_var, self._landed_var = c.meas_flow_std_mps**2, c.landed_speed_std_mps**2
        self._started = False
        self.x = np.zeros(N)
        self.P = np.zeros((N, N))
        self._t = 0.0
        self._mode = FlightMode.LANDED
        self._pad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._yaw_offset = 0.0  # magnetometer -> pad-aligned frame
        self._aligning = False
        self._align_n = 0
        self.rejected_flow = 0

    def start(self, now_s: float, navdata: Navdata, pad_pose: Pose6) -> OdometryEstimate:
        """Reset on the take-off pad (the original's setInitDroneYaw).

        Parameters
        ----------
        now_s : float
            Time of the reset (s).
        navdata : Navdata
            The latest navdata: altitude (m), pitch and roll (rad), magnetometer yaw (rad).
        pad_pose : Pose6
            The pad in the world (m, rad): the estimate starts at its x, y and yaw. Its z (and
            pitch, roll) are ignored: z is the ultrasonic altitude above the floor, which is the
            world z. Starting in the air (e.g. hovering after take-off) is fine.

        Returns
        -------
        OdometryEstimate
            The estimate right after the reset.
        """
        c = self.config
        self._pad = tuple(float(v) for v in pad_pose)
        pad_yaw = self._pad[3]
        self.x[:] = 0.0
        self.x[YAW] = pad_yaw
        self.x[Z] = navdata.altitude_m
        self.x[PITCH], self.x[ROLL] = navdata.pitch_rad, navdata.roll_rad
        self._yaw_offset = wrap_angle(pad_yaw - navdata.yaw_rad)
        self._mode = navdata.mode
        self._aligning = navdata.mode is FlightMode.LANDED
        self._align_n = 1
        var = np.zeros(N)
        var[X] = var[Y] = c.initial_xy_std_m**2
        var[Z] = c.initial_z_std_m**2
        var[YAW] = c.meas_yaw_std_rad**2
        var[PITCH] = var[ROLL] = c.initial_tilt_std_rad**2
        var[YAW_RATE] = var[YAW_ACC] = c.initial_yaw_rate_std_radps**2
        var[VZ] = var[VZ_ACC] = c.initial_vz_std_mps**2
        var[VX] = var[VY] = c.initial_vxy_std_mps**2
        self.P = np.diag(var)
        self._t = now_s
        self._started = True
        return self.estimate()

    def step(
        self, now_s: float, navdata: Navdata | None, last_command: DroneCommand
    ) -> OdometryEstimate:
        """Predict to now_s, then correct with the navdata (if any).

        Parameters
        ----------
        now_s : float
            Current time (s); a gap longer than ``integration_time_s`` is sub-stepped equally.
        navdata : Navdata or None
            The navdata received since the last step, or None (prediction only).
        last_command : DroneCommand
            The command in force since the last step (normalized, -1..1).

        Returns
        -------
        OdometryEstimate
            The world-frame pose (m, rad), velocity (m/s), yaw rate (rad/s) and the x, y, z, yaw
            covariance.
        """
        if not self._started:
            raise RuntimeError("PoseEstimator.step called before start()")
        prediction = self._prediction(now_s, last_command)
        n_sub, h_s = prediction[0], prediction[1]
        if n_sub and h_s != self._last_h:
            self._last_coef = self._coefficients(h_s)
            self._last_h = h_s
        update = _NO_UPDATE if navdata is None else self._nav_update(navdata)
        _step_k(self.x, self.P, self._params, self._last_coef, prediction, update)
        return self.estimate()

    def coast(self, now_s: float, position_std_m: float) -> OdometryEstimate:
        """Jump the clock to ``now_s`` over a gap in which nothing was integrated (the agent was
        frozen, starved or suspended): the last command is not integrated over it (the drone did
        something else meanwhile: its own hover, a failsafe). The position becomes uncertain by
        ``position_std_m`` (m, added in quadrature) and the velocity by its initial std; the
        next navdata's flow measures the speed again.

        Parameters
        ----------
        now_s : float
            The time (s) the gap ended.
        position_std_m : float
            How far (m, one std) the drone may have gone during the gap.

        Returns
        -------
        OdometryEstimate
            The estimate after the gap.
        """
        if not self._started:
            raise RuntimeError("PoseEstimator.coast called before start()")
        self._t = max(self._t, now_s)
        self.x[VX] = self.x[VY] = 0.0
        var_v = self.config.initial_vxy_std_mps**2
        for k in (VX, VY):
            self.P[k, :] = 0.0
            self.P[:, k] = 0.0
            self.P[k, k] = var_v
        self.P[X, X] += position_std_m**2
        self.P[Y, Y] += position_std_m**2
        return self.estimate()

    def resync(
        self, now_s: float, navdata: Navdata, last_command: DroneCommand
    ) -> OdometryEstimate:
        """``step``, then the states the navdata measures directly (yaw, altitude, pitch, roll)
        set to its values: after a gap (``coast``) they are stale by whatever the drone did, and
        converging to them over the next steps would look like motion to whoever composes the
        odometry's increments (the localization). Call it with the first navdata after a gap."""
        self.step(now_s, navdata, last_command)
        yaw = wrap_angle(navdata.yaw_rad + self._yaw_offset)
        self.x[YAW] += wrap_angle(yaw - self.x[YAW])
        self.x[Z] = navdata.altitude_m
        self.x[PITCH], self.x[ROLL] = navdata.pitch_rad, navdata.roll_rad
        for k, var in (
            (YAW, self._yaw_var),
            (Z, self._z_var),
            (PITCH, self._tilt_var),
            (ROLL, self._tilt_var),
        ):
            self.P[k, :] = 0.0
            self.P[:, k] = 0.0
            self.P[k, k] = var
        return self.estimate()

    def _prediction(self, now_s: float, last_command: DroneCommand) -> tuple:
        """The sub-steps to now_s and the command they run under (advances the clock): a
        Prediction's fields as a plain tuple (the kernel's argument)."""
        gap = now_s - self._t
        if not gap > 0.0:
            return _NO_PREDICTION
        self._t = now_s
        mode = self._mode
        if mode is FlightMode.LANDED:
            return _NO_PREDICTION
        # up to 10 % over integration_time is one step (30 Hz on 200 Hz ticks gives 0.035 s)
        n = max(1, math.ceil(gap / self.config.integration_time_s - 0.1))
        u = (0.0, 0.0, 0.0, 0.0)
        if mode is FlightMode.FLYING:
            lc = last_command
            u = (lc.pitch_cmd, lc.roll_cmd, lc.yaw_rate_cmd, lc.climb_rate_cmd)
        elif mode is FlightMode.TAKING_OFF:
            u = (0.0, 0.0, 0.0, self.config.takeoff_climb_mps / self._climb_gain_mps)
        elif mode is FlightMode.LANDING:
            u = (0.0, 0.0, 0.0, -self.config.landing_descent_mps / self._climb_gain_mps)
        return (n, gap / n, u, mode is FlightMode.FLYING)

    def _nav_update(self, nav: Navdata) -> tuple:
        """This navdata's measurements (updates the flight mode, the pad alignment and the count
        of rejected flow samples): a NavUpdate's fields as a plain tuple (the kernel's
        argument)."""
        self._mode = nav.mode
        landed = nav.mode is FlightMode.LANDED
        if self._aligning and not landed:
            self._aligning = False
        align_var = self._align_yaw(nav.yaw_rad) if self._aligning else 0.0
        if landed:
            use_flow, fx, fy, flow_var = True, 0.0, 0.0, self._landed_var
        else:
            fx, fy, flow_var = nav.vx_body_mps, nav.vy_body_mps, self._flow_var
            use_flow = not math.hypot(fx, fy) > self.config.flow_limit_mps
            if not use_flow:
                self.rejected_flow += 1
        return (  # NavUpdate's order
            True,
            nav.pitch_rad,
            nav.roll_rad,
            nav.altitude_m,
            self._tilt_var,
            self._z_var,
            nav.yaw_rad + self._yaw_offset,
            self._yaw_var,
            align_var,
            self._pad[3],
            use_flow,
            fx,
            fy,
            flow_var,
        )

    def _align_yaw(self, nav_yaw_rad: float) -> float:
        """On the pad before the first take-off (only then called: once aligned, yaw is measured):
        refine the magnetometer offset with this navdata's yaw; returns the yaw variance to reset
        to."""
        self._align_n += 1
        self._yaw_offset += (
            wrap_angle(self._pad[3] - nav_yaw_rad - self._yaw_offset) / self._align_n
        )
        return self._yaw_var / self._align_n

    def _coefficients(self, h_s: float) -> np.ndarray:
        key = round(h_s, 9)
        cached = self._coeff_cache.get(key)
        if cached is None:
            if len(self._coeff_cache) > 64:
                self._coeff_cache.clear()
            cached = self._coeff_cache[key] = step_coefficients(self.config.vehicle, h_s)
        return cached

    def estimate(self) -> OdometryEstimate:
        """The current estimate in the world frame.

        Returns
        -------
        OdometryEstimate
            Pose (m, rad; yaw wrapped to [-pi, pi)), velocity (m/s, world axes), yaw rate
            (rad/s) and the covariance of x, y, z, yaw (m^2, rad^2).
        """
        x = self.x.tolist()
        return OdometryEstimate(
            time_s=self._t,
            pose=(
                self._pad[0] + x[X],
                self._pad[1] + x[Y],
                x[Z],
                wrap_angle(x[YAW]),
                x[PITCH],
                x[ROLL],
            ),
            velocity_mps=(x[VX], x[VY], x[VZ]),
            yaw_rate_radps=x[YAW_RATE],
            covariance_xyz_yaw=self.P[:4, :4].copy(),  # rows/columns X, Y, Z, YAW
        )


@warmup
def _warm_up() -> None:
    """Compile (or load) the step kernel for the flying path with and without a navdata update."""
    est = PoseEstimator()
    nav = Navdata(
        time_s=0.0,
        mode=FlightMode.FLYING,
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=0.0,
        altitude_m=1.0,
        vx_body_mps=0.1,
        vy_body_mps=0.0,
        battery_pct=100.0,
    )
    est.start(0.0, nav, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    est.step(1.0 / 30.0, nav, DroneCommand(pitch_cmd=0.1))
    est.step(2.0 / 30.0, None, DroneCommand())
