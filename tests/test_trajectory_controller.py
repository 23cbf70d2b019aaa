"""Trajectory controller and its profile: saturations, cascade, state machine, closed loop."""

from __future__ import annotations

import math
import tomllib

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imavctl.agent.controller_profile import ControllerProfile, load_controller_profile
from imavctl.agent.trajectory_controller import TrajectoryController
from imavctl.agent.trajectory_plan import plan_trajectory, planned_speed
from imavctl.errors import ConfigError
from imavctl.messages import Trajectory


def test_packaged_default_profile_equals_model_defaults_and_reference_numbers():
    profile = load_controller_profile(None)
    assert profile == ControllerProfile()
    sat = profile.saturations
    assert (sat.v_at_max_mps, sat.v_ct_max_mps, sat.vxy_max_mps) == (0.525, 0.175, 0.70)
    assert (sat.pitch_max_cmd, sat.roll_max_cmd, sat.yaw_rate_max_cmd, sat.climb_max_cmd) == (
        0.30,
        0.30,
        0.75,
        1.0,
    )
    assert (profile.speed.kp, profile.speed.ki, profile.speed.kd) == (0.322, 0.322, 0.0699)
    assert profile.altitude.kp == pytest.approx(0.665) and profile.altitude.kd == pytest.approx(
        0.175
    )
    assert profile.trajectory.checkpoint_clearance_m == 0.5


def test_profile_roundtrips_through_tomli_w(tmp_path):
    changed = ControllerProfile().model_copy(update={"name": "tuned"})
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(changed.model_dump()), encoding="utf-8")
    assert load_controller_profile(path) == changed
    assert tomllib.loads(path.read_text())["saturations"]["v_at_max_mps"] == 0.525


