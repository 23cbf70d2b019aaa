"""Textbook oracles for the two EKFs (odometry and localization), written plainly with numpy.

Independent of the production kernels: Jacobians by central finite differences of the model
functions, the update in the dense Joseph form with numpy's solve, the motion model of the odometry
EKF integrated from its continuous ODE (RK4). Tests compare the kernels with these at physical
tolerances.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from imavctl.geometry import compose, inverse, wrap_angle, wrap_angles

Array = np.ndarray

# the odometry state layout, spelled out here (independent of the production constants)
X, Y, Z, YAW, PITCH, ROLL, VZ, VZ_ACC, YAW_RATE, YAW_ACC, VX, VY = range(12)


def numeric_jacobian(
    f: Callable[[Array], Array], x: Array, eps: float = 1e-6, poses: bool = False
) -> Array:
    """d f / d x by central differences (columns: the entries of x). poses: f returns stacked
    6-poses, whose angle differences are wrapped (an angle near pi may cross the cut)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = eps
        diff = np.asarray(f(x + d), dtype=float) - np.asarray(f(x - d), dtype=float)
        if poses:
            diff = diff.reshape(-1, 6)
            diff[:, 3:] = wrap_angles(diff[:, 3:])
            diff = diff.reshape(-1)
        cols.append(diff / (2.0 * eps))
    return np.array(cols).T


def joseph_update(x: Array, P: Array, H: Array, R: Array, innov: Array) -> tuple[Array, Array]:
    """The EKF update, dense: K = P H' S^-1, x + K innov, (I - K H) P (I - K H)' + K R K'."""
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    ikh = np.eye(P.shape[0]) - K @ H
    return x + K @ innov, ikh @ P @ ikh.T + K @ R @ K.T


def nis(innov: Array, S: Array) -> float:
    """Normalized innovation squared h' S^-1 h."""
    return float(innov @ np.linalg.solve(S, innov))


# --------------------------------------------------------------------- odometry EKF
def command_reference(u: Array, vehicle, limits) -> Array:
    """The references the driver makes of a normalized command (clamped to -1..1 and the limits)."""
    gains = np.array(
        [
            vehicle.pitch_rad_per_cmd,
            vehicle.roll_rad_per_cmd,
            vehicle.yaw_rate_radps_per_cmd,
            vehicle.climb_gain_mps,
        ]
    )
    lim = np.array(
        [
            limits.euler_angle_max_rad,
            limits.euler_angle_max_rad,
            limits.control_yaw_radps,
            limits.control_vz_max_mps,
        ]
    )
    return np.clip(gains * np.clip(u, -1.0, 1.0), -lim, lim)


def odometry_derivative(x: Array, ref: Array, vehicle) -> Array:
    """dx/dt of the identified continuous model under constant references."""
    m = vehicle
    dx = np.zeros(12)
    dx[PITCH] = m.pitch_pole_per_s * (ref[0] - x[PITCH])
    dx[ROLL] = m.roll_pole_per_s * (ref[1] - x[ROLL])
    for angle, rate, acc, (wn, zeta), r in (
        (YAW, YAW_RATE, YAW_ACC, m.yaw_rate_wn_zeta, ref[2]),
        (Z, VZ, VZ_ACC, m.climb_wn_zeta, ref[3]),
    ):
        dx[angle] = x[rate]
        dx[rate] = x[acc]
        dx[acc] = wn * wn * (r - x[rate]) - 2.0 * zeta * wn * x[acc]
    c, s = math.cos(x[YAW]), math.sin(x[YAW])
    a_fwd, a_left = m.g_mps2 * math.sin(x[PITCH]), -m.g_mps2 * math.sin(x[ROLL])
    v = x[[VX, VY]]
    drag = m.ki * (np.hypot(*v) + m.ci)
    dx[VX] = m.ktr * (c * a_fwd - s * a_left - drag * v[0])
    dx[VY] = m.ktr * (s * a_fwd + c * a_left - drag * v[1])
    dx[X], dx[Y] = v
    return dx


def odometry_ode_step(x0: Array, u: Array, h_s: float, vehicle, limits, n_sub: int = 200) -> Array:
    """The state after h_s seconds under command u: RK4 of the continuous model."""
    ref = command_reference(np.asarray(u, dtype=float), vehicle, limits)
    x = np.array(x0, dtype=float)
    dt = h_s / n_sub
    for _ in range(n_sub):
        k1 = odometry_derivative(x, ref, vehicle)
        k2 = odometry_derivative(x + 0.5 * dt * k1, ref, vehicle)
        k3 = odometry_derivative(x + 0.5 * dt * k2, ref, vehicle)
        k4 = odometry_derivative(x + dt * k3, ref, vehicle)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def navdata_measurement(x: Array, use_yaw: bool = True, use_flow: bool = True) -> Array:
    """h(x) of one navdata: pitch, roll, altitude, [yaw], [body-frame vx, vy]."""
    rows = [x[PITCH], x[ROLL], x[Z]]
    if use_yaw:
        rows.append(x[YAW])
    if use_flow:
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        rows += [c * x[VX] + s * x[VY], -s * x[VX] + c * x[VY]]
    return np.array(rows)


