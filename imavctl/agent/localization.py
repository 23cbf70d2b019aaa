"""Localization: EKF-SLAM on the 6D drone pose plus the poses of markers it maps (paper Sec. 3.3.3).

State ``[drone pose (6), mapped marker 1 (6), ...]`` with poses ``[x, y, z, yaw, pitch, roll]``.
Choice: mapped (unknown) markers live IN the state (EKF-SLAM), not one filter per landmark. The
drone and landmark errors are strongly correlated (a marker is mapped from the drone's own,
uncertain pose); a filter per landmark drops that correlation and becomes overconfident when the
same marker later corrects the drone. With at most a few dozen markers the state stays small
(IMAV 2013: 6 + 6*16 = 102).

- predict: increment = (previous odometry)^-1 ⊕ (current odometry) composed on the drone pose with
  the composition Jacobians. Q is physical and scales with the increment: sigma_xy = floor + k *
  distance, sigma_yaw = floor + k * |dyaw| + k' * distance (LocalizationConfig defaults; the
  original's per-step sigmas mixed units).
- correct: innovation of the paper h = pose_difference((pose ⊕ z), marker) with wrapped angles;
  known markers come from the arena (fixed), mapped ones from the state (dh/dm = -I). Each
  marker is gated on its own (chi-square, 6 dof); the accepted ones are stacked in one update
  (Joseph form). R grows with range^2 / size (depth), range / size (lateral, angles) and with the
  facing angle (see ``observation_covariance``).
- mapping: a marker id not in the map is added at pose ⊕ z when seen within ``init_max_range_m``,
  with the covariance J1 P J1' + J2 R J2' and the cross-covariance J1 P_r. A mapped marker whose
  observations are rejected ``reinit_after_rejections`` frames in a row (a planar-flip
  initialisation) is re-initialised from the current view.
- lock-out: when known markers are in view and every one is rejected
  ``relocalize_after_rejections`` frames in a row, the fixed map is right and the drone's own
  pose is not: its covariance grows by ``relocalize_sigma_xy_m`` / ``relocalize_sigma_yaw_deg``
  (:meth:`Localization.inflate`), again after each such streak, until the markers pass the gate
  and pull the estimate back. Without it an estimate a few tenths off with a covariance too small
  for it gates out every marker that would correct it, and stays off while markers are in view
  (the warehouse example, 3 drones, seed 3, real profile, under giving-way rules that made drones
  yield more than today's: one accepted frame in a fast yaw turn left drone 3
  0.15 m and 4 deg off, every marker after it was rejected for 40 s while its error grew to 0.7 m
  at a std of 0.19 m, and it flew into the bay's west wall).
Angles are wrapped to [-pi, pi) after every step (the original wrapped once).

The maths of predict and correct are compiled kernels (imavctl.agent.localization_model); this
module keeps the bookkeeping (which markers are known, mapped or new, rejection streaks, counts,
mapping) and the output. estimate() reuses its landmarks tuple until the map changes.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from imavctl.agent.localization_model import (
    OBSERVATION_ROW_FLOATS,
    ObservationModel,
    ProcessNoise,
)
from imavctl.agent.localization_model import correct as _correct_k
from imavctl.agent.localization_model import observation_covariance as _observation_covariance_k
from imavctl.agent.localization_model import predict as _predict_k
from imavctl.arena.model import Arena
from imavctl.config import FiniteFloat, StrictModel
from imavctl.geometry import Array, compose_with_jacobians, wrap_angles
from imavctl.jit import warmup
from imavctl.messages import (
    Landmark,
    LocalizationEstimate,
    MarkerObservations,
    OdometryEstimate,
    Pose6,
)

CHI2_6DOF_99 = 16.81


class LocalizationConfig(StrictModel):
    """Defaults are ours (the original's were buggy, [ref §4.5]); obs sigmas fitted to the geometric sensor."""

    initial_sigma_xy_m: FiniteFloat = Field(
        default=0.05, ge=0.0, description="take-off pad placement"
    )
    initial_sigma_z_m: FiniteFloat = Field(default=0.05, ge=0.0)
    initial_sigma_yaw_deg: FiniteFloat = Field(default=2.0, ge=0.0)
    initial_sigma_tilt_deg: FiniteFloat = Field(default=1.0, ge=0.0)
    # Process noise per odometry increment (30 Hz).
    q_xy_floor_m: FiniteFloat = Field(default=0.003, ge=0.0, description="per step, hover drift")
    q_xy_per_m: FiniteFloat = Field(default=0.06, ge=0.0, description="optical-flow scale error")
    q_z_floor_m: FiniteFloat = Field(default=0.002, ge=0.0)
    q_z_per_m: FiniteFloat = Field(default=0.03, ge=0.0)
    q_yaw_floor_rad: FiniteFloat = Field(default=0.001, ge=0.0)
    q_yaw_per_rad: FiniteFloat = Field(default=0.03, ge=0.0)
    q_yaw_per_m: FiniteFloat = Field(default=0.01, ge=0.0)
    q_tilt_rad: FiniteFloat = Field(default=0.003, ge=0.0, description="pitch/roll per step")
    # Observation model (sigma of T_drone_marker), for range r and marker size s.
    obs_pos_floor_m: FiniteFloat = Field(
        default=0.01, gt=0.0, description="map + calibration error"
    )
    obs_depth_per_r2_s: FiniteFloat = Field(default=0.0012, ge=0.0, description="m per (m^2/m)")
    obs_lateral_per_r_s: FiniteFloat = Field(default=0.0004, ge=0.0, description="m per (m/m)")
    obs_angle_floor_deg: FiniteFloat = Field(default=0.5, gt=0.0)
    obs_angle_per_r_s_deg: FiniteFloat = Field(
        default=0.22, ge=0.0, description="yaw/pitch, deg per (m/m)"
    )
    obs_facing_floor_cos: FiniteFloat = Field(
        default=0.3, gt=0.0, le=1.0, description="R /= max(cos, this)"
    )
    gate_chi2: FiniteFloat = Field(
        default=CHI2_6DOF_99, gt=0.0, description="chi-square 6 dof, 99%"
    )
    init_max_range_m: FiniteFloat = Field(
        default=4.0, gt=0.0, description="map new markers only this close"
    )
    reinit_after_rejections: int = Field(default=15, ge=1)
    relocalize_after_rejections: int = Field(
        default=15,
        ge=1,
        description="frames in a row with known markers in view and all of them rejected, after "
        "which the drone's own pose is taken to be wrong: its covariance grows (ours)",
    )
    relocalize_sigma_xy_m: FiniteFloat = Field(
        default=0.1, ge=0.0, description="position std added then, each such streak (ours)"
    )
    relocalize_sigma_yaw_deg: FiniteFloat = Field(
        default=1.5, ge=0.0, description="heading std added then, each such streak (ours)"
    )
    default_marker_size_m: FiniteFloat = Field(default=0.253, gt=0.0, description="[ref §3.6]")


def observation_model(cfg: LocalizationConfig) -> ObservationModel:
    """The observation noise model of a config (angles in radians)."""
    return ObservationModel(
        pos_floor_m=cfg.obs_pos_floor_m,
        depth_per_r2_s=cfg.obs_depth_per_r2_s,
        lateral_per_r_s=cfg.obs_lateral_per_r_s,
        angle_floor_rad=math.radians(cfg.obs_angle_floor_deg),
        angle_per_r_s_rad=math.radians(cfg.obs_angle_per_r_s_deg),
        facing_floor_cos=cfg.obs_facing_floor_cos,
    )


def process_noise(cfg: LocalizationConfig) -> ProcessNoise:
    """The process noise model of a config."""
    return ProcessNoise(
        xy_floor_m=cfg.q_xy_floor_m,
        xy_per_m=cfg.q_xy_per_m,
        z_floor_m=cfg.q_z_floor_m,
        z_per_m=cfg.q_z_per_m,
        yaw_floor_rad=cfg.q_yaw_floor_rad,
        yaw_per_rad=cfg.q_yaw_per_rad,
        yaw_per_m=cfg.q_yaw_per_m,
        tilt_rad=cfg.q_tilt_rad,
    )


def observation_covariance(z: Array, size_m: float, cfg: LocalizationConfig) -> Array:
    """6x6 covariance of a marker observation z = T_drone_marker (m, rad) of a marker of size_m.

    Position: depth (along the ray) sigma = floor + k r^2/s, lateral = floor + k r/s. Angles:
    yaw/pitch grow with r/s, roll (about the normal) less. Everything is divided by
    max(cos facing, floor).
    """
    out = np.empty((6, 6))
    _observation_covariance_k(np.asarray(z, dtype=float), size_m, observation_model(cfg), out)
    return out


@warmup
def _warm_localization() -> None:
    x = np.array([1.0, 2.0, 1.5, 0.3, 0.01, -0.02, 3.0, 2.5, 1.4, 1.6, 0.0, 0.0])
    P = np.eye(12) * 1e-3
    cfg = LocalizationConfig()
    _predict_k(
        np.zeros(6), np.array([0.01, 0.0, 0.0, 0.01, 0.0, 0.0]), x, P, tuple(process_noise(cfg))
    )
    obs = np.zeros((2, OBSERVATION_ROW_FLOATS))
    obs[0, :6] = (2.0, 0.1, 0.0, math.pi, 0.0, 0.0)
    obs[0, 6:12] = (3.0, 2.0, 1.5, 1.6, 0.0, 0.0)
    obs[0, 12:] = (0.253, -1.0)
    obs[1, :6] = (2.0, -0.1, 0.0, math.pi, 0.0, 0.0)
    obs[1, 12:] = (0.253, 6.0)
    model = tuple(observation_model(cfg))
    _correct_k(x, P, obs, model, CHI2_6DOF_99, np.empty(2), np.empty((1, 6, 6)))
    _observation_covariance_k(obs[0, :6].copy(), 0.253, observation_model(cfg), np.empty((6, 6)))


class Localization:
    """EKF-SLAM over the drone pose and the mapped markers (see the module docstring).

    Parameters
    ----------
    arena : Arena
        The arena: its known markers correct the drone, the others are mapped.
    initial_pose : Pose6
        The take-off pose in the world (m, rad).
    config : LocalizationConfig, optional
        Noise models, gate and mapping rules.

    Attributes
    ----------
    x : numpy.ndarray
        The state, drone pose then the mapped markers' poses (m, rad), 6 entries each.
    P : numpy.ndarray
        Its covariance.
    slots : dict[int, int]
        Mapped marker id -> offset of its pose in x.
    """

    def __init__(self, arena: Arena, initial_pose: Pose6, config: LocalizationConfig | None = None):
        self.config = cfg = config or LocalizationConfig()
        self.arena = arena
        self.known: dict[int, Array] = {m.id: np.array(m.pose) for m in arena.markers if m.known}
        self.sizes: dict[int, float] = {m.id: m.size_m for m in arena.markers}
        self.x = np.array(initial_pose, dtype=float)
        self.x[3:6] = wrap_angles(self.x[3:6])
        sxy, sz = cfg.initial_sigma_xy_m, cfg.initial_sigma_z_m
        syaw, stilt = (
            math.radians(cfg.initial_sigma_yaw_deg),
            math.radians(cfg.initial_sigma_tilt_deg),
        )
        self.P = np.diag([sxy**2, sxy**2, sz**2, syaw**2, stilt**2, stilt**2])
        self.slots: dict[int, int] = {}  # marker id -> state offset
        self.obs_count: dict[int, int] = {}
        self.reject_streak: dict[int, int] = {}
        self.known_reject_streak = 0  # frames in a row whose known markers were all rejected
        self.prev_odom: Array | None = None
        self.markers_used = 0
        self.markers_rejected = 0
        self.last_nis: list[float] = []
        self.time_s = 0.0
        # For the kernels: the known markers' [pose, size] rows, the config as float arrays, and the
        # landmarks tuple of estimate(), rebuilt only when the map changed (_map_version).
        self._known_rows = {
            mid: (*(float(v) for v in p), self.sizes[mid]) for mid, p in self.known.items()
        }
        self._known_landmarks: dict[int, Landmark] = {
            mid: self._known_landmark(mid) for mid in self.known
        }
        self._known_dirty: set[int] = set()  # known markers whose observation count changed
        self._obs_model_t = tuple(observation_model(cfg))  # the kernels take plain tuples
        self._process_noise = tuple(process_noise(cfg))
        self._map_version = 0
        self._landmarks: tuple[Landmark, ...] = ()
        self._landmarks_version = -1
        self._blocks = np.empty((0, 6, 6))  # the landmarks' covariance blocks at _blocks_version
        self._blocks_version = -1

    # --- prediction -----------------------------------------------------------------------
    def predict(self, odometry: OdometryEstimate) -> None:
        """Compose the odometry increment since the previous call on the drone pose.

        Parameters
        ----------
        odometry : OdometryEstimate
            The odometry EKF's latest estimate (pose in m, rad). The first call only stores it.
        """
        current = np.array(odometry.pose, dtype=float)
        self.time_s = odometry.time_s
        if self.prev_odom is not None:
            _predict_k(self.prev_odom, current, self.x, self.P, self._process_noise)
        self.prev_odom = current

    def inflate(self, xy_std_m: float, yaw_std_rad: float) -> None:
        """Add ``xy_std_m`` (m) of position and ``yaw_std_rad`` (rad) of heading uncertainty to
        the drone pose (in quadrature): after a gap in the agent's own steps the drone went
        somewhere unobserved, and the next markers must be able to pull the estimate there
        (not be gated out against a covariance that never grew)."""
        self.P[0, 0] += xy_std_m**2
        self.P[1, 1] += xy_std_m**2
        self.P[3, 3] += yaw_std_rad**2

    def rebase(self, odometry: OdometryEstimate) -> None:
        """Compose the next increments from ``odometry``: a jump of the odometry itself (its
        re-synchronisation after a gap) is not motion of the drone."""
        self.prev_odom = np.array(odometry.pose, dtype=float)
        self.time_s = odometry.time_s

    # --- correction -----------------------------------------------------------------------
    def correct(self, obs: MarkerObservations) -> None:
        """Gate each observation on its own, then one stacked update with the accepted ones.

        Markers not in the map are mapped (within ``init_max_range_m``); a mapped marker rejected
        ``reinit_after_rejections`` frames in a row is re-initialised from this view.

        Parameters
        ----------
        obs : MarkerObservations
            The markers seen in one frame, each as T_drone_marker (m, rad) with its range (m).
        """
        cfg = self.config
        self.time_s = max(self.time_s, obs.time_s)
        new: list[tuple[int, Array, Array]] = []
        reinit: list[int] = []
        rows = []  # per candidate: z (6), known marker pose (6, zeros if mapped), size, slot or -1
        cand = []
        for ob in obs.observations:
            mid = ob.marker_id
            known = self._known_rows.get(mid)
            if known is not None:
                rows.append((*ob.pose_in_drone, *known, -1.0))
            elif mid in self.slots:
                size = self.sizes.get(mid, cfg.default_marker_size_m)
                rows.append(
                    (*ob.pose_in_drone, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, size, float(self.slots[mid]))
                )
            else:
                if ob.range_m <= cfg.init_max_range_m:
                    z = np.array(ob.pose_in_drone, dtype=float)
                    size = self.sizes.get(mid, cfg.default_marker_size_m)
                    new.append((mid, z, observation_covariance(z, size, cfg)))
                continue
            cand.append(ob)
        self.last_nis = []
        if cand:
            nis = np.empty(len(cand))
            blocks = np.empty((len(self.slots), 6, 6))
            rows_array = np.array(rows, dtype=float)
            used = _correct_k(
                self.x, self.P, rows_array, self._obs_model_t, cfg.gate_chi2, nis, blocks
            )
            if used < 0:
                raise np.linalg.LinAlgError("Singular matrix")
            self.last_nis = nis_list = nis.tolist()
            gate = cfg.gate_chi2
            known_seen = known_used = False
            for ob, n in zip(cand, nis_list):
                mid = ob.marker_id
                is_known = mid in self.known
                known_seen |= is_known
                if n > gate:
                    self.markers_rejected += 1
                    if mid in self.slots:
                        streak = self.reject_streak.get(mid, 0) + 1
                        self.reject_streak[mid] = streak
                        if (
                            streak >= cfg.reinit_after_rejections
                            and ob.range_m <= cfg.init_max_range_m
                        ):
                            z = np.array(ob.pose_in_drone, dtype=float)
                            size = self.sizes.get(mid, cfg.default_marker_size_m)
                            reinit.append(mid)
                            new.append((mid, z, observation_covariance(z, size, cfg)))
                    continue
                if mid in self.slots:
                    self.reject_streak[mid] = 0
                elif is_known:
                    self._known_dirty.add(mid)
                    known_used = True
                self.obs_count[mid] = self.obs_count.get(mid, 0) + 1
            if known_seen:
                self._known_lockout(known_used)
            if used:
                self.markers_used += used
                self._map_version += 1
                self._blocks, self._blocks_version = blocks, self._map_version
        for mid in reinit:
            self._remove_landmark(mid)
        for mid, z, R in new:
            self._add_landmark(mid, z, R)

    def _known_lockout(self, accepted: bool) -> None:
        """Count the frames in a row whose known markers were all rejected; after
        ``relocalize_after_rejections`` of them, grow the pose covariance (the lock-out of the
        module docstring) and count afresh."""
        if accepted:
            self.known_reject_streak = 0
            return
        self.known_reject_streak += 1
        cfg = self.config
        if self.known_reject_streak >= cfg.relocalize_after_rejections:
            self.known_reject_streak = 0
            self.inflate(cfg.relocalize_sigma_xy_m, math.radians(cfg.relocalize_sigma_yaw_deg))

    def _add_landmark(self, mid: int, z: Array, R: Array) -> None:
        m, j1, j2 = compose_with_jacobians(self.x[:6], z)
        n = self.x.shape[0]
        P = self.P
        p_mm = j1 @ P[:6, :6] @ j1.T + j2 @ R @ j2.T
        p_mx = j1 @ P[:6, :]
        newP = np.zeros((n + 6, n + 6))
        newP[:n, :n] = P
        newP[n:, :n] = p_mx
        newP[:n, n:] = p_mx.T
        newP[n:, n:] = p_mm
        self.P = newP
        self.x = np.concatenate([self.x, m])
        self.slots[mid] = n
        self.obs_count[mid] = self.obs_count.get(mid, 0) + 1
        self.reject_streak[mid] = 0
        self._map_version += 1

    def _remove_landmark(self, mid: int) -> None:
        slot = self.slots.pop(mid)
        keep = np.r_[0:slot, slot + 6 : self.x.shape[0]]
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        for other, s in self.slots.items():
            if s > slot:
                self.slots[other] = s - 6
        self.obs_count[mid] = 0
        self._map_version += 1

    # --- output ---------------------------------------------------------------------------
    def estimate(self, now_s: float) -> LocalizationEstimate:
        """The drone pose and the map.

        Parameters
        ----------
        now_s : float
            Time stamp of the estimate (s).

        Returns
        -------
        LocalizationEstimate
            The drone pose (m, rad) and its 6x6 covariance, the known and mapped markers (poses
            in m, rad; mapped ones with their covariance) and the markers used / rejected so far.
        """
        # the landmarks tuple is reused until the map changes (an accepted update or a landmark
        # added or removed; predict does not touch it)
        if self._landmarks_version != self._map_version:
            self._landmarks = self._build_landmarks()
            self._landmarks_version = self._map_version
        return LocalizationEstimate(
            time_s=now_s,
            pose=tuple(self.x[:6].tolist()),
            covariance=self.P[:6, :6].copy(),
            landmarks=self._landmarks,
            markers_used=self.markers_used,
            markers_rejected=self.markers_rejected,
        )

    def _build_landmarks(self) -> tuple[Landmark, ...]:
        """Known markers (cached; only those whose count changed are rebuilt), then the mapped ones
        by id. Their covariance blocks come from the correct kernel, which copies them while P is
        in cache (in the sim, P is cold by the time estimate runs); else one numpy call."""
        known = self._known_landmarks
        for mid in self._known_dirty:
            known[mid] = self._known_landmark(mid)
        self._known_dirty.clear()
        if not self.slots:
            return tuple(known.values())
        n_mapped = len(self.slots)
        poses = self.x[6:].tolist()
        if self._blocks_version == self._map_version:
            blocks = self._blocks  # copied by the correct kernel (fresh array per update)
        else:
            k = np.arange(n_mapped)
            blocks = self.P[6:, 6:].reshape(n_mapped, 6, n_mapped, 6)[k, :, k, :]  # a copy
        counts = self.obs_count
        mapped = [
            Landmark(
                mid,
                tuple(poses[slot - 6 : slot]),
                False,
                blocks[(slot - 6) // 6],
                counts.get(mid, 0),
            )
            for mid, slot in sorted(self.slots.items())
        ]
        return (*known.values(), *mapped)

    def _known_landmark(self, mid: int) -> Landmark:
        return Landmark(
            mid, tuple(self.known[mid].tolist()), True, None, self.obs_count.get(mid, 0)
        )
