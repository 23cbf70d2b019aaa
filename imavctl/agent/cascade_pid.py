"""The controller's cascade PID step, compiled: one function, one call per controller step.

Position PID (world x/y) -> velocity reference -> speed PID (world) -> rotated by yaw into body
tilt; yaw PD -> yaw-rate command; altitude PD -> climb command.
In trajectory mode the velocity reference is the planned along-track feed-forward (2-D saturated
to v_at_max) plus the position correction (2-D saturated to v_ct_max); in position mode the
correction alone, saturated to vxy_max. Every output is clipped to its saturation and the tilt
output is low-passed (a convex combination, so it stays inside the limits).

The step is plain scalar ``math`` (3-vectors are too small for numpy to pay off) compiled by
:func:`imavctl.jit.njit`: a call with a dozen scalars costs ~1 us, the Python lines it replaces
~5 us. Its state and constants are structured arrays with named fields (numba reads them as
records; a NamedTuple of 30 floats would cost ~6 us to pass per call):

- :data:`CASCADE_CONSTANTS` (one record, from :func:`cascade_constants`): gains, saturations,
  filter time constants and feed-forward settings of a profile;
- :data:`INTEGRATORS` (one record): the integrators and the filtered tilt;
- :data:`DERIVATIVE` (one record per :class:`Signal`): a filtered derivative's state.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from imavctl.agent.controller_profile import ControllerProfile, Filters, Saturations
from imavctl.geometry import wrap_angle_k
from imavctl.jit import njit

GRAVITY_MPS2 = 9.81
MIN_DT_S = 1e-4  # steps closer than this do not update derivatives (avoids inf/NaN from dt -> 0)

# the PID gains, every Saturations and Filters field under its own name, the feed-forward settings
CASCADE_CONSTANTS = np.dtype(
    [
        (f"{loop}_{g}", np.float64)
        for loop in ("pos", "speed", "yaw", "alt")
        for g in ("kp", "ki", "kd")
    ]
    + [(name, np.float64) for name in (*Saturations.model_fields, *Filters.model_fields)]
    + [
        (name, np.float64)
        for name in ("feedforward_cmd_per_rad", "feedforward_tr_s", "climb_rate_per_cmd_mps")
    ]
    + [("feedforward_on", np.bool_)]
)

INTEGRATORS = np.dtype(
    [
        (name, np.float64)
        for name in (
            "pos_x",
            "pos_y",
            "speed_x",
            "speed_y",
            "alt",
            "yaw",
            "tilt_pitch_cmd",
            "tilt_roll_cmd",
        )
    ]
)

DERIVATIVE = np.dtype([("primed", np.bool_), ("previous", np.float64), ("value", np.float64)])


class Signal(IntEnum):
    """The filtered derivatives of the cascade (rows of the derivative state)."""

    POS_ERROR_X = 0
    POS_ERROR_Y = 1
    ALT_ERROR = 2
    YAW_ERROR = 3
    SPEED_ERROR_X = 4
    SPEED_ERROR_Y = 5
    VELOCITY_REF_X = 6
    VELOCITY_REF_Y = 7


#: the derivatives of errors against the reference: restarted when the reference jumps
ERROR_SIGNALS = np.array(
    [
        Signal.POS_ERROR_X,
        Signal.POS_ERROR_Y,
        Signal.ALT_ERROR,
        Signal.SPEED_ERROR_X,
        Signal.SPEED_ERROR_Y,
    ]
)


def cascade_constants(profile: ControllerProfile) -> np.ndarray:
    """The profile's numbers as one :data:`CASCADE_CONSTANTS` record (a 1-element array)."""
    sat, f, tr = profile.saturations, profile.filters, profile.trajectory
    out = np.zeros(1, dtype=CASCADE_CONSTANTS)
    row = out[0]
    for prefix, gains in (
        ("pos", profile.position),
        ("speed", profile.speed),
        ("yaw", profile.yaw),
        ("alt", profile.altitude),
    ):
        row[f"{prefix}_kp"], row[f"{prefix}_ki"], row[f"{prefix}_kd"] = gains.kp, gains.ki, gains.kd
    for name in Saturations.model_fields:
        row[name] = getattr(sat, name)
    for name in Filters.model_fields:
        row[name] = getattr(f, name)
    row["feedforward_on"] = tr.tilt_feedforward_enabled
    row["feedforward_cmd_per_rad"] = tr.tilt_feedforward_cmd_per_rad
    row["feedforward_tr_s"] = tr.tilt_feedforward_tr_s
    row["climb_rate_per_cmd_mps"] = tr.climb_rate_per_cmd_mps
    return out


