"""Trajectory controller: state machine (STRAIGHT, TURN, HOVER) + cascade PID with saturations.

Reference Sec. 5 (the original's Controller_StateMachine_v2 / Controller_MidLevelCnt):
position PID (world) -> velocity reference -> speed PID (world) -> rotated by yaw into body tilt;
yaw PD -> yaw-rate command; altitude PD -> climb command. In trajectory mode the velocity
reference is the planned along-track feed-forward (2-D saturated to v_at_max) plus the position
correction (2-D saturated to v_ct_max); in position mode the correction alone, saturated to vxy_max.
Every output is clipped to its saturation and the tilt output is low-passed (a convex
combination, so it stays inside the limits). Scalar ``math`` throughout: 3-vectors are too small
for numpy to pay off (see DESIGN.md). The state machine and the geometry are Python; the PID
cascade (``cascade``, plain Python on float arrays) runs compiled as one numba call per step.

Conventions: world z up; pitch_cmd > 0 = nose down = forward, roll_cmd > 0 = right side down =
towards -y body (see messages.DroneCommand), so pitch_cmd = body-forward, roll_cmd = -body-left.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from imavctl.agent.controller_profile import ControllerProfile
from imavctl.geometry import wrap_angle_scalar_k
from imavctl.jit import njit, warmup
from imavctl.messages import DroneCommand, Point3, Pose6, Trajectory

GRAVITY_MPS2 = 9.81
MIN_DT_S = 1e-4  # steps closer than this do not update derivatives (avoids inf/NaN from dt -> 0)
MAX_DT_S = 0.5  # a longer gap means the loop was paused: integrate and filter as if 0.5 s passed
STATES = ("straight", "turn", "hover", "position")


# ---- small vector helpers (tuples; math only) ---------------------------------------------------
def _sub(a: Point3, b: Point3) -> Point3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _add(a: Point3, b: Point3) -> Point3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _scale(a: Point3, k: float) -> Point3:
    return (a[0] * k, a[1] * k, a[2] * k)


def _dot(a: Point3, b: Point3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a: Point3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def saturate_2d(x: float, y: float, limit: float) -> tuple[float, float]:
    """Scale (x, y) down to norm ``limit`` if longer (keeps the direction, as the original)."""
    n = math.hypot(x, y)
    if n > limit > 0.0:
        k = limit / n
        return x * k, y * k
    if limit <= 0.0:
        return 0.0, 0.0
    return x, y


def clip(value: float, limit: float) -> float:
    return limit if value > limit else (-limit if value < -limit else value)


def lowpass_alpha(dt_s: float, tr_s: float) -> float:
    """alpha = exp(-3 dt / tr): tr is the ~95 % rise time (reference 5, LowPassFilter.cpp)."""
    return math.exp(-3.0 * dt_s / tr_s) if dt_s > 0.0 else 1.0


# ---- trajectory plan (pure, computed once per trajectory) ---------------------------------------
@dataclass(frozen=True, slots=True)
class TurnArc:
    """Arc of radius Rt around checkpoint k, tangent to both segments at distance d_turn from it."""

    radius_m: float
    center: Point3
    e1: Point3  # unit, centre -> arc start
    e2: Point3  # unit, tangent at the arc start (the incoming direction)
    sweep_rad: float  # heading change pi - alpha

    def point(self, theta_rad: float) -> Point3:
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        return _add(
            self.center,
            _add(_scale(self.e1, self.radius_m * c), _scale(self.e2, self.radius_m * s)),
        )

    def tangent(self, theta_rad: float) -> Point3:
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        return _add(_scale(self.e1, -s), _scale(self.e2, c))


@dataclass(frozen=True, slots=True)
class TrajectoryPlan:
    """Checkpoints, unit directions and lengths of the segments, and per-checkpoint speed limits."""

    points: tuple[Point3, ...]
    directions: tuple[Point3, ...]  # per segment
    lengths_m: tuple[float, ...]  # per segment
    cumulative_m: tuple[float, ...]  # path position of each checkpoint
    corner_speed_mps: tuple[float, ...]  # per checkpoint (start: stall speed, last: 0)
    turn_distance_m: tuple[float, ...]  # per checkpoint: arc starts this far before it (0: no arc)
    arcs: tuple[TurnArc | None, ...]  # per checkpoint


def clean_waypoints(waypoints: tuple[Point3, ...], chk_radius_m: float) -> list[Point3]:
    """Merge/drop segments shorter than chk_R (reference 5); the last point is always kept."""
    kept: list[Point3] = []
    last = len(waypoints) - 1
    for i, w in enumerate(waypoints):
        w = (float(w[0]), float(w[1]), float(w[2]))
        if not kept or _norm(_sub(w, kept[-1])) >= chk_radius_m:
            kept.append(w)
        elif i == last:
            kept[-1] = w
    return kept


def plan_trajectory(
    waypoints: tuple[Point3, ...], profile: ControllerProfile, start_speed_mps: float = 0.0
) -> TrajectoryPlan:
    """Segments, turn arcs (Rt, vc) and corner speeds per reference 5.

    The first point's speed is max(stall speed, ``start_speed_mps``): a replan in flight must not
    brake the drone to the stall speed (the reference is silent on the first point).

    alpha = pi - (angle between segments); Rt = (chk_R/2) sin(a/2) / (1 - sin(a/2)); an arc only for
    alpha in [turn_alpha_min, turn_alpha_max]; vc = sqrt(Rt a_max) capped at v_at_max; sharper
    corners get the stall speed and no arc, flatter ones v_at_max and no arc. Decision where the
    reference is silent: the arc's tangent distance is capped at half of either adjacent segment
    (Rt shrinks accordingly), so arcs never overlap.
    """
    tr = profile.trajectory
    v_max = profile.saturations.v_at_max_mps
    pts = clean_waypoints(waypoints, tr.chk_radius_m)
    n = len(pts)
    dirs: list[Point3] = []
    lens: list[float] = []
    for a, b in itertools.pairwise(pts):
        d = _sub(b, a)
        length = _norm(d)
        lens.append(length)
        dirs.append(_scale(d, 1.0 / length))
    cum = [0.0]
    for length in lens:
        cum.append(cum[-1] + length)
    speeds = [min(max(tr.stall_speed_mps, start_speed_mps), v_max)] + [0.0] * (n - 1)
    turn_d = [0.0] * n
    arcs: list[TurnArc | None] = [None] * n
    half_c = tr.chk_radius_m / 2.0
    a_min, a_max = math.radians(tr.turn_alpha_min_deg), math.radians(tr.turn_alpha_max_deg)
    for k in range(1, n - 1):
        u1, u2 = dirs[k - 1], dirs[k]
        phi = math.acos(max(-1.0, min(1.0, _dot(u1, u2))))  # heading change
        alpha = math.pi - phi
        if alpha < a_min:
            speeds[k] = min(tr.stall_speed_mps, v_max)
            continue
        if alpha > a_max:
            speeds[k] = v_max
            continue
        sh = math.sin(alpha / 2.0)
        radius = half_c * sh / (1.0 - sh)
        d_turn = (radius + half_c) * math.sin(phi / 2.0)
        d_cap = 0.5 * min(lens[k - 1], lens[k])
        if d_turn > d_cap:
            d_turn = d_cap
            radius = d_turn * math.tan(alpha / 2.0)
        bis = _sub(u2, u1)
        bis = _scale(bis, 1.0 / _norm(bis))
        center = _add(pts[k], _scale(bis, radius / sh))
        start = _sub(pts[k], _scale(u1, d_turn))
        e1 = _sub(start, center)
        e1 = _scale(e1, 1.0 / _norm(e1))
        arcs[k] = TurnArc(radius, center, e1, u1, phi)
        turn_d[k] = d_turn
        speeds[k] = min(math.sqrt(radius * tr.a_max_mps2), v_max)
    return TrajectoryPlan(
        tuple(pts), tuple(dirs), tuple(lens), tuple(cum), tuple(speeds), tuple(turn_d), tuple(arcs)
    )


def planned_speed(
    plan: TrajectoryPlan,
    path_pos_m: float,
    speed_mps: float,
    next_index: int,
    profile: ControllerProfile,
) -> float:
    """Speed plan of reference 5: min over checkpoints within the look-ahead (forward and back) of
    sqrt(vc^2 + 2 a_max (distance - d_turn - speed_tr |v|)) ahead, sqrt(vc^2 + 2 a_max (distance - d_turn))
    behind; capped at v_at_max. The trajectory start counts as a checkpoint (see plan_trajectory)."""
    tr = profile.trajectory
    a2 = 2.0 * tr.a_max_mps2
    v = profile.saturations.v_at_max_mps
    reaction = tr.speed_tr_s * abs(speed_mps)
    look = tr.lookahead_checkpoints
    n = len(plan.points)
    cumulative, corner, turn_d = plan.cumulative_m, plan.corner_speed_mps, plan.turn_distance_m
    for j in range(max(0, next_index - look), min(n, next_index + look)):
        vc = corner[j]
        if vc >= v:
            continue  # bound >= vc: this checkpoint cannot lower v (skipping is exact)
        dist = cumulative[j] - path_pos_m
        room = dist - turn_d[j] - reaction if dist > 0.0 else -dist - turn_d[j]
        bound = math.sqrt(vc * vc + a2 * room) if room > 0.0 else math.sqrt(vc * vc)
        if bound < v:
            v = bound
    return v


# ---- outputs ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ControllerReference:
    """The reference the controller tracks now, and the estimate's errors against it (paper Table 1).

    cross_track_error_m: 3-D distance to the reference minus its along-track part (in hover/position
    modes: the whole position error); horizontal/vertical: the xy norm and the signed z part of
    (reference - estimate); along_track_error_m: signed, non-zero only before a segment start or past
    its end (the reference is the pose projected onto the segment).
    """

    position_ref: Point3
    yaw_ref_rad: float
    state: str
    cross_track_error_m: float
    along_track_error_m: float
    horizontal_error_m: float
    vertical_error_m: float
    yaw_error_rad: float
    trajectory_finished: bool
    velocity_ref_mps: Point3 = (
        0.0,
        0.0,
        0.0,
    )  # horizontal speed-loop reference; z: vertical feed-forward
    segment_index: int = -1


# ---- the cascade: one call per step (numba) ------------------------------------------------------
# ``cascade`` is plain Python on a float array of loop state and a float array of profile constants;
# ``_cascade_k`` is the same source compiled (a numba call with its ~15 arguments costs ~1 us, the
# ~100 Python lines it replaces ~5 us). Tests check the two agree.
# Loop state (TrajectoryController._loop): integrators, the filtered tilt, then 8 filtered
# derivatives of 3 slots each (has_prev 0/1, prev signal, filtered value).
L_I_POS, L_I_SPEED, L_I_ALT, L_I_YAW, L_TILT = 0, 2, 4, 5, 6
D_POS_X, D_POS_Y, D_ALT, D_YAW, D_SPEED_X, D_SPEED_Y, D_VREF_X, D_VREF_Y = (
    8,
    11,
    14,
    17,
    20,
    23,
    26,
    29,
)
L_N = 32
# Profile constants (cascade_params): gains, saturations, filters, feed-forward.
(
    K_POS_KP,
    K_POS_KI,
    K_POS_KD,
    K_SPD_KP,
    K_SPD_KI,
    K_SPD_KD,
    K_YAW_KP,
    K_YAW_KI,
    K_YAW_KD,
    K_ALT_KP,
    K_ALT_KI,
    K_ALT_KD,
    K_V_CT_MAX,
    K_VXY_MAX,
    K_V_AT_MAX,
    K_PITCH_MAX,
    K_ROLL_MAX,
    K_YAW_RATE_MAX,
    K_DZ_CT_MAX,
    K_DZ_AT_MAX,
    K_CLIMB_MAX,
    K_TR_SPEED_D,
    K_TR_CLIMB_D,
    K_TR_YAW_D,
    K_TR_TILT,
    K_SPEED_D_MAX,
    K_CLIMB_D_MAX,
    K_YAW_D_MAX,
    K_FF_ON,
    K_FF_GAIN,
    K_FF_TR,
    K_CLIMB_PER_CMD,
    K_N,
) = range(33)


def cascade_params(profile: ControllerProfile) -> np.ndarray:
    """The profile's numbers in the layout K_* that ``cascade`` reads."""
    sat, f, tr = profile.saturations, profile.filters, profile.trajectory
    values = [0.0] * K_N
    for base, gains in (
        (K_POS_KP, profile.position),
        (K_SPD_KP, profile.speed),
        (K_YAW_KP, profile.yaw),
        (K_ALT_KP, profile.altitude),
    ):
        values[base : base + 3] = gains.kp, gains.ki, gains.kd
    values[K_V_CT_MAX : K_CLIMB_MAX + 1] = (
        sat.v_ct_max_mps,
        sat.vxy_max_mps,
        sat.v_at_max_mps,
        sat.pitch_max_cmd,
        sat.roll_max_cmd,
        sat.yaw_rate_max_cmd,
        sat.dz_ct_max_cmd,
        sat.dz_at_max_cmd,
        sat.climb_max_cmd,
    )
    values[K_TR_SPEED_D : K_TR_TILT + 1] = (
        f.speed_derivative_tr_s,
        f.climb_derivative_tr_s,
        f.yaw_rate_derivative_tr_s,
        f.tilt_tr_s,
    )
    values[K_SPEED_D_MAX : K_YAW_D_MAX + 1] = (
        f.speed_derivative_max_mps,
        f.climb_derivative_max_mps,
        f.yaw_rate_derivative_max_radps,
    )
    values[K_FF_ON : K_CLIMB_PER_CMD + 1] = (
        1.0 if tr.tilt_feedforward_enabled else 0.0,
        tr.tilt_feedforward_cmd_per_rad,
        tr.tilt_feedforward_tr_s,
        tr.climb_rate_per_cmd_mps,
    )
    return np.array(values, dtype=np.float64)


