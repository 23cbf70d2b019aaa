"""What a run log (run.mcap, read by ``record.reader``) says of each drone after the run.

The report's Table 1 figures recomputed from the recorded channels (``recompute_metrics``:
tracking RMS over the scored samples, estimate errors against the truth), the tracking errors as
time series for the plots, and what each drone believed at the end: the unknown poles it mapped
(``pole_estimates``) and its window markers. The in-run scoring is ``analysis/metrics.py``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from imavctl.analysis.metrics import SCORED_PHASE, rms
from imavctl.geometry import wrap_angles
from imavctl.record.reader import DroneData, PoseSeries, RunData


def best_pose(
    data: DroneData, order: tuple[str, ...] = ("truth", "localization", "odometry")
) -> tuple[str, PoseSeries] | None:
    """The first of ``order``'s pose kinds the drone recorded: (kind, series), or None."""
    for kind in order:
        series = data.pose_series(kind)
        if series is not None:
            return kind, series
    return None


def pole_estimates(run: RunData, drone_id: int) -> list[tuple[str, float, float, float]]:
    """(name, x, y, radius) of the unknown poles as the drone last believed them.

    From its ``obstacles`` channel when recorded; else from its mapped markers: each marker sits on
    the pole surface facing outwards, so the centre is the marker minus radius along its normal.
    """
    data = run.drones.get(drone_id)
    if data is None:
        return []
    if data.obstacles:
        return [
            (p.name, p.center_xy[0], p.center_xy[1], p.radius_m)
            for p in data.obstacles[-1][1]
            if not p.known
        ]
    arena = run.arena
    if arena is None:
        return []
    if not data.landmarks:  # the runtime's report.json: per_drone[].unknown_poles[].estimate
        entry = next(
            (
                d
                for d in (run.report or {}).get("per_drone", [])
                if isinstance(d, dict) and d.get("id") == drone_id
            ),
            {},
        )
        out = []
        for pole in entry.get("unknown_poles") or []:
            est = pole.get("estimate") if isinstance(pole, dict) else None
            if est and pole.get("name") in arena.pole_by_name:
                radius_m = arena.pole_by_name[pole["name"]].radius_m
                out.append((pole["name"], float(est[0]), float(est[1]), radius_m))
        return out
    sums: dict[str, list[float]] = {}
    for lm in data.landmarks[-1][1]:
        marker = arena.marker_by_id.get(lm.marker_id)
        if lm.known or marker is None or marker.on not in arena.pole_by_name:
            continue
        pole = arena.pole_by_name[marker.on]
        x, y, _, yaw = lm.pose[:4]
        acc = sums.setdefault(pole.name, [0.0, 0.0, 0.0, pole.radius_m])
        acc[0] += x - pole.radius_m * math.cos(yaw)
        acc[1] += y - pole.radius_m * math.sin(yaw)
        acc[2] += 1
    return [(name, sx / n, sy / n, r) for name, (sx, sy, n, r) in sums.items()]


def mapped_window_markers(run: RunData, drone_id: int) -> list[tuple[float, float]]:
    """(x, y) of the window markers the drone mapped (its last landmark map)."""
    data = run.drones.get(drone_id)
    if data is None or not data.landmarks or run.arena is None:
        return []
    windows = {w.name for _, w in run.arena.windows}
    out = []
    for lm in data.landmarks[-1][1]:
        marker = run.arena.marker_by_id.get(lm.marker_id)
        if not lm.known and marker is not None and marker.on in windows:
            out.append((lm.pose[0], lm.pose[1]))
    return out


# Tracking-channel keys understood (first match wins), with the scale to m / rad.
TRACKING_KEYS = {
    "e_ct_m": (("e_ct_m", 1.0), ("cross_track_error_m", 1.0)),
    "e_horizontal_m": (("e_horizontal_m", 1.0), ("horizontal_error_m", 1.0)),
    "e_vertical_m": (("e_vertical_m", 1.0), ("vertical_error_m", 1.0)),
    "e_yaw_rad": (("e_yaw_rad", 1.0), ("yaw_error_rad", 1.0), ("yaw_error_deg", math.pi / 180.0)),
}


