"""Marker visibility: which arena markers the front camera + ArUco detector can report from a pose.

One source for the simulator's geometric marker sensor (imavctl/sim/marker_sensor.py, which adds
the measurement noise and motion blur) and the mission validator's knowledge replay
(imavctl/dsl/knowledge.py, which asks what the agents can have seen along a planned path).

For each arena marker the 4 true corners are projected with the camera intrinsics; a marker is
visible when:
- every corner is in front of the camera and inside the image (``edge_margin_px``);
- the camera-to-centre range is within [min_range_m, max_range_m] (0.5-5.5 m: the reference's
  0.8-5.5 m comment for a 0.253 m marker, with a closer near limit the image-size rule enforces anyway);
- the marker faces the camera within ``max_facing_deg`` (70 deg: beyond it ArUco rarely decodes);
- its image perimeter is within the real detector's 0.045-0.5 "size" ([ref §4.7]: ArUco 1.x counts
  perimeter >= 4 * 0.045 * max(width, height) px, i.e. sides of ~29-320 px on 640 px);
- the ray camera -> marker centre is not blocked by a pole (circle), a solid part of a wall (a
  window is an opening between its bottom and top heights) or an extra occluder (e.g. a drone).

These rules run once per camera frame per drone (30 Hz x fleet) over every marker, as one
compiled kernel (visible_kernel); tests/oracles/projection.py states them again, marker by
marker, for the tests.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import Array, pose_to_matrix
from imavctl.jit import njit, warmup
from imavctl.platform.camera import (
    CameraModel,
    marker_corners_in_marker_frame,
    marker_object_points,
)

if TYPE_CHECKING:  # annotations only: validate need not import the message types
    from imavctl.messages import Pose6


class VisibilityLimits(StrictModel):
    """The detector's geometric limits (the simulator's sensor config extends it)."""

    min_range_m: FiniteFloat = Field(
        default=0.5, gt=0.0, description="[ref §4.9] says 0.8; image-size rule binds"
    )
    max_range_m: FiniteFloat = Field(
        default=5.5, gt=0.0, description="[ref §4.9] comment: 5.5 m for 0.253 m"
    )
    max_facing_deg: FiniteFloat = Field(
        default=70.0, gt=0.0, le=90.0, description="decode limit (our choice)"
    )
    min_size_ratio: FiniteFloat = Field(
        default=0.045, gt=0.0, description="[ref §4.7] detector min size"
    )
    max_size_ratio: FiniteFloat = Field(
        default=0.5, gt=0.0, description="[ref §4.7] detector max size"
    )
    edge_margin_px: FiniteFloat = Field(
        default=2.0, ge=0.0, description="corners this far inside the image"
    )


# --- compiled kernels (numba) -----------------------------------------------------------------
# One call per camera frame applies the rules of the module docstring marker by marker (numpy
# would be a few calls per marker on tiny arrays) and tests occlusion only for the markers that
# pass the cheaper rules.

# Layout of the packed per-arena constants the kernel reads (built once in MarkerVisibility).
_P_MIN_RANGE, _P_MAX_RANGE, _P_COS_FACING, _P_U_LO, _P_V_LO, _P_U_HI, _P_V_HI = 0, 1, 2, 3, 4, 5, 6
_P_MIN_PERIM, _P_MAX_PERIM, _P_FX, _P_FY, _P_CX, _P_CY = 7, 8, 9, 10, 11, 12
_W_AX, _W_AY, _W_EX, _W_EY, _W_NX, _W_NY, _W_C, _W_LEN, _W_HEIGHT, _W_WIN_FROM, _W_WIN_TO = range(
    11
)


@njit
def _segment_hits_balls(px, py, pz, dx, dy, dz, balls, dim):
    """Segment p + t d (t in [0, 1]) within r of any ball: 2D circles (x, y, r) when dim == 2,
    3D spheres (x, y, z, r) when dim == 3 (closest point by the clamped projection)."""
    if dim == 2:
        den = max(dx * dx + dy * dy, 1e-12)
        for i in range(balls.shape[0]):
            rx, ry = balls[i, 0] - px, balls[i, 1] - py
            t = min(max((dx * rx + dy * ry) / den, 0.0), 1.0)
            qx, qy = dx * t - rx, dy * t - ry
            if math.sqrt(qx * qx + qy * qy) < balls[i, 2]:
                return True
        return False
    den = max(dx * dx + dy * dy + dz * dz, 1e-12)
    for i in range(balls.shape[0]):
        rx, ry, rz = balls[i, 0] - px, balls[i, 1] - py, balls[i, 2] - pz
        t = min(max((dx * rx + dy * ry + dz * rz) / den, 0.0), 1.0)
        qx, qy, qz = dx * t - rx, dy * t - ry, dz * t - rz
        if math.sqrt(qx * qx + qy * qy + qz * qz) < balls[i, 3]:
            return True
    return False


@njit
def _segment_hits_walls(px, py, pz, dx, dy, dz, walls, windows):
    """Segment p + s d (s in (0, 1)) through a solid part of a wall: below its height and not in
    one of its windows (openings: along-wall interval x height interval)."""
    ex_end, ey_end = px + dx, py + dy
    for j in range(walls.shape[0]):
        nx, ny, c = walls[j, _W_NX], walls[j, _W_NY], walls[j, _W_C]
        if (nx * px + ny * py - c) * (ex_end * nx + ey_end * ny - c) >= 1e-9:
            continue  # both ends clearly on one side of the wall line
        ex, ey = walls[j, _W_EX], walls[j, _W_EY]
        den = dy * ex - dx * ey
        if not abs(den) > 1e-12:
            continue  # parallel
        rx, ry = walls[j, _W_AX] - px, walls[j, _W_AY] - py
        s = (ry * ex - rx * ey) / den
        t = (dx * ry - dy * rx) / den
        if not (0.0 < s < 1.0 and 0.0 <= t <= 1.0):
            continue
        z_hit = pz + s * dz
        if not z_hit <= walls[j, _W_HEIGHT]:
            continue
        along = t * walls[j, _W_LEN]
        opening = False
        for w in range(int(walls[j, _W_WIN_FROM]), int(walls[j, _W_WIN_TO])):
            if windows[w, 0] < along < windows[w, 1] and windows[w, 2] < z_hit < windows[w, 3]:
                opening = True
                break
        if not opening:
            return True
    return False


@njit
def visible_kernel(
    x, y, z, yaw, pitch, roll, t_bc, points, normals, params, circles, walls, windows, occluders
):
    """MarkerVisibility.visible in one call: (mask (n,), uv (n, 4, 2), NaN for markers out of range/facing,
    indices of the visible markers (k,), their corners (k, 4, 2)).

    points (n, 5, 3): the 4 world corners + centre of each marker; params: see _P_*; walls: see
    _W_*, windows (M, 4) from, to, bottom, top; occluders (K, 3) circles or (K, 4) spheres."""
    # Camera in the world: T_world_body (R = Rz Ry Rx) T_body_camera, entries as in _camera_in_world.
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    r_wb = np.empty((3, 4))
    r_wb[0, 0], r_wb[0, 1], r_wb[0, 2], r_wb[0, 3] = (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        x,
    )
    r_wb[1, 0], r_wb[1, 1], r_wb[1, 2], r_wb[1, 3] = (
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        y,
    )
    r_wb[2, 0], r_wb[2, 1], r_wb[2, 2], r_wb[2, 3] = -sp, cp * sr, cp * cr, z
    t_wc = np.empty((3, 4))
    for i in range(3):
        for j in range(4):
            t_wc[i, j] = (
                r_wb[i, 0] * t_bc[0, j]
                + r_wb[i, 1] * t_bc[1, j]
                + r_wb[i, 2] * t_bc[2, j]
                + r_wb[i, 3] * t_bc[3, j]
            )
    px, py, pz = t_wc[0, 3], t_wc[1, 3], t_wc[2, 3]

    n = points.shape[0]
    mask = np.zeros(n, dtype=np.bool_)
    uv = np.full((n, 4, 2), np.nan)
    fx, fy, ccx, ccy = params[_P_FX], params[_P_FY], params[_P_CX], params[_P_CY]
    occ_dim = 2 if occluders.shape[1] == 3 else 3
    for k in range(n):
        dx, dy, dz = (
            points[k, 4, 0] - px,
            points[k, 4, 1] - py,
            points[k, 4, 2] - pz,
        )  # camera -> centre
        rng = math.sqrt(dx * dx + dy * dy + dz * dz)
        cos_facing = (dx * normals[k, 0] + dy * normals[k, 1] + dz * normals[k, 2]) / -max(
            rng, 1e-9
        )
        if not (
            rng >= params[_P_MIN_RANGE]
            and rng <= params[_P_MAX_RANGE]
            and cos_facing >= params[_P_COS_FACING]
        ):
            continue
        ok = True
        for j in range(4):
            qx, qy, qz = points[k, j, 0] - px, points[k, j, 1] - py, points[k, j, 2] - pz
            cam_x = qx * t_wc[0, 0] + qy * t_wc[1, 0] + qz * t_wc[2, 0]
            cam_y = qx * t_wc[0, 1] + qy * t_wc[1, 1] + qz * t_wc[2, 1]
            cam_z = qx * t_wc[0, 2] + qy * t_wc[1, 2] + qz * t_wc[2, 2]
            front = cam_z > 0.05
            zs = cam_z if front else 1.0
            u = cam_x * fx / zs + ccx
            v = cam_y * fy / zs + ccy
            uv[k, j, 0], uv[k, j, 1] = u, v
            if not (
                front
                and params[_P_U_LO] <= u <= params[_P_U_HI]
                and params[_P_V_LO] <= v <= params[_P_V_HI]
            ):
                ok = False
        if not ok:
            continue
        perimeter = 0.0
        for j in range(4):
            i = (j + 1) % 4
            perimeter += math.hypot(uv[k, i, 0] - uv[k, j, 0], uv[k, i, 1] - uv[k, j, 1])
        if not (perimeter >= params[_P_MIN_PERIM] and perimeter <= params[_P_MAX_PERIM]):
            continue
        # Occlusion: the segment camera -> centre, stopped 2 cm short of the marker.
        length = rng
        f = (length - 0.02) / max(length, 1e-9)
        sx, sy_, sz = dx * f, dy * f, dz * f
        if _segment_hits_balls(px, py, pz, sx, sy_, sz, circles, 2):
            continue
        if _segment_hits_walls(px, py, pz, sx, sy_, sz, walls, windows):
            continue
        if _segment_hits_balls(px, py, pz, sx, sy_, sz, occluders, occ_dim):
            continue
        mask[k] = True
    visible = np.flatnonzero(mask)
    corners = np.empty((len(visible), 4, 2))
    for i in range(len(visible)):  # element loops, not slice assignments (see imavctl.jit)
        for j in range(4):
            corners[i, j, 0], corners[i, j, 1] = uv[visible[i], j, 0], uv[visible[i], j, 1]
    return mask, uv, visible, corners


_NO_OCCLUDERS: Array = np.zeros((0, 4))


class MarkerVisibility:
    """Which arena markers the front camera can detect from a pose (see module docstring).

    Parameters
    ----------
    arena : Arena
        Markers, poles (known or not: all are physically there), walls and their windows.
    camera : CameraModel
        Intrinsics (px) and the body-to-camera transform.
    config : VisibilityLimits, optional
        Range (m), facing angle (deg), image-size and edge-margin limits of the detector.
    """

    def __init__(self, arena: Arena, camera: CameraModel, config: VisibilityLimits | None = None):
        self.arena = arena
        self.camera = camera
        self.config: VisibilityLimits = config or VisibilityLimits()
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
            self.corners_world[k] = (t[:3, :3] @ marker_corners_in_marker_frame(m.size_m).T).T + t[
                :3, 3
            ]
            self.object_points[k] = marker_object_points(m.size_m)
        truth = obstacles_from_arena(
            arena, include_unknown_poles=True, open_windows=None, include_bounds=False
        )
        self.circles = truth.circles  # (P, 3): every pole, known or not, is physically there
        # Walls as centre-line segments with window openings (along-wall intervals + heights).
        segs, windows = [], []
        for wall in arena.walls:
            segs.append((*wall.start, *wall.end))
            windows.append([(w.from_m, w.to_m, w.bottom_m, w.top_m) for w in wall.windows])
        self.wall_segments = np.array(segs, dtype=float).reshape(-1, 4)
        self.wall_heights = np.array([w.height_m for w in arena.walls], dtype=float)
        self._K = camera.K
        self._t_body_camera = camera.T_body_camera_matrix
        self._cos_facing_min = math.cos(math.radians(self.config.max_facing_deg))
        max_dim = max(camera.width_px, camera.height_px)
        self._min_perimeter_px = 4.0 * self.config.min_size_ratio * max_dim
        self._max_perimeter_px = 4.0 * self.config.max_size_ratio * max_dim
        # Per-arena constants of the per-frame kernel (float64, C-contiguous; layouts _P_*, _W_*).
        self._points_world = np.concatenate(
            [self.corners_world, self.centres[:, None, :]], axis=1
        )  # (n, 5, 3): the 4 corners and the centre of each marker
        margin = self.config.edge_margin_px
        a = self.wall_segments[:, :2]
        e = self.wall_segments[:, 2:] - a
        wall_len = np.linalg.norm(e, axis=1)
        # Unit normals and offsets of the wall lines: a segment whose ends are clearly on the same
        # side of a wall line cannot cross that wall, which skips the exact test on most frames.
        wall_n = np.c_[-e[:, 1], e[:, 0]] / np.maximum(wall_len, 1e-12)[:, None]
        wall_c = np.einsum("ij,ij->i", wall_n, a)
        wins = [(j, *w) for j, ws in enumerate(windows) for w in ws]
        win_wall = np.array([w[0] for w in wins], dtype=int)
        win_box = np.array([w[1:] for w in wins], dtype=float).reshape(
            -1, 4
        )  # from, to, bottom, top
        self._params = np.array(
            [
                self.config.min_range_m,
                self.config.max_range_m,
                self._cos_facing_min,
                margin,
                margin,
                camera.width_px - 1 - margin,
                camera.height_px - 1 - margin,
                self._min_perimeter_px,
                self._max_perimeter_px,
                camera.fx,
                camera.fy,
                camera.cx,
                camera.cy,
            ],
            dtype=float,
        )
        order = np.argsort(win_wall, kind="stable")  # each wall's windows contiguous
        self._windows_packed = np.ascontiguousarray(win_box[order])
        counts = np.zeros(len(self.wall_segments), dtype=int)  # windows per wall
        np.add.at(counts, win_wall, 1)
        win_to = np.cumsum(counts)
        self._walls_packed = np.ascontiguousarray(
            np.c_[
                a,
                e,
                wall_n,
                wall_c,
                wall_len,
                self.wall_heights,
                win_to - counts,
                win_to,
            ].reshape(-1, 11),
            dtype=float,
        )
        self._circles_packed = np.ascontiguousarray(self.circles[:, :3], dtype=float).reshape(-1, 3)
        self._normals = np.ascontiguousarray(self.normals)
        self._t_bc = np.ascontiguousarray(self._t_body_camera, dtype=float)

    @property
    def _arrays(self) -> tuple[Array, ...]:
        """visible_kernel's per-arena arguments (t_bc to windows), read at each call: a test may
        swap one."""
        return (
            self._t_bc,
            self._points_world,
            self._normals,
            self._params,
            self._circles_packed,
            self._walls_packed,
            self._windows_packed,
        )

    # --- geometry -------------------------------------------------------------------------
    def visible(
        self, drone_pose: Pose6 | Array, occluders: Array | None = None
    ) -> tuple[Array, Array, Array, Array]:
        """visible_kernel on a pose ``[x_m, y_m, z_m, yaw_rad, pitch_rad, roll_rad]`` and optional
        occluders ((K, 3) circles or (K, 4) spheres, m): (mask over the arena's markers, (n, 4, 2)
        projected true corners (NaN outside range/facing), visible indices, their corners). One
        compiled kernel call per camera frame."""
        x, y, z, yaw, pitch, roll = drone_pose
        occ = _NO_OCCLUDERS if occluders is None else np.ascontiguousarray(occluders, dtype=float)
        occ = occ.reshape(0, 4) if occ.size == 0 else occ
        return visible_kernel(
            float(x), float(y), float(z), float(yaw), float(pitch), float(roll), *self._arrays, occ
        )


VIEW_HEADINGS = 24
"""Headings (evenly spaced, rad) tried when a hovering drone may turn its camera anywhere."""


def best_view_yaw(
    vis: MarkerVisibility,
    x: float,
    y: float,
    z: float,
    usable: Array,
    prefer_yaw_rad: float,
) -> tuple[float, int]:
    """The heading from which the camera at (x, y, z) (m) sees the most ``usable`` markers.

    Parameters
    ----------
    vis
        The visibility model (the one the marker sensor and the validator use).
    x, y, z
        The camera's position (m); the drone level (pitch and roll 0).
    usable
        Bool over ``vis.arena.markers``: the markers that count (those the drone's map holds).
    prefer_yaw_rad
        Ties go to the heading nearest this one (rad); it is tried itself first, so a heading
        that sees as many as any other is kept (no turning back and forth).

    Returns
    -------
    (yaw_rad, count)
        The heading (rad, wrapped to [-pi, pi)) and how many usable markers it sees; count 0
        (and ``prefer_yaw_rad``) when none is in view from any heading.
    """
    usable = np.ascontiguousarray(usable, dtype=np.bool_)
    prefer = float(prefer_yaw_rad)
    return best_view_kernel(
        float(x), float(y), float(z), usable, prefer, *vis._arrays, _NO_OCCLUDERS
    )


@njit
def best_view_kernel(x, y, z, usable, prefer_yaw_rad, *arrays):
    """best_view_yaw in one call (``arrays``: visible_kernel's from t_bc on): visible_kernel from
    the preferred heading, then VIEW_HEADINGS evenly spaced ones, level; the first with the most
    usable markers wins, ties to the smallest turn from the preferred heading."""
    prefer = (prefer_yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
    best_yaw, best_n, best_turn = prefer, 0, 0.0
    step = 2.0 * math.pi / VIEW_HEADINGS
    for k in range(VIEW_HEADINGS + 1):
        yaw = prefer if k == 0 else -math.pi + (k - 1) * step
        turn = abs((yaw - prefer + math.pi) % (2.0 * math.pi) - math.pi)
        mask = visible_kernel(x, y, z, yaw, 0.0, 0.0, *arrays)[0]
        n = 0
        for i in range(mask.shape[0]):
            if mask[i] and usable[i]:
                n += 1
        if n > best_n or (n == best_n and n > 0 and turn < best_turn):
            best_yaw, best_n, best_turn = yaw, n, turn
    return best_yaw, best_n


@warmup
def _warm_up_kernels() -> None:
    """Compile (or load) the kernel with the argument types MarkerVisibility.visible passes."""
    points = np.zeros((1, 5, 3))
    points[0, :, 0] = 2.0
    t_bc = np.eye(4)
    params = np.array(
        [0.5, 5.5, 0.3, 2.0, 2.0, 637.0, 357.0, 115.0, 1280.0, 560.0, 560.0, 320.0, 180.0]
    )
    walls = np.zeros((1, 11))
    walls[0, [_W_EX, _W_NY, _W_LEN, _W_HEIGHT, _W_WIN_TO]] = 1.0
    args = (t_bc, points, np.ones((1, 3)), params, np.zeros((1, 3)), walls, np.zeros((1, 4)))
    for occluders in (np.zeros((0, 4)), np.array([[1.0, 0, 0, 0.1]]), np.array([[1.0, 0, 0.1]])):
        visible_kernel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *args, occluders)
    best_view_kernel(0.0, 0.0, 0.0, np.ones(1, dtype=np.bool_), 0.0, *args, _NO_OCCLUDERS)
