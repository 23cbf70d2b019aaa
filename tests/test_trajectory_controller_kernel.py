"""The compiled cascade (_cascade_k) against its plain-Python source (cascade).

Arbitrary profiles (integrators and tilt feed-forward on), loop states and inputs, and whole
controller runs with use_kernel on and off: the numbers must agree (to rounding).
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imavctl.agent.controller_profile import ControllerProfile
from imavctl.agent.trajectory_controller import (
    D_ALT,
    D_POS_X,
    D_POS_Y,
    D_SPEED_X,
    D_SPEED_Y,
    D_VREF_X,
    D_VREF_Y,
    D_YAW,
    L_N,
    TrajectoryController,
    _cascade_k,
    _wrap_angle_k,
    cascade,
    cascade_params,
)
from imavctl.geometry import wrap_angle
from imavctl.messages import Trajectory

gain = st.one_of(
    st.just(0.0), st.floats(1e-6, 3.0)
)  # (a subnormal ki overflows the integrator limit)
unit = st.floats(0.05, 1.0)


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


def random_loop(rng: np.random.Generator) -> np.ndarray:
    loop = rng.normal(0.0, 0.3, L_N)
    for d in (D_POS_X, D_POS_Y, D_ALT, D_YAW, D_SPEED_X, D_SPEED_Y, D_VREF_X, D_VREF_Y):
        loop[d] = float(rng.random() < 0.7)  # has_prev flag: 0 or 1
    return loop


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    profile=profiles(),
    seed=st.integers(0, 2**32 - 1),
    dt=st.one_of(st.just(0.0), st.floats(0.0, 0.5)),
    trajectory_mode=st.booleans(),
)
def test_cascade_kernel_matches_python(profile, seed, dt, trajectory_mode):
    rng = np.random.default_rng(seed)
    params = cascade_params(profile)
    loop = random_loop(rng)
    inputs = (*rng.normal(0.0, 2.0, 8), rng.uniform(-10.0, 10.0), rng.uniform(-10.0, 10.0))
    loop_k, loop_p = loop.copy(), loop.copy()
    out_k = _cascade_k(loop_k, params, *inputs, dt, trajectory_mode)
    out_p = cascade(loop_p, params, *inputs, dt, trajectory_mode)
    np.testing.assert_allclose(out_k, out_p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(loop_k, loop_p, rtol=0, atol=1e-12)


def test_cascade_params_follow_the_profile():
    profile = ControllerProfile.model_validate(
        {"speed": {"kp": 0.5, "ki": 0.25, "kd": 0.125}, "saturations": {"pitch_max_cmd": 0.4}}
    )
    controller = TrajectoryController(ControllerProfile())
    controller.profile = profile  # replacing the profile refreshes the kernel's constants
    np.testing.assert_array_equal(controller._params, cascade_params(profile))
    assert {0.5, 0.25, 0.125, 0.4} <= set(controller._params.tolist())


@settings(max_examples=500, deadline=None)
@given(angle=st.floats(-1e6, 1e6))
def test_wrap_angle_kernel_matches_geometry(angle):
    assert _wrap_angle_k(angle) == wrap_angle(angle)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=profiles(), seed=st.integers(0, 2**32 - 1))
def test_controller_with_and_without_kernel_agree(profile, seed):
    rng = np.random.default_rng(seed)
    waypoints = tuple(tuple(p) for p in rng.uniform((-3, -3, 0.5), (3, 3, 2.0), (4, 3)))
    runs = []
    for use_kernel in (True, False):
        controller = TrajectoryController(profile)
        controller.use_kernel = use_kernel
        controller.hold((0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        controller.set_trajectory(Trajectory(0.0, waypoints, waypoints[-1]), 0.0)
        r = np.random.default_rng(seed)
        out = []
        t = 0.0
        for _ in range(60):
            t += 1.0 / 30.0 if r.random() < 0.9 else r.uniform(0.0, 0.3)
            pose = (*r.uniform(-3, 3, 2), r.uniform(0.5, 2.0), r.uniform(-4, 4), 0.0, 0.0)
            cmd = controller.step(t, pose, tuple(r.normal(0.0, 0.5, 3)), r.uniform(-4, 4))
            ref = controller.reference
            out.append(
                [
                    cmd.pitch_cmd,
                    cmd.roll_cmd,
                    cmd.yaw_rate_cmd,
                    cmd.climb_rate_cmd,
                    ref.yaw_error_rad,
                    *ref.velocity_ref_mps,
                ]
            )
        runs.append(np.array(out))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-12)
    assert np.all(np.isfinite(runs[0]))
