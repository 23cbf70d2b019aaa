"""A camera calibration file: one drone's front-camera intrinsics and distortion (TOML).

Written by ``imavctl calibrate`` (OpenCV's ChArUco calibration) and named per drone by the fleet
file (``camera = "cam1.toml"``). The marker detector refuses frames of another size than the
calibration's (intrinsics scale with the image: a 1280x720 frame read with 640x360 intrinsics
gives wrong ranges without any error) and undistorts the marker corners with ``distortion``.

```toml
width_px = 640
height_px = 360
K = [[564.4, 0.0, 324.2], [0.0, 562.4, 194.4], [0.0, 0.0, 1.0]]
distortion = [-0.514, 0.277, 0.0047, 0.0002, 0.0]   # plumb bob k1 k2 p1 p2 k3
reprojection_error_px = 0.31
date = "2026-12-17"
source = "imavctl calibrate --charuco 7x5 ... frames/"
```
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
from pydantic import Field, field_validator, model_validator

from imavctl.config import FiniteFloat, StrictModel, load_model
from imavctl.errors import UsageError
from imavctl.platform.camera import CameraModel


class CameraCalibration(StrictModel):
    """Intrinsics (pixels) and plumb-bob distortion of one camera at one image size."""

    width_px: int = Field(gt=0, description="image width the calibration is valid for (px)")
    height_px: int = Field(gt=0, description="image height (px)")
    K: tuple[
        tuple[FiniteFloat, FiniteFloat, FiniteFloat],
        tuple[FiniteFloat, FiniteFloat, FiniteFloat],
        tuple[FiniteFloat, FiniteFloat, FiniteFloat],
    ] = Field(description="camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (px)")
    distortion: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        default=(0.0, 0.0, 0.0, 0.0, 0.0), description="plumb bob k1 k2 p1 p2 k3"
    )
    reprojection_error_px: FiniteFloat | None = Field(
        default=None, ge=0.0, description="RMS reprojection error of the calibration (px)"
    )
    date: dt.date | None = Field(default=None, description="when the calibration was made")
    source: str = Field(default="", max_length=500, description="how it was made")

    @field_validator("K")
    @classmethod
    def _pinhole(cls, k: tuple) -> tuple:
        if not (k[0][0] > 0.0 and k[1][1] > 0.0):
            raise ValueError("fx = K[0][0] and fy = K[1][1] must be > 0")
        if k[0][1] != 0.0 or k[1][0] != 0.0 or k[2] != (0.0, 0.0, 1.0):
            raise ValueError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
        return k

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.distortion)

    def camera_model(self, base: CameraModel | None = None) -> CameraModel:
        """``base`` (default: the AR Drone's front camera mounting) with these intrinsics."""
        base = base or CameraModel()
        return base.model_copy(
            update={
                "width_px": self.width_px,
                "height_px": self.height_px,
                "fx": self.K[0][0],
                "fy": self.K[1][1],
                "cx": self.K[0][2],
                "cy": self.K[1][2],
                "distortion": self.distortion,
            }
        )

    def to_toml(self) -> str:
        """The file's text (what ``load_calibration`` reads back)."""
        rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in self.K)
        lines = [
            f"width_px = {self.width_px}",
            f"height_px = {self.height_px}",
            f"K = [{rows}]",
            "distortion = [" + ", ".join(repr(float(v)) for v in self.distortion) + "]",
        ]
        if self.reprojection_error_px is not None:
            lines.append(f"reprojection_error_px = {float(self.reprojection_error_px)!r}")
        if self.date is not None:
            lines.append(f'date = "{self.date.isoformat()}"')
        if self.source:
            escaped = self.source.replace("\\", "\\\\").replace('"', '\\"')
            lines.append(f'source = "{escaped}"')
        return "\n".join(lines) + "\n"


def calibration_from_camera(
    camera: CameraModel, source: str = "", rectified: bool = True
) -> CameraCalibration:
    """The calibration of a ``CameraModel``'s frames: ``rectified`` ones (the simulator's and the
    emulators' renders) have no distortion; otherwise the model's distortion is kept."""
    return CameraCalibration(
        width_px=camera.width_px,
        height_px=camera.height_px,
        K=(
            (camera.fx, 0.0, camera.cx),
            (0.0, camera.fy, camera.cy),
            (0.0, 0.0, 1.0),
        ),
        distortion=(0.0, 0.0, 0.0, 0.0, 0.0) if rectified else camera.distortion,
        source=source,
    )


