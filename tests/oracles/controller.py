"""Textbook cascade PID for the trajectory controller (an oracle for tests, never production).

Written from the controller's specification, not from its kernel: small PID objects with
first-order filtered derivatives, conditional-integration anti-windup, 2-D saturations that keep
the direction, and a first-order low-pass on the tilt output. Outer loop: position error (world)
-> velocity reference; inner loop: velocity error (world) -> tilt, rotated into the body by yaw;
separate yaw and altitude loops. All filters are x_k = a x_{k-1} + (1 - a) u_k, a = exp(-3 dt/tr).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from imavctl.agent.controller_profile import ControllerProfile

MIN_DT_S = 1e-4


def wrap(angle_rad: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


def limit_norm(v: tuple[float, float], limit: float) -> tuple[float, float]:
    """Shrink a 2-vector to length ``limit`` (same direction); a zero limit gives zero."""
    if limit <= 0.0:
        return 0.0, 0.0
    n = math.hypot(*v)
    return (v[0] * limit / n, v[1] * limit / n) if n > limit else v


def smoothing(dt_s: float, tr_s: float) -> float:
    return math.exp(-3.0 * dt_s / tr_s) if dt_s > 0.0 else 1.0


@dataclass
class Derivative:
    """Low-passed, clipped finite difference; the first sample only primes it."""

    limit: float
    angle: bool = False
    previous: float | None = None
    value: float = 0.0

    def update(self, signal: float, dt_s: float, a: float) -> float:
        if self.previous is None:
            self.previous = signal
            return self.value
        if dt_s < MIN_DT_S:
            return self.value
        diff = signal - self.previous
        if self.angle:
            diff = wrap(diff)
        self.previous = signal
        self.value = clamp(a * self.value + (1.0 - a) * diff / dt_s, self.limit)
        return self.value


@dataclass
class Output:
    pitch_cmd: float
    roll_cmd: float
    yaw_rate_cmd: float
    climb_cmd: float
    velocity_ref_mps: tuple[float, float, float]
    yaw_error_rad: float


@dataclass
class TextbookCascade:
    """One controller's loops; ``step`` is one control cycle from a position error."""

    profile: ControllerProfile
    pos_i: list[float] = field(default_factory=lambda: [0.0, 0.0])
    speed_i: list[float] = field(default_factory=lambda: [0.0, 0.0])
    alt_i: float = 0.0
    yaw_i: float = 0.0
    tilt: list[float] = field(default_factory=lambda: [0.0, 0.0])  # filtered pitch, roll
    d: dict[str, Derivative] = field(default_factory=dict)

    def __post_init__(self) -> None:
        f = self.profile.filters
        self.d = {
            "ex": Derivative(f.speed_derivative_max_mps),
            "ey": Derivative(f.speed_derivative_max_mps),
            "ez": Derivative(f.climb_derivative_max_mps),
            "yaw": Derivative(f.yaw_rate_derivative_max_radps, angle=True),
            "evx": Derivative(100.0),
            "evy": Derivative(100.0),
            "vrx": Derivative(100.0),
            "vry": Derivative(100.0),
        }

    def step(
        self,
        error_m: tuple[float, float, float],
        feedforward_mps: tuple[float, float, float],
        velocity_xy_mps: tuple[float, float],
        yaw_rad: float,
        yaw_ref_rad: float,
        dt_s: float,
        trajectory_mode: bool,
    ) -> Output:
        p, sat, f, tr = (
            self.profile,
            self.profile.saturations,
            self.profile.filters,
            self.profile.trajectory,
        )
        a_v = smoothing(dt_s, f.speed_derivative_tr_s)
        ex, ey, ez = error_m

        # outer loop: position PID -> velocity correction (integrate only while unsaturated)
        limit = sat.v_ct_max_mps if trajectory_mode else sat.vxy_max_mps
        g = p.position
        dx, dy = self.d["ex"].update(ex, dt_s, a_v), self.d["ey"].update(ey, dt_s, a_v)
        corr = [g.kp * e + g.kd * de + g.ki * i for e, de, i in zip((ex, ey), (dx, dy), self.pos_i)]
        if g.ki > 0.0:
            new_i = [self.pos_i[0] + ex * dt_s, self.pos_i[1] + ey * dt_s]
            trial = [corr[0] + g.ki * ex * dt_s, corr[1] + g.ki * ey * dt_s]
            if math.hypot(*trial) <= limit or math.hypot(*new_i) < math.hypot(*self.pos_i):
                self.pos_i, corr = new_i, trial
        corr_xy = limit_norm((corr[0], corr[1]), limit)
        if trajectory_mode:
            ff = limit_norm(feedforward_mps[:2], sat.v_at_max_mps)
            v_ref = limit_norm((ff[0] + corr_xy[0], ff[1] + corr_xy[1]), sat.vxy_max_mps)
        else:
            v_ref = corr_xy
        v_ref = limit_norm(v_ref, sat.vxy_max_mps)

        # inner loop: speed PID (world) -> tilt, rotated into the body frame
        g = p.speed
        ev = (v_ref[0] - velocity_xy_mps[0], v_ref[1] - velocity_xy_mps[1])
        dev = (self.d["evx"].update(ev[0], dt_s, a_v), self.d["evy"].update(ev[1], dt_s, a_v))
        u = [g.kp * ev[0] + g.kd * dev[0], g.kp * ev[1] + g.kd * dev[1]]
        if tr.tilt_feedforward_enabled:
            a_ff = smoothing(dt_s, tr.tilt_feedforward_tr_s)
            acc = (
                self.d["vrx"].update(v_ref[0], dt_s, a_ff),
                self.d["vry"].update(v_ref[1], dt_s, a_ff),
            )
            u = [u[k] + tr.tilt_feedforward_cmd_per_rad * math.atan(acc[k] / 9.81) for k in (0, 1)]

        def to_body(w: list[float]) -> tuple[float, float]:
            c, s = math.cos(yaw_rad), math.sin(yaw_rad)
            return c * w[0] + s * w[1], -s * w[0] + c * w[1]  # forward, left

        if g.ki > 0.0:
            i_limit = max(sat.pitch_max_cmd, sat.roll_max_cmd) / g.ki
            new_i = [clamp(self.speed_i[k] + ev[k] * dt_s, i_limit) for k in (0, 1)]
            fwd, left = to_body([u[k] + g.ki * new_i[k] for k in (0, 1)])
            inside = abs(fwd) <= sat.pitch_max_cmd and abs(left) <= sat.roll_max_cmd
            if inside or math.hypot(*new_i) < math.hypot(*self.speed_i):
                self.speed_i = new_i
            u = [u[k] + g.ki * self.speed_i[k] for k in (0, 1)]
        else:
            self.speed_i = [0.0, 0.0]
        fwd, left = to_body(u)
        a_t = smoothing(dt_s, f.tilt_tr_s)
        raw = (clamp(fwd, sat.pitch_max_cmd), clamp(-left, sat.roll_max_cmd))
        self.tilt = [
            clamp(a_t * self.tilt[0] + (1.0 - a_t) * raw[0], sat.pitch_max_cmd),
            clamp(a_t * self.tilt[1] + (1.0 - a_t) * raw[1], sat.roll_max_cmd),
        ]

        # yaw PID on the wrapped error
        g = p.yaw
        e_yaw = wrap(yaw_ref_rad - yaw_rad)
        de_yaw = self.d["yaw"].update(e_yaw, dt_s, smoothing(dt_s, f.yaw_rate_derivative_tr_s))
        yaw_cmd = g.kp * e_yaw + g.kd * de_yaw
        if g.ki > 0.0:
            new = self.yaw_i + e_yaw * dt_s
            if abs(yaw_cmd + g.ki * new) <= sat.yaw_rate_max_cmd or abs(new) < abs(self.yaw_i):
                self.yaw_i = new
            yaw_cmd += g.ki * self.yaw_i
        yaw_cmd = clamp(yaw_cmd, sat.yaw_rate_max_cmd)

        # altitude PID -> climb; trajectory mode adds the vertical feed-forward
        g = p.altitude
        dez = self.d["ez"].update(ez, dt_s, smoothing(dt_s, f.climb_derivative_tr_s))
        climb = g.kp * ez + g.kd * dez
        limit = sat.dz_ct_max_cmd if trajectory_mode else sat.climb_max_cmd
        if g.ki > 0.0:
            new = self.alt_i + ez * dt_s
            if abs(climb + g.ki * new) <= limit or abs(new) < abs(self.alt_i):
                self.alt_i = new
            climb += g.ki * self.alt_i
        climb = clamp(climb, limit)
        vz_ff = 0.0
        if trajectory_mode:
            ff_cmd = clamp(feedforward_mps[2] / tr.climb_rate_per_cmd_mps, sat.dz_at_max_cmd)
            vz_ff = ff_cmd * tr.climb_rate_per_cmd_mps
            climb += ff_cmd
        climb = clamp(climb, sat.climb_max_cmd)
        return Output(
            self.tilt[0], self.tilt[1], yaw_cmd, climb, (v_ref[0], v_ref[1], vz_ff), e_yaw
        )
