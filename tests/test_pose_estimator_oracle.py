"""The odometry EKF's compiled model and step against the textbook oracles (tests/oracles/ekf.py):
the continuous model integrated by RK4, finite-difference Jacobians, the dense Joseph update;
and properties over random flights (P symmetric positive definite)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles.ekf import (
    PITCH,
    YAW,
    joseph_update,
    navdata_measurement,
    numeric_jacobian,
    odometry_ode_step,
)

from imavctl.agent.odometry_model import (
    MAX_ROWS,
    N,
    NavUpdate,
    Prediction,
    kalman_update,
    measurement_rows,
    step,
    step_coefficients,
    transition,
)
from imavctl.agent.pose_estimator import PoseEstimator
from imavctl.geometry import wrap_angle
from imavctl.messages import DroneCommand, FlightMode, Navdata

EST = PoseEstimator()
PARAMS = EST._params
VEHICLE, LIMITS = EST.config.vehicle, EST.config.limits
# state scales of random draws: m, rad, m/s, m/s^2, rad/s, rad/s^2
SCALE = np.array([1, 1, 1, 3, 0.3, 0.3, 1, 1, 1, 1, 1.5, 1.5])


def run_transition(x0, u, h_s):
    x1, F, G = np.empty(N), np.empty((N, N)), np.empty((N, 4))
    coef = step_coefficients(VEHICLE, h_s)
    transition(np.asarray(x0, float), np.asarray(u, float), h_s, coef[0], PARAMS[0], x1, F, G)
    return x1, F, G


def random_spd(rng, n, scale=0.1):
    a = rng.normal(0.0, scale, (n, n))
    return a @ a.T + 1e-4 * np.eye(n)


seeds = st.integers(0, 2**32 - 1)


@settings(max_examples=200, deadline=None)
@given(seed=seeds, h_s=st.floats(0.005, 0.05), saturate=st.booleans())
def test_transition_matches_the_continuous_model(seed, h_s, saturate):
    """Linear channels: exact zero-order hold (to rounding). vx, vy: the step-averaged drag law is
    one Euler step, good to O(h^2) (measured <= 7 h^2 m/s with these states); x, y then O(h^2)."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1.0, 1.0, N) * SCALE
    u = rng.uniform(-1.5, 1.5, 4) if saturate else rng.uniform(-0.9, 0.9, 4)
    x1, _, _ = run_transition(x0, u, h_s)
    ref = odometry_ode_step(x0, u, h_s, VEHICLE, LIMITS)
    tol = np.full(N, 1e-8)
    tol[[10, 11]] = 10.0 * h_s**2  # vx, vy (m/s)
    tol[[0, 1]] = 1.0 * h_s**2  # x, y (m)
    assert np.all(np.abs(x1 - ref) <= tol), np.abs(x1 - ref) / tol


@settings(max_examples=200, deadline=None)
@given(seed=seeds, h_s=st.floats(0.001, 0.2))
def test_transition_jacobians_match_finite_differences(seed, h_s):
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1.0, 1.0, N) * SCALE
    u = rng.uniform(-0.95, 0.95, 4)  # away from the clamps, where the derivative jumps
    ref_gain, ref_limit = PARAMS["ref_gain"][0], PARAMS["ref_limit"][0]
    u = np.where(np.abs(ref_gain * u) > 0.98 * ref_limit, 0.0, u)
    _, F, G = run_transition(x0, u, h_s)
    Fn = numeric_jacobian(lambda x: run_transition(x, u, h_s)[0], x0)
    Gn = numeric_jacobian(lambda v: run_transition(x0, v, h_s)[0], u)
    np.testing.assert_allclose(F, Fn, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(G, Gn, rtol=1e-6, atol=1e-7)


def nav_update(rng, align: bool, use_flow: bool) -> NavUpdate:
    return NavUpdate(
        apply=True,
        pitch_rad=rng.normal(0.0, 0.1),
        roll_rad=rng.normal(0.0, 0.1),
        altitude_m=1.0 + rng.normal(0.0, 0.1),
        tilt_var=rng.uniform(1e-6, 1e-3),
        altitude_var=rng.uniform(1e-4, 1e-2),
        yaw_rad=rng.uniform(-4.0, 4.0),
        yaw_var=rng.uniform(1e-4, 1e-2),
        align_yaw_var=rng.uniform(1e-4, 1e-2) if align else 0.0,
        pad_yaw_rad=0.3,
        use_flow=use_flow,
        flow_x_mps=rng.normal(0.0, 0.5),
        flow_y_mps=rng.normal(0.0, 0.5),
        flow_var=rng.uniform(1e-4, 1e-2),
    )


@settings(max_examples=200, deadline=None)
@given(seed=seeds, align=st.booleans(), use_flow=st.booleans())
def test_measurement_rows_are_the_navdata_model(seed, align, use_flow):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, N) * SCALE
    nav = nav_update(rng, align, use_flow)
    H, innov, var = np.empty((MAX_ROWS, N)), np.empty(MAX_ROWS), np.empty(MAX_ROWS)
    m = measurement_rows(x, nav, H, innov, var)
    h = navdata_measurement(x, use_yaw=not align, use_flow=use_flow)
    z = [nav.pitch_rad, nav.roll_rad, nav.altitude_m]
    z += [] if align else [nav.yaw_rad]
    z += [nav.flow_x_mps, nav.flow_y_mps] if use_flow else []
    expected = np.array(z) - h
    if not align:
        expected[3] = wrap_angle(expected[3])
    assert m == h.size
    np.testing.assert_allclose(innov[:m], expected, rtol=0, atol=1e-12)
    Hn = numeric_jacobian(lambda s: navdata_measurement(s, not align, use_flow), x)
    np.testing.assert_allclose(H[:m], Hn, rtol=0, atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(seed=seeds, use_flow=st.booleans())
def test_update_equals_the_dense_joseph_form(seed, use_flow):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, N) * SCALE
    P = random_spd(rng, N)
    nav = nav_update(rng, False, use_flow)
    H, innov, var = np.empty((MAX_ROWS, N)), np.empty(MAX_ROWS), np.empty(MAX_ROWS)
    m = measurement_rows(x, nav, H, innov, var)
    x_ref, P_ref = joseph_update(x, P, H[:m], np.diag(var[:m]), innov[:m])
    kalman_update(x, P, H, innov, var, m)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-9 * np.abs(P_ref).max())


