"""The rendered camera's real-frame effects (RenderEffects): lens and motion blur, exposure
changes, H.264 artefacts; each deterministic per seed, and the detector still finds the markers."""

import math

import numpy as np
import pytest

from imavctl.agent.marker_detector import MarkerDetector
from imavctl.geometry import compose, inverse
from imavctl.platform.camera import CameraModel
from imavctl.sim.camera_render import CameraRenderer, linear_blur_kernel
from imavctl.sim.realism import REAL_RENDER_EFFECTS, RenderEffects

UP = math.pi / 2
PAD_VIEW = (6.8, -3.5, 1.5, UP, 0.0, 0.0)  # the small window's four markers, 3.5 m ahead
NEAR_VIEW = (1.2, 1.0, 1.5, UP, 0.0, 0.0)  # marker 13 (P2 south face) 2 m ahead


def _renderer(arena, **effects):
    return CameraRenderer(arena, CameraModel(), effects=RenderEffects(**effects))


@pytest.mark.parametrize(("du", "dv"), [(8.0, 0.0), (0.0, 6.0), (5.0 * 0.866, 5.0 * 0.5)])
def test_blur_kernel_is_a_normalised_line_of_the_motion(du, dv):
    k = linear_blur_kernel(du, dv)
    assert k is not None and k.sum() == pytest.approx(1.0)
    h, w = k.shape
    y, x = np.mgrid[0:h, 0:w]
    x, y = x - (w - 1) / 2, y - (h - 1) / 2
    length = math.hypot(du, dv)
    along = (x * du + y * dv) / length
    across = (-x * dv + y * du) / length
    assert float((k * along).sum()) == pytest.approx(0.0, abs=1e-6)  # centred: no image shift
    # a box of the motion's length along it (variance L^2 / 12, plus the line's own width)
    assert float((k * along**2).sum()) == pytest.approx(length**2 / 12.0, rel=0.2)
    assert float((k * across**2).sum()) < 0.35
    assert linear_blur_kernel(0.3, 0.2) is None


def test_velocity_blur_follows_the_image_motion(imav_arena):
    r = _renderer(imav_arena, velocity_blur=True)
    sharp = r.render(PAD_VIEW).astype(float)

    def grads(img):
        return np.abs(np.diff(img, axis=1)).max(), np.abs(np.diff(img, axis=0)).max()

    gx0, gy0 = grads(sharp)
    # yaw: horizontal smear of |r| exposure fx = 17 px, as the yaw-only blur
    gx, gy = grads(r.render(PAD_VIEW, 3.0, rates_radps=(0.0, 0.0, 3.0)).astype(float))
    assert gx < 0.25 * gx0 and gy > 0.6 * gy0
    # pitch rate: vertical smear; climbing at 2 m/s with markers 3.5 m away: 3 px vertical
    gx, gy = grads(r.render(PAD_VIEW, rates_radps=(0.0, 2.0, 0.0)).astype(float))
    assert gy < 0.25 * gy0 and gx > 0.6 * gx0
    gx, gy = grads(r.render(PAD_VIEW, velocity_mps=(0.0, 0.0, 2.0)).astype(float))
    assert gy < 0.8 * gy0 and gx > 0.8 * gx0


def _stream(renderer, seed, n=3):
    rng = np.random.default_rng(seed)
    return [
        renderer.render(PAD_VIEW, 0.3, rng, velocity_mps=(0.2, 0.0, 0.0), time_s=k / 30.0)
        for k in range(n)
    ]


@pytest.mark.parametrize(
    "effects",
    [
        {},
        {"lens_blur_sigma_px": 0.6},
        {"velocity_blur": True},
        {"exposure_changes": True},
        {"h264": True},
        REAL_RENDER_EFFECTS.model_dump() | {"h264": True},
    ],
    ids=["none", "lens", "motion", "exposure", "h264", "all"],
)
def test_every_effect_is_deterministic_per_seed(imav_arena, effects):
    a = _stream(_renderer(imav_arena, **effects), 5)
    b = _stream(_renderer(imav_arena, **effects), 5)
    c = _stream(_renderer(imav_arena, **effects), 6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[-1], c[-1])
    if not effects:  # default effects are the plain renderer's frames
        plain = CameraRenderer(imav_arena, CameraModel())
        assert all(np.array_equal(x, y) for x, y in zip(a, _stream(plain, 5)))


def test_exposure_gain_is_a_slow_walk_with_the_configured_spread(imav_arena):
    r = _renderer(imav_arena, exposure_changes=True)
    rng = np.random.default_rng(2)
    sigma = r.effects.exposure_log_std
    # frames far apart in time: independent draws of the stationary law
    far = np.log([r._exposure_gain(rng, 100.0 * k) for k in range(600)])
    assert np.std(far) == pytest.approx(sigma, rel=0.15) and abs(np.mean(far)) < 0.03
    # frame to frame at 30 fps it barely moves: std sigma sqrt(2 dt / tau)
    near = np.log([r._exposure_gain(rng, 1e5 + k / 30.0) for k in range(600)])
    step_std = sigma * math.sqrt(2.0 / 30.0 / r.effects.exposure_time_constant_s)
    assert np.std(np.diff(near)) == pytest.approx(step_std, rel=0.15)


def test_h264_leaves_artefacts_and_markers_are_still_detected_at_short_range(imav_arena):
    detector = MarkerDetector.for_arena(imav_arena)
    plain = _renderer(imav_arena)
    coded = _renderer(imav_arena, h264=True)
    for pose, ids in ((NEAR_VIEW, {13}), (PAD_VIEW, {5, 6, 7, 8})):
        frames = [coded.render(pose, rng=np.random.default_rng(k)) for k in range(4)]
        clean = plain.render(pose, rng=np.random.default_rng(3))
        diff = np.abs(frames[-1].astype(float) - clean.astype(float))
        assert diff.mean() > 0.5  # blocking and ringing, beyond the noise's own change
        obs = {o.marker_id: o for o in detector.detect(frames[-1], 0.0).observations}
        assert ids <= set(obs)
        for mid in ids:
            truth = compose(inverse(np.array(pose)), np.array(imav_arena.marker_by_id[mid].pose))
            assert obs[mid].range_m == pytest.approx(float(np.linalg.norm(truth[:3])), rel=0.03)


def test_real_profile_frames_still_give_the_markers(imav_arena):
    """All of ``real``'s effects and H.264 on a slow turn: the detector keeps the markers."""
    detector = MarkerDetector.for_arena(imav_arena)
    r = CameraRenderer(
        imav_arena, CameraModel(), effects=REAL_RENDER_EFFECTS.model_copy(update={"h264": True})
    )
    rng = np.random.default_rng(1)
    for k in range(4):
        frame = r.render(
            PAD_VIEW, 0.3, rng, rates_radps=(0.0, 0.0, 0.3), velocity_mps=(0.3, 0, 0), time_s=k / 30
        )
    assert {5, 6, 7, 8} <= {o.marker_id for o in detector.detect(frame, 0.0).observations}
