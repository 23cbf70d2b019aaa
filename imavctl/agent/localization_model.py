"""The localization EKF's models and compiled steps (used by imavctl.agent.localization).

State ``[drone pose (6), mapped marker 1 (6), ...]``, poses ``[x, y, z, yaw, pitch, roll]`` (m,
rad), angles kept wrapped to [-pi, pi).

- ``predict``: increment = prev^-1 ⊕ cur of the odometry, x_r <- x_r ⊕ inc,
  P_rr <- J1 P_rr J1' + J2 Q J2', P_rl <- J1 P_rl (Q: ``process_variances``).
- ``correct``: per observed marker the innovation h = wrap(x_r ⊕ z - m) (m: the known marker's
  pose, or the mapped one's state), gated on its own against the prior (chi-square); the accepted
  ones stacked into one Joseph-form update with H = [J1 on the drone, -I on a mapped marker's slot].

Constants are NamedTuples (``ObservationModel``, ``ProcessNoise``), passed into the kernels as
plain tuples (numba dispatches those in C; named tuples and structured arrays go through Python,
microseconds a call); a frame's observations cross as one (k, 14) float array whose columns are
named once, by ``observation_columns``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from imavctl.geometry import compose_k, compose_with_jacobians_k, inverse_k, wrap_angle_k
from imavctl.jit import njit
from imavctl.linalg import (
    Array,
    axpy_rows,
    lu_factor,
    lu_solve,
    matmul_into,
    sym_update,
)


class ObservationModel(NamedTuple):
    """Marker observation noise (sigma of T_drone_marker) for range r (m) and marker size s (m):
    position depth = (pos_floor + depth_per_r2_s r^2/s) / facing, lateral = (pos_floor +
    lateral_per_r_s r/s) / facing; angles (angle_floor + angle_per_r_s r/s) / facing (roll with
    0.35 of the growth); facing = max(cos of the viewing angle, facing_floor_cos)."""

    pos_floor_m: float
    depth_per_r2_s: float
    lateral_per_r_s: float
    angle_floor_rad: float
    angle_per_r_s_rad: float
    facing_floor_cos: float


class ProcessNoise(NamedTuple):
    """Process noise (sigma) of one odometry increment: xy = xy_floor + xy_per_m d, z = z_floor +
    z_per_m |dz|, yaw = yaw_floor + yaw_per_rad |dyaw| + yaw_per_m d (d: horizontal distance),
    pitch and roll tilt_rad."""

    xy_floor_m: float
    xy_per_m: float
    z_floor_m: float
    z_per_m: float
    yaw_floor_rad: float
    yaw_per_rad: float
    yaw_per_m: float
    tilt_rad: float


class Observations(NamedTuple):
    """The markers seen in one frame (k of them): z = T_drone_marker (k, 6), the known marker's
    pose (k, 6; unused for a mapped one), the size (k, m) and the state slot of a mapped marker
    (k; -1 for a known one)."""

    z: Array
    marker_pose: Array
    size_m: Array
    slot: Array


OBSERVATION_ROW_FLOATS = 14  # a row of the frame's (k, 14) float array: z, marker pose, size, slot


@njit
def observation_columns(rows: Array) -> Observations:
    """The named columns of a frame's (k, 14) observation rows (the one place of this layout),
    as contiguous copies: a column slice is a strided array, with which every kernel given a z
    row (observation_covariance, compose_with_jacobians_k) would compile a second time."""
    k = rows.shape[0]
    z, pose, size, slot = np.empty((k, 6)), np.empty((k, 6)), np.empty(k), np.empty(k)
    for i in range(k):  # element loops (np.ascontiguousarray compiles slower, see imavctl.jit)
        for a in range(6):
            z[i, a], pose[i, a] = rows[i, a], rows[i, 6 + a]
        size[i], slot[i] = rows[i, 12], rows[i, 13]
    return Observations(z, pose, size, slot)


@njit
def observation_covariance(z: Array, size_m: float, model, out: Array) -> None:
    """6x6 covariance of a marker observation z = T_drone_marker into out (model: an
    ObservationModel). Isotropic lateral part plus the extra depth variance along the ray;
    yaw and pitch (about the marker's in-plane axes, where the PnP is weakest) grow with r/s, roll
    (about the normal) less."""
    x, y, zz, yaw, pitch = z[0], z[1], z[2], z[3], z[4]
    r = max(math.sqrt(x * x + y * y + zz * zz), 1e-3)
    ux, uy, uz = x / r, y / r, zz / r
    # facing: the marker's normal (its x axis) against the ray back to the drone
    cp = math.cos(pitch)
    nx, ny, nz = math.cos(yaw) * cp, math.sin(yaw) * cp, -math.sin(pitch)
    scale = 1.0 / max(-(nx * ux + ny * uy + nz * uz), model.facing_floor_cos)
    s_depth = (model.pos_floor_m + model.depth_per_r2_s * r * r / size_m) * scale
    s_lat = (model.pos_floor_m + model.lateral_per_r_s * r / size_m) * scale
    extra = s_depth * s_depth - s_lat * s_lat
    a_grow = model.angle_per_r_s_rad * r / size_m
    s_ang = (model.angle_floor_rad + a_grow) * scale
    s_roll = (model.angle_floor_rad + 0.35 * a_grow) * scale
    u = (ux, uy, uz)
    out[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            out[i, j] = extra * u[i] * u[j]
        out[i, i] += s_lat * s_lat
    out[3, 3] = s_ang * s_ang
    out[4, 4] = s_ang * s_ang
    out[5, 5] = s_roll * s_roll


@njit
def process_variances(increment: Array, q, out: Array) -> None:
    """The diagonal of Q for one odometry increment (body frame) into out (q: ProcessNoise)."""
    dist = math.hypot(increment[0], increment[1])
    s_xy = q.xy_floor_m + q.xy_per_m * dist
    s_z = q.z_floor_m + q.z_per_m * abs(increment[2])
    s_yaw = q.yaw_floor_rad + q.yaw_per_rad * abs(increment[3]) + q.yaw_per_m * dist
    out[0], out[1], out[2] = s_xy * s_xy, s_xy * s_xy, s_z * s_z
    out[3], out[4], out[5] = s_yaw * s_yaw, q.tilt_rad**2, q.tilt_rad**2


@njit
def wrap_pose_angles(x: Array) -> None:
    """Wrap the angles (entries 3-5 of every 6-pose) of a stacked state in place."""
    for p in range(x.shape[0] // 6):
        for a in range(3, 6):
            x[6 * p + a] = wrap_angle_k(x[6 * p + a])


@njit
def predict(prev: Array, cur: Array, x: Array, P: Array, q_t: tuple) -> None:
    """Compose the odometry increment prev^-1 ⊕ cur on the drone pose, in place on x and P
    (q_t: ProcessNoise as a plain tuple)."""
    n = x.shape[0]
    inv, inc = np.empty(6), np.empty(6)
    inverse_k(prev, inv)
    compose_k(inv, cur, inc)
    for a in range(3, 6):
        inc[a] = wrap_angle_k(inc[a])
    pose, j1, j2 = np.empty(6), np.empty((6, 6)), np.empty((6, 6))
    compose_with_jacobians_k(x, inc, pose, j1, j2)
    for a in range(6):  # element loops, not slice assignments (see imavctl.jit)
        x[a] = pose[a]
    q = np.empty(6)
    process_variances(inc, ProcessNoise(*q_t), q)
    t, prr = np.empty((6, 6)), np.empty((6, 6))
    matmul_into(j1, P[:6, :6], t)
    matmul_into(t, j1.T, prr)
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += j2[i, k] * q[k] * j2[j, k]
            P[i, j] = prr[i, j] + acc
    # P_rl <- J1 P_rl column by column (no temporary; P is cold in cache in the sim), P_lr = P_rl'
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
def gate_work():
    """Scratch arrays of gate_statistic: pred (6), j2, R, t, S (6x6), piv (6), rhs (6x1)."""
    return (
        np.empty(6),
        np.empty((6, 6)),
        np.empty((6, 6)),
        np.empty((6, 6)),
        np.empty((6, 6)),
        np.empty(6, dtype=np.int64),
        np.empty((6, 1)),
    )


@njit
def gate_statistic(
    x: Array, P: Array, obs, i, model, h: Array, J1: Array, Rz: Array, work
) -> float:
    """Observation i (of Observations obs) against the prior (x, P before any update
    of this frame): writes its innovation h = wrap(x_r ⊕ z - m), J1 = d(x_r ⊕ z)/dx_r and
    Rz = J2 R J2'; returns h' S^-1 h with S = H P H' + Rz (inf if singular). work: the scratch
    arrays of gate_work() (allocated once per frame)."""
    slot = int(obs.slot[i])
    z = obs.z[i]
    pred, j2, R, t, S, piv, rhs = work
    observation_covariance(z, obs.size_m[i], model, R)
    compose_with_jacobians_k(x, z, pred, J1, j2)
    for a in range(6):
        h[a] = pred[a] - (x[slot + a] if slot >= 0 else obs.marker_pose[i, a])
    for a in range(3, 6):
        h[a] = wrap_angle_k(h[a])
    matmul_into(j2, R, t)
    matmul_into(t, j2.T, Rz)
    matmul_into(J1, P[:6, :6], t)
    matmul_into(t, J1.T, S)
    for a in range(6):
        for b in range(6):
            S[a, b] += Rz[a, b]
    if slot >= 0:  # H = [J1, -I]: S += P_mm - A - A' with A = J1 P_rm
        matmul_into(J1, P[:6, slot : slot + 6], t)
        for a in range(6):
            for b in range(6):
                S[a, b] += P[slot + a, slot + b] - t[a, b] - t[b, a]
    for a in range(6):
        rhs[a, 0] = h[a]
    if not lu_factor(S, piv):
        return math.inf
    lu_solve(S, piv, rhs)
    acc = 0.0
    for a in range(6):
        acc += h[a] * rhs[a, 0]
    return acc


@njit
def correct(
    x: Array, P: Array, rows: Array, model_t: tuple, gate_chi2: float, nis: Array, blocks: Array
) -> int:
    """Gate every observation (rows: the frame's (k, 14) rows, see Observations; model_t:
    ObservationModel as a plain tuple) against the prior, then one stacked
    Joseph-form update with the accepted ones, in place on x and P; returns the number of markers
    used (-1 if the stacked S is singular: x and P are then untouched).

    nis (out): each gate statistic. blocks (out, (mapped markers, 6, 6)): after an update, the
    mapped markers' covariance blocks in slot order, copied while P is in cache (for estimate()).
    Update with H = [J1 on the drone, -I on the slot] (sparse): HP = H P, S = HP H' + R,
    K' = S^-1 HP, x -= K h, P = sym(P - K HP - (K HP)' + K S K') (the Joseph form
    (I-KH) P (I-KH)' + K R K' expanded).
    """
    n = x.shape[0]
    obs = observation_columns(rows)
    k_obs = rows.shape[0]
    model = ObservationModel(*model_t)
    h = np.empty((k_obs, 6))
    J1 = np.empty((k_obs, 6, 6))
    Rz = np.empty((k_obs, 6, 6))
    accepted = np.empty(k_obs, dtype=np.int64)
    n_acc = 0
    work = gate_work()
    for i in range(k_obs):
        nis[i] = gate_statistic(x, P, obs, i, model, h[i], J1[i], Rz[i], work)
        if not nis[i] > gate_chi2:
            accepted[n_acc] = i
            n_acc += 1
    if n_acc == 0:
        return 0

    m = 6 * n_acc
    hv = np.empty(m)
    HP = np.zeros((m, n))
    for r in range(n_acc):
        i = accepted[r]
        slot = int(obs.slot[i])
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
            slot = int(obs.slot[i])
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
    if not lu_factor(S, piv):
        return -1
    X = HP.copy()  # K' = S^-1 H P (S symmetric)
    lu_solve(S, piv, X)
    for j in range(n):
        acc = 0.0
        for p in range(m):
            acc += X[p, j] * hv[p]
        x[j] -= acc
    # Joseph form expanded, P - K HP - (K HP)' + K S K', with K S K' = X' W and W = S X (not
    # simplified to X' HP: that keeps the form valid for a K off by rounding). Grouped as
    # P - (C + C') with C = X' V, V = HP - W / 2, then symmetrised.
    V = HP.copy()
    axpy_rows(V, S0, X, -0.5)
    sym_update(P, X, V)
    wrap_pose_angles(x)
    for b in range(blocks.shape[0]):
        s0 = 6 + 6 * b
        for i in range(6):
            for j in range(6):
                blocks[b, i, j] = P[s0 + i, s0 + j]
    return n_acc