_saturate_2d_k = njit(saturate_2d)
_clip_k = njit(clip)


_wrap_angle_k = wrap_angle_scalar_k  # imavctl.geometry.wrap_angle inside kernels


@njit
def _derivative_k(
    loop, d: int, signal: float, dt_s: float, alpha: float, limit: float, wrapped: bool
) -> float:
    """Filtered derivative (reference 5: alpha = exp(-3 dt / tr)), clipped, in loop[d:d + 3].
    The first sample (or dt < MIN_DT_S) only records the signal; ``wrapped``: the signal is an angle
    (the difference is wrapped)."""
    if loop[d] == 0.0 or dt_s < MIN_DT_S:
        if loop[d] == 0.0:
            loop[d], loop[d + 1] = 1.0, signal
        return loop[d + 2]
    delta = _wrap_angle_k(signal - loop[d + 1]) if wrapped else signal - loop[d + 1]
    loop[d + 1] = signal
    v = alpha * loop[d + 2] + (1.0 - alpha) * (delta / dt_s)
    v = limit if v > limit else (-limit if v < -limit else v)
    loop[d + 2] = v
    return v


def cascade(
    loop,
    k,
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
    """One step of the cascade PID (reference 5) on position error e (world, reference - estimate),
    along-track feed-forward ff, the estimate's (saturated) horizontal speed and yaw; updates the
    loop state in place. Returns (pitch, roll, yaw_rate, climb) commands, the speed reference
    (vx, vy, vz feed-forward) and the wrapped yaw error."""
    # filter coefficients of this step, one exp per time constant (lowpass_alpha)
    if dt > 0.0:
        a_v = math.exp(-3.0 * dt / k[K_TR_SPEED_D])
        a_z = math.exp(-3.0 * dt / k[K_TR_CLIMB_D])
        a_yaw = math.exp(-3.0 * dt / k[K_TR_YAW_D])
        a_tilt = math.exp(-3.0 * dt / k[K_TR_TILT])
        a_ff = math.exp(-3.0 * dt / k[K_FF_TR])
    else:
        a_v = a_z = a_yaw = a_tilt = a_ff = 1.0

    # position PID (world x/y) -> velocity correction
    kp, ki, kd = k[K_POS_KP], k[K_POS_KI], k[K_POS_KD]
    dex = _derivative_k(loop, D_POS_X, ex, dt, a_v, k[K_SPEED_D_MAX], False)
    dey = _derivative_k(loop, D_POS_Y, ey, dt, a_v, k[K_SPEED_D_MAX], False)
    corr_limit = k[K_V_CT_MAX] if trajectory_mode else k[K_VXY_MAX]
    ipx, ipy = loop[L_I_POS], loop[L_I_POS + 1]
    cx = kp * ex + kd * dex + ki * ipx
    cy = kp * ey + kd * dey + ki * ipy
    if ki > 0.0:
        nx, ny = ipx + ex * dt, ipy + ey * dt
        tx, ty = cx + ki * ex * dt, cy + ki * ey * dt
        if math.hypot(tx, ty) <= corr_limit or math.hypot(nx, ny) < math.hypot(ipx, ipy):
            loop[L_I_POS], loop[L_I_POS + 1] = nx, ny
            cx, cy = tx, ty
    cx, cy = _saturate_2d_k(cx, cy, corr_limit)
    if trajectory_mode:
        fx, fy = _saturate_2d_k(ffx, ffy, k[K_V_AT_MAX])
        vrx, vry = _saturate_2d_k(fx + cx, fy + cy, k[K_VXY_MAX])
    else:
        vrx, vry = cx, cy
    vrx, vry = _saturate_2d_k(vrx, vry, k[K_VXY_MAX])

    # speed PID (world) -> tilt in the world, rotated into the body by yaw
    skp, ski, skd = k[K_SPD_KP], k[K_SPD_KI], k[K_SPD_KD]
    evx, evy = vrx - vx, vry - vy
    devx = _derivative_k(loop, D_SPEED_X, evx, dt, a_v, 100.0, False)
    devy = _derivative_k(loop, D_SPEED_Y, evy, dt, a_v, 100.0, False)
    ux = skp * evx + skd * devx
    uy = skp * evy + skd * devy
    if k[K_FF_ON] != 0.0:
        ax = _derivative_k(loop, D_VREF_X, vrx, dt, a_ff, 100.0, False)
        ay = _derivative_k(loop, D_VREF_Y, vry, dt, a_ff, 100.0, False)
        ux += k[K_FF_GAIN] * math.atan(ax / GRAVITY_MPS2)
        uy += k[K_FF_GAIN] * math.atan(ay / GRAVITY_MPS2)
    pitch_max, roll_max = k[K_PITCH_MAX], k[K_ROLL_MAX]
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)  # world -> body (forward, left)
    if ski > 0.0:
        i_lim = max(pitch_max, roll_max) / ski
        isx, isy = loop[L_I_SPEED], loop[L_I_SPEED + 1]
        nix = _clip_k(isx + evx * dt, i_lim)
        niy = _clip_k(isy + evy * dt, i_lim)
        tx, ty = ux + ski * nix, uy + ski * niy
        fwd, left = cos_yaw * tx + sin_yaw * ty, -sin_yaw * tx + cos_yaw * ty
        saturated = abs(fwd) > pitch_max or abs(left) > roll_max
        if not saturated or math.hypot(nix, niy) < math.hypot(isx, isy):
            loop[L_I_SPEED], loop[L_I_SPEED + 1] = nix, niy
        ux += ski * loop[L_I_SPEED]
        uy += ski * loop[L_I_SPEED + 1]
    else:
        loop[L_I_SPEED], loop[L_I_SPEED + 1] = 0.0, 0.0
    fwd, left = cos_yaw * ux + sin_yaw * uy, -sin_yaw * ux + cos_yaw * uy
    pitch_raw = _clip_k(fwd, pitch_max)
    roll_raw = _clip_k(-left, roll_max)
    pitch = _clip_k(a_tilt * loop[L_TILT] + (1.0 - a_tilt) * pitch_raw, pitch_max)
    roll = _clip_k(a_tilt * loop[L_TILT + 1] + (1.0 - a_tilt) * roll_raw, roll_max)
    loop[L_TILT], loop[L_TILT + 1] = pitch, roll

    # yaw PD on the wrapped error
    yaw_err = _wrap_angle_k(yaw_ref - yaw)
    dyaw_err = _derivative_k(loop, D_YAW, yaw_err, dt, a_yaw, k[K_YAW_D_MAX], True)
    yaw_cmd = k[K_YAW_KP] * yaw_err + k[K_YAW_KD] * dyaw_err
    yki, yaw_max = k[K_YAW_KI], k[K_YAW_RATE_MAX]
    if yki > 0.0:
        n_i = loop[L_I_YAW] + yaw_err * dt
        if abs(yaw_cmd + yki * n_i) <= yaw_max or abs(n_i) < abs(loop[L_I_YAW]):
            loop[L_I_YAW] = n_i
        yaw_cmd += yki * loop[L_I_YAW]
    yaw_cmd = _clip_k(yaw_cmd, yaw_max)

    # altitude PD (z up) -> climb; in trajectory mode correction <= dz_ct_max plus feed-forward <= dz_at_max
    dez = _derivative_k(loop, D_ALT, ez, dt, a_z, k[K_CLIMB_D_MAX], False)
    climb = k[K_ALT_KP] * ez + k[K_ALT_KD] * dez
    climb_limit = k[K_DZ_CT_MAX] if trajectory_mode else k[K_CLIMB_MAX]
    aki = k[K_ALT_KI]
    if aki > 0.0:
        n_i = loop[L_I_ALT] + ez * dt
        if abs(climb + aki * n_i) <= climb_limit or abs(n_i) < abs(loop[L_I_ALT]):
            loop[L_I_ALT] = n_i
        climb += aki * loop[L_I_ALT]
    climb = _clip_k(climb, climb_limit)
    vz_ff = 0.0
    if trajectory_mode:
        ff_cmd = _clip_k(ffz / k[K_CLIMB_PER_CMD], k[K_DZ_AT_MAX])
        vz_ff = ff_cmd * k[K_CLIMB_PER_CMD]
        climb += ff_cmd
    climb = _clip_k(climb, k[K_CLIMB_MAX])
    return pitch, roll, yaw_cmd, climb, vrx, vry, vz_ff, yaw_err


