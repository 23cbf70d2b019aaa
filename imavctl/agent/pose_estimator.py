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

from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import wrap_angle, wrap_angle_scalar_k
from imavctl.jit import njit, warmup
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
    second_order_zoh,
)

N = 12
_DEG = math.pi / 180.0
assert (X, Y, Z, YAW) == (0, 1, 2, 3)  # estimate() reports P[:4, :4] as the x, y, z, yaw block
_HCOLS = [PITCH, ROLL, YAW, YAW_RATE, YAW_ACC, VX, VY]
# flat indices of F's state-dependent entries (rows VX, VY, X, Y x _HCOLS) and of G's non-zeros
_F_IDX = np.array([r * 12 + col for r in (VX, VY, X, Y) for col in _HCOLS])
_G_IDX = np.array(
    [
        PITCH * 4 + 0,
        ROLL * 4 + 1,
        YAW_RATE * 4 + 2,
        YAW_ACC * 4 + 2,
        YAW * 4 + 2,
        VZ * 4 + 3,
        VZ_ACC * 4 + 3,
        Z * 4 + 3,
    ]
    + [r * 4 + col for r in (VX, VY, X, Y) for col in (0, 1, 2)]
)

# ---- compiled step (one call per PoseEstimator.step) ------------------------------------------
# The numpy/Python methods below (transition, _predict, _correct) are the documented reference of
# the model; the kernel does the same arithmetic in one call (numpy's per-call overhead on 12x12
# arrays was most of the cost), and tests check the two agree to 1e-9.
# params: per-estimator constants (layout P_*); coef: per-step-length coefficients (layout C_*).
P_GAIN, P_LIM, P_G, P_KI, P_CI, P_KTR, P_Q_FLY, P_Q_HOVER, P_PROC, P_N = (
    0,
    4,
    8,
    9,
    10,
    11,
    12,
    16,
    20,
    32,
)
C_AP, C_AR, C_BP, C_BR, C_CY, C_CZ, C_N = 0, 1, 2, 3, 4, 13, 22


_wrap_angle_k = wrap_angle_scalar_k  # imavctl.geometry.wrap_angle inside kernels


@njit
def _reference_k(value: float, gain: float, lim: float) -> tuple[float, float]:
    """(reference, d reference / d command) of one command channel, clamped like the driver."""
    v = gain * (-1.0 if value < -1.0 else (1.0 if value > 1.0 else value))
    if -lim < v < lim and -1.0 < value < 1.0:
        return v, gain
    return max(-lim, min(lim, v)), 0.0


