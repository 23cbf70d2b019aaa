"""Geometric marker sensor: what the front camera + ArUco detector would report, without pixels.

For each arena marker the 4 true corners are projected with the camera intrinsics; a marker is
visible when (all vectorized over markers):
- every corner is in front of the camera and inside the image (``edge_margin_px``);
- the camera-to-centre range is within [min_range_m, max_range_m] (0.5-5.5 m: the reference's
  0.8-5.5 m comment for a 0.253 m marker, with a closer near limit the image-size rule enforces anyway);
- the marker faces the camera within ``max_facing_deg`` (70 deg: beyond it ArUco rarely decodes);
- its image perimeter is within the real detector's 0.045-0.5 "size" (ref 2.2: ArUco 1.x counts
  perimeter >= 4 * 0.045 * max(width, height) px, i.e. sides of ~29-320 px on 640 px);
- the ray camera -> marker centre is not blocked by a pole (circle), a solid part of a wall (a
  window is an opening between its bottom and top heights) or an extra occluder (e.g. a drone).
The measurement is made the camera's way: corners + Gaussian pixel noise (0.7 px std: a typical
sub-pixel corner error of the refined ArUco detector on a 640x360 frame), cv2.solvePnP with
SOLVEPNP_IPPE_SQUARE, then T_camera_marker -> T_drone_marker (body FLU). Error therefore grows with
range and planar-pose flips happen at long range. Optional motion-blur drop-out: above
``blur_start_radps`` of yaw rate a marker is lost with a probability growing linearly to 1 at
``blur_full_radps`` (set blur_start_radps very large to disable).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from pydantic import Field

from imavctl.agent.messages import MarkerObservation, MarkerObservations, Pose6
from imavctl.arena.geometry import obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import Array, matrix_to_pose, pose_to_matrix
from imavctl.platform.camera import (
    R_MARKER_CVMARKER,
    CameraModel,
    marker_corners_in_marker_frame,
    marker_object_points,
)


class MarkerSensorConfig(StrictModel):
    min_range_m: FiniteFloat = Field(default=0.5, gt=0.0, description="ref 8.2 says 0.8; image-size rule binds")
    max_range_m: FiniteFloat = Field(default=5.5, gt=0.0, description="ref 8.2 comment: 5.5 m for 0.253 m")
    max_facing_deg: FiniteFloat = Field(default=70.0, gt=0.0, le=90.0, description="decode limit (our choice)")
    min_size_ratio: FiniteFloat = Field(default=0.045, gt=0.0, description="ref 2.2 detector min size")
    max_size_ratio: FiniteFloat = Field(default=0.5, gt=0.0, description="ref 2.2 detector max size")
    edge_margin_px: FiniteFloat = Field(default=2.0, ge=0.0, description="corners this far inside the image")
    pixel_noise_px: FiniteFloat = Field(default=0.7, ge=0.0, description="corner noise std (our choice)")
    blur_start_radps: FiniteFloat = Field(default=1.5, gt=0.0, description="yaw rate where blur drop-out starts")
    blur_full_radps: FiniteFloat = Field(default=3.5, gt=0.0, description="yaw rate where every marker is lost")


def camera_to_drone_marker(camera: CameraModel, rvec: Array, tvec: Array, t_body_camera: Array | None = None) -> Array:
    """PnP result (OpenCV marker frame in the camera) -> T_drone_marker as a Pose6 array."""
    r_cam_cv, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    t_cam_marker = np.eye(4)
    t_cam_marker[:3, :3] = r_cam_cv @ R_MARKER_CVMARKER.T
    t_cam_marker[:3, 3] = np.asarray(tvec, dtype=float).reshape(3)
    t_bc = camera.T_body_camera_matrix if t_body_camera is None else t_body_camera
    return matrix_to_pose(t_bc @ t_cam_marker)


class GeometricMarkerSensor:
    """Simulated marker detections from the ground-truth pose (see module docstring)."""

    def __init__(self, arena: Arena, camera: CameraModel, config: MarkerSensorConfig | None = None):
        self.arena = arena
        self.camera = camera
        self.config = config or MarkerSensorConfig()
        markers = arena.markers
        self.ids = np.array([m.id for m in markers], dtype=int)
        self.sizes = np.array([m.size_m for m in markers], dtype=float)
        n = len(markers)
        self.centres = np.zeros((n, 3))
        self.normals = np.zeros((n, 3))
        self.corners_world = np.zeros((n, 4, 3))
        self.object_points = np.zeros((n, 4, 3))
        for k, m in enumerate(markers):
            t = pose_to_matrix(np.array(m.pose))
            self.centres[k] = t[:3, 3]
            self.normals[k] = t[:3, 0]
            self.corners_world[k] = (t[:3, :3] @ marker_corners_in_marker_frame(m.size_m).T).T + t[:3, 3]
            self.object_points[k] = marker_object_points(m.size_m)
        truth = obstacles_from_arena(arena, include_unknown_poles=True, open_windows=None, include_bounds=False)
        self.circles = truth.circles  # (P, 3): every pole, known or not, is physically there
        # Walls as centre-line segments with window openings (along-wall intervals + heights).
        segs, windows = [], []
        for wall in arena.walls:
            segs.append((*wall.start, *wall.end))
            windows.append([(w.from_m, w.to_m, w.bottom_m, w.top_m) for w in wall.windows])
        self.wall_segments = np.array(segs, dtype=float).reshape(-1, 4)
        self.wall_windows = windows
        self.wall_heights = np.array([w.height_m for w in arena.walls], dtype=float)
        self._K = camera.K
        self._t_body_camera = camera.T_body_camera_matrix
        self._cos_facing_min = math.cos(math.radians(self.config.max_facing_deg))
        self._zero_dist = np.zeros(5)
        max_dim = max(camera.width_px, camera.height_px)
        self._min_perimeter_px = 4.0 * self.config.min_size_ratio * max_dim
        self._max_perimeter_px = 4.0 * self.config.max_size_ratio * max_dim

    # --- geometry -------------------------------------------------------------------------
    def visible_mask(self, drone_pose: Pose6 | Array, occluders: Array | None = None) -> tuple[Array, Array]:
        """(mask over arena markers, (n, 4, 2) projected true corners)."""
        cfg, cam = self.config, self.camera
        t_wc = pose_to_matrix(np.asarray(drone_pose, dtype=float)) @ self._t_body_camera
        r_wc, p_wc = t_wc[:3, :3], t_wc[:3, 3]
        n = len(self.ids)
        mask = np.zeros(n, dtype=bool)
        uv_all = np.full((n, 4, 2), np.nan)
        # Cheap tests on the centres first (range, facing), then corners only for candidates.
        to_cam = p_wc - self.centres
        rng = np.sqrt(np.einsum("ij,ij->i", to_cam, to_cam))
        cos_facing = np.einsum("ij,ij->i", to_cam, self.normals) / np.maximum(rng, 1e-9)
        cand = np.flatnonzero((rng >= cfg.min_range_m) & (rng <= cfg.max_range_m) & (cos_facing >= self._cos_facing_min))
        if not len(cand):
            return mask, uv_all
        pc = (self.corners_world[cand] - p_wc) @ r_wc  # (k, 4, 3) in the camera frame
        z = pc[..., 2]
        in_front = np.all(z > 0.05, axis=1)
        zs = np.where(z > 0.05, z, 1.0)
        uv = np.empty(pc.shape[:2] + (2,))
        uv[..., 0] = cam.fx * pc[..., 0] / zs + cam.cx
        uv[..., 1] = cam.fy * pc[..., 1] / zs + cam.cy
        m = cfg.edge_margin_px
        u, v = uv[..., 0], uv[..., 1]
        inside = np.all((u >= m) & (u <= cam.width_px - 1 - m) & (v >= m) & (v <= cam.height_px - 1 - m), axis=1)
        edges = uv - uv[:, [1, 2, 3, 0], :]
        perim = np.sqrt((edges**2).sum(axis=2)).sum(axis=1)
        sized = (perim >= self._min_perimeter_px) & (perim <= self._max_perimeter_px)
        ok = in_front & inside & sized
        uv_all[cand] = uv
        idx = cand[ok]
        if len(idx):
            blocked = self._occluded(p_wc, self.centres[idx], occluders)
            mask[idx[~blocked]] = True
        return mask, uv_all

    def _occluded(self, cam_p: Array, targets: Array, occluders: Array | None) -> Array:
        """(k,) True where the segment camera -> target is blocked. The segment stops 2 cm short
        of the marker so the marker's own pole/wall face does not count (facing handles that)."""
        d = targets - cam_p
        length = np.linalg.norm(d, axis=1)
        d_short = d * ((length - 0.02) / np.maximum(length, 1e-9))[:, None]
        blocked = np.zeros(len(targets), dtype=bool)
        if len(self.circles):
            c = self.circles
            rel = c[None, :, :2] - cam_p[None, None, :2]
            dxy = d_short[:, None, :2]
            den = np.maximum((dxy**2).sum(axis=2), 1e-12)
            t = np.clip((rel * dxy).sum(axis=2) / den, 0.0, 1.0)
            closest = dxy * t[..., None] - rel
            dist = np.hypot(closest[..., 0], closest[..., 1])
            blocked |= np.any(dist < c[None, :, 2], axis=1)
        if len(self.wall_segments):
            blocked |= self._walls_block(cam_p, d_short)
        if occluders is not None and len(occluders):
            occ = np.asarray(occluders, dtype=float)
            if occ.shape[1] == 3:  # circles in the plane
                rel = occ[None, :, :2] - cam_p[None, None, :2]
                dxy = d_short[:, None, :2]
                den = np.maximum((dxy**2).sum(axis=2), 1e-12)
                t = np.clip((rel * dxy).sum(axis=2) / den, 0.0, 1.0)
                closest = dxy * t[..., None] - rel
                blocked |= np.any(np.hypot(closest[..., 0], closest[..., 1]) < occ[None, :, 2], axis=1)
            else:  # spheres (x, y, z, r)
                rel = occ[None, :, :3] - cam_p[None, None, :]
                dd = d_short[:, None, :]
                den = np.maximum((dd**2).sum(axis=2), 1e-12)
                t = np.clip((rel * dd).sum(axis=2) / den, 0.0, 1.0)
                closest = dd * t[..., None] - rel
                blocked |= np.any(np.linalg.norm(closest, axis=2) < occ[None, :, 3], axis=1)
        return blocked

    def _walls_block(self, cam_p: Array, d: Array) -> Array:
        w = self.wall_segments
        a = w[:, :2]
        e = w[:, 2:] - a
        wall_len = np.linalg.norm(e, axis=1)
        p = cam_p[:2]
        # Solve p + s d = a + t e for each (ray, wall).
        dx, dy = d[:, None, 0], d[:, None, 1]
        ex, ey = e[None, :, 0], e[None, :, 1]
        den = dx * (-ey) - dy * (-ex)
        rx, ry = a[None, :, 0] - p[0], a[None, :, 1] - p[1]
        safe = np.where(np.abs(den) > 1e-12, den, 1.0)
        s = (rx * (-ey) - ry * (-ex)) / safe
        t = (dx * ry - dy * rx) / safe
        hit = (np.abs(den) > 1e-12) & (s > 0.0) & (s < 1.0) & (t >= 0.0) & (t <= 1.0)
        if not hit.any():
            return np.zeros(len(d), dtype=bool)
        z_hit = cam_p[2] + s * d[:, None, 2]
        along = t * wall_len[None, :]
        solid = hit & (z_hit <= self.wall_heights[None, :])
        for j, wins in enumerate(self.wall_windows):
            for w_from, w_to, w_bot, w_top in wins:
                opening = (along[:, j] > w_from) & (along[:, j] < w_to) & (z_hit[:, j] > w_bot) & (z_hit[:, j] < w_top)
                solid[:, j] &= ~opening
        return np.any(solid, axis=1)

    # --- measurement ----------------------------------------------------------------------
    def observe(
        self,
        drone_pose: Pose6,
        rng: np.random.Generator,
        now_s: float,
        occluders: Array | None = None,
        yaw_rate_radps: float = 0.0,
    ) -> MarkerObservations:
        """Detections from the ground-truth pose; ``occluders`` are extra (K,3) circles or (K,4) spheres."""
        cfg = self.config
        mask, uv = self.visible_mask(drone_pose, occluders)
        idx = np.flatnonzero(mask)
        if len(idx) and abs(yaw_rate_radps) > cfg.blur_start_radps:
            span = max(cfg.blur_full_radps - cfg.blur_start_radps, 1e-9)
            p_drop = min(1.0, (abs(yaw_rate_radps) - cfg.blur_start_radps) / span)
            idx = idx[rng.random(len(idx)) >= p_drop]
        observations = []
        if len(idx):
            noisy = uv[idx] + rng.normal(0.0, cfg.pixel_noise_px, size=(len(idx), 4, 2))
            for j, k in enumerate(idx):
                ok, rvec, tvec = cv2.solvePnP(
                    self.object_points[k], noisy[j], self._K, self._zero_dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
                if not ok:
                    continue
                pose = camera_to_drone_marker(self.camera, rvec, tvec, self._t_body_camera)
                observations.append(
                    MarkerObservation(
                        marker_id=int(self.ids[k]),
                        pose_in_drone=tuple(float(x) for x in pose),
                        range_m=float(math.sqrt(pose[0] ** 2 + pose[1] ** 2 + pose[2] ** 2)),
                    )
                )
        return MarkerObservations(time_s=now_s, observations=tuple(observations))
