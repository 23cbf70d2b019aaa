"""Fit the geometric marker sensor's corner model to detection on rendered frames.

``python -m imavctl.runtime.fit_camera [--samples N] [--seed S] [--quick] [--out FILE]``
(defaults: 2000 views, seed 1; ``--out imavctl/sim/camera_fit.toml`` rewrites the packaged fit).
It lives in runtime/ because it joins the simulator's renderer and the agent's detector, which
meet only here (the layer contracts).

1. Views: an ArUco marker (0.253 m, a few ids) seen from a random pose at 0.75-7 m and 0-70 deg
   off its normal (mostly from the side, a little from above or below), anywhere in the image,
   the drone slightly tilted. Each frame has what real frames have, drawn at random per view:
   lens blur, motion blur from random angular rates and velocity, an exposure gain, 1-3 grey
   levels of sensor noise, and either JPEG (quality 60-95) or H.264 at the AR Drone's bitrate
   (three frames of a short approach through one encoder, the last one measured, so it is a
   P-frame as in a stream). Rendering is ``sim.camera_render`` (its ``RenderEffects``).
   (``runtime/camera_views.py``.)
2. Detection: the project's detector (``agent.marker_detector.MarkerDetector``, its ArUco
   parameters and PnP) on each frame; its corners against the true projected outline.
3. Fit (``sim.realism.CornerModel``): the noise std per image axis around the corners' mean
   inward shift, per (range, angle) cell (gross misses over ``GROSS_PX`` excluded and counted),
   fitted as sigma = a + b r + c tan^2(theta) by weighted least squares; the inward bias as
   d + e r on the shift that explains the detector's PnP range per range bin (``range_cells``
   says why not the corners' own mean shift, which is printed beside it).
4. Check: the same views through the geometric sensor, ``ideal`` (0.7 px, no bias) and with the
   fitted model, against the image-based detections: per range bin the detection rate, the
   median position and orientation errors, the planar-flip rate (orientation error over
   ``FLIP_DEG``, all views and head-on ones) and the median signed range error. Both tables are
   printed (markdown); ``--out`` writes the parameters and their provenance (TOML, no date).

Seeded: the same seed and sample count give the same file (libx264 runs single-threaded).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from imavctl.geometry import Array, pose_to_matrix
from imavctl.platform.camera import CameraModel, marker_object_points
from imavctl.runtime.camera_views import (
    H264_SHARE,
    MARKER_IDS,
    View,
    collect,
    fit_arena,
)
from imavctl.sim.marker_sensor import GeometricMarkerSensor, MarkerSensorConfig
from imavctl.sim.realism import CAMERA_FIT_FILE, CornerModel, FitProvenance

MARKER_SIZE_M = 0.253
GROSS_PX = 4.0
FLIP_DEG = 10.0
RANGE_BINS_M = (0.75, 1.5, 2.5, 3.5, 4.5, 5.5, 7.0)
ANGLE_BINS_DEG = (0.0, 20.0, 40.0, 55.0, 70.0)
FIT_RANGE_BINS_M = (0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.75, 4.25, 4.75, 5.25)
HEAD_ON_DEG = 15.0
COMMAND = "python -m imavctl.runtime.fit_camera"


def _rotation_angle_deg(a: Array, b: Array) -> float:
    ra, rb = pose_to_matrix(a)[:3, :3], pose_to_matrix(b)[:3, :3]
    c = (float(np.trace(ra.T @ rb)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def corner_residuals(views: list[View]) -> tuple[Array, Array, Array, Array]:
    """Per detected corner: range (m), tan^2 of the angle, inward shift and tangential error (px)."""
    rows = []
    for v in views:
        if v.detected_corners is None:
            continue
        inward = v.true_corners.mean(axis=0) - v.true_corners
        inward /= np.linalg.norm(inward, axis=1, keepdims=True)
        tangent = np.c_[-inward[:, 1], inward[:, 0]]
        res = v.detected_corners - v.true_corners
        tan2 = math.tan(math.radians(v.angle_deg)) ** 2
        for c in range(4):
            rows.append((v.range_m, tan2, float(res[c] @ inward[c]), float(res[c] @ tangent[c])))
    a = np.array(rows, dtype=float).reshape(-1, 4)
    return a[:, 0], a[:, 1], a[:, 2], a[:, 3]


@dataclass
class Cell:
    range_m: float
    tan2: float
    angle_deg: float
    count: int
    gross: int
    bias_px: float
    sigma_px: float


def cells(views: list[View]) -> list[Cell]:
    """Mean inward shift and noise std per image axis in each (range, angle) cell."""
    r, tan2, inward, tangential = corner_residuals(views)
    angle = np.degrees(np.arctan(np.sqrt(tan2)))
    out = []
    for r0, r1 in itertools.pairwise(FIT_RANGE_BINS_M):
        for a0, a1 in itertools.pairwise(ANGLE_BINS_DEG):
            sel = (r >= r0) & (r < r1) & (angle >= a0) & (angle < a1)
            gross = sel & (np.hypot(inward, tangential) > GROSS_PX)
            use = sel & ~gross
            n = int(use.sum())
            if n < 24:
                continue
            b = float(inward[use].mean())
            var = 0.5 * (float(np.var(inward[use])) + float(np.mean(tangential[use] ** 2)))
            out.append(
                Cell(
                    float(r[use].mean()),
                    float(tan2[use].mean()),
                    float(angle[use].mean()),
                    n,
                    int(gross.sum()),
                    b,
                    math.sqrt(var),
                )
            )
    return out


def _pnp_range_m(corners: Array, camera: CameraModel) -> float:
    """Camera-to-marker range (m) of IPPE-square PnP on 4 corners (px)."""
    _, _, tvec = cv2.solvePnP(
        marker_object_points(MARKER_SIZE_M),
        np.ascontiguousarray(corners, dtype=float),
        camera.K,
        None,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    return float(np.linalg.norm(tvec))


@dataclass
class RangeCell:
    range_m: float
    views: int
    corner_bias_px: float  # mean inward component of the corner residuals
    range_bias_px: float  # median inward shift that gives the detector's PnP range


def range_cells(views: list[View]) -> list[RangeCell]:
    """Per range bin: the corners' mean inward shift, and the shift that explains the range.

    The second is what the sensor applies: for each view, the inward shift s (px, towards the
    image centre of the marker, every corner alike) that moves PnP's range from the true
    corners' to the detector's, s = (r_detected - r_true) / (r(1 px) - r_true) to first order.
    The corners' own mean shift over-predicts the range error by up to 0.4 % at 2.5-4.5 m: the
    detector's other corner errors shorten the range more than independent noise does."""
    camera = CameraModel()
    r, _, inward, _ = corner_residuals(views)
    rows = []
    for v in views:
        if v.detected_corners is None:
            continue
        toward = v.true_corners.mean(axis=0) - v.true_corners
        toward /= np.linalg.norm(toward, axis=1, keepdims=True)
        r_true = _pnp_range_m(v.true_corners, camera)
        r_one = _pnp_range_m(v.true_corners + toward, camera)
        r_det = _pnp_range_m(v.detected_corners, camera)
        rows.append((v.range_m, (r_det - r_true) / (r_one - r_true)))
    per_view = np.array(rows, dtype=float).reshape(-1, 2)
    out = []
    for r0, r1 in itertools.pairwise(FIT_RANGE_BINS_M):
        sel = (per_view[:, 0] >= r0) & (per_view[:, 0] < r1)
        corners = (r >= r0) & (r < r1) & (np.abs(inward) < GROSS_PX)
        if sel.sum() < 6:
            continue
        out.append(
            RangeCell(
                float(per_view[sel, 0].mean()),
                int(sel.sum()),
                float(inward[corners].mean()),
                float(np.median(per_view[sel, 1])),
            )
        )
    return out