_cascade_k = njit(cascade)


class TrajectoryController:
    """Follows a planner trajectory (or holds a point) and outputs saturated DroneCommands at ~30 Hz.

    ``set_trajectory``: empty -> hold the current estimate (paper Sec. 3.3: empty trajectory = hover
    in place; state 'position' as the original's 0-point case), 1 point -> HOVER at it, otherwise
    STRAIGHT/TURN along it and HOVER at its last point. ``hold(pose)``: position mode at a pose.
    """

    #: False runs the cascade as plain Python (``cascade``) instead of its compiled twin.
    use_kernel: bool = True

    def __init__(self, profile: ControllerProfile):
        self.profile = profile
        self._loop = np.zeros(L_N)  # cascade loop state, layout L_* / D_*
        self._state = "position"
        self._plan: TrajectoryPlan | None = None
        self._waypoints: tuple[Point3, ...] | None = None
        self._segment = -1  # STRAIGHT: segment index; TURN/HOVER: checkpoint index
        self._hold_point: Point3 | None = None
        self._hold_pending = True  # capture the hold point from the next pose
        self._finished = True
        self._yaw_ref: float | None = None
        self._last_pose: Pose6 | None = None
        self._last_time_s: float | None = None
        self._last_speed_mps = 0.0
        self._straight_memo: tuple = (None, None)
        self._reset_loops()
        self._reference = ControllerReference(
            (0.0, 0.0, 0.0), 0.0, "position", 0.0, 0.0, 0.0, 0.0, 0.0, True
        )

    @property
    def profile(self) -> ControllerProfile:
        return self._profile

    @profile.setter
    def profile(self, profile: ControllerProfile) -> None:
        self._profile = profile
        self._params = cascade_params(profile)

    # ---- inputs ----------------------------------------------------------------------------
    def _reset_loops(self) -> None:
        """Integrators, filtered tilt and every derivative back to rest."""
        self._loop[:] = 0.0

    def _reset_error_derivatives(self) -> None:
        """The reference jumps on a state change: restart the error derivatives (no derivative kick)."""
        loop = self._loop
        for d in (D_POS_X, D_POS_Y, D_ALT, D_SPEED_X, D_SPEED_Y):
            loop[d] = loop[d + 1] = loop[d + 2] = 0.0

    def hold(self, pose: Pose6) -> None:
        """Position mode at ``pose`` (x, y, z and its yaw); loops restart from rest."""
        self._reset_loops()
        self._state = "position"
        self._plan = None
        self._waypoints = None
        self._segment = -1
        self._hold_point = (float(pose[0]), float(pose[1]), float(pose[2]))
        self._hold_pending = False
        self._finished = True
        self._yaw_ref = float(pose[3])
        self._last_pose = pose
        self._last_time_s = None  # the first step after a (re)start uses dt = 1 / rate_hz

    def set_trajectory(self, trajectory: Trajectory, now_s: float) -> None:
        """Start following a new trajectory; an identical one (same waypoints) keeps the progress."""
        waypoints = tuple(trajectory.waypoints)
        if waypoints == self._waypoints and self._plan is not None:
            return
        if not waypoints:
            # Keep an existing hold point while already holding: repeated empty trajectories at the
            # planner rate must not let the hold point creep with the estimate.
            if self._state not in ("position", "hover") or self._hold_point is None:
                self._hold_pending = True
                if self._last_pose is not None:
                    self._hold_point = (self._last_pose[0], self._last_pose[1], self._last_pose[2])
            self._state = "position"
            self._plan = None
            self._waypoints = waypoints
            self._finished = True
            self._reset_error_derivatives()
            return
        plan = plan_trajectory(waypoints, self.profile, self._last_speed_mps)
        self._plan = plan
        self._waypoints = waypoints
        self._hold_pending = False
        self._reset_error_derivatives()
        if len(plan.points) == 1:
            self._enter_hover(0)
        else:
            self._state = "straight"
            self._segment = 0
            self._finished = False

    def _enter_hover(self, checkpoint: int) -> None:
        assert self._plan is not None
        self._state = "hover"
        self._segment = checkpoint
        self._hold_point = self._plan.points[checkpoint]
        self._finished = False
        self._reset_error_derivatives()

    @property
    def reference(self) -> ControllerReference:
        return self._reference

    @property
    def state(self) -> str:
        return self._state

    # ---- the state machine -------------------------------------------------------------------
    def _straight_geometry(self, p: Point3) -> tuple[float, float, Point3]:
        """Along-track position s, perpendicular distance and the projected reference on the segment."""
        plan = self._plan
        i = self._segment
        key = (plan, i, p)
        if self._straight_memo[0] == key:  # the state machine and the reference ask for the same p
            return self._straight_memo[1]
        a = plan.points[i]
        u = plan.directions[i]
        rx, ry, rz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
        s = rx * u[0] + ry * u[1] + rz * u[2]
        perp = _norm((rx - u[0] * s, ry - u[1] * s, rz - u[2] * s))
        s_clamped = min(max(s, 0.0), plan.lengths_m[i])
        out = (s, perp, (a[0] + u[0] * s_clamped, a[1] + u[1] * s_clamped, a[2] + u[2] * s_clamped))
        self._straight_memo = (key, out)
        return out

    def _turn_geometry(self, p: Point3) -> tuple[float, float, float]:
        """Arc angle, in-plane radius and out-of-plane offset of p for the current turn."""
        arc = self._plan.arcs[self._segment]
        rel = _sub(p, arc.center)
        a, b = _dot(rel, arc.e1), _dot(rel, arc.e2)
        normal = _sub(rel, _add(_scale(arc.e1, a), _scale(arc.e2, b)))
        return math.atan2(b, a), math.hypot(a, b), _norm(normal)

    def _update_state(self, p: Point3) -> None:
        tr = self.profile.trajectory
        plan = self._plan
        for _ in range(2 * len(plan.points) + 2):
            last = len(plan.points) - 1
            if self._state == "straight":
                i = self._segment
                s, perp, _ = self._straight_geometry(p)
                length = plan.lengths_m[i]
                if perp > tr.safety_zone_m or s < -tr.safety_zone_m:
                    self._enter_hover(i)  # safety zone: back to the segment's start checkpoint
                    return
                nxt = i + 1
                if plan.arcs[nxt] is not None and s >= length - plan.turn_distance_m[nxt]:
                    self._state = "turn"
                    self._segment = nxt
                    self._reset_error_derivatives()
                    continue
                if s >= length - tr.chk_radius_m:
                    if nxt == last:
                        self._enter_hover(last)
                    else:
                        self._segment = nxt
                        self._reset_error_derivatives()
                    continue
                return
            if self._state == "turn":
                k = self._segment
                arc = plan.arcs[k]
                theta, radius, offset = self._turn_geometry(p)
                if (
                    abs(radius - arc.radius_m) > tr.safety_zone_m
                    or offset > tr.safety_zone_m
                    or theta < math.radians(tr.turn_safety_angle_deg)
                ):
                    self._enter_hover(k)
                    return
                if theta >= arc.sweep_rad:
                    self._state = "straight"
                    self._segment = k
                    self._reset_error_derivatives()
                    continue
                return
            if self._state == "hover":
                j = self._segment
                if _norm(_sub(p, plan.points[j])) <= tr.checkpoint_clearance_m:
                    if j == last:
                        self._finished = True
                        return
                    self._state = "straight"
                    self._segment = j
                    self._reset_error_derivatives()
                    continue
                return
            return

    # ---- the cascade -------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        pose: Pose6,
        velocity_mps: tuple[float, float, float],
        yaw_ref_rad: float | None,
    ) -> DroneCommand:
        prof = self.profile
        dt = (now_s - self._last_time_s) if self._last_time_s is not None else 1.0 / prof.rate_hz
        dt = min(max(dt, 0.0), MAX_DT_S)
        self._last_time_s = now_s
        self._last_pose = pose
        p: Point3 = (float(pose[0]), float(pose[1]), float(pose[2]))
        yaw = float(pose[3])
        if self._hold_pending or self._hold_point is None:
            self._hold_point = p
            self._hold_pending = False
        if yaw_ref_rad is not None:
            self._yaw_ref = float(yaw_ref_rad)
        elif self._yaw_ref is None:
            self._yaw_ref = yaw
        v_max = self._params[K_SPEED_D_MAX]
        vx, vy = saturate_2d(float(velocity_mps[0]), float(velocity_mps[1]), v_max)
        speed = min(_norm((vx, vy, float(velocity_mps[2]))), v_max)
        self._last_speed_mps = speed

        if self._state in ("straight", "turn", "hover") and self._plan is not None:
            self._update_state(p)

        # reference point, along-track direction and planned speed
        ff = (0.0, 0.0, 0.0)
        along_dir: Point3 | None = None
        state = self._state
        plan = self._plan
        if state == "straight":
            i = self._segment
            s, _, ref = self._straight_geometry(p)
            along_dir = plan.directions[i]
            pos = plan.cumulative_m[i] + min(max(s, 0.0), plan.lengths_m[i])
            v_plan = planned_speed(plan, pos, speed, i + 1, prof)
            ff = _scale(along_dir, v_plan)
        elif state == "turn":
            k = self._segment
            arc = plan.arcs[k]
            theta, _, _ = self._turn_geometry(p)
            theta_c = min(max(theta, 0.0), arc.sweep_rad)
            ref = arc.point(theta_c)
            along_dir = arc.tangent(theta_c)
            d_turn = plan.turn_distance_m[k]
            pos = plan.cumulative_m[k] - d_turn + 2.0 * d_turn * theta_c / arc.sweep_rad
            v_plan = min(planned_speed(plan, pos, speed, k + 1, prof), plan.corner_speed_mps[k])
            ff = _scale(along_dir, v_plan)
        else:
            ref = self._hold_point
        trajectory_mode = state in ("straight", "turn")

        ex, ey, ez = ref[0] - p[0], ref[1] - p[1], ref[2] - p[2]
        if along_dir is not None:
            ux_, uy_, uz_ = along_dir
            along_err = ex * ux_ + ey * uy_ + ez * uz_
            cross_vec = (ex - along_err * ux_, ey - along_err * uy_, ez - along_err * uz_)
        else:
            along_err = 0.0
            cross_vec = (ex, ey, ez)

        run = _cascade_k if self.use_kernel else cascade
        pitch, roll, yaw_cmd, climb, vrx, vry, vz_ff, yaw_err = run(
            self._loop,
            self._params,
            ex,
            ey,
            ez,
            ff[0],
            ff[1],
            ff[2],
            vx,
            vy,
            yaw,
            self._yaw_ref,
            dt,
            trajectory_mode,
        )

        self._reference = ControllerReference(  # positional: ref, yaw ref, state, then the errors
            ref,
            self._yaw_ref,
            state,
            _norm(cross_vec),
            along_err,
            math.hypot(cross_vec[0], cross_vec[1]),
            cross_vec[2],
            yaw_err,
            self._finished,
            (vrx, vry, vz_ff),
            self._segment,
        )
        return DroneCommand(pitch, roll, yaw_cmd, climb)


@warmup
def _warm_up() -> None:
    """Compile (or load) the cascade kernel: one trajectory step and one position-mode step."""
    from imavctl.messages import Trajectory

    controller = TrajectoryController(ControllerProfile())
    controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    controller.step(0.0, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    controller.set_trajectory(
        Trajectory(0.0, ((0.0, 0.0, 1.0), (2.0, 0.0, 1.0)), (2.0, 0.0, 1.0)), 0.0
    )
    controller.step(1.0 / 30.0, (0.1, 0.0, 1.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0)
