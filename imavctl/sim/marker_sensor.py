"""Geometric marker sensor: what the front camera + ArUco detector would report, without pixels.

Which markers are visible is imavctl/planning/visibility.py (MarkerVisibility: range, facing,
image size, occlusion by poles, walls and other drones), the one model the mission validator's
knowledge replay uses too.

The measurement is made the camera's way: corners + Gaussian pixel noise, the IPPE-square pose
(Collins and Bartoli 2014: imavctl/platform/ippe_square.py, OpenCV's SOLVEPNP_IPPE_SQUARE in one
compiled call per frame), then T_camera_marker -> T_drone_marker (body FLU). Error therefore grows with
range and planar-pose flips happen at long range. Optional motion-blur drop-out: above
``blur_start_radps`` of yaw rate a marker is lost with a probability growing linearly to 1 at
``blur_full_radps`` (set blur_start_radps very large to disable).

The corners come in two kinds:
- ``ideal`` (``corner_model`` None): the true corners + 0.7 px noise (``pixel_noise_px``), no
  bias: the sensor as it was before the fit;
- ``real`` (a ``sim.realism.CornerModel``): the project's detector's corners on real-looking
  frames. Each corner first moves by the fitted inward bias towards the centre of its marker's
  image (the detected outline sits inside the true one, so ranges come out long), then gets
  Gaussian noise whose sigma grows with the range and the viewing angle. The fit is
  ``python -m imavctl.runtime.fit_camera`` (rendered frames with blur, noise, exposure and
  compression artefacts through the detector); its parameters and provenance are in
  ``imavctl/sim/camera_fit.toml`` (``sim.realism.fitted_corner_model``).

"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from imavctl.arena.model import Arena
from imavctl.config import FiniteFloat
from imavctl.geometry import Array
from imavctl.jit import njit, warmup
from imavctl.messages import MarkerObservation, MarkerObservations, Pose6
from imavctl.planning.visibility import MarkerVisibility, VisibilityLimits, visible_kernel
from imavctl.platform.camera import CameraModel, marker_object_points, pnp_to_drone_markers
from imavctl.platform.ippe_square import ippe_square
from imavctl.sim.realism import CornerModel


class MarkerSensorConfig(VisibilityLimits):
    """The detector's limits (VisibilityLimits) plus the measurement's noise and blur."""

    pixel_noise_px: FiniteFloat = Field(
        default=0.7, ge=0.0, description="corner noise std without a corner model (our choice)"
    )
    corner_model: CornerModel | None = Field(
        default=None,
        description="fitted noise + inward bias of real detection (None: pixel_noise_px, no bias)",
    )
    blur_start_radps: FiniteFloat = Field(
        default=1.5, gt=0.0, description="yaw rate where blur drop-out starts"
    )
    blur_full_radps: FiniteFloat = Field(
        default=3.5, gt=0.0, description="yaw rate where every marker is lost"
    )


@njit
def _other_drones_kernel(poses, self_index, radius_m, min_height_m):
    """(K, 4) spheres [x, y, z, r] of the drones other than self_index above min_height_m, in
    index order, from the fleet's (N, >=3) poses."""
    count = 0
    for i in range(poses.shape[0]):
        if i != self_index and poses[i, 2] > min_height_m:
            count += 1
    out = np.empty((count, 4))
    k = 0
    for i in range(poses.shape[0]):
        if i != self_index and poses[i, 2] > min_height_m:
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = (
                poses[i, 0],
                poses[i, 1],
                poses[i, 2],
                radius_m,
            )
            k += 1
    return out


AIRBORNE_M = 0.05
"""Above this height (m) another drone hides markers from a camera."""


@njit
def _fleet_visible_kernel(
    poses, self_index, radius_m, t_bc, points, normals, params, circles, walls, windows
):
    """visible_kernel from the pose of drone self_index, a row of the fleet's (N, 6) poses, with
    the other airborne drones as occluders (_other_drones_kernel): one call per frame."""
    occluders = _other_drones_kernel(poses, self_index, radius_m, AIRBORNE_M)
    p = poses[self_index]
    x, y, z, yaw, pitch, roll = p[0], p[1], p[2], p[3], p[4], p[5]
    arena = (t_bc, points, normals, params, circles, walls, windows)
    return visible_kernel(x, y, z, yaw, pitch, roll, *arena, occluders)


def other_drones_as_spheres(
    poses: Array, self_index: int, radius_m: float, min_height_m: float = AIRBORNE_M
) -> Array | None:
    """The occluders of drone self_index's camera: the other airborne drones as (K, 4) spheres
    [x, y, z, r] in index order (None when there are none). One kernel call per frame."""
    spheres = _other_drones_kernel(
        np.array(poses, dtype=float), int(self_index), float(radius_m), float(min_height_m)
    )
    return spheres if len(spheres) else None