def test_profile_unknown_key_names_the_key_path(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[saturations]\npitch_max_cmdd = 0.3\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_controller_profile(path)
    assert "saturations.pitch_max_cmdd" in str(info.value)


# ---- trajectory controller ----------------------------------------------------------------------

PROFILE = ControllerProfile()
SAT = PROFILE.saturations
EPS = 1e-9


class StandInPlant:
    """Tiny local AR-Drone-like plant (NOT the real simulator): first-order tilt (tau 0.05 s, 1 cmd =
    0.21 rad), the ktr/ki/ci drag law [ref §5.1], first-order yaw rate (1 cmd = 1.75 rad/s) and
    climb rate (1 cmd = 1 m/s)."""

    def __init__(self, x=0.0, y=0.0, z=1.5, yaw=0.0):
        self.x, self.y, self.z, self.yaw = x, y, z, yaw
        self.vx = self.vy = self.vz = self.pitch = self.roll = self.r = 0.0

    def step(self, cmd, dt):
        self.pitch += (cmd.pitch_cmd * 0.21 - self.pitch) * dt / 0.05
        self.roll += (cmd.roll_cmd * 0.21 - self.roll) * dt / 0.05
        self.r += (cmd.yaw_rate_cmd * 1.75 - self.r) * dt / 0.1
        self.vz += (cmd.climb_rate_cmd * 1.0 - self.vz) * dt / 0.2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        a_fwd, a_left = (
            9.81 * math.sin(self.pitch),
            -9.81 * math.sin(self.roll),
        )  # roll > 0: right side down
        ax, ay = c * a_fwd - s * a_left, s * a_fwd + c * a_left
        v = math.hypot(self.vx, self.vy)
        self.vx += 2.0 * (ax - 0.12152 * (v + 4.0) * self.vx) * dt
        self.vy += 2.0 * (ay - 0.12152 * (v + 4.0) * self.vy) * dt
        self.x += self.vx * dt
        self.y += self.vy * dt
        self.z += self.vz * dt
        self.yaw += self.r * dt

    def pose(self):
        return (self.x, self.y, self.z, self.yaw, self.pitch, self.roll)


def fly(waypoints, duration_s, yaw_ref=0.0, start=(0.0, 0.0, 1.5, 0.0)):
    controller = TrajectoryController(PROFILE)
    plant = StandInPlant(*start)
    controller.hold(plant.pose())
    controller.set_trajectory(
        Trajectory(0.0, tuple(waypoints), waypoints[-1] if waypoints else None), 0.0
    )
    log = []
    t = 0.0
    cmd = controller.step(t, plant.pose(), (0.0, 0.0, 0.0), yaw_ref)
    for _ in range(int(duration_s * 30)):
        for _ in range(7):  # 210 Hz plant, 30 Hz controller
            plant.step(cmd, 1.0 / 210.0)
        t += 1.0 / 30.0
        cmd = controller.step(t, plant.pose(), (plant.vx, plant.vy, plant.vz), yaw_ref)
        log.append((t, controller.reference, cmd, plant.pose()))
    return controller, plant, log


def assert_within_saturations(cmd, ref):
    assert abs(cmd.pitch_cmd) <= SAT.pitch_max_cmd + EPS
    assert abs(cmd.roll_cmd) <= SAT.roll_max_cmd + EPS
    assert abs(cmd.yaw_rate_cmd) <= SAT.yaw_rate_max_cmd + EPS
    assert abs(cmd.climb_rate_cmd) <= SAT.climb_max_cmd + EPS
    vx, vy, _ = ref.velocity_ref_mps
    assert math.hypot(vx, vy) <= SAT.v_at_max_mps + SAT.v_ct_max_mps + EPS
    if ref.state in ("straight", "turn"):
        assert abs(cmd.climb_rate_cmd) <= SAT.dz_at_max_cmd + SAT.dz_ct_max_cmd + EPS
    assert all(
        math.isfinite(v)
        for v in (cmd.pitch_cmd, cmd.roll_cmd, cmd.yaw_rate_cmd, cmd.climb_rate_cmd)
    )


coord = st.floats(-30.0, 30.0, allow_nan=False)
point = st.tuples(coord, coord, st.floats(0.0, 5.0, allow_nan=False))
pose = st.tuples(
    coord,
    coord,
    st.floats(0.0, 5.0),
    st.floats(-10.0, 10.0),
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
)
velocity = st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-3.0, 3.0))
yaw_ref = st.one_of(st.none(), st.floats(-20.0, 20.0, allow_nan=False))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    waypoints=st.lists(point, min_size=0, max_size=6),
    steps=st.lists(
        st.tuples(pose, velocity, yaw_ref, st.floats(0.0, 0.2)), min_size=1, max_size=25
    ),
    hold_pose=pose,
)
def test_property_every_command_and_speed_reference_within_saturations(waypoints, steps, hold_pose):
    controller = TrajectoryController(PROFILE)
    controller.hold(hold_pose)
    controller.set_trajectory(Trajectory(0.0, tuple(waypoints), None), 0.0)
    t = 0.0
    for k, (p, v, y, dt) in enumerate(steps):
        t += dt
        if k == len(steps) // 2:  # a new trajectory mid-flight
            controller.set_trajectory(Trajectory(t, tuple(reversed(waypoints)), None), t)
        cmd = controller.step(t, p, v, y)
        assert_within_saturations(cmd, controller.reference)


@settings(max_examples=40, deadline=None)
@given(
    start=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.5, 3.0), st.floats(-3.2, 3.2)),
    waypoints=st.lists(point, min_size=2, max_size=4),
    yaw=st.floats(-3.2, 3.2),
)
def test_property_closed_loop_commands_stay_within_saturations(start, waypoints, yaw):
    _, _, log = fly(waypoints, 4.0, yaw_ref=yaw, start=start)
    for _, ref, cmd, _ in log:
        assert_within_saturations(cmd, ref)