@njit
def _transition_k(x0, u, h, coef, params, x1, F, G):
    """PoseEstimator.transition, compiled: writes x1, F (dx1/dx) and G (dx1/du) in place."""
    rp, dp = _reference_k(u[0], params[P_GAIN], params[P_LIM])
    rr, dr = _reference_k(u[1], params[P_GAIN + 1], params[P_LIM + 1])
    ry, dy = _reference_k(u[2], params[P_GAIN + 2], params[P_LIM + 2])
    rz, dz = _reference_k(u[3], params[P_GAIN + 3], params[P_LIM + 3])
    ap, ar, bp, br = coef[C_AP], coef[C_AR], coef[C_BP], coef[C_BR]
    for i in range(N):
        x1[i] = x0[i]
        for j in range(N):
            F[i, j] = 0.0
        F[i, i] = 1.0
        for j in range(4):
            G[i, j] = 0.0
    x1[PITCH] = ap * x0[PITCH] + (1.0 - ap) * rp
    x1[ROLL] = ar * x0[ROLL] + (1.0 - ar) * rr
    F[PITCH, PITCH], F[ROLL, ROLL] = ap, ar
    G[PITCH, 0], G[ROLL, 1] = (1.0 - ap) * dp, (1.0 - ar) * dr
    # the two second-order channels: yaw (rate, acc, angle) and z (vz, vz_acc, z)
    for ch in range(2):
        if ch == 0:
            q, y, yd, r, d, o, col = YAW, YAW_RATE, YAW_ACC, ry, dy, C_CY, 2
        else:
            q, y, yd, r, d, o, col = Z, VZ, VZ_ACC, rz, dz, C_CZ, 3
        p00, p01, p10, p11 = coef[o], coef[o + 1], coef[o + 2], coef[o + 3]
        g0, g1, qy, qyd, qr = coef[o + 4], coef[o + 5], coef[o + 6], coef[o + 7], coef[o + 8]
        y0, yd0 = x0[y], x0[yd]
        x1[y] = p00 * y0 + p01 * yd0 + g0 * r
        x1[yd] = p10 * y0 + p11 * yd0 + g1 * r
        x1[q] = x0[q] + qy * y0 + qyd * yd0 + qr * r
        F[y, y], F[y, yd], F[yd, y], F[yd, yd] = p00, p01, p10, p11
        F[q, y], F[q, yd] = qy, qyd
        G[y, col], G[yd, col], G[q, col] = g0 * d, g1 * d, qr * d

    # horizontal: tilt and yaw averaged over the step
    p_avg = bp * x0[PITCH] + (1.0 - bp) * rp
    r_avg = br * x0[ROLL] + (1.0 - br) * rr
    psi = 0.5 * (x0[YAW] + x1[YAW])
    c, s = math.cos(psi), math.sin(psi)
    g, ki = params[P_G], params[P_KI]
    af, al = g * math.sin(p_avg), -g * math.sin(r_avg)
    dafdp, daldr = g * math.cos(p_avg), -g * math.cos(r_avg)
    vx, vy = x0[VX], x0[VY]
    speed = math.hypot(vx, vy)
    drag = ki * (speed + params[P_CI])
    k = h * params[P_KTR]
    x1[VX] = vx + k * (c * af - s * al - drag * vx)
    x1[VY] = vy + k * (s * af + c * al - drag * vy)
    half = 0.5 * h
    x1[X] = x0[X] + half * (vx + x1[VX])
    x1[Y] = x0[Y] + half * (vy + x1[VY])
    if speed > 1e-9:
        dxx, dxy, dyy = ki * vx * vx / speed, ki * vx * vy / speed, ki * vy * vy / speed
    else:
        dxx = dxy = dyy = 0.0
    qy_, qyd_, qr_ = coef[C_CY + 6], coef[C_CY + 7], coef[C_CY + 8]
    kx, ky = k * (-s * af - c * al), k * (c * af - s * al)
    # rows VX, VY (X, Y = half of them, plus the trapezoid's own terms)
    F[VX, PITCH], F[VX, ROLL], F[VX, YAW] = k * c * dafdp * bp, -k * s * daldr * br, kx
    F[VX, YAW_RATE], F[VX, YAW_ACC] = 0.5 * kx * qy_, 0.5 * kx * qyd_
    F[VX, VX], F[VX, VY] = 1.0 - k * (drag + dxx), -k * dxy
    F[VY, PITCH], F[VY, ROLL], F[VY, YAW] = k * s * dafdp * bp, k * c * daldr * br, ky
    F[VY, YAW_RATE], F[VY, YAW_ACC] = 0.5 * ky * qy_, 0.5 * ky * qyd_
    F[VY, VX], F[VY, VY] = -k * dxy, 1.0 - k * (drag + dyy)
    G[VX, 0], G[VX, 1], G[VX, 2] = (
        k * c * dafdp * (1.0 - bp) * dp,
        -k * s * daldr * (1.0 - br) * dr,
        0.5 * kx * qr_ * dy,
    )
    G[VY, 0], G[VY, 1], G[VY, 2] = (
        k * s * dafdp * (1.0 - bp) * dp,
        k * c * daldr * (1.0 - br) * dr,
        0.5 * ky * qr_ * dy,
    )
    for rv, rp_ in ((VX, X), (VY, Y)):
        for j in (PITCH, ROLL, YAW, YAW_RATE, YAW_ACC, VX, VY):
            F[rp_, j] = half * F[rv, j]
        for j in range(3):
            G[rp_, j] = half * G[rv, j]
    F[X, VX] += half
    F[Y, VY] += half


