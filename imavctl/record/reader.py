"""Read a run back: ``read_run(dir) -> RunData`` (numpy arrays per drone and kind), CSV export.

A run directory holds ``run.mcap`` (written by RunRecorder) and usually ``report.json``.
``read_run`` also accepts the .mcap file itself.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.model import Arena
from imavctl.errors import SourceLocation, UsageError
from imavctl.record.foxglove import LEVEL_NAMES, POSE_KINDS

Array = NDArray[np.float64]
_TOPIC = re.compile(r"^/drone(\d+)/(\w+)$")


@dataclass
class PoseSeries:
    """Poses of one drone and kind, sorted by time (seconds, metres, radians)."""

    t_s: Array
    x: Array
    y: Array
    z: Array
    yaw: Array
    pitch: Array
    roll: Array

    def __len__(self) -> int:
        return len(self.t_s)

    def as_array(self) -> Array:
        """(N, 6) [x, y, z, yaw, pitch, roll]."""
        return np.column_stack([self.x, self.y, self.z, self.yaw, self.pitch, self.roll])


@dataclass
class TrajectorySample:
    t_s: float
    waypoints: Array  # (K, 3); K = 0 means hover
    status: str
    goal: tuple[float, float, float] | None


@dataclass
class EventRecord:
    t_s: float
    drone_id: int | None
    level: str
    text: str


@dataclass
class RecordSeries:
    """Timestamped free-form JSON records (status, tracking); ``column`` gives numpy columns."""

    t_s: Array
    rows: list[dict[str, Any]]

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, key: str) -> Array:
        """Numeric column (NaN where missing or not a number)."""
        out = np.full(len(self.rows), np.nan)
        for i, row in enumerate(self.rows):
            value = row.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out[i] = value
        return out


@dataclass
class LandmarkRecord:
    marker_id: int
    pose: tuple[float, float, float, float, float, float]
    known: bool
    observations: int


@dataclass
class PoleEstimate:
    name: str
    center_xy: tuple[float, float]
    radius_m: float
    known: bool


@dataclass
class DroneData:
    drone_id: int
    poses: dict[str, PoseSeries] = field(default_factory=dict)
    trajectories: list[TrajectorySample] = field(default_factory=list)
    events: list[EventRecord] = field(default_factory=list)
    status: RecordSeries = field(default_factory=lambda: RecordSeries(np.zeros(0), []))
    tracking: RecordSeries = field(default_factory=lambda: RecordSeries(np.zeros(0), []))
    landmarks: list[tuple[float, list[LandmarkRecord]]] = field(default_factory=list)
    obstacles: list[tuple[float, list[PoleEstimate]]] = field(default_factory=list)

    def pose_series(self, kind: str) -> PoseSeries | None:
        series = self.poses.get(kind)
        return series if series is not None and len(series) else None


@dataclass
class RunData:
    path: Path  # the run directory
    arena_name: str
    arena: Arena | None  # from the arena.json attachment
    mission_text: str | None
    metadata: dict[str, str]
    drones: dict[int, DroneData]
    events: list[EventRecord]  # run-wide events (topic /events)
    report: dict[str, Any] | None  # report.json if present
    truncated: bool = False  # unfinished file (killed run): what was readable

    @property
    def drone_ids(self) -> list[int]:
        return sorted(self.drones)


def quaternion_to_zyx(qx: Array, qy: Array, qz: Array, qw: Array) -> tuple[Array, Array, Array]:
    """(yaw, pitch, roll) of unit quaternions, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    pitch = np.arcsin(np.clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    roll = np.arctan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    return yaw, pitch, roll


def _f(value: Any) -> float:
    return math.nan if value is None else float(value)


def _meta(entity: dict) -> dict[str, str]:
    return {kv.get("key", ""): kv.get("value", "") for kv in entity.get("metadata", [])}


def resolve_mcap(run_dir: Path | str) -> tuple[Path, Path]:
    """(run directory, run.mcap path), or a UsageError saying what is missing."""
    path = Path(run_dir)
    if path.is_file() and path.suffix == ".mcap":
        return path.parent, path
    if not path.exists():
        raise UsageError(
            f"run directory {str(path)!r} does not exist",
            SourceLocation(str(path)),
            hint="pass the --out directory of an `imavctl sim` or `imavctl run`",
        )
    if not path.is_dir():
        raise UsageError(
            "not a run directory or an .mcap file",
            SourceLocation(str(path)),
            hint="pass the directory that holds run.mcap and report.json",
        )
    mcap_path = path / "run.mcap"
    if not mcap_path.is_file():
        raise UsageError(
            "the run directory has no run.mcap",
            SourceLocation(str(mcap_path)),
            hint="was the run interrupted before it started recording?",
        )
    return path, mcap_path


def read_report_json(run_dir: Path) -> dict[str, Any] | None:
    path = Path(run_dir) / "report.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as error:
        raise UsageError(f"cannot read report.json: {error}", SourceLocation(str(path))) from None
    except json.JSONDecodeError as error:
        raise UsageError(
            f"report.json is not valid JSON: {error.msg}",
            SourceLocation(str(path), error.lineno, error.colno),
            hint="delete it to recompute the metrics from run.mcap",
        ) from None
    if not isinstance(data, dict):
        raise UsageError("report.json must hold a JSON object", SourceLocation(str(path)))
    return data


def _load_records(mcap_path: Path):
    """(messages [(topic, log_time_ns, bytes)] in time order, metadata, attachments, truncated).

    The file is read sequentially up to its end, or in an unfinished one (a run killed before
    ``close``) up to the first incomplete record, so a crash still leaves a usable log.
    """
    from mcap.records import Attachment, Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    records, metadata, attachments = [], [], []
    complete = False
    try:
        with open(mcap_path, "rb") as stream:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    records.append((channels[record.channel_id], record.log_time, record.data))
                elif isinstance(record, Metadata):
                    metadata.append((record.name, dict(record.metadata)))
                elif isinstance(record, Attachment):
                    attachments.append((record.name, bytes(record.data)))
            complete = True
    except Exception:
        pass
    if not records and not complete:
        raise ValueError("no readable MCAP records")
    records.sort(key=lambda r: r[1])
    return records, metadata, attachments, not complete


def _event(t_s: float, drone_id: int | None, msg: dict) -> EventRecord:
    """An event of the run (``drone_id`` None) or of one drone, from its Foxglove Log message."""
    return EventRecord(
        t_s, drone_id, LEVEL_NAMES.get(msg.get("level", 0), "unknown"), msg.get("message", "")
    )


def read_run(run_dir: Path | str) -> RunData:
    """Everything a report needs from one run, as numpy arrays per drone and kind."""
    directory, mcap_path = resolve_mcap(run_dir)
    raw_poses: dict[tuple[int, str], list[tuple]] = {}
    drones: dict[int, DroneData] = {}
    run_events: list[EventRecord] = []
    metadata: dict[str, str] = {}
    mission_text: str | None = None
    arena: Arena | None = None
    arena_name = ""
    plain: dict[tuple[int, str], tuple[list[float], list[dict]]] = {}

    def drone(i: int) -> DroneData:
        if i not in drones:
            drones[i] = DroneData(i)
        return drones[i]

    try:
        records, metadata_records, attachments, truncated = _load_records(mcap_path)
        for name, data in metadata_records:
            if name == "run":
                metadata.update(data)
        for name, data in attachments:
            if name == "mission.imav":
                mission_text = data.decode()
            elif name == "arena.json":
                arena = Arena.model_validate_json(data)
        for topic, log_time, payload in records:
            t_s = log_time / 1e9
            msg = json.loads(payload)
            if topic == "/arena":
                for entity in msg.get("entities", []):
                    arena_name = _meta(entity).get("arena", arena_name)
                continue
            if topic == "/events":
                run_events.append(_event(t_s, None, msg))
                continue
            match = _TOPIC.match(topic)
            if not match:
                continue
            drone_id, kind = int(match.group(1)), match.group(2)
            data = drone(drone_id)
            if kind in POSE_KINDS:
                p, q = msg["pose"]["position"], msg["pose"]["orientation"]
                row = (t_s, *(_f(p[k]) for k in "xyz"), *(_f(q[k]) for k in "xyzw"))
                raw_poses.setdefault((drone_id, kind), []).append(row)
            elif kind == "trajectory":
                for entity in msg.get("entities", []):
                    meta = _meta(entity)
                    lines = entity.get("lines", [])
                    points = lines[0].get("points", []) if lines else []
                    goal = tuple(json.loads(meta["goal"])) if "goal" in meta else None
                    data.trajectories.append(
                        TrajectorySample(
                            t_s,
                            np.array(
                                [[pt["x"], pt["y"], pt["z"]] for pt in points], dtype=float
                            ).reshape(-1, 3),
                            meta.get("status", ""),
                            goal,
                        )
                    )
            elif kind == "events":
                data.events.append(_event(t_s, drone_id, msg))
            elif kind in ("status", "tracking"):
                times, rows = plain.setdefault((drone_id, kind), ([], []))
                msg.pop("timestamp", None)
                msg.pop("t_s", None)
                times.append(t_s)
                rows.append(msg)
            elif kind == "landmarks":
                landmark_items: list[LandmarkRecord] = []
                for entity in msg.get("entities", []):
                    meta = _meta(entity)
                    cube = entity["cubes"][0]
                    p, q = cube["pose"]["position"], cube["pose"]["orientation"]
                    qx, qy, qz, qw = (np.array(_f(q[k])) for k in "xyzw")
                    yaw, pitch, roll = (float(v) for v in quaternion_to_zyx(qx, qy, qz, qw))
                    landmark_items.append(
                        LandmarkRecord(
                            int(meta.get("marker_id", -1)),
                            (_f(p["x"]), _f(p["y"]), _f(p["z"]), yaw, pitch, roll),
                            meta.get("known") == "true",
                            int(meta.get("observations", 0)),
                        )
                    )
                data.landmarks.append((t_s, landmark_items))
            elif kind == "obstacles":
                pole_items: list[PoleEstimate] = []
                for entity in msg.get("entities", []):
                    meta = _meta(entity)
                    p = entity["cylinders"][0]["pose"]["position"]
                    pole_items.append(
                        PoleEstimate(
                            meta.get("name", ""),
                            (_f(p["x"]), _f(p["y"])),
                            float(meta.get("radius_m", "nan")),
                            meta.get("known") == "true",
                        )
                    )
                data.obstacles.append((t_s, pole_items))
    except (ValueError, KeyError, IndexError, TypeError, EOFError, OSError, struct.error) as error:
        # json.JSONDecodeError and pydantic.ValidationError are ValueErrors
        raise UsageError(
            f"run.mcap is unreadable or truncated ({type(error).__name__}: {error})".splitlines()[
                0
            ],
            SourceLocation(str(mcap_path)),
            hint="a run killed before it closed its log leaves an unfinished file; re-run it",
        ) from None

    for (drone_id, kind), pose_rows in raw_poses.items():
        a = np.array(pose_rows, dtype=float)
        yaws, pitches, rolls = quaternion_to_zyx(a[:, 4], a[:, 5], a[:, 6], a[:, 7])
        drones[drone_id].poses[kind] = PoseSeries(
            a[:, 0], a[:, 1], a[:, 2], a[:, 3], yaws, pitches, rolls
        )
    for (drone_id, kind), (times, records) in plain.items():
        setattr(drones[drone_id], kind, RecordSeries(np.array(times, dtype=float), records))
    if not arena_name:
        arena_name = arena.name if arena is not None else metadata.get("arena", "")
    return RunData(
        directory,
        arena_name,
        arena,
        mission_text,
        metadata,
        drones,
        run_events,
        read_report_json(directory),
        truncated,
    )
