"""The trajectory as the controller flies it: segments, turn arcs and the speed plan.

Computed once per trajectory (pure): waypoints closer than chk_R are merged, each corner gets a
turn arc of radius Rt and a corner speed vc, and :func:`planned_speed` gives the speed allowed at
a path position. 3-vectors are tuples with ``math`` helpers.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from imavctl.agent.controller_profile import ControllerProfile
from imavctl.messages import Point3


# ---- small vector helpers (tuples; math only) ---------------------------------------------------
def sub3(a: Point3, b: Point3) -> Point3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def add3(a: Point3, b: Point3) -> Point3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def scale3(a: Point3, k: float) -> Point3:
    return (a[0] * k, a[1] * k, a[2] * k)


def dot3(a: Point3, b: Point3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def norm3(a: Point3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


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
        return add3(
            self.center,
            add3(scale3(self.e1, self.radius_m * c), scale3(self.e2, self.radius_m * s)),
        )

    def tangent(self, theta_rad: float) -> Point3:
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        return add3(scale3(self.e1, -s), scale3(self.e2, c))

    def polar(self, p: Point3) -> tuple[float, float, float]:
        """Arc angle (rad), in-plane radius (m) and out-of-plane offset (m) of point ``p``."""
        rel = sub3(p, self.center)
        a, b = dot3(rel, self.e1), dot3(rel, self.e2)
        normal = sub3(rel, add3(scale3(self.e1, a), scale3(self.e2, b)))
        return math.atan2(b, a), math.hypot(a, b), norm3(normal)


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
    """Merge/drop segments shorter than chk_R [ref §4.3]; the last point is always kept."""
    kept: list[Point3] = []
    last = len(waypoints) - 1
    for i, w in enumerate(waypoints):
        w = (float(w[0]), float(w[1]), float(w[2]))
        if not kept or norm3(sub3(w, kept[-1])) >= chk_radius_m:
            kept.append(w)
        elif i == last:
            kept[-1] = w
    return kept


def plan_trajectory(
    waypoints: tuple[Point3, ...], profile: ControllerProfile, start_speed_mps: float = 0.0
) -> TrajectoryPlan:
    """Segments, turn arcs (Rt, vc) and corner speeds [ref §4.3].

    The first point's speed is max(stall speed, ``start_speed_mps``): a replan in flight must not
    brake the drone to the stall speed (the original is silent on the first point, [ref §4.3]).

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
        d = sub3(b, a)
        length = norm3(d)
        lens.append(length)
        dirs.append(scale3(d, 1.0 / length))
    cum = list(itertools.accumulate(lens, initial=0.0))
    speeds = [min(max(tr.stall_speed_mps, start_speed_mps), v_max)] + [0.0] * (n - 1)
    turn_d = [0.0] * n
    arcs: list[TurnArc | None] = [None] * n
    half_c = tr.chk_radius_m / 2.0
    a_min, a_max = math.radians(tr.turn_alpha_min_deg), math.radians(tr.turn_alpha_max_deg)
    for k in range(1, n - 1):
        u1, u2 = dirs[k - 1], dirs[k]
        phi = math.acos(max(-1.0, min(1.0, dot3(u1, u2))))  # heading change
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
        bis = sub3(u2, u1)
        bis = scale3(bis, 1.0 / norm3(bis))
        center = add3(pts[k], scale3(bis, radius / sh))
        start = sub3(pts[k], scale3(u1, d_turn))
        e1 = sub3(start, center)
        e1 = scale3(e1, 1.0 / norm3(e1))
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
    """Speed plan [ref §4.3]: min over checkpoints within the look-ahead (forward and back) of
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
