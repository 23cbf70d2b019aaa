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
from numpy.typing import NDArray

Array = NDArray[np.float64]

TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """Wrap to [-pi, pi). Idempotent, exact for any finite input (the original wrapped only once)."""
    wrapped = math.fmod(angle_rad + math.pi, TWO_PI)
    if wrapped < 0.0:
        wrapped += TWO_PI
    result = wrapped - math.pi
    return -math.pi if result >= math.pi else result


def wrap_angles(angles_rad: Array) -> Array:
    """Vectorized wrap_angle to [-pi, pi)."""
    return np.mod(np.asarray(angles_rad, dtype=float) + math.pi, TWO_PI) - math.pi


def angle_diff(a_rad: float, b_rad: float) -> float:
    """Smallest signed difference a - b, in [-pi, pi)."""
    return wrap_angle(a_rad - b_rad)


def rot_x(angle: float) -> Array:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> Array:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> Array:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_zyx(yaw: float, pitch: float, roll: float) -> Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _rot_zyx_derivatives(yaw: float, pitch: float, roll: float) -> tuple[Array, Array, Array]:
    """dR/dyaw, dR/dpitch, dR/droll of R = Rz Ry Rx."""
    rz, ry, rx = rot_z(yaw), rot_y(pitch), rot_x(roll)
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    drz = np.array([[-sy, -cy, 0.0], [cy, -sy, 0.0], [0.0, 0.0, 0.0]])
    dry = np.array([[-sp, 0.0, cp], [0.0, 0.0, 0.0], [-cp, 0.0, -sp]])
    drx = np.array([[0.0, 0.0, 0.0], [0.0, -sr, -cr], [0.0, cr, -sr]])
    return drz @ ry @ rx, rz @ dry @ rx, rz @ ry @ drx


def euler_zyx(rotation: Array) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a rotation matrix; pitch in [-pi/2, pi/2]."""
    r = rotation
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    return yaw, pitch, roll


def _euler_zyx_jacobian(rotation: Array) -> Array:
    """d(yaw, pitch, roll) / d vec(R) as a 3x9 matrix (row-major vec). Singular at pitch = ±90°."""
    r = rotation
    jac = np.zeros((3, 9))
    r00, r10, r20, r21, r22 = r[0, 0], r[1, 0], r[2, 0], r[2, 1], r[2, 2]
    n_yaw = r00 * r00 + r10 * r10
    jac[0, 0] = -r10 / n_yaw  # d yaw / d r00
    jac[0, 3] = r00 / n_yaw  # d yaw / d r10
    jac[1, 6] = -1.0 / math.sqrt(max(1e-300, 1.0 - r20 * r20))  # d pitch / d r20
    n_roll = r21 * r21 + r22 * r22
    jac[2, 7] = r22 / n_roll  # d roll / d r21
    jac[2, 8] = -r21 / n_roll  # d roll / d r22
    return jac


def pose_to_matrix(pose: Array) -> Array:
    """4x4 homogeneous transform of ``[x, y, z, yaw, pitch, roll]``."""
    t = np.eye(4)
    t[:3, :3] = rot_zyx(pose[3], pose[4], pose[5])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(transform: Array) -> Array:
    yaw, pitch, roll = euler_zyx(transform[:3, :3])
    return np.array([transform[0, 3], transform[1, 3], transform[2, 3], yaw, pitch, roll])


def compose(a: Array, b: Array) -> Array:
    """a ⊕ b: the pose of C in A, given B in A (a) and C in B (b)."""
    ra = rot_zyx(a[3], a[4], a[5])
    rb = rot_zyx(b[3], b[4], b[5])
    position = np.asarray(a[:3]) + ra @ np.asarray(b[:3])
    yaw, pitch, roll = euler_zyx(ra @ rb)
    return np.array([position[0], position[1], position[2], yaw, pitch, roll])


def inverse(a: Array) -> Array:
    """⊖a: the pose of A in B, given B in A."""
    ra = rot_zyx(a[3], a[4], a[5])
    position = -ra.T @ np.asarray(a[:3])
    yaw, pitch, roll = euler_zyx(ra.T)
    return np.array([position[0], position[1], position[2], yaw, pitch, roll])


def compose_jacobians(a: Array, b: Array) -> tuple[Array, Array]:
    """(d(a⊕b)/da, d(a⊕b)/db), both 6x6."""
    ra = rot_zyx(a[3], a[4], a[5])
    rb = rot_zyx(b[3], b[4], b[5])
    dra = _rot_zyx_derivatives(a[3], a[4], a[5])
    drb = _rot_zyx_derivatives(b[3], b[4], b[5])
    pb = np.asarray(b[:3], dtype=float)
    euler_jac = _euler_zyx_jacobian(ra @ rb)

    jac_a = np.zeros((6, 6))
    jac_b = np.zeros((6, 6))
    jac_a[:3, :3] = np.eye(3)
    jac_b[:3, :3] = ra
    for k in range(3):
        jac_a[:3, 3 + k] = dra[k] @ pb
        jac_a[3:, 3 + k] = euler_jac @ (dra[k] @ rb).reshape(9)
        jac_b[3:, 3 + k] = euler_jac @ (ra @ drb[k]).reshape(9)
    return jac_a, jac_b


def inverse_jacobian(a: Array) -> Array:
    """d(⊖a)/da, 6x6."""
    ra = rot_zyx(a[3], a[4], a[5])
    dra = _rot_zyx_derivatives(a[3], a[4], a[5])
    pa = np.asarray(a[:3], dtype=float)
    euler_jac = _euler_zyx_jacobian(ra.T)
    jac = np.zeros((6, 6))
    jac[:3, :3] = -ra.T
    for k in range(3):
        jac[:3, 3 + k] = -dra[k].T @ pa
        jac[3:, 3 + k] = euler_jac @ dra[k].T.reshape(9)
    return jac


def pose_difference(a: Array, b: Array) -> Array:
    """a - b with the three angles wrapped: the Euclidean-with-wrapping innovation of the paper."""
    diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    diff[3:] = wrap_angles(diff[3:])
    return diff


def yaw_towards(from_xy: tuple[float, float], to_xy: tuple[float, float]) -> float:
    """Yaw (rad) that makes the body x axis point from one horizontal point to another."""
    return math.atan2(to_xy[1] - from_xy[1], to_xy[0] - from_xy[0])


def world_to_body_xy(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """Rotate a horizontal world vector into the yaw-only body frame (forward, left)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def body_to_world_xy(forward: float, left: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * forward - s * left, s * forward + c * left
