"""SE(3) poses, ZYX (yaw-pitch-roll) Euler angles, angle wrapping, composition Jacobians.

Conventions (one place for all of them; see docs/frames.md):
- World frame: x along the window wall, y away from the take-off side, z up.
- Body frame: x forward, y left, z up (FLU). Yaw about z (yaw = pi/2 faces +y).
- A pose is the 6-vector ``[x, y, z, yaw, pitch, roll]`` (metres, radians) of a frame B in a
  frame A, i.e. ``T_A_B`` with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (z-y'-x'' intrinsic).
  Positive pitch tilts the nose down, positive roll tilts the right side down.
- ``compose(a, b)`` is ``a ⊕ b`` (T_A_C = T_A_B @ T_B_C); ``inverse(a)`` is ``⊖a``.

The Jacobians are analytic (chain rule through the rotation matrix), so an EKF step costs a few
small matrix products rather than finite differences.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from imavctl.jit import njit, warmup

Array = NDArray[np.float64]

TWO_PI = 2.0 * math.pi


# Angle wrapping: one semantics everywhere, [-pi, pi), computed with fmod (exact for any finite
# input, so wrapping is idempotent; the original wrapped only once). Three forms: wrap_angle (a
# Python float), wrap_angles (an array) and wrap_angle_k (inside compiled kernels).


def wrap_angle(angle_rad: float) -> float:
    """The angle in [-pi, pi) (rad); ``pi`` maps to ``-pi``."""
    wrapped = math.fmod(angle_rad + math.pi, TWO_PI)
    if wrapped < 0.0:
        wrapped += TWO_PI
    result = wrapped - math.pi
    return -math.pi if result >= math.pi else result


def wrap_angles(angles_rad: ArrayLike) -> Array:
    """wrap_angle elementwise (rad): a new float array in [-pi, pi)."""
    wrapped = np.fmod(np.asarray(angles_rad, dtype=float) + math.pi, TWO_PI)
    wrapped = np.where(wrapped < 0.0, wrapped + TWO_PI, wrapped) - math.pi
    return np.where(wrapped >= math.pi, -math.pi, wrapped)


def angle_diff(a_rad: float, b_rad: float) -> float:
    """Smallest signed difference a - b, in [-pi, pi)."""
    return wrap_angle(a_rad - b_rad)


def rot_zyx(yaw: float, pitch: float, roll: float) -> Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.array(_rot9(yaw, pitch, roll)).reshape(3, 3)


def euler_zyx(rotation: Array) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a rotation matrix; pitch in [-pi/2, pi/2]."""
    r = rotation
    return _euler5(float(r[0, 0]), float(r[1, 0]), float(r[2, 0]), float(r[2, 1]), float(r[2, 2]))


def pose_to_matrix(pose: Array) -> Array:
    """4x4 homogeneous transform of ``[x, y, z, yaw, pitch, roll]`` (built as one array: the marker
    sensor calls this per frame, where np.eye + slice assignments cost more than the maths)."""
    x, y, z, yaw, pitch, roll = _pose6(pose)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rot9(yaw, pitch, roll)
    return np.array(
        [[r00, r01, r02, x], [r10, r11, r12, y], [r20, r21, r22, z], [0.0, 0.0, 0.0, 1.0]]
    )


def matrix_to_pose(transform: Array) -> Array:
    yaw, pitch, roll = euler_zyx(transform[:3, :3])
    return np.array([transform[0, 3], transform[1, 3], transform[2, 3], yaw, pitch, roll])


# compose / inverse and their Jacobians run thousands of times a second in the EKFs on 6-vectors:
# numpy's per-call overhead (~1 us) dominated the old 3x3-product versions (~100 us a Jacobian), so
# they are written in scalar math: rotations as 9-tuples (row-major), only the five entries of
# R_a R_b the ZYX Euler angles depend on are formed, compiled (the kernels below, which the
# Python functions call). tests/test_geometry.py checks them against the matrix-product
# formulation to 1e-12.


def _rot9(yaw: float, pitch: float, roll: float) -> tuple[float, ...]:
    """Row-major entries of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


def _drot9(yaw: float, pitch: float, roll: float) -> tuple[tuple[float, ...], ...]:
    """Row-major dR/dyaw, dR/dpitch, dR/droll of R = Rz Ry Rx (analytic)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    d_yaw = (
        -sy * cp,
        -sy * sp * sr - cy * cr,
        -sy * sp * cr + cy * sr,
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        0.0,
        0.0,
        0.0,
    )
    d_pitch = (
        -cy * sp,
        cy * cp * sr,
        cy * cp * cr,
        -sy * sp,
        sy * cp * sr,
        sy * cp * cr,
        -cp,
        -sp * sr,
        -sp * cr,
    )
    d_roll = (
        0.0,
        cy * sp * cr + sy * sr,
        -cy * sp * sr + sy * cr,
        0.0,
        sy * sp * cr - cy * sr,
        -sy * sp * sr - cy * cr,
        0.0,
        cp * cr,
        -cp * sr,
    )
    return d_yaw, d_pitch, d_roll