@settings(max_examples=100, deadline=None)
@given(
    seed=seeds,
    n_sub=st.integers(0, 4),
    h_s=st.floats(0.005, 0.05),
    flying=st.booleans(),
    align=st.booleans(),
    use_flow=st.booleans(),
)
def test_step_equals_the_textbook_ekf(seed, n_sub, h_s, flying, align, use_flow):
    """predict: F P F' + G Q G' + D with F, G by finite differences; then the pad alignment (yaw
    reset) and the dense Joseph update."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, N) * SCALE
    P = random_spd(rng, N)
    u = rng.uniform(-0.9, 0.9, 4)
    nav = nav_update(rng, align, use_flow)
    x_ref, P_ref = x.copy(), P.copy()
    q_u = PARAMS["q_fly"][0] if flying else PARAMS["q_hover"][0]
    process = np.diag(PARAMS["process_var"][0]) * h_s / PARAMS["integration_time_s"][0]
    for _ in range(n_sub):
        F = numeric_jacobian(lambda s: run_transition(s, u, h_s)[0], x_ref)
        G = numeric_jacobian(lambda v, x0=x_ref: run_transition(x0, v, h_s)[0], u)
        x_ref = run_transition(x_ref, u, h_s)[0]
        P_ref = F @ P_ref @ F.T + G @ np.diag(q_u) @ G.T + process
    if align:
        P_ref[YAW, :] = P_ref[:, YAW] = 0.0
        P_ref[YAW, YAW] = nav.align_yaw_var
        x_ref[YAW] = nav.pad_yaw_rad
    h = navdata_measurement(x_ref, not align, use_flow)
    H = numeric_jacobian(lambda s: navdata_measurement(s, not align, use_flow), x_ref)
    z = [nav.pitch_rad, nav.roll_rad, nav.altitude_m] + ([] if align else [nav.yaw_rad])
    z += [nav.flow_x_mps, nav.flow_y_mps] if use_flow else []
    innov = np.array(z) - h
    if not align:
        innov[3] = wrap_angle(innov[3])
    var = [nav.tilt_var, nav.tilt_var, nav.altitude_var] + ([] if align else [nav.yaw_var])
    var += [nav.flow_var, nav.flow_var] if use_flow else []
    x_ref, P_ref = joseph_update(x_ref, P_ref, H, np.diag(var), innov)
    coef = step_coefficients(VEHICLE, h_s)
    step(x, P, PARAMS, coef, tuple(Prediction(n_sub, h_s, tuple(u), flying)), tuple(nav))
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-6 * np.abs(P_ref).max())


def random_flight(rng):
    """(time, navdata or None, command): landed, take-off, a flight with random (also saturating)
    commands, flow spikes, dropped navdata and long gaps, landing, landed again."""
    t = 0.0
    phases = [
        (FlightMode.LANDED, 1.0),
        (FlightMode.TAKING_OFF, 2.0),
        (FlightMode.HOVERING, 1.0),
        (FlightMode.FLYING, 6.0),
        (FlightMode.LANDING, 2.0),
        (FlightMode.LANDED, 1.0),
    ]
    cmd = DroneCommand()
    for mode, duration in phases:
        end = t + duration
        while t < end:
            t += 0.1 if rng.random() < 0.05 else (0.035 if rng.random() < 0.5 else 0.03)
            if rng.random() < 0.1:
                cmd = DroneCommand(*rng.uniform(-1.3, 1.3, 4))
            flow = rng.normal(0.0, 0.3, 2) * (10.0 if rng.random() < 0.05 else 1.0)
            yaw = wrap_angle(3.0 + 0.3 * t)
            nav = Navdata(
                t, mode, *rng.normal(0.0, 0.05, 2), yaw, 1.0 + rng.normal(0.0, 0.05), *flow, 90.0
            )
            yield t, (None if rng.random() < 0.1 else nav), cmd


@settings(max_examples=15, deadline=None)
@given(seed=seeds)
def test_covariance_stays_symmetric_positive_semidefinite_through_random_flights(seed):
    rng = np.random.default_rng(seed)
    est = PoseEstimator()
    est.start(
        0.0,
        Navdata(0.0, FlightMode.LANDED, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 90.0),
        (1, 2, 0, 0.5, 0, 0),
    )
    steps = 0
    for t, nav, cmd in random_flight(rng):
        est.step(t, nav, cmd)
        P = est.P
        assert np.all(np.isfinite(est.x))
        np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-14 * np.abs(P).max())
        # semi-definite to rounding: while landed, directions without process noise (e.g. the
        # vertical speed against the measured altitude) shrink to zero
        assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(P).max()
        assert abs(est.estimate().pose[3]) <= math.pi
        steps += 1
    assert steps > 300 and est.rejected_flow > 0
    assert est.P[PITCH, PITCH] < 1e-3  # and the tilt is measured, not just predicted
