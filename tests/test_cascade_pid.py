"""The compiled cascade PID against a textbook cascade (tests/oracles/controller.py), and the
controller's commands inside their saturations whatever it is fed."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracles.controller import TextbookCascade

from imavctl.agent.cascade_pid import cascade_constants, cascade_step, rest_state
from imavctl.agent.controller_profile import ControllerProfile
from imavctl.agent.trajectory_controller import TrajectoryController
from imavctl.messages import Trajectory

gain = st.one_of(st.just(0.0), st.floats(1e-3, 3.0))
unit = st.floats(0.05, 1.0)
TOL = 1e-9  # commands are normalized to [-1, 1]; speeds in m/s


@st.composite
def profiles(draw):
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
            "trajectory": {"tilt_feedforward_enabled": draw(st.booleans())},
        }
    )


def _inputs(rng: np.random.Generator):
    """A step's inputs: errors (m), feed-forward (m/s), velocity (m/s), yaw, yaw ref, dt (s)."""
    dt = 1.0 / 30.0 if rng.random() < 0.8 else float(rng.choice([0.0, rng.uniform(0.0, 0.5)]))
    return (
        tuple(rng.normal(0.0, 1.0, 3)),
        tuple(rng.normal(0.0, 0.6, 3)),
        tuple(rng.normal(0.0, 0.5, 2)),
        float(rng.uniform(-4.0, 4.0)),
        float(rng.uniform(-4.0, 4.0)),
        dt,
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=profiles(), seed=st.integers(0, 2**32 - 1))
def test_cascade_matches_the_textbook_cascade(profile, seed):
    """60 steps from rest, random inputs and modes: same commands, speed reference, yaw error."""
    rng = np.random.default_rng(seed)
    oracle = TextbookCascade(profile)
    integrators, derivatives = rest_state()
    constants = cascade_constants(profile)
    for _ in range(60):
        error, ff, velocity, yaw, yaw_ref, dt = _inputs(rng)
        mode = bool(rng.random() < 0.7)
        got = cascade_step(
            integrators, derivatives, constants, *error, *ff, *velocity, yaw, yaw_ref, dt, mode
        )
        want = oracle.step(error, ff, velocity, yaw, yaw_ref, dt, mode)
        expected = (
            want.pitch_cmd,
            want.roll_cmd,
            want.yaw_rate_cmd,
            want.climb_cmd,
            *want.velocity_ref_mps,
            want.yaw_error_rad,
        )
        np.testing.assert_allclose(got, expected, rtol=0, atol=TOL)


def test_cascade_constants_follow_the_profile():
    profile = ControllerProfile.model_validate(
        {"speed": {"kp": 0.5, "ki": 0.25, "kd": 0.125}, "saturations": {"pitch_max_cmd": 0.4}}
    )
    row = cascade_constants(profile)[0]
    assert (row["speed_kp"], row["speed_ki"], row["speed_kd"]) == (0.5, 0.25, 0.125)
    assert row["pitch_max_cmd"] == 0.4
    assert row["yaw_kp"] == profile.yaw.kp and not row["feedforward_on"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=profiles(), seed=st.integers(0, 2**32 - 1))
def test_commands_stay_within_saturations(profile, seed):
    """Any poses, velocities, yaw references, time steps and trajectory switches."""
    rng = np.random.default_rng(seed)
    sat = profile.saturations
    waypoints = tuple(tuple(p) for p in rng.uniform((-3, -3, 0.5), (3, 3, 2.0), (4, 3)))
    controller = TrajectoryController(profile)
    controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    controller.set_trajectory(Trajectory(0.0, waypoints, waypoints[-1]), 0.0)
    t = 0.0
    for k in range(80):
        t += 1.0 / 30.0 if rng.random() < 0.9 else rng.uniform(0.0, 0.8)
        if k == 40:
            controller.set_trajectory(Trajectory(t, (), None), t)
        if k == 60:
            controller.set_trajectory(Trajectory(t, waypoints[::-1], waypoints[0]), t)
        pose = (*rng.uniform(-8, 8, 2), rng.uniform(-1.0, 4.0), rng.uniform(-9, 9), 0.0, 0.0)
        yaw_ref = float(rng.uniform(-9, 9)) if rng.random() < 0.5 else None
        cmd = controller.step(t, pose, tuple(rng.normal(0.0, 3.0, 3)), yaw_ref)
        assert abs(cmd.pitch_cmd) <= sat.pitch_max_cmd + 1e-12
        assert abs(cmd.roll_cmd) <= sat.roll_max_cmd + 1e-12
        assert abs(cmd.yaw_rate_cmd) <= sat.yaw_rate_max_cmd + 1e-12
        assert abs(cmd.climb_rate_cmd) <= sat.climb_max_cmd + 1e-12
        vx, vy, _ = controller.reference.velocity_ref_mps
        assert math.hypot(vx, vy) <= sat.vxy_max_mps * (1.0 + 1e-12)
        assert all(math.isfinite(v) for v in (cmd.pitch_cmd, cmd.roll_cmd, cmd.climb_rate_cmd))