@njit
def _predict_k(x, P, u, h, q_u, coef, params, x1, F, G, FP):
    """One prediction step in place: x <- f(x, u); P <- F P F' + G diag(q_u) G' + process noise.
    F is identity plus ~40 entries: the products skip its zeros."""
    _transition_k(x, u, h, coef, params, x1, F, G)
    for i in range(N):
        x[i] = x1[i]
        for j in range(N):
            FP[i, j] = 0.0
        for k in range(N):
            f = F[i, k]
            if f != 0.0:
                for j in range(N):
                    FP[i, j] += f * P[k, j]
    for i in range(N):
        for j in range(N):
            P[i, j] = 0.0
    for j in range(N):
        for k in range(N):
            f = F[j, k]
            if f != 0.0:
                for i in range(N):
                    P[i, j] += FP[i, k] * f
    for c in range(4):
        qc = q_u[c]
        for i in range(N):
            gi = G[i, c] * qc
            if gi != 0.0:
                for j in range(N):
                    P[i, j] += gi * G[j, c]
    scale = h / params[P_PROC + N]
    for i in range(N):
        P[i, i] += params[P_PROC + i] * scale


@njit
def _correct_k(x, P, H, innov, var, m, PHt, S, B, nz_col, nz_val, nz_n):
    """Batched EKF update in place with the first m rows of H, innov, var: K by Gauss elimination
    with partial pivoting (like np.linalg.solve), P symmetrized. H's rows have at most 3 non-zeros
    (tilt, altitude, yaw: one; flow: three), so P H' and H P H' are sums over those.
    Work buffers: PHt (N, m), S (m, m), B (m, N), nz_col, nz_val (m, 3), nz_n (m)."""
    for r in range(m):
        nz_n[r] = 0
        for k in range(N):
            if H[r, k] != 0.0:
                nz_col[r, nz_n[r]] = k
                nz_val[r, nz_n[r]] = H[r, k]
                nz_n[r] += 1
    for i in range(N):
        for r in range(m):
            acc = 0.0
            for q in range(nz_n[r]):
                acc += P[i, nz_col[r, q]] * nz_val[r, q]
            PHt[i, r] = acc
    # solve S K' = B with S = H P H' + R, B = (P H')'; B becomes K'
    for r in range(m):
        for c in range(m):
            acc = 0.0
            for q in range(nz_n[r]):
                acc += nz_val[r, q] * PHt[nz_col[r, q], c]
            S[r, c] = acc
        S[r, r] += var[r]
        for j in range(N):
            B[r, j] = PHt[j, r]
    for col in range(m):
        piv = col
        best = abs(S[col, col])
        for r in range(col + 1, m):
            if abs(S[r, col]) > best:
                best = abs(S[r, col])
                piv = r
        if piv != col:
            for j in range(m):
                S[col, j], S[piv, j] = S[piv, j], S[col, j]
            for j in range(N):
                B[col, j], B[piv, j] = B[piv, j], B[col, j]
        d = S[col, col]
        for r in range(col + 1, m):
            f = S[r, col] / d
            if f != 0.0:
                for j in range(col, m):
                    S[r, j] -= f * S[col, j]
                for j in range(N):
                    B[r, j] -= f * B[col, j]
    for r in range(m - 1, -1, -1):
        for j in range(N):
            acc = B[r, j]
            for c in range(r + 1, m):
                acc -= S[r, c] * B[c, j]
            B[r, j] = acc / S[r, r]
    Kt = B
    for i in range(N):
        acc = 0.0
        for r in range(m):
            acc += Kt[r, i] * innov[r]
        x[i] += acc
    # P - K (P H')' is symmetric: compute the upper triangle from both sides, average, mirror
    for i in range(N):
        for j in range(i, N):
            a = 0.0
            b = 0.0
            for r in range(m):
                a += Kt[r, i] * PHt[j, r]
                b += Kt[r, j] * PHt[i, r]
            v = 0.5 * ((P[i, j] - a) + (P[j, i] - b))
            P[i, j] = v
            P[j, i] = v


