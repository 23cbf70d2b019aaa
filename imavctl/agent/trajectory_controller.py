"""Trajectory controller: state machine (STRAIGHT, TURN, HOVER, POSITION) around the cascade PID.

The state machine follows the trajectory (:mod:`imavctl.agent.trajectory_plan`): along a segment
the reference is the pose projected onto it, in a turn the point of the arc at the pose's angle,
in HOVER and POSITION a fixed point. It hands the position error and the planned along-track
velocity to :func:`imavctl.agent.cascade_pid.cascade_step` (compiled), which returns saturated
commands. A drone that leaves the safety zone around its segment or arc falls back to HOVER at the
last checkpoint.

Conventions: world z up; pitch_cmd > 0 = nose down = forward, roll_cmd > 0 = right side down =
towards -y body (see messages.DroneCommand), so pitch_cmd = body-forward, roll_cmd = -body-left.

The cascade stops at the loop the platform closes itself (``platform.driver.ControlLevel``):
``step`` returns attitude-level commands (AR Drone, Tello: position -> speed -> tilt, yaw rate,
climb rate); ``step_velocity`` returns the velocity reference of the position loop (PX4,
ArduPilot: the autopilot closes velocity and attitude), with the altitude and yaw loops' rate
commands in m/s and rad/s. Same state machine, same kernel: only the outputs taken differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from imavctl.agent.cascade_pid import (
    ERROR_SIGNALS,
    cascade_constants,
    cascade_step,
    rest_state,
    saturate_2d,
)
from imavctl.agent.controller_profile import ControllerProfile
from imavctl.agent.trajectory_plan import (
    TrajectoryPlan,
    TurnArc,
    norm3,
    plan_trajectory,
    planned_speed,
    scale3,
    sub3,
)
from imavctl.jit import warmup
from imavctl.messages import DroneCommand, Point3, Pose6, Trajectory, VelocityCommand

MAX_DT_S = 0.5  # a longer gap means the loop was paused: integrate and filter as if 0.5 s passed


# ---- outputs ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ControllerReference:
    """The reference the controller tracks now, and the estimate's errors against it (paper Table 1).

    cross_track_error_m: 3-D distance to the reference minus its along-track part (in hover/position
    modes: the whole position error); horizontal/vertical: the xy norm and the signed z part of
    that cross-track error.
    """

    position_ref: Point3
    yaw_ref_rad: float
    state: str
    cross_track_error_m: float
    horizontal_error_m: float
    vertical_error_m: float
    yaw_error_rad: float
    trajectory_finished: bool
    velocity_ref_mps: Point3 = (
        0.0,
        0.0,
        0.0,
    )  # horizontal speed-loop reference; z: vertical feed-forward


class TrajectoryController:
    """Follows a planner trajectory (or holds a point) and outputs saturated DroneCommands at ~30 Hz.

    ``set_trajectory``: empty -> hold the current estimate (an empty trajectory means hover in
    place: state 'position'), 1 point -> HOVER at it, otherwise STRAIGHT/TURN along it and HOVER
    at its last point. ``hold(pose)``: position mode at a pose. ``step`` runs one control cycle.

    Parameters
    ----------
    profile
        Gains, saturations, filters and trajectory limits; assigning a new one later takes
        effect at the next step.
    """

    def __init__(self, profile: ControllerProfile):
        self.profile = profile
        self._integrators, self._derivatives = rest_state()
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
            (0.0, 0.0, 0.0), 0.0, "position", 0.0, 0.0, 0.0, 0.0, True
        )

    @property
    def profile(self) -> ControllerProfile:
        return self._profile

    @profile.setter
    def profile(self, profile: ControllerProfile) -> None:
        self._profile = profile
        self._constants = cascade_constants(profile)

    # ---- inputs ----------------------------------------------------------------------------
    def _reset_loops(self) -> None:
        """Integrators, filtered tilt and every derivative back to rest."""
        self._integrators, self._derivatives = rest_state()

    def _reset_error_derivatives(self) -> None:
        """The reference jumps on a state change: restart the error derivatives (no derivative
        kick)."""
        self._derivatives[ERROR_SIGNALS] = (False, 0.0, 0.0)

    def _active_plan(self) -> TrajectoryPlan:
        plan = self._plan
        assert plan is not None, "a trajectory state without a plan"
        return plan

    def _active_arc(self) -> TurnArc:
        arc = self._active_plan().arcs[self._segment]
        assert arc is not None, "TURN at a checkpoint without an arc"
        return arc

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
        """Along-track position s, perpendicular distance and the projected reference on the
        segment."""
        plan = self._active_plan()
        i = self._segment
        key = (plan, i, p)
        if self._straight_memo[0] == key:  # the state machine and the reference ask for the same p
            return self._straight_memo[1]
        a = plan.points[i]
        u = plan.directions[i]
        rx, ry, rz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
        s = rx * u[0] + ry * u[1] + rz * u[2]
        perp = norm3((rx - u[0] * s, ry - u[1] * s, rz - u[2] * s))
        s_clamped = min(max(s, 0.0), plan.lengths_m[i])
        out = (s, perp, (a[0] + u[0] * s_clamped, a[1] + u[1] * s_clamped, a[2] + u[2] * s_clamped))
        self._straight_memo = (key, out)
        return out

    def _update_state(self, p: Point3) -> None:
        tr = self.profile.trajectory
        plan = self._active_plan()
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
                arc = self._active_arc()
                theta, radius, offset = arc.polar(p)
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
                if norm3(sub3(p, plan.points[j])) <= tr.checkpoint_clearance_m:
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
        """One control cycle: update the state machine from the pose, return the commands.

        Parameters
        ----------
        now_s
            Time of the pose (s); the step's dt is the time since the previous step (the first
            step after a start or a ``hold`` uses 1 / rate_hz), clipped to [0, 0.5] s.
        pose
            Estimated (x, y, z, yaw, pitch, roll): m, m, m, rad, rad, rad (world, z up).
        velocity_mps
            Estimated world velocity (m/s).
        yaw_ref_rad
            Yaw to hold (rad); None keeps the previous one (at first the current yaw).

        Returns
        -------
        DroneCommand
            Pitch, roll, yaw-rate and climb commands (normalized, each within its saturation).
            :attr:`reference` then holds this step's reference and tracking errors.
        """
        pitch, roll, yaw_cmd, climb = self._step(now_s, pose, velocity_mps, yaw_ref_rad)
        return DroneCommand(pitch, roll, yaw_cmd, climb)

    def step_velocity(
        self,
        now_s: float,
        pose: Pose6,
        velocity_mps: tuple[float, float, float],
        yaw_ref_rad: float | None,
    ) -> VelocityCommand:
        """One control cycle for a platform that closes its own velocity loop.

        Parameters as :meth:`step`.

        Returns
        -------
        VelocityCommand
            The position loop's velocity reference turned into the heading frame (forward,
            left; m/s, within ``vxy_max_mps``), the altitude loop's climb (climb cmd x
            ``climb_rate_per_cmd_mps``, m/s) and the yaw loop's rate (yaw cmd x
            ``yaw_rate_per_cmd_radps``, rad/s). The speed loop's gains are not used.
        """
        _pitch, _roll, yaw_cmd, climb = self._step(now_s, pose, velocity_mps, yaw_ref_rad)
        vrx, vry, _vz_ff = self._reference.velocity_ref_mps
        yaw = float(pose[3])
        c, s = math.cos(yaw), math.sin(yaw)
        tr = self.profile.trajectory
        return VelocityCommand(
            forward_mps=c * vrx + s * vry,
            left_mps=-s * vrx + c * vry,
            up_mps=climb * tr.climb_rate_per_cmd_mps,
            yaw_rate_radps=yaw_cmd * tr.yaw_rate_per_cmd_radps,
        )

    def _step(
        self,
        now_s: float,
        pose: Pose6,
        velocity_mps: tuple[float, float, float],
        yaw_ref_rad: float | None,
    ) -> tuple[float, float, float, float]:
        """The state machine and the cascade kernel; sets :attr:`reference`; returns (pitch,
        roll, yaw rate, climb) commands."""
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
        v_max = prof.filters.speed_derivative_max_mps
        vx, vy = saturate_2d(float(velocity_mps[0]), float(velocity_mps[1]), v_max)
        speed = min(norm3((vx, vy, float(velocity_mps[2]))), v_max)
        self._last_speed_mps = speed

        if self._state in ("straight", "turn", "hover") and self._plan is not None:
            self._update_state(p)

        # reference point, along-track direction and planned speed
        ff = (0.0, 0.0, 0.0)
        along_dir: Point3 | None = None
        state = self._state
        if state == "straight":
            plan = self._active_plan()
            i = self._segment
            s, _, ref = self._straight_geometry(p)
            along_dir = plan.directions[i]
            pos = plan.cumulative_m[i] + min(max(s, 0.0), plan.lengths_m[i])
            v_plan = planned_speed(plan, pos, speed, i + 1, prof)
            ff = scale3(along_dir, v_plan)
        elif state == "turn":
            plan = self._active_plan()
            k = self._segment
            arc = self._active_arc()
            theta, _, _ = arc.polar(p)
            theta_c = min(max(theta, 0.0), arc.sweep_rad)
            ref = arc.point(theta_c)
            along_dir = arc.tangent(theta_c)
            d_turn = plan.turn_distance_m[k]
            pos = plan.cumulative_m[k] - d_turn + 2.0 * d_turn * theta_c / arc.sweep_rad
            v_plan = min(planned_speed(plan, pos, speed, k + 1, prof), plan.corner_speed_mps[k])
            ff = scale3(along_dir, v_plan)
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

        pitch, roll, yaw_cmd, climb, vrx, vry, vz_ff, yaw_err = cascade_step(
            self._integrators,
            self._derivatives,
            self._constants,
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
            norm3(cross_vec),
            math.hypot(cross_vec[0], cross_vec[1]),
            cross_vec[2],
            yaw_err,
            self._finished,
            (vrx, vry, vz_ff),
        )
        return pitch, roll, yaw_cmd, climb


@warmup
def _warm_up() -> None:
    """Compile (or load) the cascade kernel: one trajectory step and one position-mode step."""
    controller = TrajectoryController(ControllerProfile())
    controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    controller.step(0.0, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    controller.set_trajectory(
        Trajectory(0.0, ((0.0, 0.0, 1.0), (2.0, 0.0, 1.0)), (2.0, 0.0, 1.0)), 0.0
    )
    controller.step(1.0 / 30.0, (0.1, 0.0, 1.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0), 0.0)
