"""The detector and its calibration: frames of another size are refused, raw corners undistorted."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from imavctl.agent.marker_detector import FrameDetectorSource, FrameSizeError, MarkerDetector
from imavctl.messages import CameraFrame
from imavctl.platform.camera import CameraModel
from imavctl.sim.camera_render import CameraRenderer

POSE = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)  # pad 1, looking at the window markers
DISTORTION = (-0.28, 0.09, 0.001, -0.0005, 0.0)


class _OneFrame:
    platform = "test"

    def __init__(self, image: np.ndarray):
        self.image: np.ndarray | None = image

    def frame(self) -> CameraFrame | None:
        image, self.image = self.image, None
        return None if image is None else CameraFrame(1.0, image)


@pytest.fixture(scope="module")
def rectified(imav_arena) -> np.ndarray:
    return CameraRenderer(imav_arena, CameraModel()).render(POSE, rng=np.random.default_rng(1))


def ranges(obs) -> dict[int, float]:
    return {o.marker_id: o.range_m for o in obs.observations}


def test_a_frame_of_another_size_is_refused_and_counted(imav_arena):
    big = CameraModel(width_px=1280, height_px=720, fx=1128.8, fy=1124.8, cx=648.4, cy=388.8)
    frame = CameraRenderer(imav_arena, big).render(POSE, rng=np.random.default_rng(1))
    detector = MarkerDetector.for_arena(imav_arena)  # calibrated for 640x360
    with pytest.raises(FrameSizeError, match="1280x720 px but the calibration is for 640x360"):
        detector.detect(frame, 0.0)
    source = FrameDetectorSource(_OneFrame(frame), detector)  # type: ignore[arg-type]
    assert source.observe(1.0) is None
    assert source.frames_rejected == 1
    assert source.first_error is not None and "1280x720" in source.first_error
    # the same scene at its own calibration reads like the 640x360 one
    assert ranges(MarkerDetector.for_arena(imav_arena, big).detect(frame, 0.0))


def distort(image: np.ndarray, camera: CameraModel, coefficients) -> np.ndarray:
    """The raw image a lens with ``coefficients`` would give of the rectified ``image``."""
    h, w = image.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(pts, camera.K, np.array(coefficients), P=camera.K).reshape(h, w, 2)
    return cv2.remap(image, ideal[..., 0], ideal[..., 1], cv2.INTER_LINEAR, borderValue=128)


def test_distorted_corners_are_undistorted_before_pnp(imav_arena, rectified):
    truth = ranges(MarkerDetector.for_arena(imav_arena).detect(rectified, 0.0))
    assert len(truth) >= 2
    lens = CameraModel(distortion=DISTORTION)
    raw = distort(rectified, lens, DISTORTION)
    fixed = ranges(MarkerDetector.for_arena(imav_arena, lens, undistort=True).detect(raw, 0.0))
    naive = ranges(MarkerDetector.for_arena(imav_arena, lens, undistort=False).detect(raw, 0.0))
    common = sorted(set(truth) & set(fixed) & set(naive))
    assert len(common) >= 2
    fixed_err = max(abs(fixed[i] - truth[i]) / truth[i] for i in common)
    naive_err = max(abs(naive[i] - truth[i]) / truth[i] for i in common)
    assert fixed_err < 0.02
    assert naive_err > 2 * fixed_err  # the distortion matters, and undistortion removes it
