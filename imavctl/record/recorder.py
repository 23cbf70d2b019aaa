"""RunRecorder: one MCAP file per run, JSON-encoded channels Foxglove shows without converters.

The runtime calls the methods below from its hot loop (20-50x real time, several drones), so
each call is one small string format plus ``Writer.add_message``, which appends to an
in-memory chunk (the writer compresses and writes whole chunks). Crash safety: every
``sync_every_s`` of wall time (1 s) the chunk in progress is ended and written to the file, so a
process killed at any moment loses at most that much; ``reader`` reads such an unfinished file.
Log times never go back within a channel (``_monotonic_s``). The runtime decides the rates;
10-20 Hz per drone for poses is plenty for plots and Foxglove.

Channels (``{id}`` is the 1-based drone id):
- ``/drone{id}/{kind}`` for kind in truth | odometry | localization | reference: ``foxglove.PoseInFrame``
- ``/drone{id}/trajectory``: ``foxglove.SceneUpdate``, one LINE_STRIP through the waypoints
  (metadata ``status`` and ``goal``); empty waypoints mean "hover in place".
- ``/drone{id}/events`` (or ``/events`` for drone_id None): ``foxglove.Log``
- ``/drone{id}/status``, ``/drone{id}/tracking``: plain JSON objects (``imavctl.Status``, ``imavctl.Tracking``)
- ``/drone{id}/landmarks``: ``foxglove.SceneUpdate``, one thin cube per marker (red = mapped, black = known)
- ``/drone{id}/obstacles``: ``foxglove.SceneUpdate``, one cylinder per pole the drone believes in
- ``/arena``: ``foxglove.SceneUpdate`` written once at t = 0 (walls as cubes, poles as cylinders,
  markers as thin cubes, pads, landing zone, bounds)
Attachments: ``mission.imav`` (the mission text) and ``arena.json`` (the arena model, so a report
can redraw it exactly). Metadata record ``run``: the caller's metadata plus arena and version.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

from mcap.writer import CompressionType, Writer

from imavctl.arena.model import Arena
from imavctl.errors import SourceLocation, UsageError

POSE_KINDS = ("truth", "odometry", "localization", "reference")
LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "fatal": 5}
LEVEL_NAMES = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
LINE_STRIP = 0

# Colours (r, g, b) per drone, shared with the plots so Foxglove and the report agree.
DRONE_COLORS = (
    (0.13, 0.63, 0.17),
    (0.12, 0.35, 0.85),
    (1.0, 0.5, 0.05),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.2, 0.76),
    (0.5, 0.5, 0.0),
    (0.09, 0.75, 0.81),
)


def drone_color(drone_id: int) -> tuple[float, float, float]:
    return DRONE_COLORS[(max(1, drone_id) - 1) % len(DRONE_COLORS)]


# --- JSON schemas (the subset of Foxglove's published schemas we write; names are what matter) ---


def _num() -> dict:
    return {"type": "number"}


_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
_VEC3 = {"title": "foxglove.Vector3", "type": "object", "properties": {k: _num() for k in "xyz"}}
_QUAT = {
    "title": "foxglove.Quaternion",
    "type": "object",
    "properties": {k: _num() for k in "xyzw"},
}
_POSE = {
    "title": "foxglove.Pose",
    "type": "object",
    "properties": {"position": _VEC3, "orientation": _QUAT},
}
_COLOR = {"title": "foxglove.Color", "type": "object", "properties": {k: _num() for k in "rgba"}}
_POINT3 = {"title": "foxglove.Point3", "type": "object", "properties": {k: _num() for k in "xyz"}}
_KV = {
    "title": "foxglove.KeyValuePair",
    "type": "object",
    "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
}

POSE_IN_FRAME_SCHEMA = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
}
LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {
            "oneOf": [
                {"title": name.upper(), "const": value} for value, name in LEVEL_NAMES.items()
            ]
        },
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
_PRIMITIVE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}
_CYLINDER = {
    "type": "object",
    "properties": {
        "pose": _POSE,
        "size": _VEC3,
        "bottom_scale": _num(),
        "top_scale": _num(),
        "color": _COLOR,
    },
}
_LINE = {
    "type": "object",
    "properties": {
        "type": {"type": "integer"},
        "pose": _POSE,
        "thickness": _num(),
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _POINT3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
}
_TEXT = {
    "type": "object",
    "properties": {
        "pose": _POSE,
        "billboard": {"type": "boolean"},
        "font_size": _num(),
        "scale_invariant": {"type": "boolean"},
        "color": _COLOR,
        "text": {"type": "string"},
    },
}
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "type": {"type": "integer"},
                    "id": {"type": "string"},
                },
            },
        },
        "entities": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "metadata": {"type": "array", "items": _KV},
                    "arrows": {"type": "array"},
                    "cubes": {"type": "array", "items": _PRIMITIVE},
                    "spheres": {"type": "array", "items": _PRIMITIVE},
                    "cylinders": {"type": "array", "items": _CYLINDER},
                    "lines": {"type": "array", "items": _LINE},
                    "triangles": {"type": "array"},
                    "texts": {"type": "array", "items": _TEXT},
                    "models": {"type": "array"},
                },
            },
        },
    },
}


def _plain_schema(title: str, description: str) -> dict:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _TIME, "t_s": _num()},
        "additionalProperties": True,
    }


STATUS_SCHEMA = _plain_schema(
    "imavctl.Status", "Agent status: flight mode, supervisor state, task, battery ..."
)
TRACKING_SCHEMA = _plain_schema("imavctl.Tracking", "Trajectory-following errors (metres, radians)")


# --- small pure helpers -------------------------------------------------------------------------


def quaternion_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = math.cos(yaw * 0.5), math.sin(yaw * 0.5)
    cp, sp = math.cos(pitch * 0.5), math.sin(pitch * 0.5)
    cr, sr = math.cos(roll * 0.5), math.sin(roll * 0.5)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def stamp(t_s: float) -> tuple[int, int, int]:
    """(log_time_ns, sec, nsec) of a run time in seconds (negative times clamp to 0)."""
    ns = max(0, round(t_s * 1e9))
    return ns, ns // 1_000_000_000, ns % 1_000_000_000


def jsonable(value: Any) -> Any:
    """Turn numpy scalars/arrays, enums, dataclasses, paths into JSON values; NaN/inf -> null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return jsonable(value.tolist())
    if isinstance(value, Path):
        return str(value)
    return str(value)


