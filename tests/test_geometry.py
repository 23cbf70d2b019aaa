import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.geometry import (
    body_to_world_xy,
    compose,
    compose_jacobians,
    euler_zyx,
    inverse,
    inverse_jacobian,
    matrix_to_pose,
    pose_difference,
    pose_to_matrix,
    rot_zyx,
    wrap_angle,
    wrap_angles,
    world_to_body_xy,
)

coord = st.floats(-20, 20, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
# keep pitch away from the ±90° gimbal singularity of ZYX angles, where no Jacobian exists
pitch = st.floats(-1.3, 1.3, allow_nan=False)
poses = st.tuples(coord, coord, coord, angle, pitch, angle).map(np.array)


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_is_idempotent_and_in_range(a):
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert wrap_angle(w) == w
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_handles_many_turns_unlike_the_original_single_step():
    assert math.isclose(wrap_angle(7 * math.pi + 0.1), -math.pi + 0.1, abs_tol=1e-9)
    assert np.allclose(wrap_angles(np.array([3 * math.pi, -5 * math.pi / 2])), [-math.pi, -math.pi / 2])


@given(poses)
def test_compose_with_inverse_is_identity(a):
    assert np.allclose(pose_difference(compose(a, inverse(a)), np.zeros(6)), 0.0, atol=1e-9)
    assert np.allclose(pose_difference(compose(inverse(a), a), np.zeros(6)), 0.0, atol=1e-9)


@given(poses, poses)
def test_compose_matches_matrix_product(a, b):
    expected = matrix_to_pose(pose_to_matrix(a) @ pose_to_matrix(b))
    assert np.allclose(pose_difference(compose(a, b), expected), 0.0, atol=1e-9)


@given(poses)
def test_euler_round_trip(a):
    yaw, p, roll = euler_zyx(rot_zyx(a[3], a[4], a[5]))
    assert np.allclose(pose_difference([0, 0, 0, yaw, p, roll], [0, 0, 0, *a[3:]]), 0.0, atol=1e-9)


def _numeric(f, x, eps=1e-6):
    jac = np.zeros((6, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        jac[:, k] = pose_difference(f(x + d), f(x - d)) / (2 * eps)
    return jac


@settings(max_examples=60)
@given(poses, poses)
def test_compose_jacobians_match_finite_differences(a, b):
    ja, jb = compose_jacobians(a, b)
    # tolerance relative to the entries' size: near the singularity the entries grow large
    assert np.allclose(ja, _numeric(lambda x: compose(x, b), a), atol=1e-4, rtol=1e-4)
    assert np.allclose(jb, _numeric(lambda x: compose(a, x), b), atol=1e-4, rtol=1e-4)


@settings(max_examples=60)
@given(poses)
def test_inverse_jacobian_matches_finite_differences(a):
    assert np.allclose(inverse_jacobian(a), _numeric(inverse, a), atol=1e-4, rtol=1e-4)


def test_frame_convention_yaw_90_faces_plus_y_and_positive_pitch_is_nose_down():
    r = rot_zyx(math.pi / 2, 0.0, 0.0)
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    nose = rot_zyx(0.0, 0.2, 0.0) @ [1, 0, 0]
    assert nose[2] < 0  # nose down
    right_side = rot_zyx(0.0, 0.0, 0.2) @ [0, -1, 0]
    assert right_side[2] < 0  # positive roll: right side down


@given(coord, coord, angle)
def test_body_world_rotation_round_trip(vx, vy, yaw):
    f, l = world_to_body_xy(vx, vy, yaw)
    x, y = body_to_world_xy(f, l, yaw)
    assert math.isclose(x, vx, abs_tol=1e-9) and math.isclose(y, vy, abs_tol=1e-9)