# --------------------------------------------------------------------- localization EKF
def _wrap_poses(x: Array) -> Array:
    x = np.array(x, dtype=float)
    poses = x.reshape(-1, 6)
    poses[:, 3:] = wrap_angles(poses[:, 3:])
    return poses.reshape(-1)


def localization_predict(
    x: Array, P: Array, prev_odom: Array, odom: Array, process_var: Callable[[Array], Array]
) -> tuple[Array, Array]:
    """The drone pose composed with the odometry increment; F and the increment's Jacobian by
    finite differences; process_var(increment) gives the diagonal of Q."""
    inc = compose(inverse(prev_odom), odom)
    inc[3:] = wrap_angles(inc[3:])
    n = x.size

    def f(state: Array) -> Array:
        out = np.array(state, dtype=float)
        out[:6] = compose(state[:6], inc)
        return out

    F = numeric_jacobian(f, x, poses=True)
    Gi = numeric_jacobian(lambda i: compose(x[:6], i), inc, poses=True)
    G = np.zeros((n, 6))
    G[:6] = Gi
    x1 = f(x)
    x1[3:6] = wrap_angles(x1[3:6])
    return x1, F @ P @ F.T + G @ np.diag(process_var(inc)) @ G.T


def marker_innovation(x: Array, z: Array, marker: Array | None, slot: int | None) -> Array:
    """h = wrap((x_r ⊕ z) - m), m the known marker's pose or the mapped marker's state."""
    m = x[slot : slot + 6] if slot is not None else marker
    d = compose(x[:6], z) - m
    return np.array([*d[:3], *(wrap_angle(a) for a in d[3:])])


def localization_correct(
    x: Array,
    P: Array,
    observations: list[tuple[Array, Array | None, int | None, Array]],
    gate_chi2: float,
) -> tuple[Array, Array, list[float]]:
    """Gate each observation (z, known marker pose or None, mapped slot or None, R of z) on its
    own against the prior, then one dense Joseph update with the accepted ones; returns x, P and
    the gate statistics."""
    hs, Hs, Rs, stats = [], [], [], []
    for z, marker, slot, R in observations:
        h = marker_innovation(x, z, marker, slot)
        H = numeric_jacobian(
            lambda s, z=z, m=marker, k=slot: marker_innovation(s, z, m, k), x, poses=True
        )
        J2 = numeric_jacobian(lambda zz: compose(x[:6], zz), z, poses=True)
        Rz = J2 @ R @ J2.T
        stat = nis(h, H @ P @ H.T + Rz)
        stats.append(stat)
        if stat <= gate_chi2:
            hs.append(h)
            Hs.append(H)
            Rs.append(Rz)
    if not hs:
        return x.copy(), P.copy(), stats
    h, H = np.concatenate(hs), np.vstack(Hs)
    R = np.zeros((h.size, h.size))
    for k, Rz in enumerate(Rs):
        R[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = Rz
    # the innovation is (predicted - measured): the update subtracts it
    x1, P1 = joseph_update(x, P, H, R, -h)
    return _wrap_poses(x1), P1, stats


def observation_covariance(z: Array, size_m: float, cfg) -> Array:
    """The marker observation noise written as an outer product: depth sigma along the ray,
    lateral sigma across it, angles; all divided by the (floored) cosine of the facing angle."""
    r = max(float(np.linalg.norm(z[:3])), 1e-3)
    ray = np.asarray(z[:3]) / r
    normal = np.array(
        [math.cos(z[3]) * math.cos(z[4]), math.sin(z[3]) * math.cos(z[4]), -math.sin(z[4])]
    )
    scale = 1.0 / max(-float(normal @ ray), cfg.obs_facing_floor_cos)
    s_d = (cfg.obs_pos_floor_m + cfg.obs_depth_per_r2_s * r * r / size_m) * scale
    s_l = (cfg.obs_pos_floor_m + cfg.obs_lateral_per_r_s * r / size_m) * scale
    a_f = math.radians(cfg.obs_angle_floor_deg)
    a_g = math.radians(cfg.obs_angle_per_r_s_deg) * r / size_m
    out = np.zeros((6, 6))
    out[:3, :3] = (s_d**2 - s_l**2) * np.outer(ray, ray) + s_l**2 * np.eye(3)
    out[3, 3] = out[4, 4] = ((a_f + a_g) * scale) ** 2
    out[5, 5] = ((a_f + 0.35 * a_g) * scale) ** 2
    return out
