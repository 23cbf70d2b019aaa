"""Camera renderer: frame format, shading, marker placement, occlusion order, blur."""

import math

import numpy as np
import pytest

from imavctl.geometry import pose_to_matrix
from imavctl.platform.camera import CameraModel
from imavctl.sim.camera_render import SHADE_BACKGROUND, SHADE_FLOOR, SHADE_WALL, CameraRenderer


@pytest.fixture(scope="module")
def renderer(imav_arena):
    return CameraRenderer(imav_arena, CameraModel())


def _project(pose, point):
    cam = CameraModel()
    t_wc = pose_to_matrix(np.array(pose)) @ cam.T_body_camera_matrix
    pc = t_wc[:3, :3].T @ (np.array(point) - t_wc[:3, 3])
    return cam.fx * pc[0] / pc[2] + cam.cx, cam.fy * pc[1] / pc[2] + cam.cy


def test_frame_format_and_shading(renderer):
    pose = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)
    img = renderer.render(pose)
    assert img.shape == (360, 640) and img.dtype == np.uint8
    # Facing the wall 3.6 m away, it fills the frame (3 m high); a solid point left of the window:
    u, v = _project(pose, (4.0, 0.0, 2.5))
    assert img[int(v), int(u)] == SHADE_WALL
    # Facing away: floor in the bottom row, background in the top row.
    away = renderer.render((6.8, -3.5, 1.5, -math.pi / 2, 0.0, 0.0))
    assert np.median(away[-1]) == SHADE_FLOOR and np.median(away[0]) == SHADE_BACKGROUND
    # Deterministic: same pose and seed, same frame; noise changes it.
    a = renderer.render(pose, rng=np.random.default_rng(3))
    b = renderer.render(pose, rng=np.random.default_rng(3))
    assert np.array_equal(a, b) and not np.array_equal(a, img)


def test_pixel_noise_is_zero_mean_with_the_configured_spread(renderer):
    pose = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)
    clean = renderer.render(pose).astype(float)
    noisy = renderer.render(pose, rng=np.random.default_rng(11)).astype(float)
    mid = (clean > 20) & (clean < 235)  # away from the clipping at 0 and 255
    diff = (noisy - clean)[mid]
    assert mid.sum() > 100_000
    # rounded to uint8: no bias, 1/12 added to the variance
    assert abs(diff.mean()) < 0.05
    assert math.sqrt(diff.var() - 1.0 / 12.0) == pytest.approx(renderer.pixel_noise, rel=0.05)


def test_markers_warped_at_their_projection(renderer, imav_arena):
    pose = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)
    img = renderer.render(pose)
    for mid in (5, 6, 7, 8):
        m = imav_arena.marker_by_id[mid]
        u, v = _project(pose, (m.x, m.y, m.z))
        patch = img[int(v) - 18 : int(v) + 19, int(u) - 18 : int(u) + 19]  # the 40 px marker
        assert patch.min() < 40 and patch.max() > 230, mid  # black bits and white quiet zone


def test_pole_hides_marker_behind_it(renderer, imav_arena):
    # From (4.2, 2.6) pole C8 stands in front of C7's south marker: its pixels are pole shade.
    pose = (4.2, 2.6, 1.4, math.atan2(4.0, 1.8), 0.0, 0.0)
    img = renderer.render(pose)
    m = imav_arena.marker_by_id[33]
    u, v = _project(pose, (m.x, m.y, m.z))
    patch = img[int(v) - 3 : int(v) + 4, int(u) - 3 : int(u) + 4]
    assert patch.max() - patch.min() <= 2  # flat pole shading, no marker bits


def test_yaw_rate_blur_smooths_edges(renderer):
    pose = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)
    sharp = renderer.render(pose).astype(float)
    blurred = renderer.render(pose, yaw_rate_radps=3.0).astype(float)  # 17 px horizontal blur
    grad_sharp = np.abs(np.diff(sharp, axis=1)).max()
    grad_blur = np.abs(np.diff(blurred, axis=1)).max()
    assert grad_sharp > 150 and grad_blur < 0.25 * grad_sharp
