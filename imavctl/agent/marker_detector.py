"""Visual marker detector (paper Sec. 3.3.2): ArUco detection + planar PnP on a grayscale frame.

The same module processes rendered frames (camera-in-the-loop simulation) and a real drone's
front-camera frames. Settings follow the original droneArucoEye [ref §4.7]:
- adaptive threshold window 7 and constant 7. OpenCV scans window sizes; we scan 7..27 in steps
  of 10 (7 first, as the original) because a single 7 px window misses large, close markers;
- corner refinement: sub-pixel (CORNER_REFINE_SUBPIX, OpenCV's closest to ArUco 1.x LINES);
- marker size 0.045-0.5 of the image in ArUco 1.x terms (perimeter over 4 * max(width, height)),
  i.e. OpenCV perimeter rates 0.18-2.0.
Each detected marker's 4 corners go through cv2.solvePnP(SOLVEPNP_IPPE_SQUARE) with the marker
size (per-id sizes may be given) to T_camera_marker, then T_drone_marker in the body frame (FLU).
Frames are assumed rectified (zero distortion), like the simulator's; pass ``undistort=True`` for a
raw frame from the real camera: the corners are then undistorted (cv2.undistortPoints with the
calibration's distortion, back to pixel coordinates) before the PnP.

The intrinsics are valid at one image size only: a frame of another size than the camera's
``width_px`` x ``height_px`` raises ``FrameSizeError`` (the same scene reads 1.38 m at 1280x720 and
4.50 m at 320x180 against a true 2.21 m with 640x360 intrinsics); ``FrameDetectorSource`` counts
such frames (``frames_rejected``) and keeps the first error's text for the report.
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.arena.model import Arena
from imavctl.errors import ImavError
from imavctl.messages import MarkerObservation, MarkerObservations
from imavctl.platform.camera import (
    ARUCO_DICTIONARY,
    CameraModel,
    camera_to_drone_marker,
    marker_object_points,
)
from imavctl.platform.driver import Driver


class FrameSizeError(ImavError):
    """A frame whose size is not the one the camera calibration is valid for."""


class MarkerDetector:
    """ArUco detection and per-marker PnP on one frame (settings in the module docstring).

    Parameters
    ----------
    camera : CameraModel
        Intrinsics and mounting of the camera the frames come from.
    marker_size_m : float
        Side of the black square (m) of markers not in ``sizes_by_id``.
    sizes_by_id : dict[int, float], optional
        Per-marker sizes (m).
    undistort : bool
        Apply the camera's distortion in the PnP (raw frames); False for rectified frames.
    """

    def __init__(
        self,
        camera: CameraModel,
        marker_size_m: float = 0.253,
        sizes_by_id: dict[int, float] | None = None,
        undistort: bool = False,
    ):
        self.camera = camera
        self.marker_size_m = marker_size_m
        self.sizes_by_id = dict(sizes_by_id or {})
        import cv2  # not at the top: the agent imports this module, a geometric sim needs no OpenCV

        params = cv2.aruco.DetectorParameters()
        params.adaptiveThreshWinSizeMin = 7
        params.adaptiveThreshWinSizeMax = 27
        params.adaptiveThreshWinSizeStep = 10
        params.adaptiveThreshConstant = 7
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.minMarkerPerimeterRate = 4.0 * 0.045
        params.maxMarkerPerimeterRate = 4.0 * 0.5
        self.detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY), params
        )
        self._K = camera.K
        self._dist = (
            np.array(camera.distortion, dtype=float) if undistort else camera.dist_coeffs_used
        )
        self._undistort = bool(np.any(self._dist != 0.0))
        self._no_dist = np.zeros(5)
        self.size_px = (camera.width_px, camera.height_px)
        self._t_body_camera = camera.T_body_camera_matrix
        self._objects: dict[float, np.ndarray] = {}

    @classmethod
    def for_arena(
        cls, arena: Arena, camera: CameraModel | None = None, undistort: bool = False
    ) -> MarkerDetector:
        """A detector for ``arena``'s markers (their sizes; others as the first one's, or 0.253 m)
        seen by ``camera`` (None: the AR Drone's front camera); ``undistort`` for raw frames."""
        return cls(
            camera or CameraModel(),
            marker_size_m=arena.markers[0].size_m if arena.markers else 0.253,
            sizes_by_id={m.id: m.size_m for m in arena.markers},
            undistort=undistort,
        )

    def _object_points(self, size: float) -> np.ndarray:
        pts = self._objects.get(size)
        if pts is None:
            pts = self._objects[size] = marker_object_points(size)
        return pts

    def detect(self, frame: np.ndarray, now_s: float) -> MarkerObservations:
        """The markers in ``frame`` (grayscale, the calibration's size) stamped ``now_s`` (s).

        Raises
        ------
        FrameSizeError
            The frame is not ``width_px`` x ``height_px`` of the camera model.
        """
        height, width = frame.shape[:2]
        if (width, height) != self.size_px:
            raise FrameSizeError(
                f"camera frame is {width}x{height} px but the calibration is for "
                f"{self.size_px[0]}x{self.size_px[1]} px: ranges would be wrong",
                hint="calibrate the camera at this resolution (imavctl calibrate) or set the "
                "drone's video to the calibrated size",
            )
        import cv2  # loaded by __init__

        corners, ids, _ = self.detector.detectMarkers(frame)
        observations = []
        if ids is not None:
            for quad, raw_id in zip(corners, ids.reshape(-1).tolist()):
                mid = int(raw_id)
                size = self.sizes_by_id.get(mid, self.marker_size_m)
                image_points = quad.reshape(4, 2).astype(np.float64)
                if self._undistort:  # raw frame: corners to the ideal pinhole image, then PnP
                    image_points = np.asarray(
                        cv2.undistortPoints(
                            image_points.reshape(4, 1, 2), self._K, self._dist, P=self._K
                        ),
                        dtype=np.float64,
                    ).reshape(4, 2)
                ok, rvec, tvec = cv2.solvePnP(
                    self._object_points(size),
                    image_points,
                    self._K,
                    self._no_dist,
                    flags=cv2.SOLVEPNP_IPPE_SQUARE,
                )
                if not ok:
                    continue
                pose = camera_to_drone_marker(
                    self.camera, np.asarray(rvec), np.asarray(tvec), self._t_body_camera
                )
                x, y, z, yaw, pitch, roll = (float(v) for v in pose)
                observations.append(
                    MarkerObservation(
                        marker_id=mid,
                        pose_in_drone=(x, y, z, yaw, pitch, roll),
                        range_m=math.sqrt(x * x + y * y + z * z),
                    )
                )
        observations.sort(key=lambda o: o.marker_id)
        return MarkerObservations(time_s=now_s, observations=tuple(observations))


class FrameDetectorSource:
    """ObservationSource of a real camera: ``detector`` run on each new frame of ``driver``.

    ``observe`` returns None when the driver has no new frame, else the frame's detections
    stamped with its capture time. A frame of the wrong size gives None too: it is counted in
    ``frames_rejected`` and the first error is kept in ``first_error`` (for the report).
    """

    def __init__(self, driver: Driver, detector: MarkerDetector):
        self.driver = driver
        self.detector = detector
        self.frames_rejected = 0
        self.first_error: str | None = None

    def observe(self, now_s: float) -> MarkerObservations | None:
        frame = self.driver.frame()
        if frame is None:
            return None
        try:
            return self.detector.detect(frame.image, frame.time_s)
        except FrameSizeError as error:
            self.frames_rejected += 1
            if self.first_error is None:
                self.first_error = str(error)
            return None
