"""Camera calibration files and `imavctl calibrate` on synthetic views of a ChArUco board.

The views are rendered with a known pinhole camera (a homography of the board's printed image onto
the image plane), so the calibration must give back that camera's fx, fy, cx, cy.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from imavctl.errors import ConfigError, UsageError
from imavctl.geometry import rot_zyx
from imavctl.platform.calibration import (
    CameraCalibration,
    CharucoBoardSpec,
    calibrate_charuco,
    calibration_from_camera,
    load_calibration,
)
from imavctl.platform.camera import CameraModel

SPEC = CharucoBoardSpec(squares_x=7, squares_y=5, square_m=0.04, marker_m=0.03)
TRUE = CameraModel(width_px=640, height_px=480, fx=610.0, fy=596.0, cx=331.0, cy=228.0)
PX_PER_M = 5000.0  # of the printed board image


def render_views(camera: CameraModel = TRUE, n: int = 10) -> list[np.ndarray]:
    """The board seen from ``n`` poses (0.45-0.6 m away, tilted up to ~35 deg), no distortion."""
    board = SPEC.board()
    width_m, height_m = SPEC.squares_x * SPEC.square_m, SPEC.squares_y * SPEC.square_m
    printed = board.generateImage((round(width_m * PX_PER_M), round(height_m * PX_PER_M)))
    # printed pixel (u, v) -> board plane (X, Y) in metres (OpenCV's board frame: y down)
    a = np.array([[1 / PX_PER_M, 0, 0.5 / PX_PER_M], [0, 1 / PX_PER_M, 0.5 / PX_PER_M], [0, 0, 1]])
    rng = np.random.default_rng(7)
    views = []
    for k in range(n):
        yaw = math.radians(rng.uniform(-20, 20))
        pitch = math.radians(rng.uniform(-35, 35))
        roll = math.radians(rng.uniform(-35, 35))
        r = rot_zyx(yaw, pitch, roll)
        centre = np.array([width_m / 2, height_m / 2, 0.0])
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), 0.45 + 0.015 * k])
        t = t - r @ centre  # board centre at t
        h = camera.K @ np.column_stack([r[:, 0], r[:, 1], t]) @ a
        image = cv2.warpPerspective(
            printed, h, (camera.width_px, camera.height_px), flags=cv2.INTER_AREA, borderValue=200
        )
        views.append(cv2.GaussianBlur(image, (3, 3), 0.6))
    return views


def test_charuco_calibration_recovers_the_camera():
    calibration, views = calibrate_charuco(render_views(), SPEC, source="synthetic")
    assert views >= 8
    k = calibration.K
    assert (calibration.width_px, calibration.height_px) == (640, 480)
    assert k[0][0] == pytest.approx(TRUE.fx, rel=0.01)
    assert k[1][1] == pytest.approx(TRUE.fy, rel=0.01)
    assert k[0][2] == pytest.approx(TRUE.cx, abs=4.0)
    assert k[1][2] == pytest.approx(TRUE.cy, abs=4.0)
    assert calibration.reprojection_error_px is not None
    assert calibration.reprojection_error_px < 1.0


def test_too_few_views_is_a_usage_error():
    blank = [np.full((480, 640), 128, np.uint8)] * 5
    with pytest.raises(UsageError, match="found in 0 view"):
        calibrate_charuco(blank, SPEC)


def test_mixed_sizes_are_refused():
    views = [np.zeros((480, 640), np.uint8), np.zeros((360, 640), np.uint8)]
    with pytest.raises(UsageError, match="one image size"):
        calibrate_charuco(views, SPEC)


def test_calibration_file_round_trip_and_strictness(tmp_path: Path):
    cal = calibration_from_camera(CameraModel(), source='a "quoted" source', rectified=False)
    path = tmp_path / "cam.toml"
    path.write_text(cal.to_toml())
    assert load_calibration(path) == cal
    model = load_calibration(path).camera_model()
    assert (model.fx, model.cy, model.distortion) == (564.4, 194.4, CameraModel().distortion)
    path.write_text(cal.to_toml() + "focal = 3\n")
    with pytest.raises(ConfigError, match="focal"):
        load_calibration(path)
    bad = cal.to_toml().replace("[0.0, 0.0, 1.0]]", "[0.0, 0.0, 2.0]]")
    path.write_text(bad)
    with pytest.raises(ConfigError, match="K"):
        load_calibration(path)


def test_calibrate_cli_writes_a_loadable_file(tmp_path: Path):
    from typer.testing import CliRunner

    from imavctl.cli.main import app

    folder = tmp_path / "views"
    folder.mkdir()
    for k, view in enumerate(render_views(n=8)):
        cv2.imwrite(str(folder / f"v{k:02d}.png"), view)
    out = tmp_path / "cam.toml"
    result = CliRunner().invoke(
        app,
        [
            "calibrate",
            "--charuco",
            "7x5",
            "--square-m",
            "0.04",
            "--marker-m",
            "0.03",
            str(folder),
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "RMS reprojection error" in result.output
    cal = load_calibration(out)
    assert cal.K[0][0] == pytest.approx(TRUE.fx, rel=0.01)
    assert isinstance(cal, CameraCalibration)
    bad = CliRunner().invoke(
        app,
        [
            "calibrate",
            "--charuco",
            "7by5",
            "--square-m",
            "0.04",
            "--marker-m",
            "0.03",
            str(folder),
            "--out",
            str(out),
        ],
    )
    assert bad.exit_code != 0 and "COLSxROWS" in bad.output
