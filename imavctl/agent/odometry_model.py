"""The odometry EKF's model and its compiled step (used by imavctl.agent.pose_estimator).

State (12, EKF frame: origin at the take-off pad, axes aligned with the world): x, y, z, yaw,
pitch, roll, vz, vz_acc, yaw_rate, yaw_acc, vx, vy (m, rad, m/s, m/s^2, rad/s, rad/s^2). The
index names are the platform's state layout.

Prediction: the identified AR Drone model driven by the command (clamped like the driver): exact
zero-order hold for the linear channels (pitch, roll: first order; yaw rate and vz: second order
with their integrals yaw and z), and for vx, vy the drag law under the tilt and yaw averaged over
the step, integrated with one Euler step (positions: trapezoid). The Jacobians are analytic.
Correction: one batched update with pitch, roll, altitude, yaw (magnetometer, innovation wrapped)
and the optical flow (body-frame speeds).

Constants travel as numpy structured records (named fields; numba reads them by name and
dispatches them as cheaply as a plain array): ``ODOMETRY_PARAMS`` per estimator,
``STEP_COEFFICIENTS`` per step length. One step's inputs are the NamedTuples ``Prediction`` and
``NavUpdate``; they cross into the kernel as plain tuples (numba dispatches those in C, named
tuples through Python) and are named again inside.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from imavctl.geometry import wrap_angle_k
from imavctl.jit import njit
from imavctl.linalg import Array, lu_factor, lu_solve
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
    VehicleModel,
    X,
    Y,
    Z,
    second_order_zoh,
)

N = 12  # state size
N_U = 4  # command: pitch, roll, yaw rate, climb rate (normalized, -1..1)
MAX_ROWS = 6  # measurement rows of one navdata: pitch, roll, z, yaw, flow x, flow y

#: Per-estimator constants. ref_gain: reference per unit command (rad, rad, rad/s, m/s);
#: ref_limit: the driver's clamp of each reference; q_fly / q_hover: command noise variances
#: (normalized units^2); process_var: per-state process variance for a step of
#: integration_time_s (scaled with the actual step).
ODOMETRY_PARAMS = np.dtype(
    [
        ("ref_gain", np.float64, (N_U,)),
        ("ref_limit", np.float64, (N_U,)),
        ("g_mps2", np.float64),
        ("drag_ki", np.float64),
        ("drag_ci_mps", np.float64),
        ("ktr", np.float64),
        ("q_fly", np.float64, (N_U,)),
        ("q_hover", np.float64, (N_U,)),
        ("process_var", np.float64, (N,)),
        ("integration_time_s", np.float64),
    ]
)

#: Per-step-length coefficients. a_*: first-order ZOH factor of pitch / roll; b_*: the factor of
#: the step-averaged tilt, avg = b tilt0 + (1 - b) ref; yaw_zoh, z_zoh: second_order_zoh's
#: (p00, p01, p10, p11, g0, g1, qy, qyd, qr) of the yaw-rate and climb channels.
STEP_COEFFICIENTS = np.dtype(
    [
        ("a_pitch", np.float64),
        ("a_roll", np.float64),
        ("b_pitch", np.float64),
        ("b_roll", np.float64),
        ("yaw_zoh", np.float64, (9,)),
        ("z_zoh", np.float64, (9,)),
    ]
)


class Prediction(NamedTuple):
    """n_sub model steps of h_s seconds under command u (normalized); flying selects the command
    noise (q_fly while FLYING, else the unknown on-board hover's q_hover)."""

    n_sub: int
    h_s: float
    u: tuple[float, float, float, float]
    flying: bool


class NavUpdate(NamedTuple):
    """One navdata's measurements (rad, m, m/s) and their variances. yaw_rad is the magnetometer
    yaw in the pad-aligned frame; align_yaw_var > 0 means aligning on the pad: yaw is reset to
    pad_yaw_rad with that variance instead of being measured. apply=False: no correction."""

    apply: bool
    pitch_rad: float
    roll_rad: float
    altitude_m: float
    tilt_var: float
    altitude_var: float
    yaw_rad: float
    yaw_var: float
    align_yaw_var: float
    pad_yaw_rad: float
    use_flow: bool
    flow_x_mps: float
    flow_y_mps: float
    flow_var: float


NO_UPDATE = NavUpdate(False, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0, False, 0.0, 0.0, 1.0)


def step_coefficients(model: VehicleModel, h_s: float) -> np.ndarray:
    """The STEP_COEFFICIENTS record (shape (1,)) of a model step of h_s seconds."""
    coef = np.zeros(1, dtype=STEP_COEFFICIENTS)
    a_pitch = math.exp(-model.pitch_pole_per_s * h_s)
    a_roll = math.exp(-model.roll_pole_per_s * h_s)
    coef["a_pitch"], coef["a_roll"] = a_pitch, a_roll
    coef["b_pitch"] = (1.0 - a_pitch) / (model.pitch_pole_per_s * h_s)
    coef["b_roll"] = (1.0 - a_roll) / (model.roll_pole_per_s * h_s)
    coef["yaw_zoh"] = second_order_zoh(*model.yaw_rate_wn_zeta, h_s)
    coef["z_zoh"] = second_order_zoh(*model.climb_wn_zeta, h_s)
    return coef


@njit
def command_reference(value: float, gain: float, limit: float) -> tuple[float, float]:
    """(reference, d reference / d command) of one command channel, clamped like the driver."""
    v = gain * (-1.0 if value < -1.0 else (1.0 if value > 1.0 else value))
    if -limit < v < limit and -1.0 < value < 1.0:
        return v, gain
    return max(-limit, min(limit, v)), 0.0


@njit
def transition(x0: Array, u: Array, h_s: float, coef, params, x1: Array, F: Array, G: Array):
    """One model step of h_s seconds: writes x1 = f(x0, u), F = dx1/dx0 and G = dx1/du.

    coef, params: STEP_COEFFICIENTS and ODOMETRY_PARAMS records (element 0 of their arrays).
    """
    ref = np.empty(N_U)
    dref = np.empty(N_U)
    for ch in range(N_U):
        ref[ch], dref[ch] = command_reference(u[ch], params.ref_gain[ch], params.ref_limit[ch])
    for i in range(N):  # an element loop, not a slice assignment (see imavctl.jit)
        x1[i] = x0[i]
    F[:, :] = 0.0
    for i in range(N):
        F[i, i] = 1.0
    G[:, :] = 0.0
    # pitch, roll: first order toward the reference
    for tilt, a, ch in ((PITCH, coef.a_pitch, 0), (ROLL, coef.a_roll, 1)):
        x1[tilt] = a * x0[tilt] + (1.0 - a) * ref[ch]
        F[tilt, tilt] = a
        G[tilt, ch] = (1.0 - a) * dref[ch]
    # the two second-order channels (rate, acceleration) and their integrals (angle, height)
    for angle, rate, acc, zoh, ch in (
        (YAW, YAW_RATE, YAW_ACC, coef.yaw_zoh, 2),
        (Z, VZ, VZ_ACC, coef.z_zoh, 3),
    ):
        p00, p01, p10, p11, g0, g1, q_rate, q_acc, q_ref = zoh
        r0, a0 = x0[rate], x0[acc]
        x1[rate] = p00 * r0 + p01 * a0 + g0 * ref[ch]
        x1[acc] = p10 * r0 + p11 * a0 + g1 * ref[ch]
        x1[angle] = x0[angle] + q_rate * r0 + q_acc * a0 + q_ref * ref[ch]
        F[rate, rate], F[rate, acc], F[acc, rate], F[acc, acc] = p00, p01, p10, p11
        F[angle, rate], F[angle, acc] = q_rate, q_acc
        G[rate, ch], G[acc, ch], G[angle, ch] = g0 * dref[ch], g1 * dref[ch], q_ref * dref[ch]

    # horizontal: a = ktr (g R(psi) [sin(pitch), -sin(roll)] - ki (|v| + ci) v), with the tilt
    # and the yaw psi averaged over the step
    b_p, b_r = coef.b_pitch, coef.b_roll
    pitch_avg = b_p * x0[PITCH] + (1.0 - b_p) * ref[0]
    roll_avg = b_r * x0[ROLL] + (1.0 - b_r) * ref[1]
    psi = 0.5 * (x0[YAW] + x1[YAW])
    c, s = math.cos(psi), math.sin(psi)
    g, ki = params.g_mps2, params.drag_ki
    a_fwd, a_left = g * math.sin(pitch_avg), -g * math.sin(roll_avg)
    da_fwd, da_left = g * math.cos(pitch_avg), -g * math.cos(roll_avg)
    vx, vy = x0[VX], x0[VY]
    speed = math.hypot(vx, vy)
    drag = ki * (speed + params.drag_ci_mps)
    k = h_s * params.ktr
    x1[VX] = vx + k * (c * a_fwd - s * a_left - drag * vx)
    x1[VY] = vy + k * (s * a_fwd + c * a_left - drag * vy)
    half = 0.5 * h_s
    x1[X] = x0[X] + half * (vx + x1[VX])
    x1[Y] = x0[Y] + half * (vy + x1[VY])

    if speed > 1e-9:  # d(|v| v)/dv
        dxx, dxy, dyy = ki * vx * vx / speed, ki * vx * vy / speed, ki * vy * vy / speed
    else:
        dxx = dxy = dyy = 0.0
    # psi = (yaw0 + yaw1) / 2 depends on yaw, yaw_rate, yaw_acc and the yaw-rate command
    q_rate, q_acc, q_ref = coef.yaw_zoh[6], coef.yaw_zoh[7], coef.yaw_zoh[8]
    kx, ky = k * (-s * a_fwd - c * a_left), k * (c * a_fwd - s * a_left)  # k d(ax, ay)/d psi
    F[VX, PITCH], F[VX, ROLL], F[VX, YAW] = k * c * da_fwd * b_p, -k * s * da_left * b_r, kx
    F[VX, YAW_RATE], F[VX, YAW_ACC] = 0.5 * kx * q_rate, 0.5 * kx * q_acc
    F[VX, VX], F[VX, VY] = 1.0 - k * (drag + dxx), -k * dxy
    F[VY, PITCH], F[VY, ROLL], F[VY, YAW] = k * s * da_fwd * b_p, k * c * da_left * b_r, ky
    F[VY, YAW_RATE], F[VY, YAW_ACC] = 0.5 * ky * q_rate, 0.5 * ky * q_acc
    F[VY, VX], F[VY, VY] = -k * dxy, 1.0 - k * (drag + dyy)
    G[VX, 0] = k * c * da_fwd * (1.0 - b_p) * dref[0]
    G[VX, 1] = -k * s * da_left * (1.0 - b_r) * dref[1]
    G[VX, 2] = 0.5 * kx * q_ref * dref[2]
    G[VY, 0] = k * s * da_fwd * (1.0 - b_p) * dref[0]
    G[VY, 1] = k * c * da_left * (1.0 - b_r) * dref[1]
    G[VY, 2] = 0.5 * ky * q_ref * dref[2]
    # positions: the trapezoid, half of the velocity rows plus their own half step
    for v_row, p_row in ((VX, X), (VY, Y)):
        for j in (PITCH, ROLL, YAW, YAW_RATE, YAW_ACC, VX, VY):
            F[p_row, j] = half * F[v_row, j]
        for j in range(3):
            G[p_row, j] = half * G[v_row, j]
    F[X, VX] += half
    F[Y, VY] += half


@njit
def predict(x: Array, P: Array, u: Array, h_s: float, q_u: Array, coef, params) -> None:
    """One prediction in place: x <- f(x, u); P <- F P F' + G diag(q_u) G' + process noise.
    F is the identity plus ~40 entries: the products skip its zeros."""
    x1, F, G, FP = np.empty(N), np.empty((N, N)), np.empty((N, N_U)), np.zeros((N, N))
    transition(x, u, h_s, coef, params, x1, F, G)
    for i in range(N):
        x[i] = x1[i]
    for i in range(N):
        for k in range(N):
            f = F[i, k]
            if f != 0.0:
                for j in range(N):
                    FP[i, j] += f * P[k, j]
    P[:, :] = 0.0
    for j in range(N):
        for k in range(N):
            f = F[j, k]
            if f != 0.0:
                for i in range(N):
                    P[i, j] += FP[i, k] * f
    for c in range(N_U):
        for i in range(N):
            gi = G[i, c] * q_u[c]
            if gi != 0.0:
                for j in range(N):
                    P[i, j] += gi * G[j, c]
    scale = h_s / params.integration_time_s
    for i in range(N):
        P[i, i] += params.process_var[i] * scale


@njit
def measurement_rows(x: Array, nav: NavUpdate, H: Array, innov: Array, var: Array) -> int:
    """Fill the first m rows of H, innov, var with this navdata's measurements; returns m.
    Flow: the body-frame speeds (cos yaw vx + sin yaw vy, -sin yaw vx + cos yaw vy)."""
    H[:, :] = 0.0
    H[0, PITCH], innov[0], var[0] = 1.0, nav.pitch_rad - x[PITCH], nav.tilt_var
    H[1, ROLL], innov[1], var[1] = 1.0, nav.roll_rad - x[ROLL], nav.tilt_var
    H[2, Z], innov[2], var[2] = 1.0, nav.altitude_m - x[Z], nav.altitude_var
    m = 3
    if not nav.align_yaw_var > 0.0:
        H[3, YAW], innov[3], var[3] = 1.0, wrap_angle_k(nav.yaw_rad - x[YAW]), nav.yaw_var
        m = 4
    if nav.use_flow:
        cy, sy = math.cos(x[YAW]), math.sin(x[YAW])
        v_fwd = cy * x[VX] + sy * x[VY]
        v_left = -sy * x[VX] + cy * x[VY]
        H[m, VX], H[m, VY], H[m, YAW] = cy, sy, v_left
        H[m + 1, VX], H[m + 1, VY], H[m + 1, YAW] = -sy, cy, -v_fwd
        innov[m], innov[m + 1] = nav.flow_x_mps - v_fwd, nav.flow_y_mps - v_left
        var[m], var[m + 1] = nav.flow_var, nav.flow_var
        m += 2
    return m


@njit
def kalman_update(x: Array, P: Array, H: Array, innov: Array, var: Array, m: int) -> None:
    """EKF update in place with the first m rows of H, innov and var (diagonal R):
    S = H P H' + R, K = P H' S^-1, x += K innov, P <- sym(P - K (P H')')."""
    n = x.shape[0]
    PHt = np.zeros((n, m))
    for i in range(n):
        for r in range(m):
            acc = 0.0
            for k in range(n):
                if H[r, k] != 0.0:
                    acc += P[i, k] * H[r, k]
            PHt[i, r] = acc
    S = np.empty((m, m))
    Kt = np.empty((m, n))  # solves S K' = (P H')'
    for r in range(m):
        for c in range(m):
            acc = 0.0
            for k in range(n):
                if H[r, k] != 0.0:
                    acc += H[r, k] * PHt[k, c]
            S[r, c] = acc
        S[r, r] += var[r]
        for j in range(n):
            Kt[r, j] = PHt[j, r]
    piv = np.empty(m, dtype=np.int64)
    lu_factor(S, piv)
    lu_solve(S, piv, Kt)
    for i in range(n):
        acc = 0.0
        for r in range(m):
            acc += Kt[r, i] * innov[r]
        x[i] += acc
    # P - K (P H')' is symmetric: form both triangles' values, average, mirror
    for i in range(n):
        for j in range(i, n):
            a = 0.0
            b = 0.0
            for r in range(m):
                a += Kt[r, i] * PHt[j, r]
                b += Kt[r, j] * PHt[i, r]
            v = 0.5 * ((P[i, j] - a) + (P[j, i] - b))
            P[i, j] = v
            P[j, i] = v


@njit
def step(x: Array, P: Array, params_rec, coef_rec, prediction: tuple, update: tuple) -> None:
    """PoseEstimator.step's arithmetic in place on x and P: the prediction's sub-steps, then (if
    update.apply) the navdata update. params_rec, coef_rec: ODOMETRY_PARAMS, STEP_COEFFICIENTS
    arrays of shape (1,); prediction, update: Prediction and NavUpdate as plain tuples."""
    pred = Prediction(*prediction)
    nav = NavUpdate(*update)
    params = params_rec[0]
    if pred.n_sub > 0:
        u = np.array(pred.u)
        q_u = params.q_fly if pred.flying else params.q_hover
        coef = coef_rec[0]
        for _ in range(pred.n_sub):
            predict(x, P, u, pred.h_s, q_u, coef, params)
    if not nav.apply:
        return
    if nav.align_yaw_var > 0.0:  # on the pad before the first take-off: yaw reset, not measured
        P[YAW, :] = 0.0
        P[:, YAW] = 0.0
        P[YAW, YAW] = nav.align_yaw_var
        x[YAW] = nav.pad_yaw_rad
    H, innov, var = np.empty((MAX_ROWS, N)), np.empty(MAX_ROWS), np.empty(MAX_ROWS)
    m = measurement_rows(x, nav, H, innov, var)
    kalman_update(x, P, H, innov, var, m)