def _wls(design: Array, target: Array, weights: Array) -> Array:
    w = np.sqrt(weights)
    return np.asarray(np.linalg.lstsq(design * w[:, None], target * w, rcond=None)[0], dtype=float)


def fit(views: list[View], seed: int) -> tuple[CornerModel, list[Cell], list[RangeCell]]:
    """Weighted least squares of the CornerModel: sigma on the (range, angle) cells (weights:
    corner counts), the bias on the range cells' range-explaining shift (weights: views)."""
    cs, rs = cells(views), range_cells(views)
    if len(cs) < 3 or len(rs) < 2:
        raise SystemExit("fit_camera: too few detections to fit (more --samples)")
    sigma = _wls(
        np.c_[np.ones(len(cs)), [c.range_m for c in cs], [c.tan2 for c in cs]],
        np.array([c.sigma_px for c in cs]),
        np.array([c.count for c in cs], dtype=float),
    )
    bias = _wls(
        np.c_[np.ones(len(rs)), [c.range_m for c in rs]],
        np.array([c.range_bias_px for c in rs]),
        np.array([c.views for c in rs], dtype=float),
    )
    model = CornerModel(
        sigma_px_at_0=max(0.0, round(float(sigma[0]), 4)),
        sigma_px_per_m=round(float(sigma[1]), 4),
        sigma_px_per_tan2=round(float(sigma[2]), 4),
        bias_px_at_0=round(float(bias[0]), 4),
        bias_px_per_m=round(float(bias[1]), 4),
        provenance=FitProvenance(
            command=f"{COMMAND} --samples {len(views)} --seed {seed}",
            seed=seed,
            samples=len(views),
            corners=sum(c.count for c in cs),
            artefacts=(
                "lens blur 0.3-0.8 px, motion blur (rates, 0-0.6 m/s), exposure gain, "
                f"noise 1-3 grey levels, {round(100 * H264_SHARE)} % H.264 1000 kbps "
                "(3-frame bursts), the rest JPEG quality 60-95"
            ),
            marker_size_m=MARKER_SIZE_M,
        ),
    )
    return model, cs, rs


