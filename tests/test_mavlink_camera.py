"""CompanionCamera: frames through cv2.VideoCapture from a video file (no device needed)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from imavctl.platform.mavlink_camera import CompanionCamera, parse_source

HANG_S = 30.0


def _write_video(path: Path, frames: int, size: tuple[int, int] = (320, 240)) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    assert writer.isOpened()
    for k in range(frames):
        image = np.zeros((size[1], size[0], 3), np.uint8)
        image[:, : 10 * (k + 1)] = 255  # a white band that grows by 10 px a frame
        writer.write(image)
    writer.release()


def test_reads_every_frame_of_a_file_as_gray(tmp_path: Path):
    video = tmp_path / "clip.avi"
    _write_video(video, 12)
    ticks = iter(range(1000))
    camera = CompanionCamera(str(video), clock=lambda: float(next(ticks)), reopen=False)
    try:
        assert camera.ended.wait(HANG_S), "hang: the file was not read to its end"
        assert camera.frames_read == 12 and camera.opens == 1 and camera.decode_errors == 0
        frame = camera.frame()
        assert frame is not None and camera.frame() is None  # each frame once
        assert frame.image.shape == (240, 320) and frame.image.dtype == np.uint8
        # the last frame's band is 120 px wide (MJPG is lossy: compare away from the edge)
        assert frame.image[:, :110].mean() > 240 and frame.image[:, 130:].mean() < 15
        assert frame.time_s == 11.0  # stamped with the clock when read
    finally:
        camera.close()


def test_a_missing_source_gives_no_frame_and_no_error(tmp_path: Path):
    camera = CompanionCamera(str(tmp_path / "none.avi"), reopen=False)
    try:
        assert camera.ended.wait(HANG_S)
        assert camera.frame() is None and camera.frames_read == 0 and camera.opens == 0
    finally:
        camera.close()


@pytest.mark.parametrize(
    ("source", "target", "backend"),
    [
        ("0", 0, cv2.CAP_V4L2),
        (2, 2, cv2.CAP_V4L2),
        ("/dev/video1", "/dev/video1", cv2.CAP_V4L2),
        ("rtsp://192.168.1.5:8554/cam", "rtsp://192.168.1.5:8554/cam", cv2.CAP_FFMPEG),
        ("tcp://127.0.0.40:5600", "tcp://127.0.0.40:5600", cv2.CAP_FFMPEG),
        ("v4l2src ! videoconvert ! appsink", "v4l2src ! videoconvert ! appsink", cv2.CAP_GSTREAMER),
    ],
)
def test_sources(source, target, backend):
    assert parse_source(source) == (target, backend)