def _dumps(obj: Any) -> bytes:
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        return json.dumps(jsonable(obj), allow_nan=False, separators=(",", ":")).encode()


def _pose_dict(
    x: float, y: float, z: float, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0
) -> dict:
    qx, qy, qz, qw = quaternion_zyx(yaw, pitch, roll)
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def _color(rgb: Sequence[float], a: float = 1.0) -> dict:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


def _entity(entity_id: str, sec: int, nsec: int, **primitives: list) -> dict:
    entity = {
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_id": "world",
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    entity.update(primitives)
    return entity


_POSE_TEMPLATE = (
    '{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"world","pose":{"position":{"x":%r,"y":%r,"z":%r},'
    '"orientation":{"x":%r,"y":%r,"z":%r,"w":%r}}}'
)


def _getter(item: Any) -> Callable[..., Any]:
    """``get(key, default)`` on a dict or on an object's attributes (messages or dicts)."""
    if isinstance(item, dict):
        return item.get
    return lambda key, default=None: getattr(item, key, default)


def _pose_bytes(
    ns: int, x: float, y: float, z: float, yaw: float, pitch: float, roll: float
) -> bytes:
    sec, nsec = divmod(ns, 1_000_000_000)
    if math.isfinite(x + y + z + yaw + pitch + roll):
        qx, qy, qz, qw = quaternion_zyx(yaw, pitch, roll)
        return (_POSE_TEMPLATE % (sec, nsec, x, y, z, qx, qy, qz, qw)).encode()
    # keep the file valid JSON: non-finite values become null (read back as NaN)
    return _dumps(
        {
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": "world",
            "pose": _pose_dict(x, y, z, yaw, pitch, roll),
        }
    )


def arena_scene(arena: Arena) -> dict:
    """The arena as a foxglove.SceneUpdate: walls/nets as cubes (windows are the gaps), poles as
    cylinders (known black, unknown dark red), markers as thin cubes, pads, landing zone, bounds."""
    cubes, cylinders, texts = [], [], []
    black, grey, red = (0.1, 0.1, 0.1), (0.55, 0.55, 0.55), (0.7, 0.1, 0.1)
    for wall in arena.walls:
        ux, uy = wall.direction
        yaw = math.atan2(uy, ux)
        is_net = "net" in wall.name.lower()
        colour, alpha = (grey, 0.35) if is_net else ((0.45, 0.45, 0.5), 0.9)

        pieces = [(a, b, 0.0, wall.height_m) for a, b in wall.solid_pieces()]
        for window in wall.windows:  # the wall below and above each opening
            if window.bottom_m > 0.0:
                pieces.append((window.from_m, window.to_m, 0.0, window.bottom_m))
            if window.top_m < wall.height_m:
                pieces.append((window.from_m, window.to_m, window.top_m, wall.height_m))
        for a, b, z0, z1 in pieces:
            cx, cy = wall.point_at(0.5 * (a + b))
            cubes.append(
                {
                    "pose": _pose_dict(cx, cy, 0.5 * (z0 + z1), yaw),
                    "size": {"x": b - a, "y": wall.thickness_m, "z": z1 - z0},
                    "color": _color(colour, alpha),
                }
            )
    for pole in arena.poles:
        cylinders.append(
            {
                "pose": _pose_dict(pole.center[0], pole.center[1], pole.height_m / 2),
                "size": {"x": 2 * pole.radius_m, "y": 2 * pole.radius_m, "z": pole.height_m},
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": _color(black if pole.known else red, 0.9),
            }
        )
        texts.append(
            {
                "pose": _pose_dict(pole.center[0], pole.center[1], pole.height_m + 0.2),
                "billboard": True,
                "font_size": 14.0,
                "scale_invariant": True,
                "color": _color((1, 1, 1)),
                "text": pole.name,
            }
        )
    for marker in arena.markers:
        x, y, z, yaw, pitch, roll = marker.pose
        cubes.append(
            {
                "pose": _pose_dict(x, y, z, yaw, pitch, roll),
                "size": {"x": 0.01, "y": marker.size_m, "z": marker.size_m},
                "color": _color((0.95, 0.95, 0.95) if marker.known else (1.0, 0.75, 0.75)),
            }
        )
    for pad in arena.pads:
        cylinders.append(
            {
                "pose": _pose_dict(pad.x, pad.y, 0.005),
                "size": {"x": 0.6, "y": 0.6, "z": 0.01},
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": _color((0.2, 0.6, 0.2), 0.6),
            }
        )
    zone = arena.landing_zone
    if zone is not None:
        cubes.append(
            {
                "pose": _pose_dict(zone.center[0], zone.center[1], 0.005),
                "size": {"x": zone.size[0], "y": zone.size[1], "z": 0.01},
                "color": _color((0.2, 0.4, 0.9), 0.3),
            }
        )
    bounds = arena.bounds
    corners = [
        (bounds.x_min, bounds.y_min),
        (bounds.x_max, bounds.y_min),
        (bounds.x_max, bounds.y_max),
        (bounds.x_min, bounds.y_max),
        (bounds.x_min, bounds.y_min),
    ]
    bounds_line = {
        "type": LINE_STRIP,
        "pose": _pose_dict(0.0, 0.0, 0.0),
        "thickness": 0.03,
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": 0.0} for x, y in corners],
        "color": _color((0.3, 0.3, 0.3)),
        "colors": [],
        "indices": [],
    }
    entity = _entity(
        f"arena/{arena.name}",
        0,
        0,
        cubes=cubes,
        cylinders=cylinders,
        texts=texts,
        lines=[bounds_line],
    )
    entity["metadata"] = [{"key": "arena", "value": arena.name}]
    return {"deletions": [], "entities": [entity]}


# --- the recorder -------------------------------------------------------------------------------


class MessageSink(Protocol):
    """Where the recorder also sends what it writes (a live viewer): same channels, same bytes."""

    def add_channel(self, channel_id: int, topic: str, schema: dict) -> None:
        """A new channel (its JSON schema, whose ``title`` is the schema name)."""

    def add_message(self, channel_id: int, log_time_ns: int, payload: bytes) -> None:
        """One JSON message on a channel announced before."""


class RunRecorder:
    """Writes one run to ``path`` (an .mcap file). Use as a context manager; ``close`` is idempotent.

    All ``t_s`` are run times in seconds (sim time in ``sim``, seconds since start in ``run``);
    they become the MCAP log time and the message timestamp.
    """

    def __init__(
        self,
        path: Path | str,
        arena: Arena,
        mission_text: str | None = None,
        metadata: dict[str, Any] | None = None,
        *,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        flush_every: int = 5000,
        sync_every_s: float = 1.0,
        sinks: Sequence[MessageSink] = (),
    ) -> None:
        self.path = Path(path)
        self._sinks = tuple(sinks)  # live copies of every channel and message (record/live.py)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - open for the recorder's lifetime
        except OSError as error:
            raise UsageError(
                f"cannot write the run log: {error.strerror}",
                SourceLocation(str(self.path)),
                hint="choose an --out directory you can write to",
            ) from None
        kind = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kind)
        self._writer.start(profile="", library="imavctl")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[int | None, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._closed = False
        self._pending: list[tuple[int, int, bytes | tuple]] = []
        self._flush_every = max(1, flush_every)
        self._sync_every_s = sync_every_s
        self._next_sync_mono = time.monotonic() + sync_every_s
        self._last_ns: dict[int, int] = {}  # per channel: the latest log time written
        self.stamps_clamped = 0
        self.messages_written = 0

        run_meta = {
            str(k): v if isinstance(v, str) else json.dumps(jsonable(v))
            for k, v in (metadata or {}).items()
        }
        run_meta.setdefault("arena", arena.name)
        from imavctl import __version__

        run_meta.setdefault("imavctl_version", __version__)
        self._writer.add_metadata("run", run_meta)
        self._writer.add_attachment(
            0, 0, "arena.json", "application/json", arena.model_dump_json().encode()
        )
        if mission_text is not None:
            self._writer.add_attachment(0, 0, "mission.imav", "text/plain", mission_text.encode())
        self._write(
            self._channel(None, "arena", "/arena", SCENE_UPDATE_SCHEMA),
            0,
            _dumps(arena_scene(arena)),
        )

    # -- plumbing --
    def _schema(self, schema: dict) -> int:
        name = schema["title"]
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._schemas[name] = schema_id
        return schema_id

    def _channel(self, drone_id: int | None, kind: str, topic: str, schema: dict) -> int:
        key = (drone_id, kind)
        channel_id = self._channels.get(key)
        if channel_id is None:
            if self._closed:
                raise RuntimeError("RunRecorder is closed")
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schema(schema)
            )
            self._channels[key] = channel_id
            self._sequence[channel_id] = 0
            self._last_ns[channel_id] = 0
            for sink in self._sinks:
                sink.add_channel(channel_id, topic, schema)
        return channel_id

    def _write(self, channel_id: int, log_time_ns: int, data: bytes | tuple) -> None:
        if self._sinks:  # live: serialized now, not at the next flush
            payload = _pose_bytes(log_time_ns, *data) if isinstance(data, tuple) else data
            for sink in self._sinks:
                sink.add_message(channel_id, log_time_ns, payload)
        self._pending.append((channel_id, log_time_ns, data))
        if len(self._pending) >= self._flush_every or time.monotonic() >= self._next_sync_mono:
            self.sync()

    def _monotonic_s(self, channel_id: int, t_s: float) -> float:
        """``t_s``, or the channel's last time if that is later: a channel's log times never go
        back. In ``run`` the agents stamp their records with their own clock, which follows the
        world's and falls back by the lag the world drops (up to ``MAX_CATCH_UP_S`` at a time);
        the recorder is the one place every channel of ``sim`` and ``run`` passes, so the order
        is kept here (the shift is at most that lag; ``stamps_clamped`` counts them)."""
        ns = max(0, round(t_s * 1e9))
        last = self._last_ns[channel_id]
        if ns < last:
            self.stamps_clamped += 1
            return last / 1e9
        self._last_ns[channel_id] = ns
        return t_s

    def sync(self) -> None:
        """Write everything so far as a complete chunk and hand it to the OS: a process killed
        after this loses nothing before it. Called every ``sync_every_s`` of wall time."""
        self.flush()
        if not self._closed:
            self._writer.flush()  # ends the chunk in progress and flushes the file
        self._next_sync_mono = time.monotonic() + self._sync_every_s

    def flush(self) -> None:
        """Serialize and hand the buffered messages to the MCAP writer (called automatically)."""
        pending, self._pending = self._pending, []
        add, sequence = self._writer.add_message, self._sequence
        for channel_id, ns, data in pending:
            payload = _pose_bytes(ns, *data) if isinstance(data, tuple) else data
            seq = sequence[channel_id]
            sequence[channel_id] = seq + 1
            add(channel_id=channel_id, log_time=ns, data=payload, publish_time=ns, sequence=seq)
        self.messages_written += len(pending)

    # -- channels --
    def pose(self, drone_id: int, kind: str, t_s: float, pose6: Sequence[float]) -> None:
        """A 6-D pose [x, y, z, yaw, pitch, roll] (m, rad) on ``/drone{id}/{kind}``."""
        channel_id = self._channels.get((drone_id, kind))
        if channel_id is None:
            if kind not in POSE_KINDS:
                raise ValueError(f"pose kind {kind!r} is not one of {POSE_KINDS}")
            channel_id = self._channel(
                drone_id, kind, f"/drone{drone_id}/{kind}", POSE_IN_FRAME_SCHEMA
            )
        x, y, z, yaw, pitch, roll = pose6[:6]
        ns = max(0, round(t_s * 1e9))
        if ns < self._last_ns[channel_id]:  # see _monotonic_s
            ns = self._last_ns[channel_id]
            self.stamps_clamped += 1
        self._last_ns[channel_id] = ns
        # Buffered raw (serialized at flush): the hot-loop cost is a tuple and a list append.
        self._write(
            channel_id, ns, (float(x), float(y), float(z), float(yaw), float(pitch), float(roll))
        )

    def trajectory(
        self,
        drone_id: int,
        t_s: float,
        waypoints: Iterable[Sequence[float]],
        status: str = "planned",
        goal: Sequence[float] | None = None,
    ) -> None:
        """The planned path (list of (x, y, z)); empty = hover in place. Drawn as a line strip."""
        channel_id = self._channel(
            drone_id, "trajectory", f"/drone{drone_id}/trajectory", SCENE_UPDATE_SCHEMA
        )
        t_s = self._monotonic_s(channel_id, t_s)
        ns, sec, nsec = stamp(t_s)
        points = [{"x": float(p[0]), "y": float(p[1]), "z": float(p[2])} for p in waypoints]
        line = {
            "type": LINE_STRIP,
            "pose": _pose_dict(0.0, 0.0, 0.0),
            "thickness": 0.05,
            "scale_invariant": False,
            "points": points,
            "color": _color(drone_color(drone_id)),
            "colors": [],
            "indices": [],
        }
        entity = _entity(f"drone{drone_id}/trajectory", sec, nsec, lines=[line])
        entity["metadata"] = [{"key": "status", "value": str(status)}]
        if goal is not None:
            entity["metadata"].append(
                {"key": "goal", "value": json.dumps([float(v) for v in goal[:3]])}
            )
        self._write(channel_id, ns, _dumps({"deletions": [], "entities": [entity]}))

    def event(self, drone_id: int | None, t_s: float, text: str, level: str = "info") -> None:
        """A mission event (task started/completed, conflict, mode change ...); drone_id None = run-wide."""
        topic = "/events" if drone_id is None else f"/drone{drone_id}/events"
        channel_id = self._channel(drone_id, "events", topic, LOG_SCHEMA)
        t_s = self._monotonic_s(channel_id, t_s)
        ns, sec, nsec = stamp(t_s)
        self._write(
            channel_id,
            ns,
            _dumps(
                {
                    "timestamp": {"sec": sec, "nsec": nsec},
                    "level": LOG_LEVELS.get(level.lower(), 0),
                    "message": str(text),
                    "name": "run" if drone_id is None else f"drone{drone_id}",
                    "file": "",
                    "line": 0,
                }
            ),
        )

    def status(self, drone_id: int, t_s: float, data: dict[str, Any]) -> None:
        """Free-form agent status (flight_mode, supervisor_state, task_id, battery_pct ...)."""
        self._plain(drone_id, "status", STATUS_SCHEMA, t_s, data)

    def tracking(self, drone_id: int, t_s: float, data: dict[str, Any]) -> None:
        """Tracking errors; the report reads ``e_ct_m``, ``e_horizontal_m``, ``e_vertical_m``, ``e_yaw_rad``."""
        self._plain(drone_id, "tracking", TRACKING_SCHEMA, t_s, data)

    def _plain(
        self, drone_id: int, kind: str, schema: dict, t_s: float, data: dict[str, Any]
    ) -> None:
        channel_id = self._channel(drone_id, kind, f"/drone{drone_id}/{kind}", schema)
        t_s = self._monotonic_s(channel_id, t_s)
        ns, sec, nsec = stamp(t_s)
        message = {"timestamp": {"sec": sec, "nsec": nsec}, "t_s": float(t_s)}
        message.update(data)
        self._write(channel_id, ns, _dumps(message))

    def landmarks(self, drone_id: int, t_s: float, landmarks: Iterable[Any]) -> None:
        """The drone's marker map: ``imavctl.messages.Landmark`` objects or dicts with
        marker_id, pose (6), known, observations. Written as thin cubes (red = mapped)."""
        channel_id = self._channel(
            drone_id, "landmarks", f"/drone{drone_id}/landmarks", SCENE_UPDATE_SCHEMA
        )
        t_s = self._monotonic_s(channel_id, t_s)
        ns, sec, nsec = stamp(t_s)
        entities = []
        for item in landmarks:
            get = _getter(item)
            marker_id = int(get("marker_id"))
            x, y, z, yaw, pitch, roll = (float(v) for v in get("pose"))
            known = bool(get("known", False))
            cube = {
                "pose": _pose_dict(x, y, z, yaw, pitch, roll),
                "size": {"x": 0.02, "y": 0.253, "z": 0.253},
                "color": _color((0.1, 0.1, 0.1) if known else (0.85, 0.1, 0.1)),
            }
            entity = _entity(f"drone{drone_id}/marker{marker_id}", sec, nsec, cubes=[cube])
            entity["metadata"] = [
                {"key": "marker_id", "value": str(marker_id)},
                {"key": "known", "value": "true" if known else "false"},
                {"key": "observations", "value": str(int(get("observations", 0) or 0))},
            ]
            entities.append(entity)
        self._write(channel_id, ns, _dumps({"deletions": [], "entities": entities}))

    def obstacles(self, drone_id: int, t_s: float, poles: Iterable[Any]) -> None:
        """The poles a drone plans around (``imavctl.messages.PoleObstacle`` or dicts with
        name, center_xy, radius_m, known): cylinders, black known / red mapped."""
        channel_id = self._channel(
            drone_id, "obstacles", f"/drone{drone_id}/obstacles", SCENE_UPDATE_SCHEMA
        )
        t_s = self._monotonic_s(channel_id, t_s)
        ns, sec, nsec = stamp(t_s)
        entities = []
        for item in poles:
            get = _getter(item)
            name = str(get("name"))
            cx, cy = (float(v) for v in get("center_xy"))
            radius = float(get("radius_m"))
            known = bool(get("known", False))
            cylinder = {
                "pose": _pose_dict(cx, cy, 1.5),
                "size": {"x": 2 * radius, "y": 2 * radius, "z": 3.0},
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": _color((0.1, 0.1, 0.1) if known else (0.85, 0.1, 0.1), 0.7),
            }
            entity = _entity(f"drone{drone_id}/pole/{name}", sec, nsec, cylinders=[cylinder])
            entity["metadata"] = [
                {"key": "name", "value": name},
                {"key": "known", "value": "true" if known else "false"},
                {"key": "radius_m", "value": repr(radius)},
            ]
            entities.append(entity)
        self._write(channel_id, ns, _dumps({"deletions": [], "entities": entities}))

    # -- lifetime --
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
