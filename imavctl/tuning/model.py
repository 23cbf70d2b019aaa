"""Closed-loop model of one AR Drone flying the trajectory controller: the tuner's plant.

Two implementations of the same discrete-time closed loop (step ``dt``):

- ``casadi`` steps with smooth saturations, so IPOPT gets derivatives (``leg_step_function``,
  ``yaw_step_function``, rolled out with ``mapaccum``);
- ``numpy`` rollouts with hard saturations (``leg_rollout_np``, ``yaw_rollout_np``): the independent
  check of a solution and the source of ``predict``.

Plant [ref §5.1]: first-order tilt response per axis, pitch pole 24.607/s with 23.7 deg per
cmd, roll pole 15.317/s with 25.2 deg per cmd; horizontal acceleration
``a = ktr*(g*sin(tilt) - ki*(|v| + ci)*v)`` with ktr 2.0, ki 0.12152, ci 4.0; yaw rate second order
``s^2 + 12.821 s + 72.283`` with 93 deg/s per cmd.

Controller (STRAIGHT state of trajectory mode; [ref §4.3]): the position reference is the
projection of the pose on the segment, so the along-track feed-forward is the speed plan
``v = -a*T + sqrt((a*T)^2 + 2*a*s_rem)`` (the positive root of ``v = sqrt(2 a (s_rem - T v))``, [ref §4.3])
saturated at v_at_max; the cross-track correction is ``-kp*d - kd*d_dot`` saturated at v_ct_max; a
speed PI turns the velocity error into tilt cmds saturated at pitch_max / roll_max, low-passed with
alpha = exp(-3 dt / tilt_tr). Yaw: PD on the yaw error saturated at yaw_rate_max.

Simplifications (documented in README.md): the drone faces along the leg (along-track = pitch axis,
cross-track = roll axis); the speed-PID derivative term, the feedback-speed filters and sensor noise are
left out; a new leg starts from the drone's pose at the moment the previous move was accepted (per-axis
tolerance), with its velocity, tilt and integrator state rotated into the new leg's frame.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import casadi as ca
import numpy as np

from imavctl.platform.ardrone import DriverLimits, VehicleModel

AR_DRONE = VehicleModel()
"""The identified AR Drone the simulator flies and the EKF predicts with [ref §5.1]: the plant."""
DRIVER = DriverLimits()
"""The AR Drone driver's limits (euler_angle_max, control_yaw at cmd 1.0) [ref §5.2]."""
PITCH_RAD_PER_CMD = math.radians(AR_DRONE.tilt_input_gain_deg * AR_DRONE.pitch_gain)  # 23.7 deg
ROLL_RAD_PER_CMD = math.radians(AR_DRONE.tilt_input_gain_deg * AR_DRONE.roll_gain)  # 25.2 deg
YAW_RADPS_PER_CMD = math.radians(AR_DRONE.yaw_rate_input_gain_degps * AR_DRONE.yaw_rate_gain)

# Softness of the smooth saturations used in the casadi rollouts (units of the saturated value).
SMOOTH_EPS = 0.01


@dataclass(frozen=True)
class LegState:
    """Closed-loop state in a leg's frame (a = along-track, c = cross-track, left positive)."""

    s_m: float = 0.0
    va_mps: float = 0.0
    ta_rad: float = 0.0
    ua_cmd: float = 0.0
    ia: float = 0.0
    d_m: float = 0.0
    vc_mps: float = 0.0
    tc_rad: float = 0.0
    uc_cmd: float = 0.0
    ic: float = 0.0

    def as_list(self) -> list[float]:
        """The state as the rollouts take it (field order)."""
        return list(astuple(self))


def rotate_state(x: list, turn_rad: float) -> list:
    """State at the end of a leg expressed in the next leg's frame (turned by ``turn_rad``, left +).

    Position restarts at 0 (the planner plans from the current pose); velocity, tilt, filtered cmd
    and the world-frame integrator rotate.
    """
    c, s = math.cos(turn_rad), math.sin(turn_rad)
    out = [0.0] * 10
    for ia, ic in ((1, 6), (2, 7), (3, 8), (4, 9)):
        out[ia] = c * x[ia] + s * x[ic]
        out[ic] = -s * x[ia] + c * x[ic]
    return out


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices; no scipy)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    m = a / (2.0**squarings)
    term = np.eye(a.shape[0])
    total = term.copy()
    for k in range(1, 20):
        term = term @ m / k
        total = total + term
    for _ in range(squarings):
        total = total @ total
    return total