def rest_state() -> tuple[np.ndarray, np.ndarray]:
    """(integrators, derivatives) at rest: a 1-element :data:`INTEGRATORS` array and one
    :data:`DERIVATIVE` record per :class:`Signal`."""
    return np.zeros(1, dtype=INTEGRATORS), np.zeros(len(Signal), dtype=DERIVATIVE)


@njit
def clip(value: float, limit: float) -> float:
    """``value`` clipped to [-limit, limit]."""
    return limit if value > limit else (-limit if value < -limit else value)


@njit
def saturate_2d(x: float, y: float, limit: float) -> tuple[float, float]:
    """Scale (x, y) down to norm ``limit`` if longer (keeps the direction, as the original)."""
    n = math.hypot(x, y)
    if n > limit > 0.0:
        k = limit / n
        return x * k, y * k
    if limit <= 0.0:
        return 0.0, 0.0
    return x, y


@njit
def filtered_derivative(
    state, signal: float, dt_s: float, alpha: float, limit: float, wrapped: bool
) -> float:
    """Low-passed derivative (alpha = exp(-3 dt / tr)), clipped to ``limit``; ``state`` is one
    :data:`DERIVATIVE` record. The first sample (or dt < MIN_DT_S) only records the signal;
    ``wrapped``: the signal is an angle (the difference is wrapped)."""
    if not state.primed or dt_s < MIN_DT_S:
        if not state.primed:
            state.primed = True
            state.previous = signal
        return state.value
    delta = signal - state.previous
    if wrapped:
        delta = wrap_angle_k(delta)
    state.previous = signal
    v = alpha * state.value + (1.0 - alpha) * (delta / dt_s)
    v = clip(v, limit)
    state.value = v
    return v


