"""Oracle of the IPPE-square marker pose: OpenCV's own solver (``cv2.solvePnPGeneric`` with
``SOLVEPNP_IPPE_SQUARE``), both solutions of the planar ambiguity, best first."""

from __future__ import annotations

import cv2
import numpy as np


def opencv_ippe_square(
    object_points: np.ndarray, image_points: np.ndarray, camera_matrix: np.ndarray
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[float]]:
    """[(rvec, tvec), ...] (best first) and their RMS reprojection errors (px)."""
    n, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        np.ascontiguousarray(object_points, dtype=np.float64),
        np.ascontiguousarray(image_points, dtype=np.float64),
        camera_matrix,
        None,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    poses = [(rvecs[i].reshape(3), tvecs[i].reshape(3)) for i in range(n)]
    return poses, [float(e) for e in np.asarray(errors).ravel()]
