"""Compiled marker-sensor kernels against textbook rules and OpenCV (tests/oracles/projection.py).

Random poses through the arena rarely put a window edge, a pole or another drone on the line of
sight, so these tests aim the camera at a chosen marker from inside its visibility cone: nearly
every frame then has candidates whose fate is decided by occlusion (poles, solid wall, window
openings, drones)."""

import math

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from oracles import projection

from imavctl.geometry import matrix_to_pose
from imavctl.planning.visibility import best_view_yaw
from imavctl.platform.camera import (
    R_MARKER_CVMARKER,
    CameraModel,
    pnp_to_drone_markers,
)
from imavctl.sim.marker_sensor import GeometricMarkerSensor


@pytest.fixture(scope="module")
def sensor(imav_arena):
    return GeometricMarkerSensor(imav_arena, CameraModel())


@pytest.fixture(scope="module")
def open_sensor(imav_arena):
    """The same sensor without poles and walls: what it sees is what occlusion could hide."""
    s = GeometricMarkerSensor(imav_arena, CameraModel())
    s._circles_packed = np.zeros((0, 3))
    s._walls_packed = np.zeros((0, 11))
    return s


def _aimed_pose(sensor, marker, dist_m, off_normal_rad, elev_rad, aim_err, pitch, roll):
    """A drone pose dist_m from marker's centre, off_normal_rad around its normal (in the plane)
    and elev_rad above it, looking at it (yaw), with a yaw error aim_err and small tilts."""
    c, n = sensor.centres[marker], sensor.normals[marker]
    heading = math.atan2(n[1], n[0]) + off_normal_rad
    p = c + dist_m * np.array(
        [
            math.cos(heading) * math.cos(elev_rad),
            math.sin(heading) * math.cos(elev_rad),
            math.sin(elev_rad),
        ]
    )
    yaw = math.atan2(c[1] - p[1], c[0] - p[0]) + aim_err
    return (float(p[0]), float(p[1]), float(p[2]), yaw, pitch, roll)


def _drones_on_the_way(pose, target, rng, count):
    """count drone spheres near the line camera -> target (some block it, some do not)."""
    p, t = np.array(pose[:3]), np.asarray(target)
    s = rng.uniform(0.15, 0.95, (count, 1))
    centres = p + s * (t - p) + rng.normal(0.0, 0.35, (count, 3))
    return np.c_[centres, np.full(count, 0.3)]


def _check_equal(sensor, pose, occ):
    """The kernel's mask and corners against the textbook rules (tests/oracles/projection.py)."""
    m_k, uv_k = sensor.visible(pose, occ)[:2]
    want = projection.visible_markers(sensor.arena, sensor.camera, sensor.config, pose, occ)
    assert np.flatnonzero(m_k).tolist() == sorted(want), (pose, occ)
    for k, uv in want.items():
        np.testing.assert_allclose(uv_k[k], uv, rtol=0, atol=1e-6)
    return m_k


def test_kernel_equals_the_textbook_rules_when_aimed_at_markers(sensor, open_sensor):
    rng = np.random.default_rng(5)
    n_markers = len(sensor.ids)
    visible = hidden_by_scene = hidden_by_drones = 0
    for k in range(3000):
        marker = k % n_markers
        pose = _aimed_pose(
            sensor,
            marker,
            rng.uniform(0.4, 6.0),
            rng.uniform(-1.3, 1.3),
            rng.uniform(-0.4, 0.4),
            rng.normal(0, 0.2),
            rng.uniform(-0.2, 0.2),
            rng.uniform(-0.2, 0.2),
        )
        occ = None
        if k % 2:
            occ = _drones_on_the_way(pose, sensor.centres[marker], rng, int(rng.integers(1, 5)))
            if k % 4 == 3:
                occ = np.ascontiguousarray(occ[:, [0, 1, 3]])  # drones as circles
        m = _check_equal(sensor, pose, occ)
        unoccluded = open_sensor.visible(pose)[0]
        alone = sensor.visible(pose)[0]
        visible += int(m.sum())
        hidden_by_scene += int(unoccluded.sum() - alone.sum())
        hidden_by_drones += int(alone.sum() - m.sum())
    # Occlusion is exercised: by poles/walls (alone < unoccluded) and by drones (m < alone).
    assert visible > 1500 and hidden_by_scene > 300 and hidden_by_drones > 300, (
        visible,
        hidden_by_scene,
        hidden_by_drones,
    )