class GeometricMarkerSensor(MarkerVisibility):
    """Simulated marker detections from the ground-truth pose (see module docstring)."""

    config: MarkerSensorConfig

    def __init__(self, arena: Arena, camera: CameraModel, config: MarkerSensorConfig | None = None):
        super().__init__(arena, camera, config or MarkerSensorConfig())
        self._id_list: list[int] = self.ids.tolist()
        model = self.config.corner_model
        self._corner_params = None if model is None else corner_model_params(model)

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
        _, _, idx, corners = self.visible(drone_pose, occluders)
        return self._detections(drone_pose, idx, corners, rng, now_s, yaw_rate_radps)

    def observe_in_fleet(
        self,
        poses: Array,
        index: int,
        radius_m: float,
        rng: np.random.Generator,
        now_s: float,
        yaw_rate_radps: float = 0.0,
    ) -> MarkerObservations:
        """``observe`` from drone ``index``'s pose, a row of the fleet's (N, 6) ``poses`` [x_m,
        y_m, z_m, yaw_rad, pitch_rad, roll_rad], the other airborne drones (spheres of
        ``radius_m``) hiding markers, as other_drones_as_spheres gives them: one kernel call
        for the occluders and the visibility."""
        poses = np.ascontiguousarray(poses, dtype=float)
        _, _, idx, corners = _fleet_visible_kernel(poses, index, radius_m, *self._arrays)
        return self._detections(poses[index], idx, corners, rng, now_s, yaw_rate_radps)

    def _detections(
        self,
        drone_pose: Pose6 | Array,
        idx: Array,
        corners: Array,
        rng: np.random.Generator,
        now_s: float,
        yaw_rate_radps: float,
    ) -> MarkerObservations:
        """The visible markers ``idx`` (true corners (k, 4, 2) px) as measured: blur drop-out,
        corner noise, IPPE-square pose."""
        cfg = self.config
        if len(idx) and abs(yaw_rate_radps) > cfg.blur_start_radps:
            span = max(cfg.blur_full_radps - cfg.blur_start_radps, 1e-9)
            p_drop = min(1.0, (abs(yaw_rate_radps) - cfg.blur_start_radps) / span)
            kept = rng.random(len(idx)) >= p_drop
            idx, corners = idx[kept], corners[kept]
        if not len(idx):
            return MarkerObservations(time_s=now_s, observations=())
        if cfg.corner_model is None:
            noisy = corners + rng.normal(0.0, cfg.pixel_noise_px, size=(len(idx), 4, 2))
        else:
            noisy = self._detected_corners(drone_pose, idx, corners, rng)
        poses = _measure_kernel(self.object_points, idx, noisy, self._K, self._t_bc).tolist()
        ids = self._id_list
        observations = [
            MarkerObservation(ids[k], tuple(p[:6]), p[6])
            for k, p in zip(idx.tolist(), poses)
            if not math.isnan(p[6])
        ]
        return MarkerObservations(time_s=now_s, observations=tuple(observations))

    def _detected_corners(
        self,
        drone_pose: Pose6 | Array,
        idx: Array,
        corners: Array,
        rng: np.random.Generator,
    ) -> Array:
        """The true corners (k, 4, 2) as the config's corner model says the detector finds them:
        shifted inward, then noisy (one kernel call; k x 4 x 2 standard normals drawn first)."""
        assert self._corner_params is not None
        z = rng.standard_normal(size=corners.shape)
        return _corner_model_kernel(
            np.asarray(drone_pose, dtype=float),
            self._t_body_camera,
            np.ascontiguousarray(corners),
            self.centres[idx],
            self.normals[idx],
            z,
            self._corner_params,
        )


def corner_model_params(model: CornerModel) -> Array:
    """The CornerModel's numbers in the kernel's order: sigma a, b, c, sigma floor, bias d, e."""
    return np.array(
        [
            model.sigma_px_at_0,
            model.sigma_px_per_m,
            model.sigma_px_per_tan2,
            model.sigma_px_min,
            model.bias_px_at_0,
            model.bias_px_per_m,
        ]
    )


