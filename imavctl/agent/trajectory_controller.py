"""Trajectory controller: state machine (STRAIGHT, TURN, HOVER) + cascade PID with saturations.

Reference Sec. 5 (the original's Controller_StateMachine_v2 / Controller_MidLevelCnt):
position PID (world) -> velocity reference -> speed PID (world) -> rotated by yaw into body tilt;
yaw PD -> yaw-rate command; altitude PD -> climb command. In trajectory mode the velocity
reference is the planned along-track feed-forward (2-D saturated to v_at_max) plus the position
correction (2-D saturated to v_ct_max); in position mode the correction alone, saturated to vxy_max.
Every output is clipped to its saturation and the tilt output is low-passed (a convex
combination, so it stays inside the limits). Scalar ``math`` throughout: 3-vectors are too small
for numpy to pay off (see DESIGN.md).

Conventions: world z up; pitch_cmd > 0 = nose down = forward, roll_cmd > 0 = right side down =
towards -y body (see messages.DroneCommand), so pitch_cmd = body-forward, roll_cmd = -body-left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from imavctl.agent.controller_profile import ControllerProfile
from imavctl.agent.messages import DroneCommand, Point3, Pose6, Trajectory
from imavctl.geometry import angle_diff

GRAVITY_MPS2 = 9.81
MIN_DT_S = 1e-4   # steps closer than this do not update derivatives (avoids inf/NaN from dt -> 0)
MAX_DT_S = 0.5    # a longer gap means the loop was paused: integrate and filter as if 0.5 s passed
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
    e1: Point3            # unit, centre -> arc start
    e2: Point3            # unit, tangent at the arc start (the incoming direction)
    sweep_rad: float      # heading change pi - alpha

    def point(self, theta_rad: float) -> Point3:
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        return _add(self.center, _add(_scale(self.e1, self.radius_m * c), _scale(self.e2, self.radius_m * s)))

    def tangent(self, theta_rad: float) -> Point3:
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        return _add(_scale(self.e1, -s), _scale(self.e2, c))


@dataclass(frozen=True, slots=True)
class TrajectoryPlan:
    """Checkpoints, unit directions and lengths of the segments, and per-checkpoint speed limits."""

    points: tuple[Point3, ...]
    directions: tuple[Point3, ...]        # per segment
    lengths_m: tuple[float, ...]          # per segment
    cumulative_m: tuple[float, ...]       # path position of each checkpoint
    corner_speed_mps: tuple[float, ...]   # per checkpoint (start: stall speed, last: 0)
    turn_distance_m: tuple[float, ...]    # per checkpoint: arc starts this far before it (0: no arc)
    arcs: tuple[TurnArc | None, ...]      # per checkpoint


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


def plan_trajectory(waypoints: tuple[Point3, ...], profile: ControllerProfile,
                    start_speed_mps: float = 0.0) -> TrajectoryPlan:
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
    for a, b in zip(pts[:-1], pts[1:]):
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
        phi = math.acos(max(-1.0, min(1.0, _dot(u1, u2))))   # heading change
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
    return TrajectoryPlan(tuple(pts), tuple(dirs), tuple(lens), tuple(cum), tuple(speeds), tuple(turn_d), tuple(arcs))


def planned_speed(plan: TrajectoryPlan, path_pos_m: float, speed_mps: float, next_index: int,
                  profile: ControllerProfile) -> float:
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
            continue            # bound >= vc: this checkpoint cannot lower v (skipping is exact)
        dist = cumulative[j] - path_pos_m
        if dist > 0.0:
            room = dist - turn_d[j] - reaction
        else:
            room = -dist - turn_d[j]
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
    velocity_ref_mps: Point3 = (0.0, 0.0, 0.0)   # horizontal speed-loop reference; z: vertical feed-forward
    segment_index: int = -1


class _Derivative:
    """Filtered derivative of a signal (reference 5: feedback speeds, alpha = exp(-3 dt / tr)), clipped."""

    __slots__ = ("tr_s", "limit", "prev", "value")

    def __init__(self, tr_s: float, limit: float):
        self.tr_s = tr_s
        self.limit = limit
        self.prev: float | None = None
        self.value = 0.0

    def reset(self) -> None:
        self.prev = None
        self.value = 0.0

    def update(self, signal: float, dt_s: float, alpha: float, delta: float | None = None) -> float:
        """One sample; alpha = lowpass_alpha(dt_s, tr_s), computed once per step by the caller."""
        prev = self.prev
        if prev is None or dt_s < MIN_DT_S:
            if prev is None:
                self.prev = signal
            return self.value
        raw = (signal - prev if delta is None else delta) / dt_s
        self.prev = signal
        v = alpha * self.value + (1.0 - alpha) * raw
        limit = self.limit
        v = limit if v > limit else (-limit if v < -limit else v)
        self.value = v
        return v


class TrajectoryController:
    """Follows a planner trajectory (or holds a point) and outputs saturated DroneCommands at ~30 Hz.

    ``set_trajectory``: empty -> hold the current estimate (paper Sec. 3.3: empty trajectory = hover
    in place; state 'position' as the original's 0-point case), 1 point -> HOVER at it, otherwise
    STRAIGHT/TURN along it and HOVER at its last point. ``hold(pose)``: position mode at a pose.
    """

    def __init__(self, profile: ControllerProfile):
        self.profile = profile
        f = profile.filters
        self._d_pos = (_Derivative(f.speed_derivative_tr_s, f.speed_derivative_max_mps),
                       _Derivative(f.speed_derivative_tr_s, f.speed_derivative_max_mps))
        self._d_alt = _Derivative(f.climb_derivative_tr_s, f.climb_derivative_max_mps)
        self._d_yaw = _Derivative(f.yaw_rate_derivative_tr_s, f.yaw_rate_derivative_max_radps)
        self._d_speed = (_Derivative(f.speed_derivative_tr_s, 100.0), _Derivative(f.speed_derivative_tr_s, 100.0))
        self._d_vref = (_Derivative(profile.trajectory.tilt_feedforward_tr_s, 100.0),
                        _Derivative(profile.trajectory.tilt_feedforward_tr_s, 100.0))
        self._state = "position"
        self._plan: TrajectoryPlan | None = None
        self._waypoints: tuple[Point3, ...] | None = None
        self._segment = -1           # STRAIGHT: segment index; TURN/HOVER: checkpoint index
        self._hold_point: Point3 | None = None
        self._hold_pending = True    # capture the hold point from the next pose
        self._finished = True
        self._yaw_ref: float | None = None
        self._last_pose: Pose6 | None = None
        self._last_time_s: float | None = None
        self._last_speed_mps = 0.0
        self._straight_memo: tuple = (None, None)
        self._reset_loops()
        self._reference = ControllerReference((0.0, 0.0, 0.0), 0.0, "position", 0.0, 0.0, 0.0, 0.0, 0.0, True)

    # ---- inputs ----------------------------------------------------------------------------
    def _reset_loops(self) -> None:
        self._i_pos = [0.0, 0.0]
        self._i_speed = [0.0, 0.0]
        self._i_alt = 0.0
        self._i_yaw = 0.0
        self._tilt = [0.0, 0.0]      # filtered pitch, roll
        for d in (*self._d_pos, self._d_alt, self._d_yaw, *self._d_speed, *self._d_vref):
            d.reset()

    def _reset_error_derivatives(self) -> None:
        """The reference jumps on a state change: restart the error derivatives (no derivative kick)."""
        for d in (*self._d_pos, self._d_alt, *self._d_speed):
            d.reset()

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
        self._last_time_s = None      # the first step after a (re)start uses dt = 1 / rate_hz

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
        if self._straight_memo[0] == key:      # the state machine and the reference ask for the same p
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
                    self._enter_hover(i)          # safety zone: back to the segment's start checkpoint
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
                if (abs(radius - arc.radius_m) > tr.safety_zone_m or offset > tr.safety_zone_m
                        or theta < math.radians(tr.turn_safety_angle_deg)):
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
    def step(self, now_s: float, pose: Pose6, velocity_mps: tuple[float, float, float],
             yaw_ref_rad: float | None) -> DroneCommand:
        prof = self.profile
        sat = prof.saturations
        tr = prof.trajectory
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
        vx, vy = saturate_2d(float(velocity_mps[0]), float(velocity_mps[1]), prof.filters.speed_derivative_max_mps)
        speed = min(_norm((vx, vy, float(velocity_mps[2]))), prof.filters.speed_derivative_max_mps)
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

        # filter coefficients of this step, one exp per time constant (lowpass_alpha inlined)
        f = prof.filters
        if dt > 0.0:
            a_v = math.exp(-3.0 * dt / f.speed_derivative_tr_s)
            a_z = math.exp(-3.0 * dt / f.climb_derivative_tr_s)
            a_yaw = math.exp(-3.0 * dt / f.yaw_rate_derivative_tr_s)
            a_tilt = math.exp(-3.0 * dt / f.tilt_tr_s)
        else:
            a_v = a_z = a_yaw = a_tilt = 1.0

        # position PID (world x/y) -> velocity correction
        gains = prof.position
        kp, ki, kd = gains.kp, gains.ki, gains.kd
        dex = self._d_pos[0].update(ex, dt, a_v)
        dey = self._d_pos[1].update(ey, dt, a_v)
        corr_limit = sat.v_ct_max_mps if trajectory_mode else sat.vxy_max_mps
        i_pos = self._i_pos
        cx = kp * ex + kd * dex + ki * i_pos[0]
        cy = kp * ey + kd * dey + ki * i_pos[1]
        if ki > 0.0:
            nx, ny = i_pos[0] + ex * dt, i_pos[1] + ey * dt
            tx, ty = cx + ki * ex * dt, cy + ki * ey * dt
            if math.hypot(tx, ty) <= corr_limit or math.hypot(nx, ny) < math.hypot(*i_pos):
                self._i_pos = [nx, ny]
                cx, cy = tx, ty
        cx, cy = saturate_2d(cx, cy, corr_limit)
        vxy_max = sat.vxy_max_mps
        if trajectory_mode:
            fx, fy = saturate_2d(ff[0], ff[1], sat.v_at_max_mps)
            vrx, vry = saturate_2d(fx + cx, fy + cy, vxy_max)
        else:
            vrx, vry = cx, cy
        vrx, vry = saturate_2d(vrx, vry, vxy_max)

        # speed PID (world) -> tilt in the world, rotated into the body by yaw
        gains = prof.speed
        skp, ski, skd = gains.kp, gains.ki, gains.kd
        evx, evy = vrx - vx, vry - vy
        devx = self._d_speed[0].update(evx, dt, a_v)
        devy = self._d_speed[1].update(evy, dt, a_v)
        ux = skp * evx + skd * devx
        uy = skp * evy + skd * devy
        if tr.tilt_feedforward_enabled:
            a_ff = lowpass_alpha(dt, tr.tilt_feedforward_tr_s)
            ax = self._d_vref[0].update(vrx, dt, a_ff)
            ay = self._d_vref[1].update(vry, dt, a_ff)
            ux += tr.tilt_feedforward_cmd_per_rad * math.atan(ax / GRAVITY_MPS2)
            uy += tr.tilt_feedforward_cmd_per_rad * math.atan(ay / GRAVITY_MPS2)
        pitch_max, roll_max = sat.pitch_max_cmd, sat.roll_max_cmd
        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)    # world -> body (forward, left)
        if ski > 0.0:
            i_lim = max(pitch_max, roll_max) / ski
            i_speed = self._i_speed
            nix, niy = i_speed[0] + evx * dt, i_speed[1] + evy * dt
            nix = i_lim if nix > i_lim else (-i_lim if nix < -i_lim else nix)
            niy = i_lim if niy > i_lim else (-i_lim if niy < -i_lim else niy)
            tx, ty = ux + ski * nix, uy + ski * niy
            fwd, left = cos_yaw * tx + sin_yaw * ty, -sin_yaw * tx + cos_yaw * ty
            saturated = abs(fwd) > pitch_max or abs(left) > roll_max
            if not saturated or math.hypot(nix, niy) < math.hypot(*i_speed):
                self._i_speed = i_speed = [nix, niy]
            ux += ski * i_speed[0]
            uy += ski * i_speed[1]
        else:
            self._i_speed = [0.0, 0.0]
        fwd, left = cos_yaw * ux + sin_yaw * uy, -sin_yaw * ux + cos_yaw * uy
        left = -left
        pitch_raw = pitch_max if fwd > pitch_max else (-pitch_max if fwd < -pitch_max else fwd)
        roll_raw = roll_max if left > roll_max else (-roll_max if left < -roll_max else left)
        tilt = self._tilt
        tilt[0] = clip(a_tilt * tilt[0] + (1.0 - a_tilt) * pitch_raw, pitch_max)
        tilt[1] = clip(a_tilt * tilt[1] + (1.0 - a_tilt) * roll_raw, roll_max)

        # yaw PD on the wrapped error
        gains = prof.yaw
        yaw_err = angle_diff(self._yaw_ref, yaw)
        prev = self._d_yaw.prev
        dyaw_err = self._d_yaw.update(yaw_err, dt, a_yaw, None if prev is None else angle_diff(yaw_err, prev))
        yaw_cmd = gains.kp * yaw_err + gains.kd * dyaw_err
        yaw_max = sat.yaw_rate_max_cmd
        if gains.ki > 0.0:
            n_i = self._i_yaw + yaw_err * dt
            if abs(yaw_cmd + gains.ki * n_i) <= yaw_max or abs(n_i) < abs(self._i_yaw):
                self._i_yaw = n_i
            yaw_cmd += gains.ki * self._i_yaw
        yaw_cmd = yaw_max if yaw_cmd > yaw_max else (-yaw_max if yaw_cmd < -yaw_max else yaw_cmd)

        # altitude PD (z up) -> climb; in trajectory mode correction <= dz_ct_max plus feed-forward <= dz_at_max
        gains = prof.altitude
        dez = self._d_alt.update(ez, dt, a_z)
        climb = gains.kp * ez + gains.kd * dez
        climb_limit = sat.dz_ct_max_cmd if trajectory_mode else sat.climb_max_cmd
        if gains.ki > 0.0:
            n_i = self._i_alt + ez * dt
            if abs(climb + gains.ki * n_i) <= climb_limit or abs(n_i) < abs(self._i_alt):
                self._i_alt = n_i
            climb += gains.ki * self._i_alt
        climb = clip(climb, climb_limit)
        vz_ff = 0.0
        if trajectory_mode:
            ff_cmd = clip(ff[2] / tr.climb_rate_per_cmd_mps, sat.dz_at_max_cmd)
            vz_ff = ff_cmd * tr.climb_rate_per_cmd_mps
            climb += ff_cmd
        climb = clip(climb, sat.climb_max_cmd)

        self._reference = ControllerReference(   # positional: ref, yaw ref, state, then the errors
            ref, self._yaw_ref, state, _norm(cross_vec), along_err, math.hypot(cross_vec[0], cross_vec[1]),
            cross_vec[2], yaw_err, self._finished, (vrx, vry, vz_ff), self._segment,
        )
        return DroneCommand(tilt[0], tilt[1], yaw_cmd, climb)