def test_straight_leg_tracked_with_bounded_cross_track_and_hover_at_the_end():
    # starts 0.3 m off the line: cross-track must shrink and stay bounded by the offset
    _, plant, log = fly([(0.0, 0.0, 1.5), (6.0, 0.0, 1.5)], 30.0, start=(0.0, 0.3, 1.5, 0.0))
    straight = [ref for _, ref, _, _ in log if ref.state == "straight"]
    assert len(straight) > 100
    assert max(r.cross_track_error_m for r in straight) <= 0.31
    late = [r.cross_track_error_m for t, r, _, _ in log if r.state == "straight" and t > 6.0]
    assert max(late) < 0.10
    cruise = [math.hypot(*r.velocity_ref_mps[:2]) for t, r, _, _ in log if 4.0 < t < 8.0]
    assert max(cruise) == pytest.approx(SAT.v_at_max_mps + 0.0, abs=0.06)
    final = log[-1][1]
    assert final.state == "hover" and final.trajectory_finished
    assert math.dist(plant.pose()[:3], (6.0, 0.0, 1.5)) < 0.05


def test_corner_with_arc_then_hover_and_altitude_change():
    _, plant, log = fly([(0.0, 0.0, 1.5), (4.0, 0.0, 1.5), (4.0, 4.0, 2.0)], 40.0, yaw_ref=1.0)
    states = [r.state for _, r, _, _ in log]
    assert "turn" in states and states[-1] == "hover"
    assert max(r.cross_track_error_m for _, r, _, _ in log if r.state != "hover") < 0.5
    assert math.dist(plant.pose()[:3], (4.0, 4.0, 2.0)) < 0.1
    assert abs(plant.yaw - 1.0) < 0.02