@njit
def cascade_step(
    integrators,
    derivatives,
    constants,
    ex: float,
    ey: float,
    ez: float,
    ffx: float,
    ffy: float,
    ffz: float,
    vx: float,
    vy: float,
    yaw: float,
    yaw_ref: float,
    dt: float,
    trajectory_mode: bool,
):
    """One step of the cascade on the position error e (world, reference - estimate, m), the
    along-track feed-forward ff (m/s), the estimate's horizontal velocity (m/s) and yaw (rad).

    ``integrators`` (:data:`INTEGRATORS`, 1 element) and ``derivatives`` (:data:`DERIVATIVE`
    per :class:`Signal`) are updated in place; ``constants`` is :func:`cascade_constants`.
    Returns (pitch, roll, yaw_rate, climb) commands, the speed reference (vx, vy in m/s, vz
    feed-forward in m/s) and the wrapped yaw error (rad).
    """
    k = constants[0]
    integ = integrators[0]
    # filtered_derivative's `wrapped` as values, not literals: one compiled signature, not two
    plain, angle = np.bool_(False), np.bool_(True)
    # filter coefficients of this step, one exp per time constant
    if dt > 0.0:
        a_v = math.exp(-3.0 * dt / k.speed_derivative_tr_s)
        a_z = math.exp(-3.0 * dt / k.climb_derivative_tr_s)
        a_yaw = math.exp(-3.0 * dt / k.yaw_rate_derivative_tr_s)
        a_tilt = math.exp(-3.0 * dt / k.tilt_tr_s)
        a_ff = math.exp(-3.0 * dt / k.feedforward_tr_s)
    else:
        a_v = a_z = a_yaw = a_tilt = a_ff = 1.0

    # position PID (world x/y) -> velocity correction
    kp, ki, kd = k.pos_kp, k.pos_ki, k.pos_kd
    d_limit = k.speed_derivative_max_mps
    dex = filtered_derivative(derivatives[Signal.POS_ERROR_X], ex, dt, a_v, d_limit, plain)
    dey = filtered_derivative(derivatives[Signal.POS_ERROR_Y], ey, dt, a_v, d_limit, plain)
    corr_limit = k.v_ct_max_mps if trajectory_mode else k.vxy_max_mps
    ipx, ipy = integ.pos_x, integ.pos_y
    cx = kp * ex + kd * dex + ki * ipx
    cy = kp * ey + kd * dey + ki * ipy
    if ki > 0.0:
        # conditional integration: only while the output stays inside its limit (or unwinds)
        nx, ny = ipx + ex * dt, ipy + ey * dt
        tx, ty = cx + ki * ex * dt, cy + ki * ey * dt
        if math.hypot(tx, ty) <= corr_limit or math.hypot(nx, ny) < math.hypot(ipx, ipy):
            integ.pos_x, integ.pos_y = nx, ny
            cx, cy = tx, ty
    cx, cy = saturate_2d(cx, cy, corr_limit)
    if trajectory_mode:
        fx, fy = saturate_2d(ffx, ffy, k.v_at_max_mps)
        vrx, vry = saturate_2d(fx + cx, fy + cy, k.vxy_max_mps)
    else:
        vrx, vry = cx, cy
    vrx, vry = saturate_2d(vrx, vry, k.vxy_max_mps)

    # speed PID (world) -> tilt in the world, rotated into the body by yaw
    skp, ski, skd = k.speed_kp, k.speed_ki, k.speed_kd
    evx, evy = vrx - vx, vry - vy
    devx = filtered_derivative(derivatives[Signal.SPEED_ERROR_X], evx, dt, a_v, 100.0, plain)
    devy = filtered_derivative(derivatives[Signal.SPEED_ERROR_Y], evy, dt, a_v, 100.0, plain)
    ux = skp * evx + skd * devx
    uy = skp * evy + skd * devy
    if k.feedforward_on:
        ax = filtered_derivative(derivatives[Signal.VELOCITY_REF_X], vrx, dt, a_ff, 100.0, plain)
        ay = filtered_derivative(derivatives[Signal.VELOCITY_REF_Y], vry, dt, a_ff, 100.0, plain)
        ux += k.feedforward_cmd_per_rad * math.atan(ax / GRAVITY_MPS2)
        uy += k.feedforward_cmd_per_rad * math.atan(ay / GRAVITY_MPS2)
    pitch_max, roll_max = k.pitch_max_cmd, k.roll_max_cmd
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)  # world -> body (forward, left)
    if ski > 0.0:
        i_lim = max(pitch_max, roll_max) / ski
        isx, isy = integ.speed_x, integ.speed_y
        nix = clip(isx + evx * dt, i_lim)
        niy = clip(isy + evy * dt, i_lim)
        tx, ty = ux + ski * nix, uy + ski * niy
        fwd, left = cos_yaw * tx + sin_yaw * ty, -sin_yaw * tx + cos_yaw * ty
        saturated = abs(fwd) > pitch_max or abs(left) > roll_max
        if not saturated or math.hypot(nix, niy) < math.hypot(isx, isy):
            integ.speed_x, integ.speed_y = nix, niy
        ux += ski * integ.speed_x
        uy += ski * integ.speed_y
    else:
        integ.speed_x, integ.speed_y = 0.0, 0.0
    fwd, left = cos_yaw * ux + sin_yaw * uy, -sin_yaw * ux + cos_yaw * uy
    pitch_raw = clip(fwd, pitch_max)
    roll_raw = clip(-left, roll_max)
    pitch = clip(a_tilt * integ.tilt_pitch_cmd + (1.0 - a_tilt) * pitch_raw, pitch_max)
    roll = clip(a_tilt * integ.tilt_roll_cmd + (1.0 - a_tilt) * roll_raw, roll_max)
    integ.tilt_pitch_cmd, integ.tilt_roll_cmd = pitch, roll

    # yaw PD on the wrapped error
    yaw_err = wrap_angle_k(yaw_ref - yaw)
    dyaw_err = filtered_derivative(
        derivatives[Signal.YAW_ERROR], yaw_err, dt, a_yaw, k.yaw_rate_derivative_max_radps, angle
    )
    yaw_cmd = k.yaw_kp * yaw_err + k.yaw_kd * dyaw_err
    yki, yaw_max = k.yaw_ki, k.yaw_rate_max_cmd
    if yki > 0.0:
        n_i = integ.yaw + yaw_err * dt
        if abs(yaw_cmd + yki * n_i) <= yaw_max or abs(n_i) < abs(integ.yaw):
            integ.yaw = n_i
        yaw_cmd += yki * integ.yaw
    yaw_cmd = clip(yaw_cmd, yaw_max)

    # altitude PD (z up) -> climb; in trajectory mode correction <= dz_ct_max plus
    # feed-forward <= dz_at_max
    dez = filtered_derivative(
        derivatives[Signal.ALT_ERROR], ez, dt, a_z, k.climb_derivative_max_mps, plain
    )
    climb = k.alt_kp * ez + k.alt_kd * dez
    climb_limit = k.dz_ct_max_cmd if trajectory_mode else k.climb_max_cmd
    aki = k.alt_ki
    if aki > 0.0:
        n_i = integ.alt + ez * dt
        if abs(climb + aki * n_i) <= climb_limit or abs(n_i) < abs(integ.alt):
            integ.alt = n_i
        climb += aki * integ.alt
    climb = clip(climb, climb_limit)
    vz_ff = 0.0
    if trajectory_mode:
        ff_cmd = clip(ffz / k.climb_rate_per_cmd_mps, k.dz_at_max_cmd)
        vz_ff = ff_cmd * k.climb_rate_per_cmd_mps
        climb += ff_cmd
    climb = clip(climb, k.climb_max_cmd)
    return pitch, roll, yaw_cmd, climb, vrx, vry, vz_ff, yaw_err
