"""The geometric sensor's corner model (``real``): inward bias makes ranges long, noise grows with
range and viewing angle; ``ideal`` is the sensor as it was (0.7 px, no bias)."""

import math

import numpy as np
import pytest

from imavctl.geometry import compose, inverse
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import GeometricMarkerSensor, MarkerSensorConfig
from imavctl.sim.realism import CornerModel, fitted_corner_model, ideal_profile, real_profile

UP = math.pi / 2
CAM = CameraModel()


def _head_on(dist_m):
    """Facing marker 13 (P2's south face, 1.5 m up, facing -y) from dist_m (camera to marker)."""
    return (1.2, 3.0 - dist_m - CAM.mount_xyz_m[0], 1.5 - CAM.mount_xyz_m[2], UP, 0.0, 0.0)


def _oblique(dist_m, angle_deg):
    a = math.radians(angle_deg)
    cx, cy = 1.2 - dist_m * math.sin(a), 3.0 - dist_m * math.cos(a)
    yaw = math.atan2(3.0 - cy, 1.2 - cx)
    return (cx - 0.2 * math.cos(yaw), cy - 0.2 * math.sin(yaw), 1.5 - 0.035, yaw, 0.0, 0.0)


def _range_errors(sensor, arena, pose, n, seed=0):
    truth = compose(inverse(np.array(pose)), np.array(arena.marker_by_id[13].pose))
    r_true = float(np.linalg.norm(truth[:3]))
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs = [o for o in sensor.observe(pose, rng, 0.0).observations if o.marker_id == 13]
        out.append(obs[0].range_m / r_true - 1.0)
    return np.array(out)


def test_ideal_profile_is_the_plain_sensor_and_real_uses_the_fit():
    assert ideal_profile().camera.active_corner_model() is None
    assert real_profile().camera.active_corner_model() == fitted_corner_model()


def test_ideal_observations_are_unchanged_by_the_corner_model_field(imav_arena):
    """MarkerSensorConfig(corner_model=None) draws the same normals in the same order as the
    sensor always did: the first draw of N(0, 0.7) per corner, then PnP (see the oracle test in
    test_marker_sensor_kernel.py); an explicit None is the default."""
    a = GeometricMarkerSensor(imav_arena, CAM)
    b = GeometricMarkerSensor(imav_arena, CAM, MarkerSensorConfig(corner_model=None))
    for seed in range(20):
        pose = _oblique(1.5 + 0.15 * seed, 3.0 * seed)
        assert a.observe(pose, np.random.default_rng(seed), 0.0) == b.observe(
            pose, np.random.default_rng(seed), 0.0
        )


@pytest.mark.parametrize("dist_m", [1.5, 3.0, 4.5])
def test_inward_bias_makes_ranges_long_by_the_shrunk_outline(imav_arena, dist_m):
    """Corners moved b px towards the centre shrink the half-diagonal by b: the side s (px) by
    sqrt(2) b, so the camera's range d grows by sqrt(2) b d / s (m; the drone's range, from its
    centre 0.2 m behind the camera, by as much)."""
    bias = 0.4
    model = CornerModel(
        sigma_px_at_0=0.0,
        sigma_px_per_m=0.0,
        sigma_px_per_tan2=0.0,
        bias_px_at_0=bias,
        bias_px_per_m=0.0,
        sigma_px_min=1e-9,
    )
    sensor = GeometricMarkerSensor(imav_arena, CAM, MarkerSensorConfig(corner_model=model))
    pose = _head_on(dist_m)
    err = _range_errors(sensor, imav_arena, pose, 1)[0]
    r_drone = dist_m + CAM.mount_xyz_m[0]
    side_px = CAM.fx * 0.253 / dist_m
    assert err * r_drone == pytest.approx(math.sqrt(2.0) * bias / side_px * dist_m, rel=0.03)