def _euler5(
    r00: float, r10: float, r20: float, r21: float, r22: float
) -> tuple[float, float, float]:
    """euler_zyx from the five entries it reads."""
    pitch = -math.asin(max(-1.0, min(1.0, r20)))
    return math.atan2(r10, r00), pitch, math.atan2(r21, r22)


def _euler5_weights(
    r00: float, r10: float, r20: float, r21: float, r22: float
) -> tuple[float, ...]:
    """The non-zero entries of d(yaw, pitch, roll) / d vec(R) (row-major vec): d yaw/d(r00, r10),
    d pitch/d r20, d roll/d(r21, r22); singular at pitch = ±90°."""
    n_yaw = r00 * r00 + r10 * r10
    n_roll = r21 * r21 + r22 * r22
    return (
        -r10 / n_yaw,
        r00 / n_yaw,
        -1.0 / math.sqrt(max(1e-300, 1.0 - r20 * r20)),
        r22 / n_roll,
        -r21 / n_roll,
    )


def _pose6(a) -> list[float]:
    """The first six entries of a pose (array, tuple or list) as Python floats."""
    return (
        np.asarray(a[:6], dtype=float).tolist()
        if isinstance(a, np.ndarray)
        else [float(v) for v in a[:6]]
    )


def _vec6(a) -> Array:
    """The first six entries of a pose (array, tuple or list) as a float64 array (kernel input)."""
    return np.asarray(a, dtype=np.float64)[:6]


def compose(a: Array, b: Array) -> Array:
    """a ⊕ b: the pose of C in A, given B in A (a) and C in B (b)."""
    out = np.empty(6)
    compose_k(_vec6(a), _vec6(b), out)
    return out


def inverse(a: Array) -> Array:
    """⊖a: the pose of A in B, given B in A."""
    out = np.empty(6)
    inverse_k(_vec6(a), out)
    return out


def compose_with_jacobians(a: Array, b: Array) -> tuple[Array, Array, Array]:
    """(a ⊕ b, d(a⊕b)/da, d(a⊕b)/db) in one pass (an EKF update needs all three; they share R_a R_b).

    Position rows: d(pa + Ra pb) = I, (dRa_k pb) and Ra. Angle rows: the chain rule through
    M = Ra Rb; the ZYX angles read only M's entries 00, 10, 20, 21, 22, so only those of
    dRa_k Rb and Ra dRb_k are formed.
    """
    pose, jac_a, jac_b = np.empty(6), np.empty((6, 6)), np.empty((6, 6))
    compose_with_jacobians_k(_vec6(a), _vec6(b), pose, jac_a, jac_b)
    return pose, jac_a, jac_b


def pose_difference(a: Array, b: Array) -> Array:
    """a - b with the three angles wrapped: the Euclidean-with-wrapping innovation of the paper."""
    diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    diff[3:] = wrap_angles(diff[3:])
    return diff


