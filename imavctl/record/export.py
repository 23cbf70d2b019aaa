"""CSV export of a recorded run: one file per drone and channel kind, plus the run's events.

``export_csv`` reads the run with ``reader.read_run`` and writes plain tables (SI units in the
column names) for spreadsheets and scripts that do not read MCAP.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from imavctl.errors import SourceLocation, UsageError
from imavctl.record.foxglove import POSE_KINDS
from imavctl.record.reader import RecordSeries, read_run

_POSE_COLUMNS = ["x_m", "y_m", "z_m", "yaw_rad", "pitch_rad", "roll_rad"]


def _flatten(row: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        elif isinstance(value, list):
            out[name] = json.dumps(value)
        else:
            out[name] = "" if value is None else value
    return out


def export_csv(run_dir: Path | str, out_dir: Path | str | None = None) -> list[Path]:
    """One CSV per drone and channel kind (``drone1_truth.csv`` ...) plus ``events.csv``."""
    run = read_run(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path / "csv"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UsageError(
            f"cannot create the output directory: {error.strerror}", SourceLocation(str(out))
        ) from None
    written: list[Path] = []

    def write(name: str, header: list[str], rows: list[list[Any]]) -> None:
        path = out / name
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(header)
            writer.writerows(rows)
        written.append(path)

    event_header = ["t_s", "level", "text"]
    for drone_id in run.drone_ids:
        data = run.drones[drone_id]
        stem = f"drone{drone_id}"
        for kind in POSE_KINDS:
            series = data.pose_series(kind)
            if series is not None:
                rows = np.column_stack([series.t_s, series.as_array()]).tolist()
                write(f"{stem}_{kind}.csv", ["t_s", *_POSE_COLUMNS], rows)
        if data.trajectories:  # one row per waypoint; hover (no waypoints) is one row with index -1
            rows = []
            for sample in data.trajectories:
                goal = sample.goal or ("", "", "")
                if len(sample.waypoints) == 0:
                    rows.append([sample.t_s, sample.status, -1, "", "", "", *goal])
                for k, (x, y, z) in enumerate(sample.waypoints.tolist()):
                    rows.append([sample.t_s, sample.status, k, x, y, z, *goal])
            header = ["t_s", "status", "waypoint", "x_m", "y_m", "z_m"]
            write(f"{stem}_trajectory.csv", [*header, "goal_x_m", "goal_y_m", "goal_z_m"], rows)
        if data.events:
            rows = [[e.t_s, e.level, e.text] for e in data.events]
            write(f"{stem}_events.csv", event_header, rows)
        for kind in ("status", "tracking"):
            record_series: RecordSeries = getattr(data, kind)
            if not len(record_series):
                continue
            flat = [_flatten(row) for row in record_series.rows]
            keys: dict[str, None] = {}
            for row in flat:
                keys.update(dict.fromkeys(row))
            header = list(keys)
            rows = [
                [t, *(row.get(k, "") for k in header)]
                for t, row in zip(record_series.t_s.tolist(), flat)
            ]
            write(f"{stem}_{kind}.csv", ["t_s", *header], rows)
        if data.landmarks:
            rows = [
                [t, lm.marker_id, *lm.pose, int(lm.known), lm.observations]
                for t, items in data.landmarks
                for lm in items
            ]
            header = ["t_s", "marker_id", *_POSE_COLUMNS, "known", "observations"]
            write(f"{stem}_landmarks.csv", header, rows)
        if data.obstacles:
            rows = [
                [t, p.name, *p.center_xy, p.radius_m, int(p.known)]
                for t, items in data.obstacles
                for p in items
            ]
            write(f"{stem}_obstacles.csv", ["t_s", "name", "x_m", "y_m", "radius_m", "known"], rows)
    if run.events:
        write("events.csv", event_header, [[e.t_s, e.level, e.text] for e in run.events])
    return written