def residual_table(model: CornerModel, cs: list[Cell], rs: list[RangeCell]) -> str:
    """Measured vs fitted sigma per (range, angle) cell, and the bias per range bin (markdown)."""
    lines = [
        "| range | angle | corners | gross | sigma measured | sigma fitted |",
        "|---|---|---|---|---|---|",
    ]
    for c in cs:
        cos = math.cos(math.atan(math.sqrt(c.tan2)))
        sig = float(model.sigma_px(np.array([c.range_m]), np.array([cos]))[0])
        lines.append(
            f"| {c.range_m:.2f} m | {c.angle_deg:.0f}° | {c.count} | {c.gross} "
            f"| {c.sigma_px:.3f} px | {sig:.3f} px |"
        )
    lines += [
        "",
        "| range | views | corners' inward shift | range-explaining shift | bias fitted |",
        "|---|---|---|---|---|",
    ]
    for rc in rs:
        b = float(model.bias_px(np.array([rc.range_m]))[0])
        lines.append(
            f"| {rc.range_m:.2f} m | {rc.views} | {rc.corner_bias_px:.3f} px "
            f"| {rc.range_bias_px:.3f} px | {b:.3f} px |"
        )
    return "\n".join(lines)


def _errors(truth: Array, est: Array) -> tuple[float, float, float]:
    """Position error (m), orientation error (deg), signed range error (%)."""
    r_true = float(np.linalg.norm(truth[:3]))
    return (
        float(np.linalg.norm(est[:3] - truth[:3])),
        _rotation_angle_deg(truth, est),
        100.0 * (float(np.linalg.norm(est[:3])) - r_true) / r_true,
    )