def interp_angle(t: np.ndarray, ts: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Angles [rad] sampled at ``ts`` interpolated at ``t`` across the +-pi wrap, wrapped back."""
    out = np.interp(t, ts, np.unwrap(angle))
    return wrap_angles(out)


def tracking_errors(data: DroneData) -> dict[str, np.ndarray] | None:
    """Time series of the tracking errors of one drone and ``scored`` (bool: in the phase the
    report's RMS covers). From the recorded tracking channel (the samples the report scored);
    for a log without it, the localization (else odometry, truth) estimate against the recorded
    controller reference, every sample scored."""
    tr = data.tracking
    if len(tr):
        columns = {}
        for name, aliases in TRACKING_KEYS.items():
            column = np.full(len(tr), np.nan)
            for alias, scale in aliases:
                values = tr.column(alias)
                if np.isfinite(values).any():
                    column = values * scale
                    break
            columns[name] = column
        if np.isfinite(columns["e_ct_m"]).any():
            scored = np.array([row.get("phase", SCORED_PHASE) == SCORED_PHASE for row in tr.rows])
            return {"t_s": tr.t_s, **columns, "scored": scored}
    ref = data.pose_series("reference")
    found = best_pose(data, ("localization", "odometry", "truth"))
    if ref is None or found is None or len(found[1]) < 2:
        return None
    est = found[1]
    inside = (ref.t_s >= est.t_s[0]) & (ref.t_s <= est.t_s[-1])
    t = ref.t_s[inside]
    if len(t) == 0:
        return None
    dx = np.interp(t, est.t_s, est.x) - ref.x[inside]
    dy = np.interp(t, est.t_s, est.y) - ref.y[inside]
    dz = np.interp(t, est.t_s, est.z) - ref.z[inside]
    dyaw = interp_angle(t, est.t_s, est.yaw) - ref.yaw[inside]
    horizontal = np.hypot(dx, dy)
    return {
        "t_s": t,
        "e_ct_m": np.hypot(horizontal, dz),
        "e_horizontal_m": horizontal,
        "e_vertical_m": np.abs(dz),
        "e_yaw_rad": wrap_angles(dyaw),
        "scored": np.ones(len(t), dtype=bool),
    }


def estimate_error(
    est: PoseSeries | None, truth: PoseSeries | None
) -> tuple[float | None, float | None]:
    """(RMS 3-D position error [m], RMS yaw error [deg]) of an estimate against ground truth."""
    if est is None or truth is None or len(truth) < 2:
        return None, None
    inside, error = position_error(est, truth)
    t = est.t_s[inside]
    if not len(t):
        return None, None
    dyaw = interp_angle(t, truth.t_s, truth.yaw) - est.yaw[inside]
    dyaw = wrap_angles(dyaw)
    rms_yaw = rms(dyaw)
    return rms(error), None if rms_yaw is None else math.degrees(rms_yaw)


def position_error(est: PoseSeries, truth: PoseSeries) -> tuple[np.ndarray, np.ndarray]:
    """(mask of the estimate's samples inside the truth's time span, |estimate - truth| [m] at
    those samples)."""
    inside = (est.t_s >= truth.t_s[0]) & (est.t_s <= truth.t_s[-1])
    t = est.t_s[inside]
    d = np.column_stack(
        [
            est.x[inside] - np.interp(t, truth.t_s, truth.x),
            est.y[inside] - np.interp(t, truth.t_s, truth.y),
            est.z[inside] - np.interp(t, truth.t_s, truth.z),
        ]
    )
    return inside, np.linalg.norm(d, axis=1)


def recompute_metrics(run: RunData) -> list[dict[str, Any]]:
    """Per-drone Table 1 metrics from the recorded channels (keys as report.json's per_drone).

    Tracking RMS over the scored samples of the tracking channel: the same samples, so the same
    values, as report.json. Estimate errors from the recorded poses (10 Hz; the report scores
    20 Hz), so they agree with report.json to about a millimetre, not exactly.
    """
    rows = []
    for drone_id in run.drone_ids:
        data = run.drones[drone_id]
        row: dict[str, Any] = {"id": drone_id}
        errors = tracking_errors(data)
        if errors is not None:
            scored = errors["scored"]
            row["rms_cross_track_m"] = rms(errors["e_ct_m"][scored])
            row["rms_horizontal_m"] = rms(errors["e_horizontal_m"][scored])
            row["rms_vertical_m"] = rms(errors["e_vertical_m"][scored])
            yaw = rms(errors["e_yaw_rad"][scored])
            row["rms_yaw_deg"] = None if yaw is None else math.degrees(yaw)
        truth = data.pose_series("truth")
        row["localization_rms_m"], row["localization_yaw_rms_deg"] = estimate_error(
            data.pose_series("localization"), truth
        )
        row["odometry_rms_m"], _ = estimate_error(data.pose_series("odometry"), truth)
        rows.append(row)
    return rows