def test_kernel_equals_the_textbook_rules_through_the_windows(sensor, imav_arena):
    """Rays through the window openings, on and near their edges (the only place where the
    window rule decides)."""
    rng = np.random.default_rng(9)
    through = blocked = 0
    for wall in imav_arena.walls:
        (ax, ay), (bx, by) = wall.start, wall.end
        length = math.hypot(bx - ax, by - ay)
        ux, uy = (bx - ax) / length, (by - ay) / length
        for w in wall.windows:
            for _ in range(800):
                along = rng.uniform(w.from_m - 0.3, w.to_m + 0.3)
                height = rng.uniform(w.bottom_m - 0.3, w.top_m + 0.3)
                side = rng.choice([-1.0, 1.0])
                back = rng.uniform(0.5, 3.0)
                # camera behind the wall, looking through the point (along, height) of the wall
                wx, wy = ax + ux * along, ay + uy * along
                px, py = (
                    wx - side * uy * back + rng.normal(0, 0.5),
                    wy + side * ux * back + rng.normal(0, 0.5),
                )
                pz = height + rng.normal(0, 0.3)
                yaw = math.atan2(wy - py, wx - px)
                pitch = -math.atan2(height - pz, math.hypot(wx - px, wy - py)) * 0.5
                pose = (px, py, pz, yaw, pitch, rng.uniform(-0.1, 0.1))
                m = _check_equal(sensor, pose, None)
                through += int(m.sum())
                blocked += int(len(m) - m.sum())
    assert through > 200 and blocked > 200, (through, blocked)


@settings(max_examples=300, deadline=None)
@given(
    marker=st.integers(0, 39),
    dist=st.floats(0.3, 6.5),
    off_normal=st.floats(-1.5, 1.5),
    elev=st.floats(-0.6, 0.6),
    aim_err=st.floats(-0.6, 0.6),
    pitch=st.floats(-0.3, 0.3),
    roll=st.floats(-0.3, 0.3),
    drone=st.none()
    | st.tuples(
        st.floats(0.05, 0.95),
        st.floats(-0.5, 0.5),
        st.floats(-0.5, 0.5),
        st.floats(0.05, 0.5),
        st.booleans(),
    ),
)
def test_property_kernel_equals_the_textbook_rules(
    sensor, marker, dist, off_normal, elev, aim_err, pitch, roll, drone
):
    """Any pose aimed near a marker, with or without a drone (sphere or circle) near the line."""
    marker %= len(sensor.ids)
    pose = _aimed_pose(sensor, marker, dist, off_normal, elev, aim_err, pitch, roll)
    occ = None
    if drone is not None:
        s, ox, oy, r, as_sphere = drone
        c = np.array(pose[:3]) + s * (sensor.centres[marker] - np.array(pose[:3])) + [ox, oy, 0.0]
        occ = np.array([[c[0], c[1], c[2], r]]) if as_sphere else np.array([[c[0], c[1], r]])
    _check_equal(sensor, pose, occ)


def test_kernel_takes_any_pose_and_occluder_form(sensor):
    """Pose as a tuple or a numpy array, occluders as a non-contiguous view or an empty array:
    the same answer as the textbook rules."""
    pose = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)
    base = _check_equal(sensor, pose, None)
    assert base.sum() == 4
    assert np.array_equal(sensor.visible(np.array(pose))[0], base)
    assert np.array_equal(sensor.visible(pose, np.zeros((0, 4)))[0], base)
    wide = np.array([[6.8, -2.5, 1.5, 9.0, 0.4]])  # a sphere in columns 0, 1, 2, 4 (strided view)
    view = wide[:, [0, 1, 2, 4]][:, :]
    strided = np.zeros((1, 8))[:, ::2]
    strided[:] = view
    assert not strided.flags.c_contiguous
    assert np.array_equal(sensor.visible(pose, strided)[0], _check_equal(sensor, pose, view))
    assert sensor.visible(pose, strided)[0].sum() == 0  # the sphere hides all four