def load_calibration(path: Path) -> CameraCalibration:
    """Read a calibration TOML file.

    Raises
    ------
    ConfigError
        Unreadable file, unknown key or bad value (the error names the key path).
    """
    return load_model(CameraCalibration, path, "camera calibration")


class CharucoBoardSpec(StrictModel):
    """A ChArUco board: ``squares_x`` x ``squares_y`` chessboard squares with ArUco markers."""

    squares_x: int = Field(ge=3, description="squares along the board's width")
    squares_y: int = Field(ge=3, description="squares along its height")
    square_m: FiniteFloat = Field(gt=0.0, description="chessboard square side (m)")
    marker_m: FiniteFloat = Field(gt=0.0, description="marker side (m), smaller than a square")
    dictionary: str = Field(default="DICT_4X4_50", description="OpenCV ArUco dictionary name")

    @model_validator(mode="after")
    def _fits(self) -> CharucoBoardSpec:
        if self.marker_m >= self.square_m:
            raise ValueError("marker_m must be smaller than square_m")
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r}")
        return self

    def board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )


MIN_CORNERS_PER_VIEW = 6  # fewer ChArUco corners than this: the view is not used
MIN_VIEWS = 4


def calibrate_charuco(
    images: Iterable[np.ndarray], spec: CharucoBoardSpec, source: str = ""
) -> tuple[CameraCalibration, int]:
    """Intrinsics and distortion from views of a ChArUco board (OpenCV's calibration).

    Parameters
    ----------
    images : iterable of ndarray
        Grayscale or BGR images, all of the same size.
    spec : CharucoBoardSpec
        The printed board.
    source : str
        Written into the calibration's ``source``.

    Returns
    -------
    (CameraCalibration, int)
        The calibration (with its RMS reprojection error, px) and the number of views used.

    Raises
    ------
    UsageError
        Images of different sizes, or fewer than ``MIN_VIEWS`` views with enough corners.
    """
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    object_points: list[np.ndarray] = []
    image_points: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    for image in images:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        this_size = (gray.shape[1], gray.shape[0])
        if size is None:
            size = this_size
        elif this_size != size:
            raise UsageError(
                f"image of {this_size[0]}x{this_size[1]} px among {size[0]}x{size[1]} px ones",
                hint="a calibration is valid for one image size: calibrate each size apart",
            )
        corners, ids, _marker_corners, _marker_ids = detector.detectBoard(gray)
        if ids is None or len(ids) < MIN_CORNERS_PER_VIEW:
            continue
        obj, img = board.matchImagePoints(corners, ids)  # type: ignore[call-overload]  # stubs want a list; the (N, 1, 2) array is what OpenCV returns
        if obj is None or len(obj) < MIN_CORNERS_PER_VIEW:
            continue
        object_points.append(obj.astype(np.float32))
        image_points.append(img.astype(np.float32))
    if size is None:
        raise UsageError("no image to calibrate from")
    if len(object_points) < MIN_VIEWS:
        raise UsageError(
            f"the board was found in {len(object_points)} view(s); at least {MIN_VIEWS} are needed",
            hint="check --charuco, the square and marker sizes and the dictionary; show the board "
            "at several angles and distances",
        )
    rms, k, dist, _rvecs, _tvecs = cv2.calibrateCamera(
        object_points, image_points, size, None, None
    )
    d = [float(v) for v in np.asarray(dist).reshape(-1)[:5]]
    d += [0.0] * (5 - len(d))
    calibration = CameraCalibration(
        width_px=size[0],
        height_px=size[1],
        K=(
            (float(k[0, 0]), 0.0, float(k[0, 2])),
            (0.0, float(k[1, 1]), float(k[1, 2])),
            (0.0, 0.0, 1.0),
        ),
        distortion=(d[0], d[1], d[2], d[3], d[4]),
        reprojection_error_px=float(rms),
        date=dt.date.today(),
        source=source,
    )
    return calibration, len(object_points)