def compare(views: list[View], model: CornerModel, seed: int) -> str:
    """Image-based vs geometric (ideal and fitted) per range bin, on the same views (markdown)."""
    arena = fit_arena()
    camera = CameraModel()
    sensors = {
        "ideal": GeometricMarkerSensor(arena, camera),
        "fitted": GeometricMarkerSensor(arena, camera, MarkerSensorConfig(corner_model=model)),
    }
    rows: dict[str, list[tuple[float, float, bool, tuple[float, float, float] | None]]] = {
        name: [] for name in ("image", *sensors)
    }
    for n, v in enumerate(views):
        rows["image"].append(
            (
                v.range_m,
                v.angle_deg,
                v.image_pose is not None,
                None if v.image_pose is None else _errors(v.truth, v.image_pose),
            )
        )
        mid = MARKER_IDS[v.marker]
        for name, sensor in sensors.items():
            obs = sensor.observe(tuple(v.pose), np.random.default_rng([seed, n]), 0.0)
            est = [np.array(o.pose_in_drone) for o in obs.observations if o.marker_id == mid]
            rows[name].append(
                (v.range_m, v.angle_deg, bool(est), _errors(v.truth, est[0]) if est else None)
            )
    lines = [
        "| range | views | detected (image / ideal / fitted) | position error, median (image / ideal / fitted) "
        "| orientation error, median | flips > 10° | flips head-on (< 15°), of views | range error, median |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def stat(name: str, r0: float, r1: float, what: str) -> str:
        sel = [row for row in rows[name] if r0 <= row[0] < r1]
        det = [row for row in sel if row[3] is not None]
        if what == "detected":
            return f"{100.0 * len(det) / max(1, len(sel)):.0f} %"
        if what == "head-on":
            det = [row for row in det if row[1] < HEAD_ON_DEG]
        if not det:
            return "–"
        errs = np.array([row[3] for row in det])
        if what == "pos":
            return f"{100.0 * np.median(errs[:, 0]):.1f}"
        if what == "rot":
            return f"{np.median(errs[:, 1]):.2f}"
        if what in ("flips", "head-on"):
            return f"{100.0 * np.mean(errs[:, 1] > FLIP_DEG):.0f}"
        return f"{np.median(errs[:, 2]):+.2f}"

    names = ("image", "ideal", "fitted")
    for r0, r1 in itertools.pairwise(RANGE_BINS_M):
        n_views = sum(1 for row in rows["image"] if r0 <= row[0] < r1)
        n_head_on = sum(1 for row in rows["image"] if r0 <= row[0] < r1 and row[1] < HEAD_ON_DEG)
        cols = [
            " / ".join(stat(name, r0, r1, w) for name in names)
            for w in ("detected", "pos", "rot", "flips", "head-on", "range")
        ]
        lines.append(
            f"| {r0:g}-{r1:g} m | {n_views} | {cols[0]} | {cols[1]} cm | {cols[2]}° | {cols[3]} % "
            f"| {cols[4]} % of {n_head_on} | {cols[5]} % |"
        )
    return "\n".join(lines)


def write(model: CornerModel, path: Path) -> None:
    """The parameters and their provenance as TOML (``fitted_corner_model`` reads it)."""
    data = model.model_dump(exclude_none=True)
    header = (
        "# Corner model of the geometric marker sensor, fitted to the project's detector on rendered\n"
        f"# frames. Written by `{model.provenance.command if model.provenance else COMMAND}`;\n"
        "# do not edit by hand: re-run it (imavctl/runtime/fit_camera.py says how it fits).\n"
    )
    path.write_text(header + tomli_w.dumps(data), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--samples", type=int, default=None, help="views (default 2000, --quick 300)"
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="300 views (tests)")
    parser.add_argument(
        "--out", type=Path, default=None, help=f"TOML to write (the package's: {CAMERA_FIT_FILE})"
    )
    args = parser.parse_args(argv)
    samples = args.samples if args.samples is not None else (300 if args.quick else 2000)
    views = collect(samples, args.seed)
    model, cs, rs = fit(views, args.seed)
    print(f"## Corner model fit ({samples} views, seed {args.seed})\n")
    print(model.model_dump_json(indent=2, exclude={"provenance"}))
    print("\n" + residual_table(model, cs, rs))
    print("\n## Geometric sensor vs detection on the same rendered views\n")
    print(compare(views, model, args.seed))
    if args.out is not None:
        write(model, args.out)
        print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