@njit
def _step_k(
    x,
    P,
    params,
    coef,
    n_sub,
    h,
    u0,
    u1,
    u2,
    u3,
    flying,
    correct,
    pitch_m,
    roll_m,
    z_m,
    tilt_var,
    z_var,
    yaw_m,
    yaw_var,
    align_yaw_var,
    pad_yaw,
    use_flow,
    flow_x,
    flow_y,
    flow_var,
):
    """PoseEstimator.step's arithmetic in one call: n_sub predictions of h s under command u, then
    (if correct) the navdata update. yaw_m is the magnetometer yaw in the pad-aligned frame;
    align_yaw_var > 0 means aligning on the pad: yaw is reset to pad_yaw with that variance and
    not measured. x and P are updated in place."""
    if n_sub > 0:
        u = np.array((u0, u1, u2, u3))
        x1, F, G, FP = np.empty(N), np.empty((N, N)), np.empty((N, 4)), np.empty((N, N))
        q_u = params[P_Q_FLY : P_Q_FLY + 4] if flying else params[P_Q_HOVER : P_Q_HOVER + 4]
        for _ in range(n_sub):
            _predict_k(x, P, u, h, q_u, coef, params, x1, F, G, FP)
    if not correct:
        return
    H = np.zeros((6, N))
    innov = np.empty(6)
    var = np.empty(6)
    H[0, PITCH], innov[0], var[0] = 1.0, pitch_m - x[PITCH], tilt_var
    H[1, ROLL], innov[1], var[1] = 1.0, roll_m - x[ROLL], tilt_var
    H[2, Z], innov[2], var[2] = 1.0, z_m - x[Z], z_var
    m = 3
    if align_yaw_var > 0.0:
        for i in range(N):
            P[YAW, i] = 0.0
            P[i, YAW] = 0.0
        P[YAW, YAW] = align_yaw_var
        x[YAW] = pad_yaw
    else:
        H[3, YAW], innov[3], var[3] = 1.0, _wrap_angle_k(yaw_m - x[YAW]), yaw_var
        m = 4
    if use_flow:
        yaw = x[YAW]
        cy, sy = math.cos(yaw), math.sin(yaw)
        vxm = cy * x[VX] + sy * x[VY]
        vym = -sy * x[VX] + cy * x[VY]
        H[m, VX], H[m, VY], H[m, YAW] = cy, sy, vym
        H[m + 1, VX], H[m + 1, VY], H[m + 1, YAW] = -sy, cy, -vxm
        innov[m], innov[m + 1] = flow_x - vxm, flow_y - vym
        var[m], var[m + 1] = flow_var, flow_var
        m += 2
    _correct_k(
        x,
        P,
        H,
        innov,
        var,
        m,
        np.empty((N, m)),
        np.empty((m, m)),
        np.empty((m, N)),
        np.empty((m, 3), dtype=np.int64),
        np.empty((m, 3)),
        np.empty(m, dtype=np.int64),
    )


