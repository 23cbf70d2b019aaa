"""The agent's video-lag compensation (agent/video_lag.py): a view captured ``lag`` ago, moved
by the odometry's motion since, is the view from the current pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.agent.video_lag import VideoLag
from imavctl.geometry import compose, inverse
from imavctl.messages import MarkerObservation, MarkerObservations, OdometryEstimate

MARKER_WORLD = np.array([3.0, 1.0, 1.4, -1.2, 0.0, 0.0])


def _pose(t_s: float, v: tuple[float, float, float], yaw_rate: float) -> np.ndarray:
    """A drone flying straight at velocity v (m/s) while it turns at yaw_rate (rad/s)."""
    return np.array([v[0] * t_s, v[1] * t_s, 1.5 + v[2] * t_s, 0.3 + yaw_rate * t_s, 0.05, -0.02])


def _view(pose: np.ndarray) -> MarkerObservation:
    z = compose(inverse(pose), MARKER_WORLD)
    return MarkerObservation(7, tuple(z.tolist()), float(np.linalg.norm(z[:3])))  # type: ignore[arg-type]


def _odometry(t_s: float, pose: np.ndarray) -> OdometryEstimate:
    return OdometryEstimate(t_s, tuple(pose.tolist()), (0.0, 0.0, 0.0), 0.0)  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(
    lag_s=st.floats(0.034, 0.3),  # the capture before the latest odometry sample
    vx=st.floats(-1.5, 1.5),
    vy=st.floats(-1.5, 1.5),
    vz=st.floats(-0.3, 0.3),
    yaw_rate=st.floats(-2.0, 2.0),
    phase=st.floats(0.0, 1.0),
)
def test_a_late_view_becomes_the_view_from_the_current_pose(lag_s, vx, vy, vz, yaw_rate, phase):
    lag = VideoLag(lag_s)
    dt = 1.0 / 30.0
    now_s = 2.0 + phase * dt  # the capture time falls between two odometry samples
    for k in range(int(now_s / dt) + 1):
        lag.record(_odometry(k * dt, _pose(k * dt, (vx, vy, vz), yaw_rate)))
    last_s = int(now_s / dt) * dt
    captured = _view(_pose(now_s - lag_s, (vx, vy, vz), yaw_rate))
    out = lag.compensate(MarkerObservations(now_s, (captured,)))
    # the latest odometry pose is at last_s: the view comes out as seen from there
    want = _view(_pose(last_s, (vx, vy, vz), yaw_rate))
    got = out.observations[0]
    assert got.marker_id == 7 and got.range_m == captured.range_m  # the capture's range
    np.testing.assert_allclose(got.pose_in_drone[:3], want.pose_in_drone[:3], atol=1e-9)
    diff = np.array(got.pose_in_drone[3:]) - np.array(want.pose_in_drone[3:])
    np.testing.assert_allclose(np.angle(np.exp(1j * diff)), 0.0, atol=1e-9)


def test_without_motion_or_history_the_views_are_unchanged():
    lag = VideoLag(0.075)
    view = _view(_pose(0.0, (0.0, 0.0, 0.0), 0.0))
    obs = MarkerObservations(1.0, (view,))
    assert lag.compensate(obs) is obs  # no history yet
    for k in range(40):
        lag.record(_odometry(k / 30.0, _pose(0.0, (0.0, 0.0, 0.0), 0.0)))
    assert lag.compensate(obs) is obs  # hovering: nothing moved
    assert lag.compensate(MarkerObservations(0.01, (view,))) is not None
    old = MarkerObservations(-5.0, (view,))
    assert lag.compensate(old) is old  # captured before the history


def test_history_is_bounded_and_a_clock_jump_back_resets_it():
    lag = VideoLag(0.075, history_s=0.5)
    for k in range(300):
        lag.record(_odometry(k / 30.0, _pose(k / 30.0, (1.0, 0.0, 0.0), 0.0)))
    assert lag.pose_at(300 / 30.0 - 0.4) is not None
    assert lag.pose_at(300 / 30.0 - 0.6) is None
    lag.record(_odometry(1.0, _pose(1.0, (1.0, 0.0, 0.0), 0.0)))
    assert lag.pose_at(1.0) is not None and lag.pose_at(5.0) is None


def test_interpolated_yaw_takes_the_short_way_round():
    lag = VideoLag(0.05)
    lag.record(_odometry(0.0, np.array([0, 0, 1, math.pi - 0.1, 0, 0])))
    lag.record(_odometry(0.1, np.array([0, 0, 1, -math.pi + 0.1, 0, 0])))
    mid = lag.pose_at(0.05)
    assert mid is not None and abs(abs(mid[3]) - math.pi) < 1e-9


def test_the_lag_must_be_positive():
    with pytest.raises(ValueError):
        VideoLag(0.0)
