"""Odometry pose estimator: the original's 12-state EKF (ref 6) fusing commands, attitude, altitude, flow.

State (EKF frame: origin at the take-off pad, axes aligned with the world; index names shared with
imavctl.sim.dynamics): x, y, z, yaw, pitch, roll, vz, vz_acc, yaw_rate, yaw_acc, vx, vy. This is the
original's 12-state model (ref 6.1) in physical coordinates: its internal states Paux, Raux, dYaux,
dYp, dZaux, dZp are linear rescalings of pitch, roll, yaw rate / acceleration and vz / vz_acc
(e.g. pitch = 58.227 Paux), so the model is the same but every state has a unit.

Prediction: the identified model of ref 6.2 driven by the last command (clamped to the driver limits),
exact zero-order-hold for the linear channels and a step-averaged tilt and yaw for the horizontal
drag law, sub-stepped so no step exceeds integration_time_s (0.033 s). The Jacobians are explicit.
Commands only act while the navdata says FLYING; otherwise the drone runs its own hover and the
command is treated as unknown (zero mean, hover_command_std). While LANDED nothing moves: no
prediction, and the flow is replaced by a zero-speed measurement.

Correction on each new navdata: pitch, roll, yaw (magnetometer, shifted into the pad-aligned frame,
innovation wrapped), ultrasonic altitude, optical flow (body-frame speeds, rejected above
flow_limit_mps). Yaw alignment (the original's setInitDroneYaw): the estimate starts at the pad yaw,
and until the first take-off the magnetometer offset is averaged over the landed samples.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from imavctl.agent.messages import DroneCommand, FlightMode, Navdata, OdometryEstimate, Pose6
from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import wrap_angle
from imavctl.sim.config import DriverLimits, VehicleModel
from imavctl.sim.dynamics import (
    PITCH, ROLL, VX, VY, VZ, VZ_ACC, X, Y, YAW, YAW_ACC, YAW_RATE, Z, second_order_zoh,
)

N = 12
_DEG = math.pi / 180.0
_OUT = [X, Y, Z, YAW]
_OUT_IDX = (np.array(_OUT)[:, None], np.array(_OUT))
_HCOLS = [PITCH, ROLL, YAW, YAW_RATE, YAW_ACC, VX, VY]
# flat indices of F's state-dependent entries (rows VX, VY, X, Y x _HCOLS) and of G's non-zeros
_F_IDX = np.array([r * 12 + col for r in (VX, VY, X, Y) for col in _HCOLS])
_G_IDX = np.array(
    [PITCH * 4 + 0, ROLL * 4 + 1, YAW_RATE * 4 + 2, YAW_ACC * 4 + 2, YAW * 4 + 2, VZ * 4 + 3, VZ_ACC * 4 + 3, Z * 4 + 3]
    + [r * 4 + col for r in (VX, VY, X, Y) for col in (0, 1, 2)]
)


class OdometryConfig(StrictModel):
    """EKF model and noise (ref 6.3, Set A/master values unless marked). Std devs; per-step values
    refer to a step of integration_time_s and scale with the square root of the actual step."""

    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    limits: DriverLimits = Field(default_factory=DriverLimits)
    integration_time_s: FiniteFloat = Field(0.033, gt=0, description="ref 6.4: gaps longer are sub-stepped")
    # process noise per step (ref 6.3: states 5 and 8-12)
    process_yaw_std_rad: FiniteFloat = Field(0.333 * _DEG, ge=0, description="ref 6.3: 0.333 deg")
    process_z_std_m: FiniteFloat = Field(0.01666, ge=0, description="ref 6.3")
    process_xy_std_m: FiniteFloat = Field(0.01666, ge=0, description="ref 6.3")
    process_vxy_std_mps: FiniteFloat = Field(0.01666, ge=0, description="ref 6.3")
    # command noise (through the input Jacobian), in normalized command units
    command_tilt_std: FiniteFloat = Field(0.333 / 24.0, ge=0, description="ref 6.3: 0.333 deg / 24")
    command_yaw_rate_std: FiniteFloat = Field(0.666 / 100.0, ge=0, description="ref 6.3: 0.666 deg/s / 100")
    command_climb_std: FiniteFloat = Field(0.00033, ge=0, description="ref 6.3")
    hover_command_std: FiniteFloat = Field(
        0.1, ge=0, description="chosen: unknown on-board hover inputs when not FLYING (all four channels)"
    )
    # initial std (ref 6.3 unless marked)
    initial_tilt_std_rad: FiniteFloat = Field(0.666 * _DEG, ge=0, description="ref 6.3")
    initial_yaw_rate_std_radps: FiniteFloat = Field(1.666 * _DEG, ge=0, description="ref 6.3 (both internals)")
    initial_vz_std_mps: FiniteFloat = Field(0.066, ge=0, description="ref 6.3 (both dz internals)")
    initial_z_std_m: FiniteFloat = Field(
        0.0666, gt=0, description="chosen = the altitude measurement std (ref 6.3 had 1.666 m)"
    )
    initial_xy_std_m: FiniteFloat = Field(
        0.05, gt=0, description="chosen: drone set on the pad by hand (ref 6.3 had 6.666 m, frame-less)"
    )
    initial_vxy_std_mps: FiniteFloat = Field(0.666, ge=0, description="ref 6.3")
    # measurements (ref 6.3)
    meas_tilt_std_rad: FiniteFloat = Field(0.3333 * _DEG, gt=0, description="ref 6.3")
    meas_yaw_std_rad: FiniteFloat = Field(6.6666 * _DEG, gt=0, description="ref 6.3: yaw_odometry")
    meas_z_std_m: FiniteFloat = Field(0.0666, gt=0, description="ref 6.3")
    meas_flow_std_mps: FiniteFloat = Field(0.0666, gt=0, description="ref 6.3")
    takeoff_climb_mps: FiniteFloat = Field(0.7 / 3.0, ge=0, description="ref 8.1: take-off climbs 0.7 m in 3 s")
    landing_descent_mps: FiniteFloat = Field(0.5, ge=0, description="ref 8.1: landing descends at 0.5 m/s")
    flow_limit_mps: FiniteFloat = Field(2.0, gt=0, description="ref 6.3: flow above this is rejected")
    landed_speed_std_mps: FiniteFloat = Field(0.005, gt=0, description="chosen: zero-speed update while LANDED")


class PoseEstimator:
    """Odometry EKF of one drone. ``start`` once on the pad, then ``step`` at the navdata rate."""

    def __init__(self, config: OdometryConfig | None = None):
        self.config = c = config or OdometryConfig()
        m = c.vehicle
        self._kp, self._kr = m.pitch_rad_per_cmd, m.roll_rad_per_cmd
        self._kyaw, self._kz = m.yaw_rate_radps_per_cmd, m.climb_gain_mps
        lim = c.limits
        self._lim = (lim.euler_angle_max_rad, lim.euler_angle_max_rad, lim.control_yaw_radps, lim.control_vz_max_mps)
        self._coeff_cache: dict[float, tuple] = {}
        # command noise variances (diagonal), used as (G * q) @ G.T
        self._q_fly = np.square([c.command_tilt_std, c.command_tilt_std, c.command_yaw_rate_std, c.command_climb_std])
        self._q_hover = np.full(4, c.hover_command_std**2)
        proc = np.zeros(N)
        proc[YAW], proc[Z] = c.process_yaw_std_rad**2, c.process_z_std_m**2
        proc[X] = proc[Y] = c.process_xy_std_m**2
        proc[VX] = proc[VY] = c.process_vxy_std_mps**2
        self._proc_var = proc
        self._started = False
        self.x = np.zeros(N)
        self.P = np.zeros((N, N))
        self._t = 0.0
        self._mode = FlightMode.LANDED
        self._pad = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._yaw_offset = 0.0        # magnetometer -> pad-aligned frame
        self._aligning = False
        self._align_n = 0
        self.rejected_flow = 0

    # ------------------------------------------------------------------ public
    def start(self, now_s: float, navdata: Navdata, pad_pose: Pose6) -> OdometryEstimate:
        """Reset on the take-off pad: position = pad x, y; yaw = pad yaw (setInitDroneYaw).

        pad_pose z (and pitch, roll) are ignored: z is the ultrasonic altitude above the floor,
        which is the world z. Starting in the air (e.g. hovering after take-off) is fine.
        """
        c = self.config
        self._pad = tuple(float(v) for v in pad_pose)  # type: ignore[assignment]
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

    def step(self, now_s: float, navdata: Navdata | None, last_command: DroneCommand) -> OdometryEstimate:
        """Predict to now_s with the command in force since the last step, then correct with navdata."""
        if not self._started:
            raise RuntimeError("PoseEstimator.step called before start()")
        gap = now_s - self._t
        if gap > 0.0:
            if self._mode is not FlightMode.LANDED:
                # up to 10 % over integration_time is one step (30 Hz on 200 Hz ticks gives 0.035 s)
                n = max(1, math.ceil(gap / self.config.integration_time_s - 0.1))
                h = gap / n
                flying = self._mode is FlightMode.FLYING
                if flying:
                    lc = last_command
                    u = (lc.pitch_cmd, lc.roll_cmd, lc.yaw_rate_cmd, lc.climb_rate_cmd)
                elif self._mode is FlightMode.TAKING_OFF:
                    u = (0.0, 0.0, 0.0, self.config.takeoff_climb_mps / self._kz)
                elif self._mode is FlightMode.LANDING:
                    u = (0.0, 0.0, 0.0, -self.config.landing_descent_mps / self._kz)
                else:
                    u = (0.0, 0.0, 0.0, 0.0)
                for _ in range(n):
                    self._predict(h, u, self._q_fly if flying else self._q_hover)
            self._t = now_s
        if navdata is not None:
            self._mode = navdata.mode
            if self._aligning and navdata.mode is not FlightMode.LANDED:
                self._aligning = False
            self._correct(navdata)
        return self.estimate()

    def estimate(self) -> OdometryEstimate:
        x = self.x
        px, py = self._pad[0], self._pad[1]
        return OdometryEstimate(
            time_s=self._t,
            pose=(px + float(x[X]), py + float(x[Y]), float(x[Z]), wrap_angle(float(x[YAW])),
                  float(x[PITCH]), float(x[ROLL])),
            velocity_mps=(float(x[VX]), float(x[VY]), float(x[VZ])),
            yaw_rate_radps=float(x[YAW_RATE]),
            covariance_xyz_yaw=self.P[_OUT_IDX],
        )

    # ------------------------------------------------------------------ model
    def _coefficients(self, h: float) -> tuple:
        key = round(h, 9)
        cached = self._coeff_cache.get(key)
        if cached is None:
            m = self.config.vehicle
            ap = math.exp(-m.pitch_pole_per_s * h)
            ar = math.exp(-m.roll_pole_per_s * h)
            cy = second_order_zoh(*m.yaw_rate_wn_zeta, h)
            cz = second_order_zoh(*m.climb_wn_zeta, h)
            template = np.eye(N)
            template[PITCH, PITCH], template[ROLL, ROLL] = ap, ar
            for q, y, yd, (p00, p01, p10, p11, _, _, qy, qyd, _) in (
                (YAW, YAW_RATE, YAW_ACC, cy), (Z, VZ, VZ_ACC, cz)
            ):
                template[y, y], template[y, yd], template[yd, y], template[yd, yd] = p00, p01, p10, p11
                template[q, y], template[q, yd] = qy, qyd
            cached = (
                ap, ar,
                (1.0 - ap) / (m.pitch_pole_per_s * h), (1.0 - ar) / (m.roll_pole_per_s * h),
                cy, cz, template,
            )
            if len(self._coeff_cache) > 64:
                self._coeff_cache.clear()
            self._coeff_cache[key] = cached
        return cached

    def _predict(self, h: float, u: tuple[float, float, float, float], q_u: np.ndarray) -> None:
        x1, F, G = self.transition(self.x, u, h)
        self.x = x1
        P = F @ self.P @ F.T + (G * q_u) @ G.T
        P.flat[:: N + 1] += self._proc_var * (h / self.config.integration_time_s)
        self.P = P

    def transition(self, state: np.ndarray, u: tuple[float, float, float, float], h: float):
        """(x1, F = dx1/dx, G = dx1/du) of one model step of h seconds under normalized command u.

        Scalar maths in Python floats; F starts from a per-h template (identity + linear channels) and
        its 28 state-dependent entries are written in one fancy-index assignment (element writes
        into numpy arrays cost ~0.1-0.3 us each).
        """
        m = self.config.vehicle
        ap, ar, bp, br, cy, cz, f_template = self._coefficients(h)
        # references (clamped like the driver) and their derivative w.r.t. the command
        refs, drefs = [], []
        for value, gain, lim in zip(u, (self._kp, self._kr, self._kyaw, self._kz), self._lim):
            v = gain * (-1.0 if value < -1.0 else (1.0 if value > 1.0 else value))
            if -lim < v < lim and -1.0 < value < 1.0:
                refs.append(v)
                drefs.append(gain)
            else:
                refs.append(max(-lim, min(lim, v)))
                drefs.append(0.0)
        rp, rr, ry, rz = refs
        dp, dr, dy, dz = drefs
        x0 = state.tolist()
        x1 = list(x0)
        x1[PITCH] = ap * x0[PITCH] + (1.0 - ap) * rp
        x1[ROLL] = ar * x0[ROLL] + (1.0 - ar) * rr
        g_lin = [(1.0 - ap) * dp, (1.0 - ar) * dr]
        for q, y, yd, r, dref, (p00, p01, p10, p11, g0, g1, qy, qyd, qr) in (
            (YAW, YAW_RATE, YAW_ACC, ry, dy, cy),
            (Z, VZ, VZ_ACC, rz, dz, cz),
        ):
            y0, yd0 = x0[y], x0[yd]
            x1[y] = p00 * y0 + p01 * yd0 + g0 * r
            x1[yd] = p10 * y0 + p11 * yd0 + g1 * r
            x1[q] = x0[q] + qy * y0 + qyd * yd0 + qr * r
            g_lin += [g0 * dref, g1 * dref, qr * dref]

        # horizontal: tilt and yaw averaged over the step (exact for the linear channels)
        p_avg = bp * x0[PITCH] + (1.0 - bp) * rp
        r_avg = br * x0[ROLL] + (1.0 - br) * rr
        psi = 0.5 * (x0[YAW] + x1[YAW])
        c, s = math.cos(psi), math.sin(psi)
        g = m.g_mps2
        af, al = g * math.sin(p_avg), -g * math.sin(r_avg)
        dafdp, daldr = g * math.cos(p_avg), -g * math.cos(r_avg)
        vx, vy = x0[VX], x0[VY]
        speed = math.hypot(vx, vy)
        drag = m.ki * (speed + m.ci)
        k = h * m.ktr
        x1[VX] = vx + k * (c * af - s * al - drag * vx)
        x1[VY] = vy + k * (s * af + c * al - drag * vy)
        x1[X] = x0[X] + 0.5 * h * (vx + x1[VX])
        x1[Y] = x0[Y] + 0.5 * h * (vy + x1[VY])

        if speed > 1e-9:
            dxx, dxy, dyy = m.ki * vx * vx / speed, m.ki * vx * vy / speed, m.ki * vy * vy / speed
        else:
            dxx = dxy = dyy = 0.0
        # psi = (yaw0 + yaw1) / 2 depends on yaw, yaw_rate, yaw_acc and the yaw-rate command
        qy_, qyd_, qr_ = cy[6], cy[7], cy[8]
        kx, ky = k * (-s * af - c * al), k * (c * af - s * al)    # k * d(ax, ay)/d psi
        # columns: PITCH, ROLL, YAW, YAW_RATE, YAW_ACC, VX, VY
        rvx = [k * c * dafdp * bp, -k * s * daldr * br, kx, 0.5 * kx * qy_, 0.5 * kx * qyd_,
               1.0 - k * (drag + dxx), -k * dxy]
        rvy = [k * s * dafdp * bp, k * c * daldr * br, ky, 0.5 * ky * qy_, 0.5 * ky * qyd_,
               -k * dxy, 1.0 - k * (drag + dyy)]
        half = 0.5 * h
        rx = [half * a for a in rvx]
        rx[5] += half
        ry_ = [half * a for a in rvy]
        ry_[6] += half
        F = f_template.copy()
        F.flat[_F_IDX] = rvx + rvy + rx + ry_
        gvx = [k * c * dafdp * (1.0 - bp) * dp, -k * s * daldr * (1.0 - br) * dr, 0.5 * kx * qr_ * dy]
        gvy = [k * s * dafdp * (1.0 - bp) * dp, k * c * daldr * (1.0 - br) * dr, 0.5 * ky * qr_ * dy]
        G = np.zeros((N, 4))
        G.flat[_G_IDX] = g_lin + gvx + gvy + [half * a for a in gvx] + [half * a for a in gvy]
        return np.array(x1), F, G

    # ------------------------------------------------------------------ correction
    def _correct(self, nav: Navdata) -> None:
        """One batched update with every measurement this navdata carries (H is sparse: built flat)."""
        c = self.config
        x = self.x
        xl = x.tolist()
        tilt_var = c.meas_tilt_std_rad**2
        # (flat column entries of the row, innovation, variance)
        cols: list[list[tuple[int, float]]] = [[(PITCH, 1.0)], [(ROLL, 1.0)], [(Z, 1.0)]]
        innov = [nav.pitch_rad - xl[PITCH], nav.roll_rad - xl[ROLL], nav.altitude_m - xl[Z]]
        var = [tilt_var, tilt_var, c.meas_z_std_m**2]
        if self._aligning:
            # on the pad before the first take-off: refine the magnetometer offset instead
            self._align_n += 1
            pad_yaw = self._pad[3]
            self._yaw_offset += wrap_angle(pad_yaw - nav.yaw_rad - self._yaw_offset) / self._align_n
            self.P[YAW, :] = 0.0
            self.P[:, YAW] = 0.0
            self.P[YAW, YAW] = c.meas_yaw_std_rad**2 / self._align_n
            x[YAW] = xl[YAW] = pad_yaw
        else:
            cols.append([(YAW, 1.0)])
            innov.append(wrap_angle(nav.yaw_rad + self._yaw_offset - xl[YAW]))
            var.append(c.meas_yaw_std_rad**2)
        yaw = xl[YAW]
        cy, sy = math.cos(yaw), math.sin(yaw)
        vxm = cy * xl[VX] + sy * xl[VY]
        vym = -sy * xl[VX] + cy * xl[VY]
        flow: tuple[float, float] | None
        if nav.mode is FlightMode.LANDED:
            flow, flow_var = (0.0, 0.0), c.landed_speed_std_mps**2
        else:
            flow, flow_var = (nav.vx_body_mps, nav.vy_body_mps), c.meas_flow_std_mps**2
            if math.hypot(*flow) > c.flow_limit_mps:
                self.rejected_flow += 1
                flow = None
        if flow is not None:
            cols.append([(VX, cy), (VY, sy), (YAW, vym)])
            cols.append([(VX, -sy), (VY, cy), (YAW, -vxm)])
            innov += [flow[0] - vxm, flow[1] - vym]
            var += [flow_var, flow_var]
        m = len(cols)
        H = np.zeros((m, N))
        H.flat[[r * N + j for r, row in enumerate(cols) for j, _ in row]] = [v for row in cols for _, v in row]
        PHt = self.P @ H.T
        S = H @ PHt
        S.flat[:: m + 1] += var
        K = np.linalg.solve(S, PHt.T).T
        self.x = x + K @ np.array(innov)
        P = self.P - K @ PHt.T
        self.P = 0.5 * (P + P.T)
