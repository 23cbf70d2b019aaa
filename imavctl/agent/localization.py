"""Localization: EKF-SLAM on the 6D drone pose plus the poses of markers it maps (paper Sec. 3.3.3).

State ``[drone pose (6), mapped marker 1 (6), ...]`` with poses ``[x, y, z, yaw, pitch, roll]``.
Choice: mapped (unknown) markers live IN the state (EKF-SLAM), not one filter per landmark. The
drone and landmark errors are strongly correlated (a marker is mapped from the drone's own,
uncertain pose); a filter per landmark drops that correlation and becomes overconfident when the
same marker later corrects the drone. With at most a few dozen markers the state stays small
(IMAV 2013: 6 + 6*16 = 102), so a stacked update is a few hundred microseconds at most.

- predict: increment = (previous odometry)^-1 ⊕ (current odometry) composed on the drone pose with
  the composition Jacobians: P_rr <- J1 P_rr J1' + J2 Q J2', P_rl <- J1 P_rl. Q is physical and
  scales with the increment: sigma_xy = floor + k * distance, sigma_yaw = floor + k * |dyaw| + k' *
  distance (the original's sigmas were converted deg->rad for x,y,z too: 0.0087 m / 0.70 rad a
  step, ref Sec. 7; ours are LocalizationConfig defaults).
- correct: innovation of the paper h = pose_difference((pose ⊕ z), marker) with wrapped angles;
  known markers come from the arena (fixed), mapped ones from the state (dh/dm = -I). Each
  marker is gated on its own (chi-square, 6 dof); the accepted ones are stacked in one update
  (Joseph form). R grows with range^2 / size (depth), range / size (lateral, angles) and with the
  facing angle (see ``observation_covariance``).
- mapping: a marker id not in the map is added at pose ⊕ z when seen within ``init_max_range_m``,
  with the covariance J1 P J1' + J2 R J2' and the cross-covariance J1 P_r. A mapped marker whose
  observations are rejected ``reinit_after_rejections`` frames in a row (a planar-flip
  initialisation) is re-initialised from the current view.
Angles are wrapped with imavctl.geometry.wrap_angles after every step (the original wrapped once).

Speed: predict and correct each run as one numba kernel (_predict_kernel, _correct_kernel); the
numpy forms they replace stay as Localization._predict_reference / _correct_reference, the
documented reference the kernels are tested against. estimate() reuses its landmarks tuple until
the map changes.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from imavctl.arena.model import Arena
from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import (
    Array,
    compose,
    compose_k,
    compose_with_jacobians,
    compose_with_jacobians_k,
    inverse,
    inverse_k,
    wrap_angle_k,
    wrap_angles,
)
from imavctl.jit import njit, warmup
from imavctl.messages import (
    Landmark,
    LocalizationEstimate,
    MarkerObservations,
    OdometryEstimate,
    Pose6,
)

CHI2_6DOF_99 = 16.81


class LocalizationConfig(StrictModel):
    """Defaults are ours (ref Sec. 7's were buggy); obs sigmas fitted to the geometric sensor."""

    initial_sigma_xy_m: FiniteFloat = Field(
        default=0.05, ge=0.0, description="take-off pad placement"
    )
    initial_sigma_z_m: FiniteFloat = Field(default=0.05, ge=0.0)
    initial_sigma_yaw_deg: FiniteFloat = Field(default=2.0, ge=0.0)
    initial_sigma_tilt_deg: FiniteFloat = Field(default=1.0, ge=0.0)
    # Process noise per odometry increment (30 Hz).
    q_xy_floor_m: FiniteFloat = Field(default=0.003, ge=0.0, description="per step, hover drift")
    q_xy_per_m: FiniteFloat = Field(default=0.06, ge=0.0, description="optical-flow scale error")
    q_z_floor_m: FiniteFloat = Field(default=0.002, ge=0.0)
    q_z_per_m: FiniteFloat = Field(default=0.03, ge=0.0)
    q_yaw_floor_rad: FiniteFloat = Field(default=0.001, ge=0.0)
    q_yaw_per_rad: FiniteFloat = Field(default=0.03, ge=0.0)
    q_yaw_per_m: FiniteFloat = Field(default=0.01, ge=0.0)
    q_tilt_rad: FiniteFloat = Field(default=0.003, ge=0.0, description="pitch/roll per step")
    # Observation model (sigma of T_drone_marker), for range r and marker size s.
    obs_pos_floor_m: FiniteFloat = Field(
        default=0.01, gt=0.0, description="map + calibration error"
    )
    obs_depth_per_r2_s: FiniteFloat = Field(default=0.0012, ge=0.0, description="m per (m^2/m)")
    obs_lateral_per_r_s: FiniteFloat = Field(default=0.0004, ge=0.0, description="m per (m/m)")
    obs_angle_floor_deg: FiniteFloat = Field(default=0.5, gt=0.0)
    obs_angle_per_r_s_deg: FiniteFloat = Field(
        default=0.22, ge=0.0, description="yaw/pitch, deg per (m/m)"
    )
    obs_facing_floor_cos: FiniteFloat = Field(
        default=0.3, gt=0.0, le=1.0, description="R /= max(cos, this)"
    )
    gate_chi2: FiniteFloat = Field(
        default=CHI2_6DOF_99, gt=0.0, description="chi-square 6 dof, 99%"
    )
    init_max_range_m: FiniteFloat = Field(
        default=4.0, gt=0.0, description="map new markers only this close"
    )
    reinit_after_rejections: int = Field(default=15, ge=1)
    default_marker_size_m: FiniteFloat = Field(default=0.253, gt=0.0, description="ref 2.1")


def observation_covariance(z: Array, size_m: float, cfg: LocalizationConfig) -> Array:
    """6x6 covariance of a marker observation z = T_drone_marker.

    Position: depth (along the ray) sigma = floor + k r^2/s, lateral = floor + k r/s. Angles:
    yaw/pitch (rotations about the marker's in-plane axes, where IPPE is weakest) grow with r/s,
    roll (about the normal) stays at the floor. Everything is divided by max(cos facing, floor).
    """
    x, y, zz, yaw, pitch = (float(v) for v in z[:5])
    r = max(math.sqrt(x * x + y * y + zz * zz), 1e-3)
    ux, uy, uz = x / r, y / r, zz / r
    # Facing: the marker's normal (its x axis) against the ray back to the drone.
    cp = math.cos(pitch)
    nx, ny, nz = math.cos(yaw) * cp, math.sin(yaw) * cp, -math.sin(pitch)
    cos_facing = max(-(nx * ux + ny * uy + nz * uz), cfg.obs_facing_floor_cos)
    scale = 1.0 / cos_facing
    s_depth = (cfg.obs_pos_floor_m + cfg.obs_depth_per_r2_s * r * r / size_m) * scale
    s_lat = (cfg.obs_pos_floor_m + cfg.obs_lateral_per_r_s * r / size_m) * scale
    # Isotropic lateral part plus the extra depth variance along the ray (built as one array: this
    # runs per observation, and numpy's per-call overhead dominated the outer-product version).
    extra = s_depth * s_depth - s_lat * s_lat
    lat2 = s_lat * s_lat
    a_floor = math.radians(cfg.obs_angle_floor_deg)
    a_grow = math.radians(cfg.obs_angle_per_r_s_deg) * r / size_m
    s_ang = (a_floor + a_grow) * scale
    s_roll = (a_floor + 0.35 * a_grow) * scale
    exx, exy, exz = extra * ux * ux, extra * ux * uy, extra * ux * uz
    eyy, eyz, ezz = extra * uy * uy, extra * uy * uz, extra * uz * uz
    return np.array(
        [
            [exx + lat2, exy, exz, 0.0, 0.0, 0.0],
            [exy, eyy + lat2, eyz, 0.0, 0.0, 0.0],
            [exz, eyz, ezz + lat2, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, s_ang * s_ang, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, s_ang * s_ang, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, s_roll * s_roll],
        ]
    )


def process_covariance(increment: Array, cfg: LocalizationConfig) -> Array:
    """Q for one odometry increment (body frame), scaled with the distance and angle travelled."""
    dist = math.hypot(increment[0], increment[1])
    s_xy = cfg.q_xy_floor_m + cfg.q_xy_per_m * dist
    s_z = cfg.q_z_floor_m + cfg.q_z_per_m * abs(increment[2])
    s_yaw = cfg.q_yaw_floor_rad + cfg.q_yaw_per_rad * abs(increment[3]) + cfg.q_yaw_per_m * dist
    return np.diag([s_xy**2, s_xy**2, s_z**2, s_yaw**2, cfg.q_tilt_rad**2, cfg.q_tilt_rad**2])


# --- kernels -------------------------------------------------------------------------------
# predict and correct each run as one numba call: numpy's per-call overhead on 6x6 blocks was the
# cost, not the arithmetic. They are the same maths as Localization._predict_reference and
# _correct_reference (kept as the readable form; tests/test_localization_kernels.py compares them).


def _obs_config_array(cfg: LocalizationConfig) -> Array:
    """The observation-model constants for _obs_cov_k (angles already in radians)."""
    return np.array(
        [
            cfg.obs_pos_floor_m,
            cfg.obs_depth_per_r2_s,
            cfg.obs_lateral_per_r_s,
            math.radians(cfg.obs_angle_floor_deg),
            math.radians(cfg.obs_angle_per_r_s_deg),
            cfg.obs_facing_floor_cos,
        ]
    )


def _process_config_array(cfg: LocalizationConfig) -> Array:
    """The process-noise constants for _predict_kernel."""
    return np.array(
        [
            cfg.q_xy_floor_m,
            cfg.q_xy_per_m,
            cfg.q_z_floor_m,
            cfg.q_z_per_m,
            cfg.q_yaw_floor_rad,
            cfg.q_yaw_per_rad,
            cfg.q_yaw_per_m,
            cfg.q_tilt_rad,
        ]
    )


@njit
def _obs_cov_k(z: Array, size_m: float, c: Array, out: Array) -> None:
    """observation_covariance into out (6x6); c = _obs_config_array(cfg)."""
    x, y, zz, yaw, pitch = z[0], z[1], z[2], z[3], z[4]
    r = max(math.sqrt(x * x + y * y + zz * zz), 1e-3)
    ux, uy, uz = x / r, y / r, zz / r
    cp = math.cos(pitch)
    nx, ny, nz = math.cos(yaw) * cp, math.sin(yaw) * cp, -math.sin(pitch)
    cos_facing = max(-(nx * ux + ny * uy + nz * uz), c[5])
    scale = 1.0 / cos_facing
    s_depth = (c[0] + c[1] * r * r / size_m) * scale
    s_lat = (c[0] + c[2] * r / size_m) * scale
    extra = s_depth * s_depth - s_lat * s_lat
    lat2 = s_lat * s_lat
    a_grow = c[4] * r / size_m
    s_ang = (c[3] + a_grow) * scale
    s_roll = (c[3] + 0.35 * a_grow) * scale
    u = (ux, uy, uz)
    out[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            out[i, j] = extra * u[i] * u[j]
        out[i, i] += lat2
    out[3, 3] = s_ang * s_ang
    out[4, 4] = s_ang * s_ang
    out[5, 5] = s_roll * s_roll


@njit
def _abt6(a: Array, b: Array, out: Array) -> None:
    """out = a @ b.T for 6x6 blocks (b given row-major, so both inner reads are rows)."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += a[i, k] * b[j, k]
            out[i, j] = acc


@njit
def _ab6(a: Array, b: Array, out: Array) -> None:
    """out = a @ b for 6x6 blocks."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit
def _lu_factor(a: Array, piv: Array) -> bool:
    """In-place LU with partial pivoting (LAPACK getrf's choice of pivot); False if singular."""
    n = a.shape[0]
    for k in range(n):
        p = k
        best = abs(a[k, k])
        for i in range(k + 1, n):
            v = abs(a[i, k])
            if v > best:
                best, p = v, i
        piv[k] = p
        if a[p, k] == 0.0:
            return False
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            f = a[i, k] * inv
            a[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
    return True


@njit
def _lu_solve(lu: Array, piv: Array, b: Array) -> None:
    """Solve (P L U) x = b in place for the columns of b (shape (n, m): m right-hand sides)."""
    n, m = b.shape
    for k in range(n):
        p = piv[k]
        if p != k:
            for j in range(m):
                b[k, j], b[p, j] = b[p, j], b[k, j]
    for i in range(n):
        for k in range(i):
            f = lu[i, k]
            if f != 0.0:
                for j in range(m):
                    b[i, j] -= f * b[k, j]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            f = lu[i, k]
            if f != 0.0:
                for j in range(m):
                    b[i, j] -= f * b[k, j]
        inv = 1.0 / lu[i, i]
        for j in range(m):
            b[i, j] *= inv


@njit
def _wrap_state_k(x: Array) -> None:
    for p in range(x.shape[0] // 6):
        for a in range(3, 6):
            x[6 * p + a] = wrap_angle_k(x[6 * p + a])


@njit
def _predict_kernel(prev: Array, cur: Array, x: Array, P: Array, q_cfg: Array) -> None:
    """Localization.predict in place on x and P: increment = prev^-1 ⊕ cur, x_r <- x_r ⊕ inc,
    P_rr <- J1 P_rr J1' + J2 Q J2', P_rl <- J1 P_rl (and P_lr its transpose)."""
    n = x.shape[0]
    inv = np.empty(6)
    inc = np.empty(6)
    inverse_k(prev, inv)
    compose_k(inv, cur, inc)
    for a in range(3, 6):
        inc[a] = wrap_angle_k(inc[a])
    pose = np.empty(6)
    j1 = np.empty((6, 6))
    j2 = np.empty((6, 6))
    compose_with_jacobians_k(x, inc, pose, j1, j2)
    x[:6] = pose
    dist = math.hypot(inc[0], inc[1])
    s_xy = q_cfg[0] + q_cfg[1] * dist
    s_z = q_cfg[2] + q_cfg[3] * abs(inc[2])
    s_yaw = q_cfg[4] + q_cfg[5] * abs(inc[3]) + q_cfg[6] * dist
    q = (s_xy**2, s_xy**2, s_z**2, s_yaw**2, q_cfg[7] ** 2, q_cfg[7] ** 2)
    t = np.empty((6, 6))
    prr = np.empty((6, 6))
    _ab6(j1, P[:6, :6], t)
    _abt6(t, j1, prr)
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += j2[i, k] * q[k] * j2[j, k]
            P[i, j] = prr[i, j] + acc
    # P_rl <- J1 P_rl column by column (no temporary; P is cold in cache in the sim), P_lr = P_rl'.
    col = np.empty(6)
    for j in range(6, n):
        for k in range(6):
            col[k] = P[k, j]
        for i in range(6):
            acc = 0.0
            for k in range(6):
                acc += j1[i, k] * col[k]
            P[i, j] = acc
            P[j, i] = acc


@njit
def _axpy_rows(out: Array, a: Array, b: Array, scale: float) -> None:
    """out += scale * a @ b, row by row (axpy inner loops: numba vectorises these)."""
    m, n = b.shape
    for p in range(out.shape[0]):
        row = out[p]
        for q in range(m):
            w = scale * a[p, q]
            if w != 0.0:
                bq = b[q]
                for j in range(n):
                    row[j] += w * bq[j]


@njit
def _sym_update(P: Array, X: Array, V: Array) -> None:
    """P <- sym(P) - (C + C') with C = X' V (X, V: (m, n)), as sym(P - 2 C), in one sweep over P:
    row i gets its m axpys (X, V stay in cache), then is averaged with the rows above it. (In the
    sim P is cold in cache at every call: one pass over it is what costs.)"""
    m, n = X.shape
    for i in range(n):
        pi = P[i]
        for p in range(m):
            w = 2.0 * X[p, i]
            if w != 0.0:
                vp = V[p]
                for j in range(n):
                    pi[j] -= w * vp[j]
        for j in range(i):
            v = 0.5 * (pi[j] + P[j, i])
            pi[j] = v
            P[j, i] = v


@njit
def _correct_kernel(
    x: Array, P: Array, obs: Array, obs_cfg: Array, gate_chi2: float, nis: Array, blocks: Array
) -> int:
    """Localization.correct's maths in place on x and P; returns the number of markers used
    (-1 if the stacked S is singular: x and P are then untouched, as numpy's solve would raise).

    obs rows: z = T_drone_marker (6), the known marker's pose (6; unused for a mapped one), marker
    size, state slot of a mapped marker or -1. nis (out): each gate statistic against the prior.
    blocks (out, (mapped markers, 6, 6)): after an update, the landmarks' covariance blocks in
    slot order, copied while P is in cache (for estimate()).
    Gate (per marker): h = wrap(x_r ⊕ z - m), S = J1 P_rr J1' + J2 R J2' (+ P_mm - A - A' with
    A = J1 P_rm for a mapped marker), accepted if h' S^-1 h <= gate_chi2. The accepted rows are
    stacked into one Joseph-form update, H = [J1 on the drone, -I on the slot] (sparse, as in
    _update_sparse): HP = H P, S = HP H' + R, K' = S^-1 HP, x -= K h,
    P = sym(P - K HP - (K HP)' + K S K') (the Joseph form (I-KH) P (I-KH)' + K R K' expanded).
    """
    n = x.shape[0]
    k_obs = obs.shape[0]
    h = np.empty((k_obs, 6))
    J1 = np.empty((k_obs, 6, 6))
    Rz = np.empty((k_obs, 6, 6))
    slots = np.empty(k_obs, dtype=np.int64)
    pred = np.empty(6)
    j2 = np.empty((6, 6))
    R = np.empty((6, 6))
    t = np.empty((6, 6))
    S6 = np.empty((6, 6))
    piv6 = np.empty(6, dtype=np.int64)
    rhs = np.empty((6, 1))
    drone = x[:6].copy()
    accepted = np.empty(k_obs, dtype=np.int64)
    n_acc = 0
    for i in range(k_obs):
        z = obs[i, 0:6]
        slot = int(obs[i, 13])
        slots[i] = slot
        _obs_cov_k(z, obs[i, 12], obs_cfg, R)
        compose_with_jacobians_k(drone, z, pred, J1[i], j2)
        for a in range(6):
            m_a = x[slot + a] if slot >= 0 else obs[i, 6 + a]
            h[i, a] = pred[a] - m_a
        for a in range(3, 6):
            h[i, a] = wrap_angle_k(h[i, a])
        _ab6(j2, R, t)
        _abt6(t, j2, Rz[i])
        _ab6(J1[i], P[:6, :6], t)
        _abt6(t, J1[i], S6)
        for a in range(6):
            for b in range(6):
                S6[a, b] += Rz[i, a, b]
        if slot >= 0:
            _ab6(J1[i], P[:6, slot : slot + 6], t)  # A = J1 P_rm
            for a in range(6):
                for b in range(6):
                    S6[a, b] += P[slot + a, slot + b] - t[a, b] - t[b, a]
        for a in range(6):
            rhs[a, 0] = h[i, a]
        if _lu_factor(S6, piv6):
            _lu_solve(S6, piv6, rhs)
            acc = 0.0
            for a in range(6):
                acc += h[i, a] * rhs[a, 0]
            nis[i] = acc
        else:
            nis[i] = math.inf
        if not nis[i] > gate_chi2:
            accepted[n_acc] = i
            n_acc += 1
    if n_acc == 0:
        return 0

    m = 6 * n_acc
    hv = np.empty(m)
    HP = np.zeros((m, n))  # H P
    for r in range(n_acc):
        i = accepted[r]
        slot = slots[i]
        for a in range(6):
            hv[6 * r + a] = h[i, a]
            row = HP[6 * r + a]
            for c in range(6):
                w = J1[i, a, c]
                if w != 0.0:
                    for j in range(n):
                        row[j] += w * P[c, j]
            if slot >= 0:
                for j in range(n):
                    row[j] -= P[slot + a, j]
    S = np.empty((m, m))  # HP H' + R
    for p in range(m):
        for r in range(n_acc):
            i = accepted[r]
            slot = slots[i]
            for b in range(6):
                acc = 0.0
                for d in range(6):
                    acc += HP[p, d] * J1[i, b, d]
                if slot >= 0:
                    acc -= HP[p, slot + b]
                S[p, 6 * r + b] = acc
    for r in range(n_acc):
        i = accepted[r]
        for a in range(6):
            for b in range(6):
                S[6 * r + a, 6 * r + b] += Rz[i, a, b]
    S0 = S.copy()
    piv = np.empty(m, dtype=np.int64)
    if not _lu_factor(S, piv):
        return -1
    X = HP.copy()  # K' = S^-1 H P (S symmetric)
    _lu_solve(S, piv, X)
    for j in range(n):
        acc = 0.0
        for p in range(m):
            acc += X[p, j] * hv[p]
        x[j] -= acc
    # Joseph form expanded, P - K HP - (K HP)' + K S K', with K S K' = X' W and W = S X (not
    # simplified to X' HP: that is what keeps the form valid for a K off by rounding). Grouped
    # as P - (C + C') with C = X' V, V = HP - W / 2 (half the products of (I-KH) P (I-KH)' +
    # K R K'), then symmetrised like _update_sparse. Axpy loops throughout (numba vectorises
    # them; dot-product or triangular loops ran 2-3x slower).
    V = HP.copy()
    _axpy_rows(V, S0, X, -0.5)
    _sym_update(P, X, V)
    _wrap_state_k(x)
    for b in range(blocks.shape[0]):
        s0 = 6 + 6 * b
        blocks[b] = P[s0 : s0 + 6, s0 : s0 + 6]
    return n_acc


@warmup
def _warm_localization() -> None:
    x = np.array([1.0, 2.0, 1.5, 0.3, 0.01, -0.02, 3.0, 2.5, 1.4, 1.6, 0.0, 0.0])
    P = np.eye(12) * 1e-3
    cfg = LocalizationConfig()
    _predict_kernel(
        np.zeros(6), np.array([0.01, 0.0, 0.0, 0.01, 0.0, 0.0]), x, P, _process_config_array(cfg)
    )
    obs = np.zeros((2, 14))
    obs[0, :6] = (2.0, 0.1, 0.0, math.pi, 0.0, 0.0)
    obs[0, 6:12] = (3.0, 2.0, 1.5, 1.6, 0.0, 0.0)
    obs[0, 12:] = (0.253, -1.0)
    obs[1, :6] = (2.0, -0.1, 0.0, math.pi, 0.0, 0.0)
    obs[1, 12:] = (0.253, 6.0)
    _correct_kernel(
        x, P, obs, _obs_config_array(cfg), CHI2_6DOF_99, np.empty(2), np.empty((1, 6, 6))
    )


class Localization:
    """EKF-SLAM over the drone pose and the mapped markers (see module docstring)."""

    def __init__(self, arena: Arena, initial_pose: Pose6, config: LocalizationConfig | None = None):
        self.config = cfg = config or LocalizationConfig()
        self.arena = arena
        self.known: dict[int, Array] = {m.id: np.array(m.pose) for m in arena.markers if m.known}
        self.sizes: dict[int, float] = {m.id: m.size_m for m in arena.markers}
        self.x = np.array(initial_pose, dtype=float)
        self.x[3:6] = wrap_angles(self.x[3:6])
        sxy, sz = cfg.initial_sigma_xy_m, cfg.initial_sigma_z_m
        syaw, stilt = (
            math.radians(cfg.initial_sigma_yaw_deg),
            math.radians(cfg.initial_sigma_tilt_deg),
        )
        self.P = np.diag([sxy**2, sxy**2, sz**2, syaw**2, stilt**2, stilt**2])
        self.slots: dict[int, int] = {}  # marker id -> state offset
        self.obs_count: dict[int, int] = {}
        self.reject_streak: dict[int, int] = {}
        self.prev_odom: Array | None = None
        self.markers_used = 0
        self.markers_rejected = 0
        self.last_nis: list[float] = []
        self.time_s = 0.0
        # For the kernels: the known markers' [pose, size] rows, the config as float arrays, and the
        # landmarks tuple of estimate(), rebuilt only when the map changed (_map_version).
        self._known_rows = {
            mid: (*(float(v) for v in p), self.sizes[mid]) for mid, p in self.known.items()
        }
        self._known_landmarks: dict[int, Landmark] = {
            mid: self._known_landmark(mid) for mid in self.known
        }
        self._known_dirty: set[int] = set()  # known markers whose observation count changed
        self._obs_cfg = _obs_config_array(cfg)
        self._q_cfg = _process_config_array(cfg)
        self._map_version = 0
        self._landmarks: tuple[Landmark, ...] = ()
        self._landmarks_version = -1
        self._blocks = np.empty((0, 6, 6))  # the landmarks' covariance blocks at _blocks_version
        self._blocks_version = -1

    # --- prediction -----------------------------------------------------------------------
    def predict(self, odometry: OdometryEstimate) -> None:
        """Compose the odometry increment on the drone pose (one kernel call, see _predict_kernel)."""
        current = np.array(odometry.pose, dtype=float)
        self.time_s = odometry.time_s
        if self.prev_odom is not None:
            _predict_kernel(self.prev_odom, current, self.x, self.P, self._q_cfg)
        self.prev_odom = current

    def _predict_reference(self, odometry: OdometryEstimate) -> None:
        """The numpy form of predict (the documented reference the kernel is tested against)."""
        current = np.array(odometry.pose, dtype=float)
        self.time_s = odometry.time_s
        if self.prev_odom is None:
            self.prev_odom = current
            return
        inc = compose(inverse(self.prev_odom), current)
        self.prev_odom = current
        inc[3:] = wrap_angles(inc[3:])
        pose, j1, j2 = compose_with_jacobians(self.x[:6], inc)
        self.x[:6] = pose
        q = process_covariance(inc, self.config)
        P = self.P
        P[:6, :6] = j1 @ P[:6, :6] @ j1.T + j2 @ q @ j2.T
        if P.shape[0] > 6:
            P[:6, 6:] = j1 @ P[:6, 6:]
            P[6:, :6] = P[:6, 6:].T

    # --- correction -----------------------------------------------------------------------
    def correct(self, obs: MarkerObservations) -> None:
        """Gate each observation on its own, then one stacked update with the accepted ones.

        The maths run in one kernel (_correct_kernel: R, innovations, per-marker gate against the
        prior, the stacked sparse Joseph update); here only the bookkeeping (which markers are
        known, mapped or new, rejection streaks, counts, mapping). Same results as
        _correct_reference to rounding.
        """
        cfg = self.config
        self.time_s = max(self.time_s, obs.time_s)
        new: list[tuple[int, Array, Array]] = []
        reinit: list[int] = []
        rows = []  # per candidate: z (6), known marker pose (6, zeros if mapped), size, slot or -1
        cand = []
        for ob in obs.observations:
            mid = ob.marker_id
            known = self._known_rows.get(mid)
            if known is not None:
                rows.append((*ob.pose_in_drone, *known, -1.0))
            elif mid in self.slots:
                size = self.sizes.get(mid, cfg.default_marker_size_m)
                rows.append(
                    (*ob.pose_in_drone, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, size, float(self.slots[mid]))
                )
            else:
                if ob.range_m <= cfg.init_max_range_m:
                    z = np.array(ob.pose_in_drone, dtype=float)
                    size = self.sizes.get(mid, cfg.default_marker_size_m)
                    new.append((mid, z, observation_covariance(z, size, cfg)))
                continue
            cand.append(ob)
        self.last_nis = []
        if cand:
            nis = np.empty(len(cand))
            blocks = np.empty((len(self.slots), 6, 6))
            rows_array = np.array(rows, dtype=float)
            used = _correct_kernel(
                self.x, self.P, rows_array, self._obs_cfg, cfg.gate_chi2, nis, blocks
            )
            if used < 0:
                raise np.linalg.LinAlgError("Singular matrix")
            self.last_nis = nis_list = nis.tolist()
            gate = cfg.gate_chi2
            for ob, n in zip(cand, nis_list):
                mid = ob.marker_id
                if n > gate:
                    self.markers_rejected += 1
                    if mid in self.slots:
                        streak = self.reject_streak.get(mid, 0) + 1
                        self.reject_streak[mid] = streak
                        if (
                            streak >= cfg.reinit_after_rejections
                            and ob.range_m <= cfg.init_max_range_m
                        ):
                            z = np.array(ob.pose_in_drone, dtype=float)
                            size = self.sizes.get(mid, cfg.default_marker_size_m)
                            reinit.append(mid)
                            new.append((mid, z, observation_covariance(z, size, cfg)))
                    continue
                if mid in self.slots:
                    self.reject_streak[mid] = 0
                elif mid in self.known:
                    self._known_dirty.add(mid)
                self.obs_count[mid] = self.obs_count.get(mid, 0) + 1
            if used:
                self.markers_used += used
                self._map_version += 1
                self._blocks, self._blocks_version = blocks, self._map_version
        for mid in reinit:
            self._remove_landmark(mid)
        for mid, z, R in new:
            self._add_landmark(mid, z, R)

    def _correct_reference(self, obs: MarkerObservations) -> None:
        """The numpy form of correct (the documented reference the kernel is tested against).

        H is sparse: a row block is j1 on the drone pose and -I on the observed landmark (mapped
        markers only), so S and the update use P[idx] for those columns, never a dense H @ P. The
        gates of a frame are independent (all against the prior P), so their innovation
        covariances are formed and solved as one (k, 6, 6) stack.
        """
        cfg = self.config
        self.time_s = max(self.time_s, obs.time_s)
        P = self.P
        drone = self.x[:6]
        new: list[tuple[int, Array, Array]] = []
        reinit: list[int] = []
        self.last_nis = []
        cand = []  # (observation, z, R, slot)
        hs, j1s, j2s, Rs = [], [], [], []
        for ob in obs.observations:
            z = np.array(ob.pose_in_drone, dtype=float)
            size = self.sizes.get(ob.marker_id, cfg.default_marker_size_m)
            R = observation_covariance(z, size, cfg)
            mid = ob.marker_id
            if mid in self.known:
                m, slot = self.known[mid], None
            elif mid in self.slots:
                slot = self.slots[mid]
                m = self.x[slot : slot + 6]
            else:
                if ob.range_m <= cfg.init_max_range_m:
                    new.append((mid, z, R))
                continue
            pred, j1, j2 = compose_with_jacobians(drone, z)
            hs.append(pred - m)
            j1s.append(j1)
            j2s.append(j2)
            Rs.append(R)
            cand.append((ob, z, R, slot))
        if cand:
            H = np.array(hs)
            H[:, 3:] = wrap_angles(H[:, 3:])
            J1, J2 = np.array(j1s), np.array(j2s)
            Rz = J2 @ np.array(Rs) @ J2.transpose(0, 2, 1)
            # S = H P H' + Rz with H = [j1 .. -I(slot) ..]
            S = J1 @ P[:6, :6] @ J1.transpose(0, 2, 1) + Rz
            for i, (_, _, _, slot) in enumerate(cand):
                if slot is not None:
                    a = J1[i] @ P[:6, slot : slot + 6]
                    S[i] += P[slot : slot + 6, slot : slot + 6] - a - a.T
            nis_all = _gate_statistics(S, H)
            rows = []
            for i, (ob, z, R, slot) in enumerate(cand):
                mid = ob.marker_id
                nis = nis_all[i]
                self.last_nis.append(nis)
                if nis > cfg.gate_chi2:
                    self.markers_rejected += 1
                    if slot is not None:
                        streak = self.reject_streak.get(mid, 0) + 1
                        self.reject_streak[mid] = streak
                        if (
                            streak >= cfg.reinit_after_rejections
                            and ob.range_m <= cfg.init_max_range_m
                        ):
                            reinit.append(mid)
                            new.append((mid, z, R))
                    continue
                if slot is not None:
                    self.reject_streak[mid] = 0
                rows.append(i)
            if rows:
                self._update_sparse(
                    H[rows].reshape(-1),
                    [J1[i] for i in rows],
                    [cand[i][3] for i in rows],
                    _block_diag([Rz[i] for i in rows]),
                )
                self.markers_used += len(rows)
                self._map_version += 1
                for i in rows:
                    mid = cand[i][0].marker_id
                    self.obs_count[mid] = self.obs_count.get(mid, 0) + 1
                    if mid in self.known:
                        self._known_dirty.add(mid)
        for mid in reinit:
            self._remove_landmark(mid)
        for mid, z, R in new:
            self._add_landmark(mid, z, R)

    def _update_sparse(self, h: Array, j1s: list[Array], slots: list[int | None], R: Array) -> None:
        """The stacked EKF update for H = rows [j1 on the drone, -I on the landmark's slot].

        H is stored compactly over the columns idx it touches (the drone and the observed
        landmarks), so H P = Hc P[idx], H P H' = (H P)[:, idx] Hc'. The covariance keeps the Joseph
        form (I-KH) P (I-KH)' + K R K' for its robustness, evaluated by associativity:
        A = P - K (H P), then A - (A H' - K R) K' with A H' = A[:, idx] Hc' (no n x n x n product).
        """
        P = self.P
        used = sorted({s for s in slots if s is not None})
        col = {s: 6 + 6 * k for k, s in enumerate(used)}
        idx = np.array([*range(6), *(s + j for s in used for j in range(6))])
        hc = np.zeros((len(h), len(idx)))
        for r, (j1, slot) in enumerate(zip(j1s, slots)):
            hc[6 * r : 6 * r + 6, :6] = j1
            if slot is not None:
                c = col[slot]
                hc[6 * r : 6 * r + 6, c : c + 6] -= np.eye(6)
        hp = hc @ P[idx, :]  # H P, (m, n)
        S = hp[:, idx] @ hc.T + R
        K = np.linalg.solve(S, hp).T  # P H' S^-1 (S symmetric)
        self.x = self.x - K @ h
        A = P - K @ hp  # (I - KH) P
        P = A - (A[:, idx] @ hc.T - K @ R) @ K.T  # = A (I-KH)' + K R K'
        self.P = 0.5 * (P + P.T)
        self._wrap_state()

    def _wrap_state(self) -> None:
        n_poses = self.x.shape[0] // 6
        ang = self.x.reshape(n_poses, 6)[:, 3:6]
        self.x.reshape(n_poses, 6)[:, 3:6] = wrap_angles(ang)

    def _add_landmark(self, mid: int, z: Array, R: Array) -> None:
        m, j1, j2 = compose_with_jacobians(self.x[:6], z)
        n = self.x.shape[0]
        P = self.P
        p_mm = j1 @ P[:6, :6] @ j1.T + j2 @ R @ j2.T
        p_mx = j1 @ P[:6, :]
        newP = np.zeros((n + 6, n + 6))
        newP[:n, :n] = P
        newP[n:, :n] = p_mx
        newP[:n, n:] = p_mx.T
        newP[n:, n:] = p_mm
        self.P = newP
        self.x = np.concatenate([self.x, m])
        self.slots[mid] = n
        self.obs_count[mid] = self.obs_count.get(mid, 0) + 1
        self.reject_streak[mid] = 0
        self._map_version += 1

    def _remove_landmark(self, mid: int) -> None:
        slot = self.slots.pop(mid)
        keep = np.r_[0:slot, slot + 6 : self.x.shape[0]]
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        for other, s in self.slots.items():
            if s > slot:
                self.slots[other] = s - 6
        self.obs_count[mid] = 0
        self._map_version += 1

    # --- output ---------------------------------------------------------------------------
    def landmark_pose(self, marker_id: int) -> tuple[Array, Array] | None:
        """(pose, 6x6 covariance) of a mapped marker, or None."""
        slot = self.slots.get(marker_id)
        if slot is None:
            return None
        return self.x[slot : slot + 6].copy(), self.P[slot : slot + 6, slot : slot + 6].copy()

    def estimate(self, now_s: float) -> LocalizationEstimate:
        """The drone pose and the map; the landmarks tuple is reused until the map changes (only an
        accepted update or a landmark added/removed changes it; predict does not touch it)."""
        if self._landmarks_version != self._map_version:
            self._landmarks = self._build_landmarks()
            self._landmarks_version = self._map_version
        return LocalizationEstimate(
            time_s=now_s,
            pose=tuple(self.x[:6].tolist()),
            covariance=self.P[:6, :6].copy(),
            landmarks=self._landmarks,
            markers_used=self.markers_used,
            markers_rejected=self.markers_rejected,
        )

    def _build_landmarks(self) -> tuple[Landmark, ...]:
        """Known markers (cached; only those whose count changed are rebuilt), then the mapped ones
        by id. Their covariance blocks come from the correct kernel, which copies them while P is
        in cache (in the sim, P is cold by the time estimate runs); else one numpy call."""
        known = self._known_landmarks
        for mid in self._known_dirty:
            known[mid] = self._known_landmark(mid)
        self._known_dirty.clear()
        if not self.slots:
            return tuple(known.values())
        n_mapped = len(self.slots)
        poses = self.x[6:].tolist()
        if self._blocks_version == self._map_version:
            blocks = self._blocks  # copied by the correct kernel (fresh array per update)
        else:
            k = np.arange(n_mapped)
            blocks = self.P[6:, 6:].reshape(n_mapped, 6, n_mapped, 6)[k, :, k, :]  # a copy
        counts = self.obs_count
        mapped = [
            Landmark(
                mid,
                tuple(poses[slot - 6 : slot]),
                False,
                blocks[(slot - 6) // 6],
                counts.get(mid, 0),
            )
            for mid, slot in sorted(self.slots.items())
        ]
        return (*known.values(), *mapped)

    def _known_landmark(self, mid: int) -> Landmark:
        return Landmark(mid, self._known_rows[mid][:6], True, None, self.obs_count.get(mid, 0))


def _gate_statistics(S: Array, h: Array) -> list[float]:
    """h_i' S_i^-1 h_i for a (k, 6, 6) stack, one solve; inf for a singular S_i (as a lone solve)."""
    try:
        return np.einsum("ij,ij->i", h, np.linalg.solve(S, h[..., None])[..., 0]).tolist()
    except np.linalg.LinAlgError:
        out = []
        for s_i, h_i in zip(S, h):
            try:
                out.append(float(h_i @ np.linalg.solve(s_i, h_i)))
            except np.linalg.LinAlgError:
                out.append(math.inf)
        return out


def _block_diag(blocks: list[Array]) -> Array:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    k = 0
    for b in blocks:
        m = b.shape[0]
        out[k : k + m, k : k + m] = b
        k += m
    return out