def test_pnp_to_drone_markers_equals_cv2_rodrigues_and_the_homogeneous_product():
    cam = CameraModel()
    t_bc = np.ascontiguousarray(cam.T_body_camera_matrix)
    rng = np.random.default_rng(4)
    rvecs = [rng.normal(0, 1.5, 3) for _ in range(1000)]
    rvecs += [
        rng.normal(0, 1e-9, 3),
        np.zeros(3),
        np.array([math.pi, 0.0, 0.0]),
        np.array([0.0, 0.0, -3.0]),
    ]
    tvecs = [rng.uniform(-3, 3, 3) + np.array([0.0, 0.0, 3.0]) for _ in rvecs]
    out = pnp_to_drone_markers(
        np.stack([np.stack([r, t]) for r, t in zip(rvecs, tvecs)]).reshape(-1, 2, 3, 1), t_bc
    )
    assert out.shape == (len(rvecs), 7)
    for rvec, tvec, got in zip(rvecs, tvecs, out):
        t_cm = np.eye(4)
        t_cm[:3, :3] = cv2.Rodrigues(np.reshape(rvec, (3, 1)))[0] @ R_MARKER_CVMARKER.T
        t_cm[:3, 3] = tvec
        ref = matrix_to_pose(t_bc @ t_cm)
        np.testing.assert_allclose(got[:3], ref[:3], rtol=0, atol=1e-12)
        # angles to 1e-11 except at the +-pi wrap of yaw/roll (the same angle)
        d = (got[3:6] - ref[3:]) % (2 * math.pi)
        np.testing.assert_allclose(np.minimum(d, 2 * math.pi - d), 0.0, atol=1e-11)
        assert got[6] == pytest.approx(float(np.linalg.norm(ref[:3])), abs=1e-12)


def _angle_gap(a, b) -> float:
    d = (np.asarray(a) - np.asarray(b)) % (2 * math.pi)
    return float(np.max(np.minimum(d, 2 * math.pi - d)))


@pytest.mark.parametrize("noise_px", [0.0, 0.7])
def test_observe_measures_the_true_pose_and_fits_the_corners_as_opencv_does(imav_arena, noise_px):
    """observe() (the compiled IPPE-square solver) against independent references, with blur
    drop-out, on the same random draws in the same order (so the same markers):

    - exact corners: every pose is the ground truth T_drone_marker (arena marker pose and true
      drone pose, tests/oracles/projection.py) to 1e-9 m and rad;
    - noisy corners: each pose reprojects onto the noisy corners (textbook pinhole) no worse
      than OpenCV's solvePnP(SOLVEPNP_IPPE_SQUARE) does (+1e-6 px), and it is OpenCV's pose to
      1e-9 m and 1e-6 rad unless both of the planar ambiguity's solutions fit equally well (the
      flip; then either). OpenCV's rotation vector is only good to ~1e-8 near the half turn at
      which every facing marker is seen (tests/test_ippe_square.py), so no tighter agreement with
      it is meaningful; the ground truth is the check of the pose itself.
    The corners come from MarkerVisibility.visible (the oracle's own corners differ in the last bits)."""
    from imavctl.sim.marker_sensor import MarkerSensorConfig

    config = MarkerSensorConfig(pixel_noise_px=noise_px)
    sensor = GeometricMarkerSensor(imav_arena, CameraModel(), config)
    rng_pose = np.random.default_rng(21)
    compared = flips = 0
    for _ in range(400):
        marker = int(rng_pose.integers(0, len(sensor.ids)))
        pose = _aimed_pose(
            sensor,
            marker,
            rng_pose.uniform(0.8, 5.0),
            rng_pose.uniform(-1.0, 1.0),
            rng_pose.uniform(-0.2, 0.2),
            rng_pose.normal(0, 0.1),
            0.02,
            -0.01,
        )
        yaw_rate = float(rng_pose.choice([0.0, 2.0]))
        seed = int(rng_pose.integers(1 << 30))
        obs = sensor.observe(pose, np.random.default_rng(seed), 1.0, yaw_rate_radps=yaw_rate)
        # the same draws, step by step
        rng = np.random.default_rng(seed)
        mask, uv = sensor.visible(pose)[:2]
        idx = np.flatnonzero(mask)
        if len(idx) and yaw_rate > sensor.config.blur_start_radps:
            p_drop = (yaw_rate - 1.5) / 2.0
            idx = idx[rng.random(len(idx)) >= p_drop]
        expected = []
        if len(idx):
            noisy = uv[idx] + rng.normal(0.0, noise_px, size=(len(idx), 4, 2))
            for j, k in enumerate(idx):
                cv_pose = projection.measure(sensor.camera, sensor.sizes[k], noisy[j])
                if cv_pose is not None:
                    expected.append((int(k), noisy[j], cv_pose))
        assert [o.marker_id for o in obs.observations] == [
            int(sensor.ids[k]) for k, _, _ in expected
        ]
        for o, (k, corners, cv_pose) in zip(obs.observations, expected):
            got = np.array(o.pose_in_drone)
            assert o.range_m == pytest.approx(float(np.linalg.norm(got[:3])), abs=1e-12)
            if noise_px == 0.0:
                truth = projection.true_pose_in_drone(imav_arena, k, pose)
                assert np.max(np.abs(got[:3] - truth[:3])) < 1e-9
                assert _angle_gap(got[3:], truth[3:]) < 1e-9
            size = float(sensor.sizes[k])
            ours = projection.reprojection_rms_px(sensor.camera, size, got, corners)
            opencv = projection.reprojection_rms_px(sensor.camera, size, cv_pose, corners)
            assert ours <= opencv + 1e-6
            same = (
                np.max(np.abs(got[:3] - cv_pose[:3])) < 1e-9
                and _angle_gap(got[3:], cv_pose[3:]) < 1e-6
            )
            if not same:  # the other solution of the planar ambiguity: it fits as well
                assert abs(ours - opencv) < 1e-6
                flips += 1
            compared += 1
    assert compared > 300 and flips < compared // 10


