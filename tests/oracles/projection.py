"""Textbook marker visibility and measurement (an oracle for tests, never production).

Written from the geometric sensor's rules (imavctl/planning/visibility.py docstring), marker by
marker with 4x4 homogeneous transforms, not from its kernel:
- the camera pose is T_world_body T_body_camera; corners go to the camera frame by its inverse
  and through the pinhole u = fx x / z + cx, v = fy y / z + cy;
- a marker is visible if its centre is within range, it faces the camera within the facing
  limit, every corner is in front (z > 0.05 m) and inside the image margin, its image perimeter
  is within the detector's size limits, and the line of sight (stopped 2 cm short) crosses no
  pole, no solid part of a wall (windows are openings) and no extra occluder;
- a measurement is cv2.solvePnP (IPPE_SQUARE) on the corners, converted with cv2.Rodrigues and
  T_body_camera T_camera_cvmarker R_cvmarker_marker.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from imavctl.arena.model import Arena
from imavctl.geometry import matrix_to_pose, pose_to_matrix
from imavctl.platform.camera import (
    R_MARKER_CVMARKER,
    CameraModel,
    marker_corners_in_marker_frame,
    marker_object_points,
)
from imavctl.sim.marker_sensor import MarkerSensorConfig

SHORT_OF_MARKER_M = 0.02
NEAR_M = 0.05


def _segment_point_distance(p: np.ndarray, d: np.ndarray, c: np.ndarray) -> float:
    t = float(np.clip(np.dot(c - p, d) / max(float(np.dot(d, d)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p + t * d - c))


def _blocked(arena: Arena, cam: np.ndarray, target: np.ndarray, occluders) -> bool:
    d = target - cam
    d = d * (np.linalg.norm(d) - SHORT_OF_MARKER_M) / max(float(np.linalg.norm(d)), 1e-9)
    for pole in arena.poles:
        if _segment_point_distance(cam[:2], d[:2], np.array(pole.center)) < pole.radius_m:
            return True
    for wall in arena.walls:
        a, b = np.array(wall.start, dtype=float), np.array(wall.end, dtype=float)
        e = b - a
        # cam + s d = a + t e in the plane
        m = np.array([[d[0], -e[0]], [d[1], -e[1]]])
        if abs(np.linalg.det(m)) <= 1e-12:
            continue
        s, t = np.linalg.solve(m, a - cam[:2])
        if not (0.0 < s < 1.0 and 0.0 <= t <= 1.0):
            continue
        z = cam[2] + s * d[2]
        if z > wall.height_m:
            continue
        along = t * float(np.linalg.norm(e))
        if not any(w.from_m < along < w.to_m and w.bottom_m < z < w.top_m for w in wall.windows):
            return True
    for occ in [] if occluders is None else np.asarray(occluders, dtype=float):
        if len(occ) == 3:  # circle in the plane
            if _segment_point_distance(cam[:2], d[:2], occ[:2]) < occ[2]:
                return True
        elif _segment_point_distance(cam, d, occ[:3]) < occ[3]:
            return True
    return False


def visible_markers(
    arena: Arena,
    camera: CameraModel,
    config: MarkerSensorConfig,
    drone_pose,
    occluders=None,
) -> dict[int, np.ndarray]:
    """{marker index in arena.markers: its (4, 2) true corners in pixels} of the visible ones."""
    t_wc = pose_to_matrix(np.asarray(drone_pose, dtype=float)) @ camera.T_body_camera_matrix
    t_cw = np.linalg.inv(t_wc)
    cam = t_wc[:3, 3]
    size_px = max(camera.width_px, camera.height_px)
    margin = config.edge_margin_px
    out = {}
    for k, marker in enumerate(arena.markers):
        t_wm = pose_to_matrix(np.array(marker.pose, dtype=float))
        centre, normal = t_wm[:3, 3], t_wm[:3, 0]
        to_cam = cam - centre
        distance = float(np.linalg.norm(to_cam))
        if not config.min_range_m <= distance <= config.max_range_m:
            continue
        if float(np.dot(to_cam, normal)) / distance < math.cos(math.radians(config.max_facing_deg)):
            continue
        corners = marker_corners_in_marker_frame(marker.size_m)
        world = (t_wm @ np.c_[corners, np.ones(4)].T).T
        in_cam = (t_cw @ world.T).T[:, :3]
        if not np.all(in_cam[:, 2] > NEAR_M):
            continue
        uv = np.c_[
            camera.fx * in_cam[:, 0] / in_cam[:, 2] + camera.cx,
            camera.fy * in_cam[:, 1] / in_cam[:, 2] + camera.cy,
        ]
        if not (
            np.all(uv[:, 0] >= margin)
            and np.all(uv[:, 0] <= camera.width_px - 1 - margin)
            and np.all(uv[:, 1] >= margin)
            and np.all(uv[:, 1] <= camera.height_px - 1 - margin)
        ):
            continue
        perimeter = sum(float(np.linalg.norm(uv[j] - uv[(j + 1) % 4])) for j in range(4))
        if not (
            4.0 * config.min_size_ratio * size_px
            <= perimeter
            <= 4.0 * config.max_size_ratio * size_px
        ):
            continue
        if _blocked(arena, cam, centre, occluders):
            continue
        out[k] = uv
    return out


def measure(camera: CameraModel, size_m: float, corners_px: np.ndarray) -> np.ndarray | None:
    """T_drone_marker (x, y, z, yaw, pitch, roll) from a marker's 4 image corners, or None."""
    ok, rvec, tvec = cv2.solvePnP(
        marker_object_points(size_m),
        np.asarray(corners_px, dtype=np.float64),
        camera.K,
        np.zeros(5),
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok:
        return None
    t_cam_cv = np.eye(4)
    t_cam_cv[:3, :3] = cv2.Rodrigues(rvec)[0]
    t_cam_cv[:3, 3] = tvec.reshape(3)
    t_cv_marker = np.eye(4)
    t_cv_marker[:3, :3] = R_MARKER_CVMARKER.T
    return matrix_to_pose(camera.T_body_camera_matrix @ t_cam_cv @ t_cv_marker)


def true_pose_in_drone(arena: Arena, marker_index: int, drone_pose) -> np.ndarray:
    """The ground truth of a measurement: T_drone_marker (x, y, z, yaw, pitch, roll) from the
    arena's marker pose and the drone's true pose (no camera, no solver)."""
    t_wd = pose_to_matrix(np.asarray(drone_pose, dtype=float))
    t_wm = pose_to_matrix(np.array(arena.markers[marker_index].pose, dtype=float))
    return matrix_to_pose(np.linalg.inv(t_wd) @ t_wm)


def reprojection_rms_px(
    camera: CameraModel, size_m: float, pose_in_drone, corners_px: np.ndarray
) -> float:
    """RMS distance (px, over the 8 coordinates) between the pinhole images of a marker's corners
    at ``pose_in_drone`` (T_drone_marker) and ``corners_px``: how well a pose fits the corners."""
    t_cm = np.linalg.inv(camera.T_body_camera_matrix) @ pose_to_matrix(
        np.asarray(pose_in_drone, dtype=float)
    )
    corners = marker_corners_in_marker_frame(size_m)
    in_cam = (t_cm @ np.c_[corners, np.ones(4)].T).T[:, :3]
    uv = np.c_[
        camera.fx * in_cam[:, 0] / in_cam[:, 2] + camera.cx,
        camera.fy * in_cam[:, 1] / in_cam[:, 2] + camera.cy,
    ]
    return float(np.sqrt(np.mean((uv - np.asarray(corners_px)) ** 2)))


def best_view_yaw(arena, camera, config, x, y, z, usable, prefer_yaw_rad, headings=24):
    """(yaw, count): of the preferred heading and ``headings`` evenly spaced from -pi, a level
    camera at (x, y, z) sees the most ``usable`` markers from the one with the most, the least
    turn from the preferred heading among those (then the earliest); (prefer, 0) if none."""
    prefer = math.atan2(math.sin(prefer_yaw_rad), math.cos(prefer_yaw_rad))
    yaws = [prefer] + [-math.pi + k * 2.0 * math.pi / headings for k in range(headings)]
    seen = [
        sum(bool(usable[k]) for k in visible_markers(arena, camera, config, (x, y, z, a, 0.0, 0.0)))
        for a in yaws
    ]
    turns = [abs(math.atan2(math.sin(a - prefer), math.cos(a - prefer))) for a in yaws]
    best = min(range(len(yaws)), key=lambda i: (-seen[i], turns[i], i))
    return (yaws[best], seen[best]) if seen[best] else (prefer, 0)
