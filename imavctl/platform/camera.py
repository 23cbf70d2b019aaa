"""Front camera model of the AR Drone 2.0: intrinsics, distortion and mounting (reference Sec. 2.2).

Frames:
- Camera optical frame (OpenCV): x right, y down, z along the optical axis.
- Body frame FLU (x forward, y left, z up). ``T_body_camera`` is the camera's pose in the body
  frame: the optical axis is body +x, image right is body -y, image down is body -z.

The reference mounting (droneConfiguration.xml) is (0.2, 0, 0.035) m from the CoG, yaw -90 deg,
pitch 0, roll -84.5 deg in the original's GMR frame (which is FLU like ours). Roll -90 deg would be
exactly our optical frame; the extra 5.5 deg tilts the optical axis slightly up. We use the
axis-aligned mounting (tilt 0) by default, as the project decided; ``tilt_up_deg=5.5`` reproduces
the reference. The plumb-bob distortion is stored, but the simulator renders and detects
*undistorted* (rectified) frames, so ``dist_coeffs_used`` is zero.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import Array, pose_to_matrix


class CameraModel(StrictModel):
    """Pinhole camera with a rigid mounting on the drone body."""

    width_px: int = Field(default=640, gt=0, description="ref 2.2 ardrone_front.yaml")
    height_px: int = Field(default=360, gt=0, description="ref 2.2")
    fx: FiniteFloat = Field(default=564.4, gt=0.0, description="ref 2.2")
    fy: FiniteFloat = Field(default=562.4, gt=0.0, description="ref 2.2")
    cx: FiniteFloat = Field(default=324.2, description="ref 2.2")
    cy: FiniteFloat = Field(default=194.4, description="ref 2.2")
    distortion: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        default=(-0.514, 0.277, 0.0047, 0.0002, 0.0),
        description="plumb-bob k1 k2 p1 p2 k3 (ref 2.2); not applied: frames are rectified",
    )
    mount_xyz_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        default=(0.2, 0.0, 0.035), description="camera centre in the body frame (ref 2.2)"
    )
    tilt_up_deg: FiniteFloat = Field(
        default=0.0, description="optical axis pitch up from body +x; the reference has 5.5"
    )

    @property
    def K(self) -> Array:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs_used(self) -> Array:
        """Distortion applied by the simulator and detector: none (rectified frames)."""
        return np.zeros(5)

    @property
    def T_body_camera(self) -> tuple[float, float, float, float, float, float]:
        """Camera optical frame in the body frame as a pose (yaw -90, roll -90 + tilt)."""
        x, y, z = self.mount_xyz_m
        return (x, y, z, -math.pi / 2.0, 0.0, -math.pi / 2.0 + math.radians(self.tilt_up_deg))

    @property
    def T_body_camera_matrix(self) -> Array:
        return pose_to_matrix(np.array(self.T_body_camera))

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan2(self.width_px / 2.0, self.fx))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan2(self.height_px / 2.0, self.fy))


FRONT_CAMERA = CameraModel()

# OpenCV's square-marker frame (x right, y up, z out of the marker towards the viewer) in the arena's
# marker frame (x = outward normal, y to the viewer's right, z up): cv x = y, cv y = z, cv z = x.
R_MARKER_CVMARKER: Array = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def marker_object_points(size_m: float) -> Array:
    """The 4 corners in OpenCV's marker frame, in the order SOLVEPNP_IPPE_SQUARE and ArUco use
    (top-left, top-right, bottom-right, bottom-left as seen by the viewer)."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def marker_corners_in_marker_frame(size_m: float) -> Array:
    """The same 4 corners in the arena's marker frame (x normal, y viewer's right, z up)."""
    return marker_object_points(size_m) @ R_MARKER_CVMARKER.T
