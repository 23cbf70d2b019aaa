"""Localization EKF-SLAM: consistency (NEES) on a loop with drifting odometry, mapping and
refinement of unknown markers, gating, angle wrapping."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.agent.localization import (
    Localization,
    LocalizationConfig,
    observation_covariance,
    process_noise,
)
from imavctl.agent.localization_model import process_variances
from imavctl.geometry import compose, inverse, pose_difference
from imavctl.messages import MarkerObservation, MarkerObservations, OdometryEstimate
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import GeometricMarkerSensor

DT = 1.0 / 30.0


def _odom(t, pose):
    return OdometryEstimate(
        time_s=t,
        pose=tuple(float(v) for v in pose),
        velocity_mps=(0.0, 0.0, 0.0),
        yaw_rate_radps=0.0,
    )


def loop_path(n_steps):
    """One lap of an ellipse through the pole area (18 m in 60 s), yaw weaving around the tangent."""
    th = 2 * math.pi * np.arange(n_steps) / n_steps - math.pi / 2
    x, y = 4.0 + 2.0 * np.cos(th), 6.0 + 3.6 * np.sin(th)
    yaw = np.arctan2(3.6 * np.cos(th), -2.0 * np.sin(th)) + 0.6 * np.sin(3 * th)
    z = 1.4 + 0.1 * np.sin(2 * th)
    return np.stack([x, y, z, yaw, np.full_like(x, 0.02), np.full_like(x, -0.01)], axis=1)


def fly(arena, truth, seed, config=None):
    """Odometry with a 4 % scale error, 3 % noise and a 0.3 deg/s yaw bias; geometric sensor at 30 Hz."""
    sensor = GeometricMarkerSensor(arena, CameraModel())
    rng = np.random.default_rng(seed)
    loc = Localization(arena, tuple(truth[0]), config)
    odom = truth[0].copy()
    err, odo_err, nees = [], [], []
    for k in range(len(truth)):
        if k:
            inc = compose(inverse(truth[k - 1]), truth[k])
            d = math.hypot(inc[0], inc[1])
            inc[:2] = 1.04 * inc[:2] + rng.normal(0.0, 0.03 * d + 1e-4, 2)
            inc[3] += math.radians(0.3) * DT + rng.normal(0.0, 0.02 * abs(inc[3]) + 2e-4)
            odom = compose(odom, inc)
        loc.predict(_odom(k * DT, odom))
        loc.correct(sensor.observe(tuple(truth[k]), rng, k * DT))
        est = loc.estimate(k * DT)
        e = pose_difference(np.array(est.pose), truth[k])
        err.append(e)
        odo_err.append(pose_difference(odom, truth[k]))
        nees.append(float(e @ np.linalg.solve(est.covariance, e)))
    return loc, np.array(err), np.array(odo_err), np.array(nees)


@pytest.fixture(scope="module")
def loop_run(imav_arena):
    return fly(imav_arena, loop_path(1800), seed=1)


def test_bounded_error_while_odometry_drifts(loop_run):
    loc, err, odo_err, _ = loop_run
    rms_xy = math.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))
    odo_rms_xy = math.sqrt(np.mean(odo_err[:, 0] ** 2 + odo_err[:, 1] ** 2))
    yaw_rms_deg = math.degrees(math.sqrt(np.mean(err[:, 3] ** 2)))
    assert rms_xy < 0.12  # measured 0.07 m
    assert odo_rms_xy > 3.0 * rms_xy  # measured 0.57 m (1.2 m at the end)
    assert yaw_rms_deg < 3.0  # measured 1.7 deg
    assert math.sqrt(np.mean(err[:, 2] ** 2)) < 0.05
    assert loc.markers_used > 300 and loc.markers_rejected > 0


def test_filter_consistency_nees(loop_run):
    _, _, _, nees = loop_run
    # 6 dof: a consistent filter has mean NEES ~6 (measured 5.9); 99.9 % bound 22.46.
    assert 3.0 < nees.mean() < 10.0
    assert np.mean(nees > 22.46) < 0.03


def test_unknown_markers_mapped_and_converged(loop_run, imav_arena):
    loc, _, _, _ = loop_run
    est = loc.estimate(60.0)
    mapped = [lm for lm in est.landmarks if not lm.known]
    assert len(mapped) >= 3
    for lm in mapped:
        truth = np.array(imav_arena.marker_by_id[lm.marker_id].pose)
        e = pose_difference(np.array(lm.pose), truth)
        sigma = np.sqrt(np.diag(lm.covariance))
        assert np.linalg.norm(e[:3]) < 0.08, lm.marker_id  # measured <= 0.035 m
        assert abs(e[3]) < math.radians(3.0), lm.marker_id
        assert np.all(np.abs(e[:3]) < 4.0 * sigma[:3] + 0.01), lm.marker_id
    known = [lm for lm in est.landmarks if lm.known]
    assert len(known) == 16 and all(lm.covariance is None for lm in known)


def test_mapped_marker_refined_when_seen_again(imav_arena):
    # Hover 3.3 m in front of C8's south marker (37, unknown) with P1's known marker 9 in view,
    # starting 6 cm / 1 deg off: 37 is mapped on first sight and refined as it is seen again
    # (the original froze it), converging on the truth relative to the known marker.
    sensor = GeometricMarkerSensor(imav_arena, CameraModel())
    rng = np.random.default_rng(0)
    truth = np.array([5.9, 0.6, 1.4, math.pi / 2, 0.0, 0.0])
    loc = Localization(imav_arena, tuple(truth + np.array([0.05, -0.04, 0.0, 0.02, 0.0, 0.0])))
    sigmas, errors = [], []
    for k in range(90):
        loc.predict(_odom(k * DT, truth))
        obs = sensor.observe(tuple(truth), rng, k * DT)
        assert sorted(o.marker_id for o in obs.observations) == [9, 37]
        loc.correct(obs)
        pose, cov = _landmark_pose(loc, 37)
        sigmas.append(math.sqrt(cov[0, 0] + cov[1, 1]))
        errors.append(
            float(np.linalg.norm(pose[:3] - np.array(imav_arena.marker_by_id[37].pose)[:3]))
        )
    assert loc.obs_count[37] > 40
    assert sigmas[-1] < 0.3 * sigmas[0]  # measured 0.090 -> 0.015 m
    assert errors[-1] < 0.03 and errors[-1] < 0.7 * errors[0]  # measured 0.044 -> 0.014 m


def test_gating_rejects_a_flipped_observation(imav_arena):
    truth = np.array([1.2, 1.0, 1.5, math.pi / 2, 0.0, 0.0])
    loc = Localization(imav_arena, tuple(truth))
    z = compose(inverse(truth), np.array(imav_arena.marker_by_id[13].pose))
    bad = z.copy()
    bad[3] += math.radians(35.0)  # a planar-pose flip
    loc.correct(MarkerObservations(0.0, (MarkerObservation(13, tuple(bad), 2.0),)))
    assert loc.markers_rejected == 1 and loc.markers_used == 0
    assert np.allclose(loc.x[:6], truth)
    loc.correct(MarkerObservations(0.1, (MarkerObservation(13, tuple(z), 2.0),)))
    assert loc.markers_used == 1


def test_angle_wrapping_across_pi(imav_arena):
    # Facing -x at P2's east marker (16, yaw 0) from 3 m: truth yaw -179.5 deg, estimate starts at
    # +179 deg (given unwrapped as -181 deg). The innovation is 1.5 deg, not 358.5 deg.
    truth = np.array([4.4, 3.2, 1.5, math.radians(-179.5), 0.0, 0.0])
    loc = Localization(imav_arena, (4.4, 3.2, 1.5, math.radians(-181.0), 0.0, 0.0))
    assert loc.x[3] == pytest.approx(math.radians(179.0))
    z = compose(inverse(truth), np.array(imav_arena.marker_by_id[16].pose))
    for k in range(5):
        loc.correct(MarkerObservations(k * 0.1, (MarkerObservation(16, tuple(z), 2.8),)))
    assert loc.markers_used == 5 and loc.markers_rejected == 0
    assert abs(pose_difference(loc.x[:6], truth)[3]) < math.radians(0.3)
    assert -math.pi <= loc.x[3] < math.pi


def test_yaw_wraps_through_pi_on_prediction(imav_arena):
    loc = Localization(imav_arena, (0.0, 0.0, 1.0, math.radians(175.0), 0.0, 0.0))
    loc.predict(_odom(0.0, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)))
    loc.predict(_odom(0.1, (0.0, 0.0, 1.0, math.radians(10.0), 0.0, 0.0)))
    assert loc.x[3] == pytest.approx(math.radians(-175.0), abs=1e-9)


def _process_covariance(increment, cfg):
    var = np.empty(6)
    process_variances(np.asarray(increment, dtype=float), process_noise(cfg), var)
    return np.diag(var)


def _landmark_pose(loc, marker_id):
    slot = loc.slots[marker_id]
    return loc.x[slot : slot + 6].copy(), loc.P[slot : slot + 6, slot : slot + 6].copy()


def test_process_noise_scales_with_motion():
    cfg = LocalizationConfig()
    hover = _process_covariance(np.zeros(6), cfg)
    moving = _process_covariance(np.array([0.05, 0.0, 0.0, 0.02, 0.0, 0.0]), cfg)
    assert math.sqrt(hover[0, 0]) == pytest.approx(cfg.q_xy_floor_m)
    assert math.sqrt(moving[0, 0]) == pytest.approx(cfg.q_xy_floor_m + 0.05 * cfg.q_xy_per_m)
    assert math.sqrt(moving[3, 3]) == pytest.approx(
        cfg.q_yaw_floor_rad + 0.02 * cfg.q_yaw_per_rad + 0.05 * cfg.q_yaw_per_m
    )


def test_observation_covariance_grows_with_range_and_facing():
    cfg = LocalizationConfig()
    near = observation_covariance(np.array([1.0, 0.0, 0.0, math.pi, 0.0, 0.0]), 0.253, cfg)
    far = observation_covariance(np.array([4.0, 0.0, 0.0, math.pi, 0.0, 0.0]), 0.253, cfg)
    oblique = observation_covariance(
        np.array([4.0, 0.0, 0.0, math.pi + math.radians(60), 0.0, 0.0]), 0.253, cfg
    )
    # Depth sigma ~ floor + k r^2 / s: 0.0147 m at 1 m, 0.086 m at 4 m.
    assert math.sqrt(near[0, 0]) == pytest.approx(0.01 + 0.0012 / 0.253, rel=1e-9)
    assert math.sqrt(far[0, 0]) == pytest.approx(0.01 + 0.0012 * 16 / 0.253, rel=1e-9)
    assert far[1, 1] < far[0, 0]  # lateral tighter than depth
    assert oblique[0, 0] == pytest.approx(far[0, 0] * 4.0, rel=1e-6)  # 1 / cos(60 deg)^2


def test_flipped_first_view_is_reinitialised(imav_arena):
    # Marker 37 is first mapped from a flipped view (yaw +40 deg off); later exact views of it are
    # rejected by the gate until, after reinit_after_rejections frames, it is re-mapped correctly.
    truth = np.array([5.9, 0.6, 1.4, math.pi / 2, 0.0, 0.0])
    cfg = LocalizationConfig()
    loc = Localization(imav_arena, tuple(truth), cfg)
    z37 = compose(inverse(truth), np.array(imav_arena.marker_by_id[37].pose))
    z9 = compose(inverse(truth), np.array(imav_arena.marker_by_id[9].pose))
    flipped = z37.copy()
    flipped[3] += math.radians(40.0)
    loc.correct(MarkerObservations(0.0, (MarkerObservation(37, tuple(flipped), 3.3),)))
    assert abs(
        pose_difference(_landmark_pose(loc, 37)[0], np.array(imav_arena.marker_by_id[37].pose))[3]
    ) > math.radians(35)
    for k in range(cfg.reinit_after_rejections + 5):
        loc.predict(_odom(k * DT, truth))
        loc.correct(
            MarkerObservations(
                k * DT,
                (MarkerObservation(9, tuple(z9), 3.4), MarkerObservation(37, tuple(z37), 3.3)),
            )
        )
    assert loc.markers_rejected == cfg.reinit_after_rejections
    err = pose_difference(_landmark_pose(loc, 37)[0], np.array(imav_arena.marker_by_id[37].pose))
    assert abs(err[3]) < math.radians(1.0) and np.linalg.norm(err[:3]) < 0.02


_step = st.tuples(
    st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.05, 0.05), st.floats(-0.5, 0.5)
)


@settings(max_examples=40, deadline=None)
@given(start_yaw=st.floats(-10.0, 10.0), steps=st.lists(_step, min_size=1, max_size=25))
def test_property_predict_keeps_angles_wrapped_and_covariance_psd(imav_arena, start_yaw, steps):
    loc = Localization(imav_arena, (4.0, 5.0, 1.5, start_yaw, 0.0, 0.0))
    odom = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    loc.predict(_odom(0.0, odom))
    for k, (dx, dy, dz, dyaw) in enumerate(steps):
        odom = compose(odom, np.array([dx, dy, dz, dyaw, 0.0, 0.0]))
        loc.predict(_odom((k + 1) * DT, odom))
        assert all(-math.pi <= a < math.pi for a in loc.x[3:6])
        assert np.allclose(loc.P, loc.P.T, atol=1e-12)
        assert np.linalg.eigvalsh(loc.P).min() > 0.0
        assert (
            loc.P[0, 0] >= 0.05**2 and loc.P[3, 3] >= math.radians(2.0) ** 2 - 1e-12
        )  # Q only adds
