"""Front camera model of the AR Drone 2.0: intrinsics, distortion and mounting [ref §5.3].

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
from imavctl.jit import njit, warmup

# The markers' dictionary: DICT_ARUCO_ORIGINAL (5x5 bits, 1024 ids), that of the ArUco 1.x library
# the original's detector used; it covers ids 0-100 of the IMAV 2013 arena. OpenCV's enum value,
# written out so that importing the camera model (validate does) does not import OpenCV; a test
# checks it against cv2.aruco.DICT_ARUCO_ORIGINAL.
ARUCO_DICTIONARY: int = 16


class CameraModel(StrictModel):
    """Pinhole camera with a rigid mounting on the drone body."""

    width_px: int = Field(default=640, gt=0, description="[ref §5.3] ardrone_front.yaml")
    height_px: int = Field(default=360, gt=0, description="[ref §5.3]")
    fx: FiniteFloat = Field(default=564.4, gt=0.0, description="[ref §5.3]")
    fy: FiniteFloat = Field(default=562.4, gt=0.0, description="[ref §5.3]")
    cx: FiniteFloat = Field(default=324.2, description="[ref §5.3]")
    cy: FiniteFloat = Field(default=194.4, description="[ref §5.3]")
    distortion: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        default=(-0.514, 0.277, 0.0047, 0.0002, 0.0),
        description="plumb-bob k1 k2 p1 p2 k3 [ref §5.3]; not applied: frames are rectified",
    )
    mount_xyz_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        default=(0.2, 0.0, 0.035), description="camera centre in the body frame [ref §5.3]"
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


@njit
def pnp_to_drone_markers(pnp, t_bc):
    """Markers in the body frame from a frame's PnP results: pnp (k, 2, 3, 1) holds the rvec and
    tvec (OpenCV marker frame in the camera) of each detection, t_bc is T_body_camera (4x4);
    returns (k, 7) [x, y, z, yaw, pitch, roll, range_m] of T_drone_marker.

    Rodrigues as OpenCV computes it (R = cos I + (1 - cos) r r^T + sin [r]x, r the unit axis),
    then T_body_camera T_camera_cvmarker R_cvmarker_marker with 3x3 products and ZYX Euler angles."""
    out = np.empty((pnp.shape[0], 7))
    r = np.empty((3, 3))
    rot = np.empty((3, 3))
    for k in range(pnp.shape[0]):
        wx, wy, wz = pnp[k, 0, 0, 0], pnp[k, 0, 1, 0], pnp[k, 0, 2, 0]
        theta = math.sqrt(wx * wx + wy * wy + wz * wz)
        if theta < 2.220446049250313e-16:  # DBL_EPSILON, as cv::Rodrigues
            for i in range(3):
                for j in range(3):
                    r[i, j] = 1.0 if i == j else 0.0
        else:
            c, s = math.cos(theta), math.sin(theta)
            c1 = 1.0 - c
            ax, ay, az = wx / theta, wy / theta, wz / theta
            r[0, 0], r[0, 1], r[0, 2] = (
                c + c1 * ax * ax,
                c1 * ax * ay - s * az,
                c1 * ax * az + s * ay,
            )
            r[1, 0], r[1, 1], r[1, 2] = (
                c1 * ay * ax + s * az,
                c + c1 * ay * ay,
                c1 * ay * az - s * ax,
            )
            r[2, 0], r[2, 1], r[2, 2] = (
                c1 * az * ax - s * ay,
                c1 * az * ay + s * ax,
                c + c1 * az * az,
            )
        # R_camera_marker = R_camera_cvmarker R_cvmarker_marker; R_cvmarker_marker = R_MARKER_CVMARKER^T
        # permutes columns: marker x = cv z, y = cv x, z = cv y.
        for i in range(3):
            b0, b1, b2 = t_bc[i, 0], t_bc[i, 1], t_bc[i, 2]
            rot[i, 0] = b0 * r[0, 2] + b1 * r[1, 2] + b2 * r[2, 2]
            rot[i, 1] = b0 * r[0, 0] + b1 * r[1, 0] + b2 * r[2, 0]
            rot[i, 2] = b0 * r[0, 1] + b1 * r[1, 1] + b2 * r[2, 1]
            out[k, i] = (
                b0 * pnp[k, 1, 0, 0] + b1 * pnp[k, 1, 1, 0] + b2 * pnp[k, 1, 2, 0] + t_bc[i, 3]
            )
        out[k, 3] = math.atan2(rot[1, 0], rot[0, 0])
        out[k, 4] = -math.asin(max(-1.0, min(1.0, rot[2, 0])))
        out[k, 5] = math.atan2(rot[2, 1], rot[2, 2])
        out[k, 6] = math.sqrt(out[k, 0] ** 2 + out[k, 1] ** 2 + out[k, 2] ** 2)
    return out


def camera_to_drone_marker(
    camera: CameraModel, rvec: Array, tvec: Array, t_body_camera: Array | None = None
) -> Array:
    """One PnP result (OpenCV marker frame in the camera) -> T_drone_marker as a Pose6 array
    [x, y, z (m), yaw, pitch, roll (rad)] in the body frame (FLU)."""
    t_bc = camera.T_body_camera_matrix if t_body_camera is None else t_body_camera
    pnp = np.empty((1, 2, 3, 1))
    pnp[0, 0] = np.asarray(rvec, dtype=float).reshape(3, 1)
    pnp[0, 1] = np.asarray(tvec, dtype=float).reshape(3, 1)
    return pnp_to_drone_markers(pnp, np.ascontiguousarray(t_bc, dtype=float))[0, :6]


@warmup
def _warm_up() -> None:
    """Compile (or load) pnp_to_drone_markers with the argument types its callers pass."""
    pnp_to_drone_markers(np.full((2, 2, 3, 1), 0.1), np.eye(4))
