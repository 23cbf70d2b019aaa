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
from imavctl.geometry import Array, euler_zyx, pose_to_matrix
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


def _segments_hit_balls(p: Array, d: Array, centres: Array, radii: Array) -> Array:
    """(k,) True where a segment p + t d (t in [0, 1]) passes within radii of any centre (2D circles
    or 3D spheres, by the dimension of the inputs): closest point by the clamped projection."""
    rel = centres - p                                       # (K, dim)
    den = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)    # (k,)
    t = np.clip((d @ rel.T) / den[:, None], 0.0, 1.0)       # (k, K)
    closest = d[:, None, :] * t[..., None] - rel
    return (np.sqrt((closest * closest).sum(axis=2)) < radii).any(axis=1)


def _hits_circles(px: float, py: float, dx: float, dy: float, circles: list) -> bool:
    """Segment (px, py) + t (dx, dy), t in [0, 1], within r of a circle (x, y, r, ...)? Scalar form
    of _segments_hit_balls in 2D."""
    den = max(dx * dx + dy * dy, 1e-12)
    for c in circles:
        rx, ry = c[0] - px, c[1] - py
        t = min(max((dx * rx + dy * ry) / den, 0.0), 1.0)
        qx, qy = dx * t - rx, dy * t - ry
        if math.sqrt(qx * qx + qy * qy) < c[2]:
            return True
    return False


def _hits_spheres(px: float, py: float, pz: float, dx: float, dy: float, dz: float, spheres: list) -> bool:
    """The 3D case of _hits_circles for spheres (x, y, z, r)."""
    den = max(dx * dx + dy * dy + dz * dz, 1e-12)
    for c in spheres:
        rx, ry, rz = c[0] - px, c[1] - py, c[2] - pz
        t = min(max((dx * rx + dy * ry + dz * rz) / den, 0.0), 1.0)
        qx, qy, qz = dx * t - rx, dy * t - ry, dz * t - rz
        if math.sqrt(qx * qx + qy * qy + qz * qz) < c[3]:
            return True
    return False


def _hits_walls(px: float, py: float, pz: float, dx: float, dy: float, dz: float, walls: list) -> bool:
    """Scalar form of GeometricMarkerSensor._walls_block for one segment."""
    ex_end, ey_end = px + dx, py + dy
    for (ax, ay), (ex, ey), (nx, ny), c, wall_len, height, windows in walls:
        if (nx * px + ny * py - c) * (ex_end * nx + ey_end * ny - c) >= 1e-9:
            continue   # both ends clearly on one side of the wall line
        den = dy * ex - dx * ey
        if not abs(den) > 1e-12:
            continue
        rx, ry = ax - px, ay - py
        s = (ry * ex - rx * ey) / den
        t = (dx * ry - dy * rx) / den
        if not (0.0 < s < 1.0 and 0.0 <= t <= 1.0):
            continue
        z_hit = pz + s * dz
        if not z_hit <= height:
            continue
        along = t * wall_len
        if not any(w_from < along < w_to and w_bot < z_hit < w_top for w_from, w_to, w_bot, w_top in windows):
            return True
    return False


def camera_to_drone_marker(camera: CameraModel, rvec: Array, tvec: Array, t_body_camera: Array | None = None) -> Array:
    """PnP result (OpenCV marker frame in the camera) -> T_drone_marker as a Pose6 array.

    T_body_camera T_camera_marker with 3x3 products instead of 4x4 homogeneous ones (per detection).
    """
    r_cam_cv, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    t_bc = camera.T_body_camera_matrix if t_body_camera is None else t_body_camera
    r_bc = t_bc[:3, :3]
    rotation = r_bc @ (r_cam_cv @ _R_CVMARKER_MARKER)
    position = r_bc @ np.asarray(tvec, dtype=float).reshape(3) + t_bc[:3, 3]
    return np.array([*position.tolist(), *euler_zyx(rotation)])


