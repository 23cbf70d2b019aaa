"""Textbook integration of the simulator's quadrotor model (an oracle for tests, never production).

Written from the model's equations (docs: imavctl/sim/README.md, the identified AR Drone 2.0
model), not from the kernel: the continuous-time ODE of one FLYING drone integrated with classic
fourth-order Runge-Kutta at a small step, with the commands' references clamped as the driver
clamps them. The simulator instead steps the linear channels with exact zero-order-hold matrices
and the horizontal channel semi-implicitly at 200 Hz, so the two agree to a physical tolerance,
not to the last bit.

State (world frame, FLU body): x, y, z, yaw, pitch, roll, vz, vz_acc, yaw_rate, yaw_acc, vx, vy.
- pitch' = p_pitch (r_pitch - pitch), roll' = p_roll (r_roll - roll)           (first order)
- w'' + a1 w' + a0 w = a0 r  for w = yaw rate and w = vz; yaw' = yaw rate, z' = vz (second order)
- v' = ktr (g Rz(yaw) [sin pitch, -sin roll] - ki (|v| + ci) v), x' = vx, y' = vy  (drag law)
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.platform.ardrone import DriverLimits, VehicleModel


def references(
    model: VehicleModel, limits: DriverLimits, cmd: tuple[float, float, float, float]
) -> np.ndarray:
    """Normalized (pitch, roll, yaw rate, climb) commands -> clamped physical references."""
    pitch, roll, yaw_rate, climb = (max(-1.0, min(1.0, c)) for c in cmd)
    tilt = limits.euler_angle_max_rad
    raw = [
        (math.radians(model.tilt_input_gain_deg) * model.pitch_gain * pitch, tilt),
        (math.radians(model.tilt_input_gain_deg) * model.roll_gain * roll, tilt),
        (
            math.radians(model.yaw_rate_input_gain_degps) * model.yaw_rate_gain * yaw_rate,
            limits.control_yaw_radps,
        ),
        (model.climb_gain_mps * climb, limits.control_vz_max_mps),
    ]
    return np.array([max(-m, min(m, v)) for v, m in raw])


def derivative(model: VehicleModel, state: np.ndarray, ref: np.ndarray) -> np.ndarray:
    _x, _y, _z, yaw, pitch, roll, vz, vz_acc, yaw_rate, yaw_acc, vx, vy = state
    r_pitch, r_roll, r_yaw_rate, r_vz = ref
    g, ktr, ki, ci = model.g_mps2, model.ktr, model.ki, model.ci
    forward, left = g * math.sin(pitch), -g * math.sin(roll)
    ax = math.cos(yaw) * forward - math.sin(yaw) * left
    ay = math.sin(yaw) * forward + math.cos(yaw) * left
    drag = ki * (math.hypot(vx, vy) + ci)
    return np.array(
        [
            vx,
            vy,
            vz,
            yaw_rate,
            model.pitch_pole_per_s * (r_pitch - pitch),
            model.roll_pole_per_s * (r_roll - roll),
            vz_acc,
            model.climb_a0 * (r_vz - vz) - model.climb_a1 * vz_acc,
            yaw_acc,
            model.yaw_rate_a0 * (r_yaw_rate - yaw_rate) - model.yaw_rate_a1 * yaw_acc,
            ktr * (ax - drag * vx),
            ktr * (ay - drag * vy),
        ]
    )


def fly(
    model: VehicleModel,
    limits: DriverLimits,
    state0: np.ndarray,
    segments: list[tuple[tuple[float, float, float, float], float]],
    step_s: float = 1e-3,
) -> np.ndarray:
    """The states at the end of each (command, duration_s) segment, integrated by RK4."""
    state = np.array(state0, dtype=float)
    out = []
    for cmd, duration_s in segments:
        ref = references(model, limits, cmd)
        n = max(1, round(duration_s / step_s))
        h = duration_s / n
        for _ in range(n):
            k1 = derivative(model, state, ref)
            k2 = derivative(model, state + 0.5 * h * k1, ref)
            k3 = derivative(model, state + 0.5 * h * k2, ref)
            k4 = derivative(model, state + h * k3, ref)
            state = state + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out.append(state.copy())
    return np.array(out)