class OdometryConfig(StrictModel):
    """EKF model and noise (ref 6.3, Set A/master values unless marked). Std devs; per-step values
    refer to a step of integration_time_s and scale with the square root of the actual step."""

    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    limits: DriverLimits = Field(default_factory=DriverLimits)
    integration_time_s: FiniteFloat = Field(
        0.033, gt=0, description="ref 6.4: gaps longer are sub-stepped"
    )
    # process noise per step (ref 6.3: states 5 and 8-12)
    process_yaw_std_rad: FiniteFloat = Field(0.333 * _DEG, ge=0, description="ref 6.3: 0.333 deg")
    process_z_std_m: FiniteFloat = Field(0.01666, ge=0, description="ref 6.3")
    process_xy_std_m: FiniteFloat = Field(0.01666, ge=0, description="ref 6.3")
    process_vxy_std_mps: FiniteFloat = Field(0.01666, ge=0, description="ref 6.3")
    # command noise (through the input Jacobian), in normalized command units
    command_tilt_std: FiniteFloat = Field(0.333 / 24.0, ge=0, description="ref 6.3: 0.333 deg / 24")
    command_yaw_rate_std: FiniteFloat = Field(
        0.666 / 100.0, ge=0, description="ref 6.3: 0.666 deg/s / 100"
    )
    command_climb_std: FiniteFloat = Field(0.00033, ge=0, description="ref 6.3")
    hover_command_std: FiniteFloat = Field(
        0.1,
        ge=0,
        description="chosen: unknown on-board hover inputs when not FLYING (all four channels)",
    )
    # initial std (ref 6.3 unless marked)
    initial_tilt_std_rad: FiniteFloat = Field(0.666 * _DEG, ge=0, description="ref 6.3")
    initial_yaw_rate_std_radps: FiniteFloat = Field(
        1.666 * _DEG, ge=0, description="ref 6.3 (both internals)"
    )
    initial_vz_std_mps: FiniteFloat = Field(0.066, ge=0, description="ref 6.3 (both dz internals)")
    initial_z_std_m: FiniteFloat = Field(
        0.0666, gt=0, description="chosen = the altitude measurement std (ref 6.3 had 1.666 m)"
    )
    initial_xy_std_m: FiniteFloat = Field(
        0.05,
        gt=0,
        description="chosen: drone set on the pad by hand (ref 6.3 had 6.666 m, frame-less)",
    )
    initial_vxy_std_mps: FiniteFloat = Field(0.666, ge=0, description="ref 6.3")
    # measurements (ref 6.3)
    meas_tilt_std_rad: FiniteFloat = Field(0.3333 * _DEG, gt=0, description="ref 6.3")
    meas_yaw_std_rad: FiniteFloat = Field(6.6666 * _DEG, gt=0, description="ref 6.3: yaw_odometry")
    meas_z_std_m: FiniteFloat = Field(0.0666, gt=0, description="ref 6.3")
    meas_flow_std_mps: FiniteFloat = Field(0.0666, gt=0, description="ref 6.3")
    takeoff_climb_mps: FiniteFloat = Field(
        0.7 / 3.0, ge=0, description="ref 8.1: take-off climbs 0.7 m in 3 s"
    )
    landing_descent_mps: FiniteFloat = Field(
        0.5, ge=0, description="ref 8.1: landing descends at 0.5 m/s"
    )
    flow_limit_mps: FiniteFloat = Field(
        2.0, gt=0, description="ref 6.3: flow above this is rejected"
    )
    landed_speed_std_mps: FiniteFloat = Field(
        0.005, gt=0, description="chosen: zero-speed update while LANDED"
    )