def test_fitted_model_ranges_are_long_and_spread_grows_with_range_and_angle(imav_arena):
    sensor = GeometricMarkerSensor(
        imav_arena, CAM, MarkerSensorConfig(corner_model=fitted_corner_model())
    )
    ideal = GeometricMarkerSensor(imav_arena, CAM)
    near = _range_errors(sensor, imav_arena, _oblique(1.5, 0.0), 150)
    far = _range_errors(sensor, imav_arena, _oblique(4.0, 0.0), 150)
    assert np.median(near) > 0.0 and np.median(far) > np.median(near)  # long, more so far away
    assert np.median(_range_errors(ideal, imav_arena, _oblique(4.0, 0.0), 150)) < np.median(far)
    assert np.std(far) > 2.0 * np.std(near)
    m = fitted_corner_model()
    r = np.array([1.0, 2.0, 4.0])
    assert np.all(np.diff(m.sigma_px(r, np.ones(3))) > 0) and np.all(np.diff(m.bias_px(r)) > 0)
    cos = np.cos(np.radians([0.0, 30.0, 60.0]))
    assert np.all(np.diff(m.sigma_px(np.full(3, 2.0), cos)) > 0)


def test_packaged_fit_is_in_the_measured_range():
    """The fit's sigma and bias sit where detection on images puts them (a few tenths of a px,
    under the ideal sensor's 0.7 px within 4 m), with its provenance."""
    m = fitted_corner_model()
    for r in (1.0, 2.5, 4.0):
        assert 0.1 < float(m.sigma_px(r, 1.0)) < 0.7
        assert 0.1 < float(m.bias_px(r)) < 0.8
    assert m.provenance is not None and m.provenance.samples >= 1000
    assert m.provenance.command.startswith("python -m imavctl.runtime.fit_camera")


def test_each_camera_effect_switches_off_on_its_own(tmp_path):
    from imavctl.sim.realism import RenderEffects, load_realism

    f = tmp_path / "no-corners.toml"
    f.write_text("[camera]\ncorners = false\n[camera.render]\nh264 = true\nvelocity_blur = false\n")
    p = load_realism(f)
    assert p.camera.active_corner_model() is None and p.camera.enabled
    fx = p.camera.render_effects()
    assert fx.h264 and not fx.velocity_blur and fx.exposure_changes
    g = tmp_path / "other-fit.toml"
    g.write_text("[camera.corner_model]\nsigma_px_at_0 = 0.3\n")
    m = load_realism(g).camera.active_corner_model()
    assert m is not None and m.sigma_px_at_0 == 0.3
    assert m.bias_px_per_m == fitted_corner_model().bias_px_per_m
    assert ideal_profile().camera.render_effects() == RenderEffects()


def test_corner_kernel_equals_the_textbook_model(imav_arena):
    """The sensor's corner-model kernel against tests/oracles/corner_model.py: random poses and
    models (biases and slopes of both signs, floors), the same standard normals, to 1e-9 px."""
    from oracles import corner_model

    from imavctl.sim.marker_sensor import _corner_model_kernel, corner_model_params

    sensor = GeometricMarkerSensor(imav_arena, CAM)
    rng = np.random.default_rng(4)
    compared = 0
    for _ in range(300):
        pose = np.array(
            [
                rng.uniform(-1, 9),
                rng.uniform(-4, 12),
                rng.uniform(0.5, 2.5),
                rng.uniform(-math.pi, math.pi),
                rng.uniform(-0.2, 0.2),
                rng.uniform(-0.2, 0.2),
            ]
        )
        _, _, idx, corners = sensor.visible(tuple(pose))
        if not len(idx):
            continue
        model = CornerModel(
            sigma_px_at_0=rng.uniform(0.0, 0.5),
            sigma_px_per_m=rng.uniform(-0.1, 0.1),
            sigma_px_per_tan2=rng.uniform(-0.1, 0.2),
            bias_px_at_0=rng.uniform(-0.3, 0.5),
            bias_px_per_m=rng.uniform(-0.1, 0.1),
            sigma_px_min=rng.uniform(0.01, 0.2),
        )
        z = rng.standard_normal(corners.shape)
        args = (sensor.camera.T_body_camera_matrix, corners, sensor.centres[idx])
        got = _corner_model_kernel(pose, *args, sensor.normals[idx], z, corner_model_params(model))
        want = corner_model.detected_corners(model, pose, *args, sensor.normals[idx], z)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        compared += len(idx)
    assert compared > 100
