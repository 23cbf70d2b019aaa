import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from imavctl.geometry import (
    body_to_world_xy,
    compose,
    compose_with_jacobians,
    euler_zyx,
    inverse,
    matrix_to_pose,
    pose_difference,
    pose_to_matrix,
    rot_zyx,
    world_to_body_xy,
    wrap_angle,
    wrap_angles,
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
    assert np.allclose(
        wrap_angles(np.array([3 * math.pi, -5 * math.pi / 2])), [-math.pi, -math.pi / 2]
    )


@settings(deadline=None)  # the first call compiles the kernels
@given(poses)
def test_compose_with_inverse_is_identity(a):
    assert np.allclose(pose_difference(compose(a, inverse(a)), np.zeros(6)), 0.0, atol=1e-9)
    assert np.allclose(pose_difference(compose(inverse(a), a), np.zeros(6)), 0.0, atol=1e-9)


@settings(deadline=None)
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


@settings(max_examples=60, deadline=None)
@given(poses, poses)
def test_compose_jacobians_match_finite_differences(a, b):
    _, ja, jb = compose_with_jacobians(a, b)
    # tolerance relative to the entries' size: near the singularity the entries grow large
    assert np.allclose(ja, _numeric(lambda x: compose(x, b), a), atol=1e-4, rtol=1e-4)
    assert np.allclose(jb, _numeric(lambda x: compose(a, x), b), atol=1e-4, rtol=1e-4)


def test_frame_convention_yaw_90_faces_plus_y_and_positive_pitch_is_nose_down():
    r = rot_zyx(math.pi / 2, 0.0, 0.0)
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    nose = rot_zyx(0.0, 0.2, 0.0) @ [1, 0, 0]
    assert nose[2] < 0  # nose down
    right_side = rot_zyx(0.0, 0.0, 0.2) @ [0, -1, 0]
    assert right_side[2] < 0  # positive roll: right side down


@given(coord, coord, angle)
def test_body_world_rotation_round_trip(vx, vy, yaw):
    fwd, left = world_to_body_xy(vx, vy, yaw)
    x, y = body_to_world_xy(fwd, left, yaw)
    assert math.isclose(x, vx, abs_tol=1e-9) and math.isclose(y, vy, abs_tol=1e-9)


# --- the scalar compose / inverse / Jacobians against the matrix-product formulation they replaced
def _ref_compose(a, b):
    ra, rb = rot_zyx(a[3], a[4], a[5]), rot_zyx(b[3], b[4], b[5])
    position = np.asarray(a[:3]) + ra @ np.asarray(b[:3])
    return np.array([*position, *euler_zyx(ra @ rb)])


def _ref_inverse(a):
    ra = rot_zyx(a[3], a[4], a[5])
    return np.array([*(-ra.T @ np.asarray(a[:3])), *euler_zyx(ra.T)])


def _ref_drot(yaw, pitch, roll):
    cy, sy, cp, sp, cr, sr = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    drz = np.array([[-sy, -cy, 0.0], [cy, -sy, 0.0], [0.0, 0.0, 0.0]])
    dry = np.array([[-sp, 0.0, cp], [0.0, 0.0, 0.0], [-cp, 0.0, -sp]])
    drx = np.array([[0.0, 0.0, 0.0], [0.0, -sr, -cr], [0.0, cr, -sr]])
    return drz @ ry @ rx, rz @ dry @ rx, rz @ ry @ drx


def _ref_euler_jac(r):
    jac = np.zeros((3, 9))
    n_yaw = r[0, 0] ** 2 + r[1, 0] ** 2
    n_roll = r[2, 1] ** 2 + r[2, 2] ** 2
    jac[0, 0], jac[0, 3] = -r[1, 0] / n_yaw, r[0, 0] / n_yaw
    jac[1, 6] = -1.0 / math.sqrt(max(1e-300, 1.0 - r[2, 0] ** 2))
    jac[2, 7], jac[2, 8] = r[2, 2] / n_roll, -r[2, 1] / n_roll
    return jac


def _ref_compose_jacobians(a, b):
    ra, rb = rot_zyx(a[3], a[4], a[5]), rot_zyx(b[3], b[4], b[5])
    dra, drb = _ref_drot(a[3], a[4], a[5]), _ref_drot(b[3], b[4], b[5])
    ej = _ref_euler_jac(ra @ rb)
    ja, jb = np.zeros((6, 6)), np.zeros((6, 6))
    ja[:3, :3], jb[:3, :3] = np.eye(3), ra
    for k in range(3):
        ja[:3, 3 + k] = dra[k] @ np.asarray(b[:3])
        ja[3:, 3 + k] = ej @ (dra[k] @ rb).reshape(9)
        jb[3:, 3 + k] = ej @ (ra @ drb[k]).reshape(9)
    return ja, jb


def _assert_same_pose(p, q, atol=1e-12):
    """Positions to ``atol``; angles to ``atol`` modulo 2 pi (yaw -pi and +pi are one heading:
    which one comes out of atan2 at the branch cut is a signed zero's choice)."""
    np.testing.assert_allclose(p[:3], q[:3], rtol=0, atol=atol)
    for k in range(3, 6):
        assert abs(math.remainder(float(p[k]) - float(q[k]), 2.0 * math.pi)) <= atol, (k, p, q)


@settings(max_examples=300, deadline=None)
@given(poses, poses)
# pitches adding past pi/2: the result's yaw sits on atan2's branch cut (CI found it)
@example(np.array([0.0, 0.0, 0.0, -0.0, 1.0, -0.0]), np.array([0.0, 0.0, 0.0, -0.0, 1.0, 0.0]))
def test_scalar_compose_and_jacobians_equal_the_matrix_product_formulation(a, b):
    """The scalar rewrite (for speed) must give the old matrix-product results to 1e-12."""
    _assert_same_pose(compose(a, b), _ref_compose(a, b))
    _assert_same_pose(compose(tuple(a), list(b)), _ref_compose(a, b))
    _assert_same_pose(inverse(a), _ref_inverse(a))
    _, ja, jb = compose_with_jacobians(a, b)
    ra, rb = _ref_compose_jacobians(a, b)
    scale = max(1.0, float(np.abs(ra).max()), float(np.abs(rb).max()))
    np.testing.assert_allclose(ja, ra, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(jb, rb, rtol=0, atol=1e-12 * scale)


def test_compose_reads_the_first_six_entries_of_a_longer_state():
    state = np.array([1.0, 2.0, 3.0, 0.3, 0.2, 0.1, 9.0, 9.0])
    b = np.array([0.5, -0.2, 0.1, -0.4, 0.05, 0.3])
    np.testing.assert_allclose(compose(state, b), _ref_compose(state[:6], b), rtol=0, atol=1e-12)
    assert compose_with_jacobians(state, b)[1].shape == (6, 6)


wide_angle = st.floats(-20.0, 20.0, allow_nan=False)
wide_poses = st.tuples(coord, coord, coord, wide_angle, pitch, wide_angle).map(np.array)


_edges = st.sampled_from(
    [math.pi, -math.pi, 3 * math.pi, -3 * math.pi, np.nextafter(math.pi, 0.0), -1e-300, 0.0]
)


@settings(deadline=None)
@given(st.one_of(st.floats(-1e6, 1e6, allow_nan=False), _edges))
def test_the_three_wrap_forms_agree_bit_for_bit_on_one_range(a):
    from imavctl.geometry import wrap_angle_k

    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert wrap_angle_k(a) == w
    assert wrap_angles(np.array([a, a]))[1] == w
    assert float(wrap_angles(a)) == w


@settings(max_examples=200, deadline=None)
@given(wide_poses)
def test_pose_to_matrix_equals_rotation_and_translation_blocks(a):
    expected = np.eye(4)
    expected[:3, :3] = rot_zyx(a[3], a[4], a[5])
    expected[:3, 3] = a[:3]
    assert np.array_equal(pose_to_matrix(a), expected)
    assert np.array_equal(pose_to_matrix(tuple(a.tolist())), expected)
