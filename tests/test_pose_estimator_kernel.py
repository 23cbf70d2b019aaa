"""The compiled EKF step (_step_k) against the numpy reference (transition, _predict, _correct).

The reference is the documented model; the kernel must give the same numbers (to rounding: the
summation order differs) through every flight mode, the pad alignment, flow rejection, missing
navdata and sub-stepped gaps, and for arbitrary states and commands.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.agent.pose_estimator import N, PoseEstimator, _transition_k
from imavctl.messages import DroneCommand, FlightMode, Navdata


def pair() -> tuple[PoseEstimator, PoseEstimator]:
    kernel, reference = PoseEstimator(), PoseEstimator()
    reference.use_kernel = False
    return kernel, reference


def assert_same(a: PoseEstimator, b: PoseEstimator, tol: float = 1e-9) -> None:
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=tol)
    np.testing.assert_allclose(a.P, b.P, rtol=0, atol=tol)
    assert a.rejected_flow == b.rejected_flow
    assert a._yaw_offset == b._yaw_offset


def script(rng: np.random.Generator):
    """(time, navdata or None, command): landed on the pad, take-off, a flight with random (also
    saturating) commands, flow spikes, dropped navdata and long gaps, landing, landed again."""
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
            nav = Navdata(
                t,
                mode,
                *rng.normal(0.0, 0.05, 2),
                math.remainder(3.0 + 0.3 * t, 2 * math.pi),
                1.0 + rng.normal(0.0, 0.05),
                *flow,
                90.0,
            )
            yield t, (None if rng.random() < 0.1 else nav), cmd


def test_kernel_matches_reference_through_every_mode():
    rng = np.random.default_rng(7)
    kernel, reference = pair()
    first = Navdata(0.0, FlightMode.LANDED, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 90.0)
    for est in (kernel, reference):
        est.start(0.0, first, (1.0, -2.0, 0.0, 0.5, 0.0, 0.0))
    steps = 0
    for t, nav, cmd in script(rng):
        a, b = kernel.step(t, nav, cmd), reference.step(t, nav, cmd)
        assert_same(kernel, reference)
        assert a.time_s == b.time_s
        np.testing.assert_allclose(a.pose, b.pose, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.velocity_mps, b.velocity_mps, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.covariance_xyz_yaw, b.covariance_xyz_yaw, rtol=0, atol=1e-9)
        steps += 1
    assert steps > 300
    assert kernel.rejected_flow > 0  # the script did exercise the rejection
    assert abs(kernel.x[0]) > 0.01  # and the flight moved the estimate


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    x0=st.lists(finite, min_size=N, max_size=N),
    u=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    h=st.floats(0.001, 0.2),
)
def test_transition_kernel_matches_reference(x0, u, h):
    est = PoseEstimator()
    state = np.array(x0) * np.array([5, 5, 3, 4, 0.3, 0.3, 1, 3, 1, 3, 2, 2])
    x1, F, G = est.transition(state, tuple(u), h)
    xk, Fk, Gk = np.empty(N), np.empty((N, N)), np.empty((N, 4))
    _transition_k(state, np.array(u), h, est._coefficients(h)[7], est._params, xk, Fk, Gk)
    np.testing.assert_allclose(xk, x1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Fk, F, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Gk, G, rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    mode=st.sampled_from(list(FlightMode)),
    prev_mode=st.sampled_from(list(FlightMode)),
    gap=st.floats(0.0, 0.3),
    has_nav=st.booleans(),
)
def test_one_step_from_a_random_state_matches_reference(seed, mode, prev_mode, gap, has_nav):
    rng = np.random.default_rng(seed)
    kernel, reference = pair()
    A = rng.normal(0.0, 0.1, (N, N))
    P = A @ A.T + 1e-4 * np.eye(N)
    x = rng.normal(0.0, 0.5, N)
    nav = Navdata(
        gap,
        mode,
        *rng.normal(0.0, 0.1, 2),
        rng.uniform(-4.0, 4.0),
        1.0 + rng.normal(0.0, 0.1),
        *rng.normal(0.0, 1.5, 2),
        90.0,
    )
    cmd = DroneCommand(*rng.uniform(-1.5, 1.5, 4))
    for est in (kernel, reference):
        est.start(0.0, nav, (0.0, 0.0, 0.0, 1.0, 0.0, 0.0))
        est.x[:], est.P = x, P.copy()
        est._mode = prev_mode
        est._aligning = prev_mode is FlightMode.LANDED
        est.step(gap, nav if has_nav else None, cmd)
    assert_same(kernel, reference, tol=1e-9)
