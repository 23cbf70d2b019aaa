"""Geometric marker sensor: visibility rules, occlusion, camera-like noise (PnP) with numbers."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import projection

from imavctl.geometry import compose, inverse, pose_difference
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import GeometricMarkerSensor, MarkerSensorConfig

UP = math.pi / 2


@pytest.fixture(scope="module")
def sensor(imav_arena):
    return GeometricMarkerSensor(imav_arena, CameraModel())


def _visible(sensor, pose, occluders=None):
    mask, _ = sensor.visible(pose, occluders)[:2]
    return sorted(sensor.ids[mask].tolist())


def test_camera_mounting_optical_axis_is_body_x():
    cam = CameraModel()
    t = cam.T_body_camera_matrix
    assert (
        np.allclose(t[:3, 2], [1, 0, 0])
        and np.allclose(t[:3, 0], [0, -1, 0])
        and np.allclose(t[:3, 1], [0, 0, -1])
    )
    assert t[:3, 3] == pytest.approx([0.2, 0.0, 0.035])
    assert cam.hfov_deg == pytest.approx(59.1, abs=0.2) and cam.vfov_deg == pytest.approx(
        35.5, abs=0.2
    )


def test_visibility_from_take_off_pad(sensor):
    # From pad 1 at 1.5 m facing the wall: exactly the small window's four markers (3.5 m away).
    assert _visible(sensor, (6.8, -3.5, 1.5, UP, 0.0, 0.0)) == [5, 6, 7, 8]
    # Turned around: nothing in front.
    assert _visible(sensor, (6.8, -3.5, 1.5, -UP, 0.0, 0.0)) == []


def test_range_and_size_limits(sensor):
    # Marker 13 (P2 south face, 1.5 m high, facing -y) seen head-on through the big window.
    for dist, expected in [(0.8, True), (2.0, True), (4.8, True), (5.3, False), (0.6, False)]:
        pose = (1.2, 3.0 - dist, 1.5, UP, 0.0, 0.0)
        assert (13 in _visible(sensor, pose)) is expected, dist


def test_facing_limit(sensor):
    # 2.5 m from marker 13 at a growing angle off its normal; the drone looks at it.
    seen = []
    for angle_deg in (0, 30, 60, 75):
        a = math.radians(angle_deg)
        x, y = 1.2 - 2.5 * math.sin(a), 3.0 - 2.5 * math.cos(a)
        yaw = math.atan2(3.0 - y, 1.2 - x)
        seen.append(13 in _visible(sensor, (x, y, 1.5, yaw, 0.0, 0.0)))
    assert seen == [True, True, True, False]


def test_occlusion_by_pole_and_by_wall(sensor):
    # Marker 33 (C7 south) behind pole C8 from (4.2, 2.6); 0.6 m to the left the line clears C8.
    assert _visible(sensor, (4.2, 2.6, 1.4, math.atan2(4.0, 1.8), 0.0, 0.0)) == [37]
    assert 33 in _visible(sensor, (3.6, 2.6, 1.4, math.atan2(4.0, 2.4), 0.0, 0.0))
    # Through the big window at 1.5 m marker 13 is seen; at 0.3 m the ray hits the wall below it.
    assert 13 in _visible(sensor, (1.7, -2.0, 1.5, UP, 0.0, 0.0))
    assert 13 not in _visible(sensor, (1.7, -2.0, 0.3, UP, 0.0, 0.0))
    # An extra occluder (another drone as a sphere) in front of the camera blocks everything.
    blocker = np.array([[1.55, -1.0, 1.55, 0.3]])
    assert _visible(sensor, (1.7, -2.0, 1.5, UP, 0.0, 0.0), blocker) == []


def test_noise_free_measurement_is_exact(imav_arena):
    sensor = GeometricMarkerSensor(
        imav_arena, CameraModel(), MarkerSensorConfig(pixel_noise_px=0.0)
    )
    pose = np.array([4.2, 2.6, 1.4, math.atan2(4.0, 1.8), 0.03, -0.02])
    obs = sensor.observe(tuple(pose), np.random.default_rng(0), 1.0)
    assert [o.marker_id for o in obs.observations] == [37]
    truth = compose(inverse(pose), np.array(imav_arena.marker_by_id[37].pose))
    err = pose_difference(np.array(obs.observations[0].pose_in_drone), truth)
    assert np.max(np.abs(err[:3])) < 1e-6 and np.max(np.abs(err[3:])) < 1e-5
    assert obs.observations[0].range_m == pytest.approx(float(np.linalg.norm(truth[:3])), abs=1e-6)


def _error_stats(sensor, imav_arena, seed=3, n=2500):
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        pose = np.array(
            [
                rng.uniform(-1, 9),
                rng.uniform(-4, 12),
                rng.uniform(0.8, 2.0),
                rng.uniform(-math.pi, math.pi),
                0.0,
                0.0,
            ]
        )
        for ob in sensor.observe(tuple(pose), rng, 0.0).observations:
            truth = compose(inverse(pose), np.array(imav_arena.marker_by_id[ob.marker_id].pose))
            e = pose_difference(np.array(ob.pose_in_drone), truth)
            rows.append((float(np.linalg.norm(truth[:3])), float(np.linalg.norm(e[:3])), abs(e[3])))
    return np.array(rows)


def test_error_grows_with_range_and_flips_happen(sensor, imav_arena):
    stats = _error_stats(sensor, imav_arena)
    near = stats[stats[:, 0] < 2.0]
    far = stats[stats[:, 0] > 4.0]
    assert len(near) > 50 and len(far) > 50
    # 0.7 px corners: median position error ~1 cm near, several cm far (grows ~ range^2).
    assert np.median(near[:, 1]) < 0.015
    assert np.median(far[:, 1]) > 4.0 * np.median(near[:, 1])
    # Planar-pose flips (> 10 deg yaw error): rare close, common far.
    assert np.mean(near[:, 2] > math.radians(10)) < 0.02
    assert np.mean(far[:, 2] > math.radians(10)) > 0.10


def test_seeded_and_blur_dropout(sensor):
    pose = (6.8, -3.5, 1.5, UP, 0.0, 0.0)
    a = sensor.observe(pose, np.random.default_rng(7), 0.0)
    b = sensor.observe(pose, np.random.default_rng(7), 0.0)
    c = sensor.observe(pose, np.random.default_rng(8), 0.0)
    assert a == b and a != c
    assert (
        len(sensor.observe(pose, np.random.default_rng(1), 0.0, yaw_rate_radps=4.0).observations)
        == 0
    )
    kept = [
        len(sensor.observe(pose, np.random.default_rng(s), 0.0, yaw_rate_radps=2.5).observations)
        for s in range(50)
    ]
    # Drop probability at 2.5 rad/s is (2.5 - 1.5) / (3.5 - 1.5) = 0.5 of 4 markers.
    assert np.mean(kept) == pytest.approx(2.0, abs=0.4)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1.5, 9.5),
    y=st.floats(-4.5, 12.0),
    z=st.floats(0.5, 2.5),
    yaw=st.floats(-math.pi, math.pi),
    pitch=st.floats(-0.15, 0.15),
    roll=st.floats(-0.15, 0.15),
)
def test_property_noise_free_observations_are_exact(imav_arena, x, y, z, yaw, pitch, roll):
    """Whatever the pose, every noise-free observation is the true T_drone_marker (frames chain)."""
    sensor = GeometricMarkerSensor(
        imav_arena, CameraModel(), MarkerSensorConfig(pixel_noise_px=0.0)
    )
    pose = np.array([x, y, z, yaw, pitch, roll])
    for ob in sensor.observe(tuple(pose), np.random.default_rng(0), 0.0).observations:
        truth = compose(inverse(pose), np.array(imav_arena.marker_by_id[ob.marker_id].pose))
        err = pose_difference(np.array(ob.pose_in_drone), truth)
        assert np.max(np.abs(err[:3])) < 1e-5 and np.max(np.abs(err[3:])) < 1e-4
        # the range limits (0.5-5.5 m) are the camera's; the drone centre is 0.2 m behind it
        offset = float(np.linalg.norm(CameraModel().T_body_camera_matrix[:3, 3]))
        assert 0.5 - offset <= np.linalg.norm(truth[:3]) <= 5.5 + offset


def test_kernel_visibility_equals_the_textbook_rules_on_random_poses(imav_arena):
    """MarkerVisibility.visible against tests/oracles/projection.py (the same masks, corners to 1e-6 px) over
    random poses through the arena with and without drone occluders (spheres, or circles every
    third frame)."""
    sensor = GeometricMarkerSensor(imav_arena, CameraModel())
    rng = np.random.default_rng(11)
    seen = blocked_by_drones = 0
    for k in range(3000):
        pose = (
            rng.uniform(-1, 12),
            rng.uniform(-4, 14),
            rng.uniform(0.3, 2.8),
            rng.uniform(-math.pi, math.pi),
            rng.uniform(-0.3, 0.3),
            rng.uniform(-0.3, 0.3),
        )
        occ = None
        if k % 3:
            # other drones 0.5-3 m ahead of the camera, as spheres (or circles every third frame)
            ahead = rng.uniform(0.5, 3.0, (3, 1)) * np.array(
                [math.cos(pose[3]), math.sin(pose[3]), 0.0]
            )
            occ = np.c_[np.array(pose[:3]) + ahead + rng.normal(0, 0.3, (3, 3)), np.full(3, 0.35)]
            if k % 3 == 2:
                occ = occ[:, [0, 1, 3]]
        mask, uv = sensor.visible(pose, occ)[:2]
        want = projection.visible_markers(imav_arena, sensor.camera, sensor.config, pose, occ)
        assert np.flatnonzero(mask).tolist() == sorted(want), pose
        for i, corners in want.items():
            np.testing.assert_allclose(uv[i], corners, rtol=0, atol=1e-6)
        seen += len(want)
        if occ is not None:
            blocked_by_drones += int(sensor.visible(pose)[0].sum()) - len(want)
    # measured: 513 visible, 368 hidden by the drones
    assert seen > 300 and blocked_by_drones > 100


def test_camera_to_drone_marker_equals_the_homogeneous_product():
    import cv2

    from imavctl.geometry import matrix_to_pose
    from imavctl.platform.camera import R_MARKER_CVMARKER, camera_to_drone_marker

    cam = CameraModel()
    rng = np.random.default_rng(2)
    for _ in range(500):
        rvec, tvec = rng.normal(0, 1.5, 3), rng.uniform(-3, 3, 3) + np.array([0.0, 0.0, 3.0])
        t_cm = np.eye(4)
        t_cm[:3, :3] = cv2.Rodrigues(rvec.reshape(3, 1))[0] @ R_MARKER_CVMARKER.T
        t_cm[:3, 3] = tvec
        ref = matrix_to_pose(cam.T_body_camera_matrix @ t_cm)
        np.testing.assert_allclose(camera_to_drone_marker(cam, rvec, tvec), ref, rtol=0, atol=1e-12)