def yaw_discrete(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of the identified yaw-rate model (state [w, w_dot])."""
    a = np.array([[0.0, 1.0], [-AR_DRONE.yaw_rate_a0, -AR_DRONE.yaw_rate_a1]])
    b = np.array([[0.0], [AR_DRONE.yaw_rate_a0 * YAW_RADPS_PER_CMD]])
    aug = np.zeros((3, 3))
    aug[:2, :2] = a
    aug[:2, 2:] = b
    e = _expm(aug * dt_s)
    return e[:2, :2], e[:2, 2]


# ----------------------------------------------------------------------------- smooth helpers (casadi)


def _smax(a, b, eps=SMOOTH_EPS):
    return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps**2))


def _smin(a, b, eps=SMOOTH_EPS):
    return 0.5 * (a + b - ca.sqrt((a - b) ** 2 + eps**2))


def ssat(x, m, eps=SMOOTH_EPS):
    """Smooth symmetric saturation: equals clip(x, -m, m) except within ~eps of the corners."""
    return _smin(_smax(x, -m, eps), m, eps)


# ----------------------------------------------------------------------------- leg rollouts


def _speed_plan(s_rem, a_max, tr, lib):
    if lib is ca:
        s_pos = _smax(s_rem, 0.0, 1e-3)
        return -a_max * tr + ca.sqrt((a_max * tr) ** 2 + 2.0 * a_max * s_pos)
    s_pos = max(s_rem, 0.0)
    return -a_max * tr + math.sqrt((a_max * tr) ** 2 + 2.0 * a_max * s_pos)


def _max_of(a, b, lib):
    if lib is ca:
        return _smax(a, b, 1e-4)
    return max(a, b)


def _leg_step(x, p, length_m, dt_s, lib):
    """One controller + plant step. ``p`` is a dict of parameters (floats or casadi symbols)."""
    s, va, ta, ua, ia, d, vc, tc, uc, ic = x
    if lib is ca:
        sat, sqrt, sin = ssat, ca.sqrt, ca.sin
        alpha = ca.exp(-3.0 * dt_s / p["tilt_tr_s"])
    else:

        def sat(v, m):
            return min(max(v, -m), m)

        sqrt, sin = math.sqrt, math.sin
        alpha = math.exp(-3.0 * dt_s / p["tilt_tr_s"])
    v_plan = _speed_plan(length_m - s, p["a_max_mps2"], p["speed_tr_s"], lib)
    vr_a = sat(v_plan, p["v_at_max_mps"])
    vr_c = sat(-p["position_kp"] * d - p["position_kd"] * vc, p["v_ct_max_mps"])
    ea, ec = vr_a - va, vr_c - vc
    # integrator clamped at max(pitch_max, roll_max) / ki, as the controller does
    i_lim = _max_of(p["pitch_max_cmd"], p["roll_max_cmd"], lib) / p["speed_ki"]
    ia_n, ic_n = sat(ia + ea * dt_s, i_lim), sat(ic + ec * dt_s, i_lim)
    cmd_a = sat(p["speed_kp"] * ea + p["speed_ki"] * ia_n, p["pitch_max_cmd"])
    cmd_c = sat(p["speed_kp"] * ec + p["speed_ki"] * ic_n, p["roll_max_cmd"])
    ua_n = alpha * ua + (1.0 - alpha) * cmd_a
    uc_n = alpha * uc + (1.0 - alpha) * cmd_c
    ar = AR_DRONE
    ga = 1.0 - math.exp(-ar.pitch_pole_per_s * dt_s)
    gc = 1.0 - math.exp(-ar.roll_pole_per_s * dt_s)
    ta_n = ta + ga * (PITCH_RAD_PER_CMD * ua_n - ta)
    tc_n = tc + gc * (ROLL_RAD_PER_CMD * uc_n - tc)
    speed = sqrt(va * va + vc * vc + (1e-6 if lib is ca else 0.0))
    va_n = va + dt_s * ar.ktr * (ar.g_mps2 * sin(ta_n) - ar.ki * (speed + ar.ci) * va)
    vc_n = vc + dt_s * ar.ktr * (ar.g_mps2 * sin(tc_n) - ar.ki * (speed + ar.ci) * vc)
    s_n = s + dt_s * va_n
    d_n = d + dt_s * vc_n
    return [s_n, va_n, ta_n, ua_n, ia_n, d_n, vc_n, tc_n, uc_n, ic_n]


def leg_rollout_np(
    p: dict, x0: list[float], length_m: float, steps: int, dt_s: float
) -> np.ndarray:
    """Hard-saturation rollout; returns states (steps + 1, 10), row 0 = x0."""
    out = np.empty((steps + 1, 10))
    x = [float(v) for v in x0]
    out[0] = x
    for k in range(steps):
        x = _leg_step(x, p, length_m, dt_s, np)
        out[k + 1] = x
    return out


# ----------------------------------------------------------------------------- yaw rollouts


def _yaw_step(x, p, dpsi_rad, ad, bd, dt_s, lib):
    psi, w, wd = x
    if lib is ca:
        sat = ssat
    else:

        def sat(v, m):
            return min(max(v, -m), m)

    e = dpsi_rad - psi
    u = sat(p["yaw_kp"] * e - p["yaw_kd"] * w, p["yaw_rate_max_cmd"])
    w_n = ad[0, 0] * w + ad[0, 1] * wd + bd[0] * u
    wd_n = ad[1, 0] * w + ad[1, 1] * wd + bd[1] * u
    psi_n = psi + 0.5 * dt_s * (w + w_n)
    return [psi_n, w_n, wd_n]


def yaw_rollout_np(p: dict, dpsi_rad: float, steps: int, dt_s: float) -> np.ndarray:
    """Yaw step response to a re-pointing of ``dpsi_rad``; rows [psi, w, w_dot], (steps + 1, 3)."""
    ad, bd = yaw_discrete(dt_s)
    out = np.zeros((steps + 1, 3))
    x = [0.0, 0.0, 0.0]
    for k in range(steps):
        x = _yaw_step(x, p, dpsi_rad, ad, bd, dt_s, np)
        out[k + 1] = x
    return out


# ----------------------------------------------------------------------------- metrics (numpy)


def arrival_index(remaining: np.ndarray, tol: float) -> int | None:
    """First index where ``remaining <= tol`` (None if never)."""
    hits = np.nonzero(remaining <= tol)[0]
    return int(hits[0]) if hits.size else None


# ----------------------------------------------------------------------------- compact casadi steps

PARAM_KEYS = (
    "v_at_max_mps",
    "v_ct_max_mps",
    "pitch_max_cmd",
    "roll_max_cmd",
    "yaw_rate_max_cmd",
    "position_kp",
    "position_kd",
    "speed_kp",
    "speed_ki",
    "yaw_kp",
    "yaw_kd",
    "tilt_tr_s",
    "a_max_mps2",
    "speed_tr_s",
)


def leg_step_function(dt_s: float) -> ca.Function:
    """SX step ``(x[10], p[len(PARAM_KEYS)], length_m) -> x_next`` for ``mapaccum`` rollouts."""
    x = ca.SX.sym("x", 10)
    pv = ca.SX.sym("p", len(PARAM_KEYS))
    length = ca.SX.sym("L")
    p = {k: pv[i] for i, k in enumerate(PARAM_KEYS)}
    nxt = _leg_step([x[i] for i in range(10)], p, length, dt_s, ca)
    return ca.Function("leg_step", [x, pv, length], [ca.vertcat(*nxt)])


def yaw_step_function(dt_s: float) -> ca.Function:
    """SX step ``(x[3], p, dpsi_rad) -> x_next``."""
    ad, bd = yaw_discrete(dt_s)
    x = ca.SX.sym("x", 3)
    pv = ca.SX.sym("p", len(PARAM_KEYS))
    dpsi = ca.SX.sym("dpsi")
    p = {k: pv[i] for i, k in enumerate(PARAM_KEYS)}
    nxt = _yaw_step([x[i] for i in range(3)], p, dpsi, ad, bd, dt_s, ca)
    return ca.Function("yaw_step", [x, pv, dpsi], [ca.vertcat(*nxt)])
