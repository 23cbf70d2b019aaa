"""The compiled IPPE-square solver against OpenCV's (tests/oracles/pnp.py) on random poses:
the same pose where one solution is clearly better, one of OpenCV's two where the planar
ambiguity makes both fit (the flip), and no pose for degenerate corners."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.geometry import rot_zyx
from imavctl.platform.camera import CameraModel, marker_object_points
from imavctl.platform.ippe_square import ippe_square
from tests.oracles.pnp import opencv_ippe_square

K = CameraModel().K


def _project(object_points, r_cm, t_cm, noise_px, rng):
    cam = object_points @ r_cm.T + t_cm
    px = np.empty((4, 2))
    px[:, 0] = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
    px[:, 1] = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
    return px + rng.normal(0.0, noise_px, (4, 2))


def _random_view(rng, size_m, distance_m, max_tilt_deg):
    """A marker in front of the camera: centre inside the image, tilted up to max_tilt_deg."""
    tilt = math.radians(max_tilt_deg)
    # the marker's z axis towards the camera (OpenCV's marker frame), then tilted and turned
    r_cm = rot_zyx(
        rng.uniform(-math.pi, math.pi), rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt)
    ) @ rot_zyx(0.0, 0.0, math.pi)
    x = rng.uniform(-0.3, 0.3) * distance_m
    y = rng.uniform(-0.15, 0.15) * distance_m
    return marker_object_points(size_m), r_cm, np.array([x, y, distance_m])


def _rot(rvec):
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0]


def _same_pose(rvec, tvec, pose, scale):
    """Rotations to 1e-7 (OpenCV's rotation vector near a half turn is only that accurate: the
    solver's is closer to the truth there, see the half-turn test), translations to 1e-9."""
    return np.allclose(_rot(rvec), _rot(pose[0]), atol=1e-7) and np.allclose(
        tvec, pose[1], rtol=0, atol=1e-9 * scale
    )


def _solve(object_points, image_points):
    out = np.empty((1, 2, 3, 1))
    ok = ippe_square(object_points[None], image_points[None], K, out)
    return bool(ok[0]), out[0, 0].ravel(), out[0, 1].ravel()


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    size_m=st.floats(0.05, 0.4),
    distance_m=st.floats(0.5, 8.0),
    noise_px=st.sampled_from([0.0, 0.3, 1.5]),
)
def test_matches_opencv_on_random_poses(seed, size_m, distance_m, noise_px):
    rng = np.random.default_rng(seed)
    obj, r_cm, t_cm = _random_view(rng, size_m, distance_m, 70.0)
    img = _project(obj, r_cm, t_cm, noise_px, rng)
    poses, errors = opencv_ippe_square(obj, img, K)
    ok, rvec, tvec = _solve(obj, img)
    assert ok == (len(poses) > 0)
    if not poses:
        return
    scale = 1.0 + np.abs(tvec).max()
    if len(errors) < 2 or abs(errors[0] - errors[1]) > 1e-4 * max(errors[0], 1e-3):
        # one solution clearly better: exactly OpenCV's choice
        assert _same_pose(rvec, tvec, poses[0], scale)
    else:  # both fit equally: one of the two (the flip)
        assert any(_same_pose(rvec, tvec, pose, scale) for pose in poses)
    if noise_px == 0.0:  # exact corners: the true pose, at least as closely as OpenCV
        assert np.abs(_rot(rvec) - r_cm).max() <= max(np.abs(_rot(poses[0][0]) - r_cm).max(), 1e-12)


def test_the_planar_flip_both_solutions_reproject_and_the_choice_is_opencvs():
    """Small, far, nearly frontal markers: the two IPPE rotations mirror each other about the
    line of sight; over many noisy views the solver follows OpenCV's pick every time."""
    rng = np.random.default_rng(7)
    flips = 0
    for _ in range(300):
        obj, r_cm, t_cm = _random_view(rng, 0.08, 6.0, 8.0)
        img = _project(obj, r_cm, t_cm, 0.5, rng)
        poses, _ = opencv_ippe_square(obj, img, K)
        ok, rvec, tvec = _solve(obj, img)
        assert ok and len(poses) == 2
        assert _same_pose(rvec, tvec, poses[0], 10.0)
        flips += not np.allclose(_rot(poses[0][0]), _rot(poses[1][0]), atol=1e-3)
    assert flips > 100  # the ambiguity was really exercised (two distinct rotations)


def test_batch_of_markers_and_degenerate_corners():
    rng = np.random.default_rng(3)
    views = [_random_view(rng, 0.2, d, 50.0) for d in (1.0, 2.5, 4.0)]
    obj = np.stack([v[0] for v in views])
    img = np.stack([_project(o, r, t, 0.2, rng) for o, r, t in views])
    img[1] = img[1, 0]  # all four corners on one pixel: no pose
    out = np.empty((3, 2, 3, 1))
    ok = ippe_square(obj, img, K, out)
    assert ok.tolist() == [True, False, True]
    for m in (0, 2):
        best = opencv_ippe_square(obj[m], img[m], K)[0][0]
        assert _same_pose(out[m, 0].ravel(), out[m, 1].ravel(), best, 5.0)


def test_half_turns_give_the_true_rotation():
    """Near a half turn (a marker facing the camera is about rot_x(pi) from it) the rotation
    vector comes from the diagonal of R, not its vanishing skew part: the pose is the true one
    (noise-free corners) and OpenCV's to its accuracy."""
    import cv2

    rng = np.random.default_rng(11)
    for delta in (0.0, 1e-9, 1e-6, 1e-3, 0.1):
        for _ in range(10):
            axis = rng.normal(size=3)
            axis[2] = 0.0  # a turn about an axis in the image plane: the marker faces the camera
            axis /= np.linalg.norm(axis)
            r_cm = cv2.Rodrigues(axis * (math.pi - delta))[0]
            obj = marker_object_points(0.25)
            img = _project(obj, r_cm, np.array([0.1, -0.05, 2.0]), 0.0, rng)
            poses, _ = opencv_ippe_square(obj, img, K)
            ok, rvec, tvec = _solve(obj, img)
            assert ok
            assert np.abs(_rot(rvec) - r_cm).max() < 1e-9
            tol = 1e-9 if delta >= 1e-3 else 1e-5  # OpenCV's own vector, that close to pi
            assert np.abs(tvec - [0.1, -0.05, 2.0]).max() < 1e-9
            assert np.abs(_rot(rvec) - _rot(poses[0][0])).max() < max(tol, 1e-7)