def world_to_body_xy(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """Rotate a horizontal world vector into the yaw-only body frame (forward, left)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def body_to_world_xy(forward: float, left: float, yaw: float) -> tuple[float, float]:
    """Rotate a horizontal yaw-only body vector (forward, left) into the world frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * forward - s * left, s * forward + c * left


# --- compiled forms (for the EKF kernels of imavctl.agent.localization) -------------------------
# The scalar helpers above compiled with numba (one source for both), and compose / inverse /
# compose_with_jacobians writing into caller-owned arrays, so a filter step can run as one kernel
# (the Python compose / inverse / compose_with_jacobians call these).

_rot9_k = njit(_rot9)
_drot9_k = njit(_drot9)
_euler5_k = njit(_euler5)
_euler5_weights_k = njit(_euler5_weights)


@njit
def wrap_angle_k(angle_rad: float) -> float:
    """wrap_angle inside a compiled kernel, bit for bit (numba has no math.fmod; np.fmod is the
    same C fmod)."""
    wrapped = np.fmod(angle_rad + math.pi, TWO_PI)
    if wrapped < 0.0:
        wrapped += TWO_PI
    result = wrapped - math.pi
    return -math.pi if result >= math.pi else result


@njit
def compose_k(a: Array, b: Array, out: Array) -> None:
    """compose(a, b) into out[:6]."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = _rot9_k(a[3], a[4], a[5])
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = _rot9_k(b[3], b[4], b[5])
    yaw, pitch, roll = _euler5_k(
        a00 * b00 + a01 * b10 + a02 * b20,
        a10 * b00 + a11 * b10 + a12 * b20,
        a20 * b00 + a21 * b10 + a22 * b20,
        a20 * b01 + a21 * b11 + a22 * b21,
        a20 * b02 + a21 * b12 + a22 * b22,
    )
    bx, by, bz = b[0], b[1], b[2]
    out[0] = a[0] + a00 * bx + a01 * by + a02 * bz
    out[1] = a[1] + a10 * bx + a11 * by + a12 * bz
    out[2] = a[2] + a20 * bx + a21 * by + a22 * bz
    out[3], out[4], out[5] = yaw, pitch, roll


@njit
def inverse_k(a: Array, out: Array) -> None:
    """inverse(a) into out[:6]."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = _rot9_k(a[3], a[4], a[5])
    yaw, pitch, roll = _euler5_k(a00, a01, a02, a12, a22)
    ax, ay, az = a[0], a[1], a[2]
    out[0] = -(a00 * ax + a10 * ay + a20 * az)
    out[1] = -(a01 * ax + a11 * ay + a21 * az)
    out[2] = -(a02 * ax + a12 * ay + a22 * az)
    out[3], out[4], out[5] = yaw, pitch, roll


@njit
def _angle_rows_k(a, r, w):
    """d(yaw, pitch, roll) along dM = a @ r (row-major 9-tuples), Euler weights w (see
    _euler5_weights)."""
    m00 = a[0] * r[0] + a[1] * r[3] + a[2] * r[6]
    m10 = a[3] * r[0] + a[4] * r[3] + a[5] * r[6]
    m20 = a[6] * r[0] + a[7] * r[3] + a[8] * r[6]
    m21 = a[6] * r[1] + a[7] * r[4] + a[8] * r[7]
    m22 = a[6] * r[2] + a[7] * r[5] + a[8] * r[8]
    return w[0] * m00 + w[1] * m10, w[2] * m20, w[3] * m21 + w[4] * m22


@njit
def compose_with_jacobians_k(a: Array, b: Array, pose: Array, jac_a: Array, jac_b: Array) -> None:
    """compose_with_jacobians(a, b) into pose (6) and the 6x6 jac_a, jac_b (same formulas)."""
    ra = _rot9_k(a[3], a[4], a[5])
    rb = _rot9_k(b[3], b[4], b[5])
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = ra
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = rb
    m00 = a00 * b00 + a01 * b10 + a02 * b20
    m10 = a10 * b00 + a11 * b10 + a12 * b20
    m20 = a20 * b00 + a21 * b10 + a22 * b20
    m21 = a20 * b01 + a21 * b11 + a22 * b21
    m22 = a20 * b02 + a21 * b12 + a22 * b22
    bx, by, bz = b[0], b[1], b[2]
    pose[0] = a[0] + a00 * bx + a01 * by + a02 * bz
    pose[1] = a[1] + a10 * bx + a11 * by + a12 * bz
    pose[2] = a[2] + a20 * bx + a21 * by + a22 * bz
    pose[3], pose[4], pose[5] = _euler5_k(m00, m10, m20, m21, m22)
    w = _euler5_weights_k(m00, m10, m20, m21, m22)
    jac_a[:, :] = 0.0
    jac_b[:, :] = 0.0
    da = _drot9_k(a[3], a[4], a[5])
    for k in range(3):
        d = da[k]
        jac_a[k, k] = 1.0
        jac_a[0, 3 + k] = d[0] * bx + d[1] * by + d[2] * bz
        jac_a[1, 3 + k] = d[3] * bx + d[4] * by + d[5] * bz
        jac_a[2, 3 + k] = d[6] * bx + d[7] * by + d[8] * bz
        u0, u1, u2 = _angle_rows_k(d, rb, w)
        jac_a[3, 3 + k], jac_a[4, 3 + k], jac_a[5, 3 + k] = u0, u1, u2
    db = _drot9_k(b[3], b[4], b[5])
    for k in range(3):
        for c in range(3):
            jac_b[k, c] = ra[3 * k + c]
        e0, e1, e2 = _angle_rows_k(ra, db[k], w)
        jac_b[3, 3 + k], jac_b[4, 3 + k], jac_b[5, 3 + k] = e0, e1, e2


@warmup
def _warm_geometry() -> None:
    a = np.array([1.0, 2.0, 0.5, 0.3, 0.1, -0.2])
    b = np.array([0.2, -0.1, 0.3, -1.0, 0.05, 0.4])
    pose, ja, jb = np.empty(6), np.empty((6, 6)), np.empty((6, 6))
    compose_with_jacobians_k(a, b, pose, ja, jb)
    compose_k(a, b, pose)
    inverse_k(a, pose)
    wrap_angle_k(4.0)