_R_CVMARKER_MARKER: Array = np.ascontiguousarray(R_MARKER_CVMARKER.T)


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
        # Per-arena constants of the per-frame tests (see visible_mask / _occluded).
        self._points_world = np.concatenate([self.corners_world, self.centres[:, None, :]], axis=1)  # (n, 5, 3)
        m = self.config.edge_margin_px
        self._f_px = np.array([camera.fx, camera.fy])
        self._c_px = np.array([camera.cx, camera.cy])
        self._uv_lo = np.array([m, m])
        self._uv_hi = np.array([camera.width_px - 1 - m, camera.height_px - 1 - m])
        self._r_bc = self._t_body_camera[:3, :3].copy()
        self._p_bc = self._t_body_camera[:3, 3].copy()
        a = self.wall_segments[:, :2]
        e = self.wall_segments[:, 2:] - a
        self._wall_a, self._wall_e = a, e
        self._wall_len = np.linalg.norm(e, axis=1)
        # Unit normals and offsets of the wall lines: a segment whose ends are clearly on the same
        # side of every wall line cannot cross a wall, which skips the exact test on most frames.
        self._wall_n = np.c_[-e[:, 1], e[:, 0]] / np.maximum(self._wall_len, 1e-12)[:, None]
        self._wall_c = np.einsum("ij,ij->i", self._wall_n, a)
        wins = [(j, *w) for j, ws in enumerate(windows) for w in ws]
        self._win_wall = np.array([w[0] for w in wins], dtype=int)
        self._win_box = np.array([w[1:] for w in wins], dtype=float).reshape(-1, 4)  # from, to, bottom, top
        self._win_onehot = np.zeros((len(wins), len(self.wall_segments)))
        self._win_onehot[np.arange(len(wins)), self._win_wall] = 1.0
        self._circle_r = self.circles[:, 2].copy() if len(self.circles) else np.zeros(0)
        self._id_list: list[int] = self.ids.tolist()
        self._scalar_scene: tuple | None = None   # the obstacles as Python lists, built on first use

    # --- geometry -------------------------------------------------------------------------
    def visible_mask(self, drone_pose: Pose6 | Array, occluders: Array | None = None) -> tuple[Array, Array]:
        """(mask over arena markers, (n, 4, 2) projected true corners; NaN outside range/facing).

        Runs once per camera frame per drone with ~40 markers, where numpy's per-call overhead, not
        the arithmetic, is the cost: every test is one array operation over all markers (corners and
        centre stacked as 5 points), with no per-candidate gathers; occlusion only for the survivors.
        """
        cfg = self.config
        r_wc, p_wc = self._camera_in_world(drone_pose)
        d = self._points_world - p_wc                          # (n, 5, 3) camera -> point, world
        centre = d[:, 4]
        rng = np.sqrt(np.einsum("ij,ij->i", centre, centre))
        cos_facing = np.einsum("ij,ij->i", centre, self.normals) / -np.maximum(rng, 1e-9)
        cand = (rng >= cfg.min_range_m) & (rng <= cfg.max_range_m) & (cos_facing >= self._cos_facing_min)
        if not cand.any():
            return np.zeros(len(self.ids), dtype=bool), np.full((len(self.ids), 4, 2), np.nan)
        pc = d[:, :4] @ r_wc                                   # (n, 4, 3) corners in the camera frame
        z = pc[..., 2]
        front = z > 0.05
        # (f x) / z + c, in the previous order: PnP amplifies even last-bit differences in corners
        uv = pc[..., :2] * self._f_px / np.where(front, z, 1.0)[..., None] + self._c_px
        inside = ((uv >= self._uv_lo) & (uv <= self._uv_hi)).all(axis=(1, 2))
        uvc = uv.view(np.complex128)[..., 0]                  # (n, 4) corners as u + iv
        perim = np.abs(np.diff(uvc, axis=1, append=uvc[:, :1])).sum(axis=1)
        ok = cand & front.all(axis=1) & inside & (perim >= self._min_perimeter_px) & (perim <= self._max_perimeter_px)
        uv_all = np.where(cand[:, None, None], uv, np.nan)
        idx = np.flatnonzero(ok)
        if len(idx):
            blocked = self._occluded(p_wc, self.centres[idx], occluders)
            ok[idx[blocked]] = False
        return ok, uv_all

    def _camera_in_world(self, drone_pose: Pose6 | Array) -> tuple[Array, Array]:
        """(R, p) of the camera in the world, T_world_body T_body_camera (the 4x4 product, kept
        bit-identical to the previous version; a 3x3 form is no faster)."""
        t_wc = pose_to_matrix(np.asarray(drone_pose, dtype=float)) @ self._t_body_camera
        return t_wc[:3, :3], t_wc[:3, 3]

    # For few targets the occlusion test runs as plain-float loops: with ~2 visible markers a frame,
    # ~35 numpy calls on tiny arrays cost more than the arithmetic (measured: 10-20 us against
    # 30-60 us). The loops grow with targets x drone occluders, so many pairs take the array path.
    SCALAR_OCCLUSION_MAX_TARGETS = 4
    SCALAR_OCCLUSION_MAX_PAIRS = 60   # targets x occluders (2 x 29 drones: 53 us scalar, 63 us arrays)

    def _occluded(self, cam_p: Array, targets: Array, occluders: Array | None) -> Array:
        """(k,) True where the segment camera -> target is blocked. The segment stops 2 cm short
        of the marker so the marker's own pole/wall face does not count (facing handles that)."""
        k = len(targets)
        n_occ = 0 if occluders is None else len(occluders)
        if k <= self.SCALAR_OCCLUSION_MAX_TARGETS and k * n_occ <= self.SCALAR_OCCLUSION_MAX_PAIRS:
            return self._occluded_scalar(cam_p, targets, occluders)
        return self._occluded_vectorized(cam_p, targets, occluders)

    def _occluded_scalar(self, cam_p: Array, targets: Array, occluders: Array | None) -> Array:
        """_occluded_vectorized in Python floats, same formulas in the same order (for few targets)."""
        if self._scalar_scene is None:
            win = [[] for _ in range(len(self.wall_segments))]
            for j, box in zip(self._win_wall.tolist(), self._win_box.tolist()):
                win[j].append(box)
            self._scalar_scene = (
                self.circles.tolist(),
                list(zip(self._wall_a.tolist(), self._wall_e.tolist(), self._wall_n.tolist(), self._wall_c.tolist(),
                         self._wall_len.tolist(), self.wall_heights.tolist(), win)),
            )
        poles, walls = self._scalar_scene
        px, py, pz = cam_p.tolist()
        balls2, balls3 = [], []
        if occluders is not None and len(occluders):
            occ = np.asarray(occluders, dtype=float)
            (balls2 if occ.shape[1] == 3 else balls3).extend(occ.tolist())
        out = []
        for tx, ty, tz in targets.tolist():
            dx, dy, dz = tx - px, ty - py, tz - pz
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            f = (length - 0.02) / max(length, 1e-9)
            dx, dy, dz = dx * f, dy * f, dz * f
            out.append(
                _hits_circles(px, py, dx, dy, poles)
                or _hits_walls(px, py, pz, dx, dy, dz, walls)
                or _hits_circles(px, py, dx, dy, balls2)
                or _hits_spheres(px, py, pz, dx, dy, dz, balls3)
            )
        return np.array(out, dtype=bool)

    def _occluded_vectorized(self, cam_p: Array, targets: Array, occluders: Array | None) -> Array:
        """_occluded as array operations over (targets x obstacles)."""
        d = targets - cam_p
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        d_short = d * ((length - 0.02) / np.maximum(length, 1e-9))[:, None]
        blocked = np.zeros(len(targets), dtype=bool)
        if len(self.circles):
            blocked |= _segments_hit_balls(cam_p[:2], d_short[:, :2], self.circles[:, :2], self._circle_r)
        if len(self.wall_segments):
            blocked |= self._walls_block(cam_p, d_short)
        if occluders is not None and len(occluders):
            occ = np.asarray(occluders, dtype=float)
            if occ.shape[1] == 3:  # circles in the plane
                blocked |= _segments_hit_balls(cam_p[:2], d_short[:, :2], occ[:, :2], occ[:, 2])
            else:  # spheres (x, y, z, r)
                blocked |= _segments_hit_balls(cam_p, d_short, occ[:, :3], occ[:, 3])
        return blocked

    def _walls_block(self, cam_p: Array, d: Array) -> Array:
        """(k,) True where a segment crosses a solid part of a wall (windows are openings)."""
        p = cam_p[:2]
        side_cam = self._wall_n @ p - self._wall_c                       # (W,)
        side_end = (p + d[:, :2]) @ self._wall_n.T - self._wall_c        # (k, W)
        if not (side_cam * side_end < 1e-9).any():   # all ends on the camera's side of every wall line
            return np.zeros(len(d), dtype=bool)
        a, e = self._wall_a, self._wall_e
        # Solve p + s d = a + t e for each (ray, wall).
        dx, dy = d[:, None, 0], d[:, None, 1]
        ex, ey = e[None, :, 0], e[None, :, 1]
        den = dy * ex - dx * ey
        rx, ry = a[None, :, 0] - p[0], a[None, :, 1] - p[1]
        nonpar = np.abs(den) > 1e-12
        safe = np.where(nonpar, den, 1.0)
        s = (ry * ex - rx * ey) / safe
        t = (dx * ry - dy * rx) / safe
        hit = nonpar & (s > 0.0) & (s < 1.0) & (t >= 0.0) & (t <= 1.0)
        if not hit.any():
            return np.zeros(len(d), dtype=bool)
        z_hit = cam_p[2] + s * d[:, None, 2]
        solid = hit & (z_hit <= self.wall_heights)
        if len(self._win_wall):
            ww, box = self._win_wall, self._win_box
            along = t[:, ww] * self._wall_len[ww]
            zw = z_hit[:, ww]
            opening = (along > box[:, 0]) & (along < box[:, 1]) & (zw > box[:, 2]) & (zw < box[:, 3])
            solid &= ~((opening @ self._win_onehot) > 0.0)   # any opening of that wall
        return solid.any(axis=1)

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
            for j, k in enumerate(idx.tolist()):
                ok, rvec, tvec = cv2.solvePnP(
                    self.object_points[k], noisy[j], self._K, self._zero_dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
                if not ok:
                    continue
                pose = camera_to_drone_marker(self.camera, rvec, tvec, self._t_body_camera).tolist()
                x, y, z = pose[0], pose[1], pose[2]
                observations.append(
                    MarkerObservation(
                        marker_id=self._id_list[k],
                        pose_in_drone=tuple(pose),
                        range_m=math.sqrt(x**2 + y**2 + z**2),
                    )
                )
        return MarkerObservations(time_s=now_s, observations=tuple(observations))