@njit
def _corner_model_kernel(pose, t_bc, corners, centres, normals, z, params):
    """(k, 4, 2) detected corners: each true corner moved inward (towards its marker's mean
    corner) by max(d + e r, 0) px, then + z * max(a + b r + c tan^2 theta, floor) px; r is the
    camera-to-centre range (m) and cos theta = -ray . normal / r, the camera at pose's
    T_world_body T_body_camera. The CornerModel's formula (sim/realism.py) in one call."""
    cy, sy = math.cos(pose[3]), math.sin(pose[3])
    cp, sp = math.cos(pose[4]), math.sin(pose[4])
    cr, sr = math.cos(pose[5]), math.sin(pose[5])
    # R = Rz(yaw) Ry(pitch) Rx(roll) applied to the camera's mount point
    mx, my, mz = t_bc[0, 3], t_bc[1, 3], t_bc[2, 3]
    cam = np.empty(3)
    cam[0] = pose[0] + cy * cp * mx + (cy * sp * sr - sy * cr) * my + (cy * sp * cr + sy * sr) * mz
    cam[1] = pose[1] + sy * cp * mx + (sy * sp * sr + cy * cr) * my + (sy * sp * cr - cy * sr) * mz
    cam[2] = pose[2] - sp * mx + cp * sr * my + cp * cr * mz
    a, b, c, floor, d, e = params[0], params[1], params[2], params[3], params[4], params[5]
    out = np.empty_like(corners)
    for k in range(corners.shape[0]):
        rx, ry, rz = centres[k, 0] - cam[0], centres[k, 1] - cam[1], centres[k, 2] - cam[2]
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        cos_f = -(rx * normals[k, 0] + ry * normals[k, 1] + rz * normals[k, 2]) / r
        cos2 = max(cos_f * cos_f, 1e-6)
        sigma = max(a + b * r + c * (1.0 - cos2) / cos2, floor)
        bias = max(d + e * r, 0.0)
        mu = 0.25 * (corners[k, 0, 0] + corners[k, 1, 0] + corners[k, 2, 0] + corners[k, 3, 0])
        mv = 0.25 * (corners[k, 0, 1] + corners[k, 1, 1] + corners[k, 2, 1] + corners[k, 3, 1])
        for j in range(4):
            du, dv = mu - corners[k, j, 0], mv - corners[k, j, 1]
            norm = max(math.sqrt(du * du + dv * dv), 1e-9)
            out[k, j, 0] = corners[k, j, 0] + bias * du / norm + sigma * z[k, j, 0]
            out[k, j, 1] = corners[k, j, 1] + bias * dv / norm + sigma * z[k, j, 1]
    return out


@njit
def _measure_kernel(object_points, idx, corners, camera_matrix, t_bc):
    """(k, 7) T_drone_marker and range [x, y, z, yaw, pitch, roll, range_m] of the markers ``idx``
    from their detected corners (k, 4, 2) px: one IPPE-square call for the frame (Collins and
    Bartoli 2014, platform/ippe_square.py: OpenCV's SOLVEPNP_IPPE_SQUARE), then
    pnp_to_drone_markers; the range is NaN where the corners are degenerate (no pose)."""
    objects = np.empty((idx.shape[0], 4, 3))
    for j in range(idx.shape[0]):  # element loops, not slice assignments (see imavctl.jit)
        for c in range(4):
            for a in range(3):
                objects[j, c, a] = object_points[idx[j], c, a]
    pnp = np.zeros((idx.shape[0], 2, 3, 1))
    solved = ippe_square(objects, corners, camera_matrix, pnp)
    poses = pnp_to_drone_markers(pnp, t_bc)
    for j in range(idx.shape[0]):
        if not solved[j]:
            poses[j, 6] = np.nan
    return poses


@warmup
def _warm_up_kernels() -> None:
    """Compile (or load) the fleet-occluder, fleet-visibility, measurement and corner-model
    kernels (the visibility kernel warms up in its module)."""
    other_drones_as_spheres(np.zeros((3, 6)), 1, 0.26)
    points = np.zeros((1, 5, 3))
    points[0, :, 0] = 2.0
    params = np.array(
        [0.5, 5.5, 0.3, 2.0, 2.0, 637.0, 357.0, 115.0, 1280.0, 560.0, 560.0, 320.0, 180.0]
    )
    walls = np.zeros((1, 11))
    walls[0, [2, 5, 7, 8, 10]] = 1.0  # a wall of length 1 and height 1 along x (as visibility's)
    arrays = (np.eye(4), points, np.ones((1, 3)), params, np.zeros((1, 3)), walls)
    _fleet_visible_kernel(np.zeros((3, 6)), 1, 0.26, *arrays, np.zeros((1, 4)))
    corners = np.array([[[-1.0, -1], [1, -1], [1, 1], [-1, 1]]]) * 20.0 + 300.0
    _measure_kernel(
        marker_object_points(0.2)[None],
        np.zeros(1, dtype=np.intp),
        corners,
        CameraModel().K,
        np.eye(4),
    )
    _corner_model_kernel(
        np.zeros(6),
        np.eye(4),
        np.ones((1, 4, 2)),
        np.ones((1, 3)),
        np.ones((1, 3)),
        np.zeros((1, 4, 2)),
        np.ones(6),
    )