@pytest.mark.parametrize("variant", ["no walls or poles", "walls without windows"])
def test_kernel_equals_reference_in_other_arenas(imav_arena, variant):
    """The packed scene handles empty obstacle sets (no walls/poles, walls with no windows)."""
    if variant == "no walls or poles":
        arena = imav_arena.model_copy(update={"walls": [], "poles": []})
    else:
        arena = imav_arena.model_copy(
            update={"walls": [w.model_copy(update={"windows": []}) for w in imav_arena.walls]}
        )
    sensor = GeometricMarkerSensor(arena, CameraModel())
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(1500):
        pose = (
            rng.uniform(-1, 9),
            rng.uniform(-4, 12),
            rng.uniform(0.5, 2.5),
            rng.uniform(-math.pi, math.pi),
            0.0,
            0.0,
        )
        seen += int(_check_equal(sensor, pose, None).sum())
    assert seen > 300


@settings(max_examples=40, deadline=None)
@given(
    marker=st.integers(0, 39),
    dist=st.floats(0.5, 5.0),
    off_normal=st.floats(-1.2, 1.2),
    prefer=st.floats(-7.0, 7.0),
    seed=st.integers(0, 2**16),
)
@example(marker=25, dist=2.75, off_normal=0.5, prefer=0.0, seed=51)
def test_best_view_kernel_equals_the_textbook_search(
    sensor, marker, dist, off_normal, prefer, seed
):
    """From near a marker, with a random subset of markers usable: the heading and count of the
    textbook search over the same headings (the preferred one first)."""
    marker %= len(sensor.ids)
    x, y, z = _aimed_pose(sensor, marker, dist, off_normal, 0.0, 0.0, 0.0, 0.0)[:3]
    usable = np.random.default_rng(seed).random(len(sensor.ids)) < 0.6
    yaw, count = best_view_yaw(sensor, x, y, z, usable, prefer)
    want_yaw, want_count = projection.best_view_yaw(
        sensor.arena, sensor.camera, sensor.config, x, y, z, usable, prefer
    )
    assert count == want_count
    if abs(math.remainder(yaw - want_yaw, 2.0 * math.pi)) >= 1e-9:
        # a tie within rounding (CI found +-15 deg from a preferred 0, whose turns differ by
        # 5e-16): the kernel's heading must see as many usable markers, as little turn away
        def turn(a):
            return abs(math.remainder(a - prefer, 2.0 * math.pi))

        assert abs(turn(yaw) - turn(want_yaw)) < 1e-9
        pose = (x, y, z, yaw, 0.0, 0.0)
        seen = projection.visible_markers(sensor.arena, sensor.camera, sensor.config, pose)
        assert sum(bool(usable[k]) for k in seen) == count