def test_empty_trajectory_holds_the_current_estimate_and_one_point_hovers_there():
    controller = TrajectoryController(PROFILE)
    controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    controller.set_trajectory(Trajectory(0.0, ((0.0, 0.0, 1.0), (5.0, 3.0, 1.0)), None), 0.0)
    controller.step(0.0, (2.0, 1.5, 1.2, 0.5, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    assert controller.reference.state == "straight"
    # the planner finds no path mid-leg: hold where the estimate is now
    controller.set_trajectory(Trajectory(0.1, (), None, status="no_path"), 0.1)
    controller.step(0.2, (2.1, 1.5, 1.2, 0.5, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    ref = controller.reference
    assert ref.state == "position" and ref.position_ref == (2.1, 1.5, 1.2)
    assert ref.yaw_ref_rad == 0.0  # hold() set the yaw reference; None keeps it
    # repeated empty trajectories do not let the hold point creep
    controller.set_trajectory(Trajectory(0.3, (), None, status="waiting"), 0.3)
    controller.step(0.4, (2.4, 1.5, 1.2, 0.5, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    assert controller.reference.position_ref == (2.1, 1.5, 1.2)
    controller.set_trajectory(Trajectory(0.5, ((5.0, 5.0, 1.5),), (5.0, 5.0, 1.5)), 0.5)
    controller.step(0.6, (2.4, 1.5, 1.2, 0.5, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    assert controller.reference.state == "hover" and controller.reference.position_ref == (
        5.0,
        5.0,
        1.5,
    )
    assert not controller.reference.trajectory_finished


def test_position_mode_command_signs_follow_drone_command_convention():
    controller = TrajectoryController(PROFILE)
    controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    # hold 1 m ahead (+x) and 1 m left (+y) of the drone, 1 m above, yaw reference 0 with yaw -0.3
    controller.hold((1.0, 1.0, 2.0, 0.0, 0.0, 0.0))
    cmd = controller.step(0.0, (0.0, 0.0, 1.0, -0.3, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    # world (+1, +1) is forward-left in the body: pitch > 0 (nose down, forward), roll < 0 (left side down)
    assert cmd.pitch_cmd > 0.0 and cmd.roll_cmd < 0.0
    assert cmd.climb_rate_cmd == pytest.approx(0.665 * 1.0, abs=1e-9)  # altitude Kp 0.665 /m, z up
    assert cmd.yaw_rate_cmd == pytest.approx(1.68 * 0.3, abs=1e-9)  # yaw Kp 1.68 /rad, CCW
    # velocity ref 0.255 m/s per world axis (norm 0.36 < vxy_max 0.70); speed P + I after 1/30 s;
    # first tilt output = (1 - alpha) * raw with alpha = exp(-3 * (1/30) / 0.3)
    a = math.exp(-3.0 * (1.0 / 30.0) / 0.30)
    raw = 0.322 * 0.255 + 0.322 * 0.255 / 30.0
    c, s = math.cos(-0.3), math.sin(-0.3)
    fwd, left = c * raw + s * raw, -s * raw + c * raw
    assert cmd.pitch_cmd == pytest.approx((1 - a) * fwd, rel=1e-9)
    assert cmd.roll_cmd == pytest.approx((1 - a) * -left, rel=1e-9)
    assert controller.reference.velocity_ref_mps[:2] == pytest.approx((0.255, 0.255), rel=1e-9)


def test_yaw_error_is_wrapped_and_saturated():
    controller = TrajectoryController(PROFILE)
    controller.hold((0.0, 0.0, 1.0, 3.0, 0.0, 0.0))
    cmd = controller.step(0.0, (0.0, 0.0, 1.0, 3.0, 0.0, 0.0), (0.0, 0.0, 0.0), -3.0)
    # -3.0 - 3.0 wraps to +0.283 rad: turn counter-clockwise, not 6 rad clockwise
    assert controller.reference.yaw_error_rad == pytest.approx(2 * math.pi - 6.0, abs=1e-9)
    assert cmd.yaw_rate_cmd == pytest.approx(1.68 * (2 * math.pi - 6.0), abs=1e-9)
    cmd = controller.step(0.033, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 3.0)
    assert cmd.yaw_rate_cmd == SAT.yaw_rate_max_cmd


def test_turn_geometry_matches_reference_formulas():
    plan = plan_trajectory(
        ((0.0, 0.0, 1.0), (4.0, 0.0, 1.0), (4.0, 4.0, 1.0), (4.0, 4.0 + 0.1, 1.0)), PROFILE
    )
    # the last 0.1 m segment is shorter than chk_R 0.25 m: merged into the previous point
    assert len(plan.points) == 3 and plan.points[-1] == (4.0, 4.1, 1.0)
    arc = plan.arcs[1]
    sh = math.sin(math.radians(45.0))
    rt = 0.125 * sh / (1 - sh)  # alpha 90 deg: Rt = 0.302 m
    assert arc.radius_m == pytest.approx(rt, rel=1e-9)
    assert plan.turn_distance_m[1] == pytest.approx(
        (rt + 0.125) * math.sin(math.radians(45.0)), rel=1e-9
    )
    assert plan.corner_speed_mps[1] == pytest.approx(math.sqrt(rt * 0.5), rel=1e-9)  # 0.389 m/s
    end = arc.point(arc.sweep_rad)
    assert end == pytest.approx(
        (4.0, plan.turn_distance_m[1], 1.0), abs=1e-9
    )  # tangent to segment 2
    assert arc.tangent(arc.sweep_rad) == pytest.approx((0.0, 1.0, 0.0), abs=1e-9)
    # sharper than 75 deg: stall speed, no arc; flatter than 171 deg: no arc, full speed
    sharp = plan_trajectory(((0, 0, 1), (4, 0, 1), (0, 1, 1)), PROFILE)
    assert sharp.arcs[1] is None and sharp.corner_speed_mps[1] == 0.25
    flat = plan_trajectory(((0, 0, 1), (4, 0, 1), (8, 0.2, 1)), PROFILE)
    assert flat.arcs[1] is None and flat.corner_speed_mps[1] == SAT.v_at_max_mps


def test_speed_plan_brakes_with_a_max_and_reaction_distance():
    plan = plan_trajectory(((0.0, 0.0, 1.0), (10.0, 0.0, 1.0)), PROFILE)
    assert planned_speed(plan, 5.0, 0.5, 1, PROFILE) == SAT.v_at_max_mps
    # 0.6 m before the end at 0.2 m/s: sqrt(2 * 0.5 * (0.6 - 1.7 * 0.2)) = 0.51 -> capped? no: 0.51 < 0.525
    assert planned_speed(plan, 9.4, 0.2, 1, PROFILE) == pytest.approx(
        math.sqrt(1.0 * (0.6 - 0.34)), rel=1e-9
    )
    # at the start: the stall speed plus acceleration from it (back constraint)
    assert planned_speed(plan, 0.0, 0.0, 1, PROFILE) == pytest.approx(0.25, rel=1e-9)


def test_straight_safety_zone_sends_to_hover_at_the_segment_start():
    controller = TrajectoryController(PROFILE)
    controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    controller.set_trajectory(Trajectory(0.0, ((0.0, 0.0, 1.0), (5.0, 0.0, 1.0)), None), 0.0)
    controller.step(0.0, (1.0, 0.9, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert controller.reference.state == "straight"
    assert controller.reference.cross_track_error_m == pytest.approx(0.9, abs=1e-9)
    controller.step(
        0.033, (1.0, 1.1, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0
    )  # > 1.0 m off the line
    assert controller.reference.state == "hover" and controller.reference.position_ref == (
        0.0,
        0.0,
        1.0,
    )
    controller.step(
        0.066, (0.3, 0.2, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0
    )  # within 0.5 m: resume
    assert controller.reference.state == "straight"


unit = st.floats(0.05, 1.0)
gain = st.floats(0.0, 5.0)


@st.composite
def profiles(draw):
    """Arbitrary saturations and gains (integrators on, tilt feed-forward on): the limits must still hold."""
    sat = {
        k: draw(unit)
        for k in (
            "dz_at_max_cmd",
            "dz_ct_max_cmd",
            "pitch_max_cmd",
            "roll_max_cmd",
            "yaw_rate_max_cmd",
            "climb_max_cmd",
        )
    }
    sat.update(
        v_at_max_mps=draw(st.floats(0.05, 2.0)),
        v_ct_max_mps=draw(st.floats(0.05, 1.0)),
        vxy_max_mps=draw(st.floats(0.05, 3.0)),
    )
    pid = {
        name: {"kp": draw(gain), "ki": draw(gain), "kd": draw(gain)}
        for name in ("position", "speed", "yaw", "altitude")
    }
    return ControllerProfile.model_validate(
        {
            "saturations": sat,
            **pid,
            "trajectory": {
                "tilt_feedforward_enabled": True,
                "chk_radius_m": draw(st.floats(0.05, 1.0)),
            },
        }
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    profile=profiles(),
    waypoints=st.lists(point, min_size=0, max_size=5),
    steps=st.lists(
        st.tuples(pose, velocity, yaw_ref, st.floats(0.0, 0.2)), min_size=1, max_size=20
    ),
)
def test_property_saturations_hold_for_arbitrary_profiles(profile, waypoints, steps):
    s = profile.saturations
    controller = TrajectoryController(profile)
    controller.set_trajectory(Trajectory(0.0, tuple(waypoints), None), 0.0)
    t = 0.0
    for p, v, y, dt in steps:
        t += dt
        cmd = controller.step(t, p, v, y)
        ref = controller.reference
        assert (
            abs(cmd.pitch_cmd) <= s.pitch_max_cmd + EPS
            and abs(cmd.roll_cmd) <= s.roll_max_cmd + EPS
        )
        assert (
            abs(cmd.yaw_rate_cmd) <= s.yaw_rate_max_cmd + EPS
            and abs(cmd.climb_rate_cmd) <= s.climb_max_cmd + EPS
        )
        assert (
            math.hypot(*ref.velocity_ref_mps[:2])
            <= min(s.vxy_max_mps, s.v_at_max_mps + s.v_ct_max_mps) + EPS
            if ref.state in ("straight", "turn")
            else math.hypot(*ref.velocity_ref_mps[:2]) <= s.vxy_max_mps + EPS
        )


def test_speed_integrator_does_not_wind_up_while_the_drone_cannot_move():
    controller = TrajectoryController(PROFILE)
    controller.hold(
        (3.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    )  # 3 m ahead: velocity reference saturates at 0.70
    t = 0.0
    for _ in range(300):  # 10 s stuck at the origin (velocity 0)
        cmd = controller.step(t, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        t += 1.0 / 30.0
    # conditional integration stops within one integration step (0.322 * 0.70 / 30 = 0.0075) of the limit
    assert SAT.pitch_max_cmd - 0.0076 <= cmd.pitch_cmd <= SAT.pitch_max_cmd
    for _ in range(30):  # teleported onto the target, at rest
        cmd = controller.step(t, (3.0, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        t += 1.0 / 30.0
    # integrating stops once P + I reaches pitch_max: I <= 0.30 - 0.322 * 0.70 = 0.075 (without
    # anti-windup it would be 0.322 * 0.70 * 10 s = 2.25, i.e. a saturated 0.30 here)
    assert 0.0 < cmd.pitch_cmd <= 0.30 - 0.322 * 0.70 + 0.005


def test_turn_safety_zone_sends_to_hover_at_the_corner():
    controller = TrajectoryController(PROFILE)
    wps = ((0.0, 0.0, 1.0), (4.0, 0.0, 1.0), (4.0, 4.0, 1.0))
    controller.set_trajectory(Trajectory(0.0, wps, None), 0.0)
    d_turn = plan_trajectory(wps, PROFILE).turn_distance_m[1]
    controller.step(0.0, (4.0 - d_turn + 0.01, 0.0, 1.0, 0.0, 0.0, 0.0), (0.3, 0.0, 0.0), 0.0)
    assert controller.reference.state == "turn"
    controller.step(
        0.033, (4.0, 0.05, 2.2, 0.0, 0.0, 0.0), (0.3, 0.0, 0.0), 0.0
    )  # 1.2 m above the arc
    assert controller.reference.state == "hover" and controller.reference.position_ref == (
        4.0,
        0.0,
        1.0,
    )


def test_replanning_in_flight_keeps_the_speed():
    controller = TrajectoryController(PROFILE)
    plant = StandInPlant(0.0, 0.0, 1.5, 0.0)
    controller.hold(plant.pose())
    controller.set_trajectory(Trajectory(0.0, ((0.0, 0.0, 1.5), (10.0, 0.0, 1.5)), None), 0.0)
    t, cmd = 0.0, controller.step(0.0, plant.pose(), (0.0, 0.0, 0.0), 0.0)
    speeds_after_replan = []
    for k in range(1, 300):
        for _ in range(7):
            plant.step(cmd, 1.0 / 210.0)
        t += 1.0 / 30.0
        if k >= 150 and k % 10 == 0:  # the planner sends a fresh trajectory from the current pose
            controller.set_trajectory(
                Trajectory(t, ((plant.x, plant.y, plant.z), (10.0, 0.0, 1.5)), None), t
            )
        cmd = controller.step(t, plant.pose(), (plant.vx, plant.vy, plant.vz), 0.0)
        if k >= 150:
            speeds_after_replan.append(controller.reference.velocity_ref_mps[0])
    assert plant.vx > 0.5
    assert min(speeds_after_replan) > 0.5  # not braked to the 0.25 m/s stall speed by each replan


def test_restart_after_a_pause_starts_like_a_fresh_controller():
    paused = TrajectoryController(PROFILE)
    paused.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    for k in range(30):
        paused.step(k / 30.0, (0.5, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    paused.hold((2.0, 1.0, 1.0, 0.3, 0.0, 0.0))  # supervisor restarts the controller 60 s later
    fresh = TrajectoryController(PROFILE)
    fresh.hold((2.0, 1.0, 1.0, 0.3, 0.0, 0.0))
    args = ((1.5, 1.2, 1.3, 0.1, 0.0, 0.0), (0.2, -0.1, 0.0), None)
    assert paused.step(61.0, *args) == fresh.step(0.0, *args)