class PoseEstimator:
    """Odometry EKF of one drone. ``start`` once on the pad, then ``step`` at the navdata rate."""

    #: False runs step with the numpy reference (transition, _predict, _correct) instead of the
    #: compiled kernel; the two give the same result to rounding (tests compare them).
    use_kernel: bool = True

    def __init__(self, config: OdometryConfig | None = None):
        self.config = c = config or OdometryConfig()
        m = c.vehicle
        self._kp, self._kr = m.pitch_rad_per_cmd, m.roll_rad_per_cmd
        self._kyaw, self._kz = m.yaw_rate_radps_per_cmd, m.climb_gain_mps
        lim = c.limits
        self._lim = (
            lim.euler_angle_max_rad,
            lim.euler_angle_max_rad,
            lim.control_yaw_radps,
            lim.control_vz_max_mps,
        )
        self._coeff_cache: dict[float, tuple] = {}
        self._last_h, self._last_coef = -1.0, np.zeros(C_N)
        # command noise variances (diagonal), used as (G * q) @ G.T
        self._q_fly = np.square(
            [c.command_tilt_std, c.command_tilt_std, c.command_yaw_rate_std, c.command_climb_std]
        )
        self._q_hover = np.full(4, c.hover_command_std**2)
        proc = np.zeros(N)
        proc[YAW], proc[Z] = c.process_yaw_std_rad**2, c.process_z_std_m**2
        proc[X] = proc[Y] = c.process_xy_std_m**2
        proc[VX] = proc[VY] = c.process_vxy_std_mps**2
        self._proc_var = proc
        params = np.empty(P_N + 1)
        params[P_GAIN : P_GAIN + 4] = (self._kp, self._kr, self._kyaw, self._kz)
        params[P_LIM : P_LIM + 4] = self._lim
        params[P_G], params[P_KI], params[P_CI], params[P_KTR] = m.g_mps2, m.ki, m.ci, m.ktr
        params[P_Q_FLY : P_Q_FLY + 4] = self._q_fly
        params[P_Q_HOVER : P_Q_HOVER + 4] = self._q_hover
        params[P_PROC : P_PROC + N] = proc
        params[P_PROC + N] = c.integration_time_s
        self._params = params
        self._tilt_var, self._z_var = c.meas_tilt_std_rad**2, c.meas_z_std_m**2
        self._yaw_var = c.meas_yaw_std_rad**2
        self._flow_var, self._landed_var = c.meas_flow_std_mps**2, c.landed_speed_std_mps**2
        self._started = False
        self.x = np.zeros(N)
        self.P = np.zeros((N, N))
        self._t = 0.0
        self._mode = FlightMode.LANDED
        self._pad = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._yaw_offset = 0.0  # magnetometer -> pad-aligned frame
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

    def step(
        self, now_s: float, navdata: Navdata | None, last_command: DroneCommand
    ) -> OdometryEstimate:
        """Predict to now_s with the command in force since the last step, then correct with navdata."""
        if not self._started:
            raise RuntimeError("PoseEstimator.step called before start()")
        gap = now_s - self._t
        n, h, u, flying = 0, 0.0, (0.0, 0.0, 0.0, 0.0), False
        if gap > 0.0:
            mode = self._mode
            if mode is not FlightMode.LANDED:
                # up to 10 % over integration_time is one step (30 Hz on 200 Hz ticks gives 0.035 s)
                n = max(1, math.ceil(gap / self.config.integration_time_s - 0.1))
                h = gap / n
                flying = mode is FlightMode.FLYING
                if flying:
                    lc = last_command
                    u = (lc.pitch_cmd, lc.roll_cmd, lc.yaw_rate_cmd, lc.climb_rate_cmd)
                elif mode is FlightMode.TAKING_OFF:
                    u = (0.0, 0.0, 0.0, self.config.takeoff_climb_mps / self._kz)
                elif mode is FlightMode.LANDING:
                    u = (0.0, 0.0, 0.0, -self.config.landing_descent_mps / self._kz)
            self._t = now_s
        if not self.use_kernel:
            for _ in range(n):
                self._predict(h, u, self._q_fly if flying else self._q_hover)
            if navdata is not None:
                self._mode = navdata.mode
                if self._aligning and navdata.mode is not FlightMode.LANDED:
                    self._aligning = False
                self._correct(navdata)
            return self.estimate()
        if not n:
            coef = self._params  # (unused without prediction)
        elif h == self._last_h:  # the navdata period repeats: skip the cache lookup
            coef = self._last_coef
        else:
            coef = self._last_coef = self._coefficients(h)[7]
            self._last_h = h
        if navdata is None:
            _step_k(
                self.x,
                self.P,
                self._params,
                coef,
                n,
                h,
                u[0],
                u[1],
                u[2],
                u[3],
                flying,
                False,
                0.0,
                0.0,
                0.0,
                1.0,
                1.0,
                0.0,
                1.0,
                0.0,
                0.0,
                False,
                0.0,
                0.0,
                1.0,
            )
            return self.estimate()
        nav = navdata
        self._mode = nav.mode
        landed = nav.mode is FlightMode.LANDED
        if self._aligning and not landed:
            self._aligning = False
        align_var = self._align_yaw(nav.yaw_rad) if self._aligning else 0.0
        yaw_m = nav.yaw_rad + self._yaw_offset
        if landed:
            use_flow, fx, fy, flow_var = True, 0.0, 0.0, self._landed_var
        else:
            fx, fy, flow_var = nav.vx_body_mps, nav.vy_body_mps, self._flow_var
            use_flow = not math.hypot(fx, fy) > self.config.flow_limit_mps
            if not use_flow:
                self.rejected_flow += 1
        _step_k(
            self.x,
            self.P,
            self._params,
            coef,
            n,
            h,
            u[0],
            u[1],
            u[2],
            u[3],
            flying,
            True,
            nav.pitch_rad,
            nav.roll_rad,
            nav.altitude_m,
            self._tilt_var,
            self._z_var,
            yaw_m,
            self._yaw_var,
            align_var,
            self._pad[3],
            use_flow,
            fx,
            fy,
            flow_var,
        )
        return self.estimate()

    def _align_yaw(self, nav_yaw_rad: float) -> float:
        """On the pad before the first take-off: refine the magnetometer offset with this navdata's
        yaw; returns the yaw variance to reset to (0 once aligned: yaw is then measured)."""
        if not self._aligning:
            return 0.0
        self._align_n += 1
        self._yaw_offset += (
            wrap_angle(self._pad[3] - nav_yaw_rad - self._yaw_offset) / self._align_n
        )
        return self._yaw_var / self._align_n

    def estimate(self) -> OdometryEstimate:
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
                (YAW, YAW_RATE, YAW_ACC, cy),
                (Z, VZ, VZ_ACC, cz),
            ):
                template[y, y], template[y, yd], template[yd, y], template[yd, yd] = (
                    p00,
                    p01,
                    p10,
                    p11,
                )
                template[q, y], template[q, yd] = qy, qyd
            bp, br = (1.0 - ap) / (m.pitch_pole_per_s * h), (1.0 - ar) / (m.roll_pole_per_s * h)
            flat = np.array((ap, ar, bp, br, *cy, *cz))  # the kernel's layout C_*
            cached = (ap, ar, bp, br, cy, cz, template, flat)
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
        ap, ar, bp, br, cy, cz, f_template, _ = self._coefficients(h)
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
        kx, ky = k * (-s * af - c * al), k * (c * af - s * al)  # k * d(ax, ay)/d psi
        # columns: PITCH, ROLL, YAW, YAW_RATE, YAW_ACC, VX, VY
        rvx = [
            k * c * dafdp * bp,
            -k * s * daldr * br,
            kx,
            0.5 * kx * qy_,
            0.5 * kx * qyd_,
            1.0 - k * (drag + dxx),
            -k * dxy,
        ]
        rvy = [
            k * s * dafdp * bp,
            k * c * daldr * br,
            ky,
            0.5 * ky * qy_,
            0.5 * ky * qyd_,
            -k * dxy,
            1.0 - k * (drag + dyy),
        ]
        half = 0.5 * h
        rx = [half * a for a in rvx]
        rx[5] += half
        ry_ = [half * a for a in rvy]
        ry_[6] += half
        F = f_template.copy()
        F.flat[_F_IDX] = rvx + rvy + rx + ry_
        gvx = [
            k * c * dafdp * (1.0 - bp) * dp,
            -k * s * daldr * (1.0 - br) * dr,
            0.5 * kx * qr_ * dy,
        ]
        gvy = [
            k * s * dafdp * (1.0 - bp) * dp,
            k * c * daldr * (1.0 - br) * dr,
            0.5 * ky * qr_ * dy,
        ]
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
            pad_yaw = self._pad[3]
            self.P[YAW, :] = 0.0
            self.P[:, YAW] = 0.0
            self.P[YAW, YAW] = self._align_yaw(nav.yaw_rad)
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
        H.flat[[r * N + j for r, row in enumerate(cols) for j, _ in row]] = [
            v for row in cols for _, v in row
        ]
        PHt = self.P @ H.T
        S = H @ PHt
        S.flat[:: m + 1] += var
        K = np.linalg.solve(S, PHt.T).T
        self.x = x + K @ np.array(innov)
        P = self.P - K @ PHt.T
        self.P = 0.5 * (P + P.T)


@warmup
def _warm_up() -> None:
    """Compile (or load) _step_k for the flying path with and without a navdata update."""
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
