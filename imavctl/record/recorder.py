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

import json
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

from mcap.writer import CompressionType, Writer

from imavctl.arena.model import Arena
from imavctl.errors import SourceLocation, UsageError
from imavctl.jsonsafe import jsonable
from imavctl.record.foxglove import (
    LOG_LEVELS,
    LOG_SCHEMA,
    POSE_IN_FRAME_SCHEMA,
    POSE_KINDS,
    SCENE_UPDATE_SCHEMA,
    STATUS_SCHEMA,
    TRACKING_SCHEMA,
    arena_scene,
    cube,
    cylinder,
    drone_color,
    field_getter,
    json_bytes,
    line_strip,
    pose_in_frame_bytes,
    pose_json,
    rgba,
    scene_entity,
    stamp,
)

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
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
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
            json_bytes(arena_scene(arena)),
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

    def _stamped(
        self, drone_id: int | None, kind: str, topic: str, schema: dict, t_s: float
    ) -> tuple[int, float, int, int, int]:
        """The channel of ``kind`` (registered on first use), the time kept monotonic on it
        (``_monotonic_s``) and that time as (log_time_ns, sec, nsec)."""
        channel_id = self._channel(drone_id, kind, topic, schema)
        t_s = self._monotonic_s(channel_id, t_s)
        return (channel_id, t_s, *stamp(t_s))

    def _write(self, channel_id: int, log_time_ns: int, data: bytes | tuple) -> None:
        if self._sinks:  # live: serialized now, not at the next flush
            payload = pose_in_frame_bytes(log_time_ns, *data) if isinstance(data, tuple) else data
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
            payload = pose_in_frame_bytes(ns, *data) if isinstance(data, tuple) else data
            seq = sequence[channel_id]
            sequence[channel_id] = seq + 1
            add(channel_id=channel_id, log_time=ns, data=payload, publish_time=ns, sequence=seq)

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
        channel_id, t_s, ns, sec, nsec = self._stamped(
            drone_id, "trajectory", f"/drone{drone_id}/trajectory", SCENE_UPDATE_SCHEMA, t_s
        )
        points = [(float(p[0]), float(p[1]), float(p[2])) for p in waypoints]
        line = line_strip(points, 0.05, rgba(drone_color(drone_id)))
        entity = scene_entity(f"drone{drone_id}/trajectory", sec, nsec, lines=[line])
        entity["metadata"] = [{"key": "status", "value": str(status)}]
        if goal is not None:
            entity["metadata"].append(
                {"key": "goal", "value": json.dumps([float(v) for v in goal[:3]])}
            )
        self._write(channel_id, ns, json_bytes({"deletions": [], "entities": [entity]}))

    def event(self, drone_id: int | None, t_s: float, text: str, level: str = "info") -> None:
        """A mission event (task started/completed, conflict, mode change ...); drone_id None = run-wide."""
        topic = "/events" if drone_id is None else f"/drone{drone_id}/events"
        channel_id, t_s, ns, sec, nsec = self._stamped(drone_id, "events", topic, LOG_SCHEMA, t_s)
        self._write(
            channel_id,
            ns,
            json_bytes(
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
        channel_id, t_s, ns, sec, nsec = self._stamped(
            drone_id, kind, f"/drone{drone_id}/{kind}", schema, t_s
        )
        message = {"timestamp": {"sec": sec, "nsec": nsec}, "t_s": float(t_s)}
        message.update(data)
        self._write(channel_id, ns, json_bytes(message))

    def landmarks(self, drone_id: int, t_s: float, landmarks: Iterable[Any]) -> None:
        """The drone's marker map: ``imavctl.messages.Landmark`` objects or dicts with
        marker_id, pose (6), known, observations. Written as thin cubes (red = mapped)."""
        channel_id, t_s, ns, sec, nsec = self._stamped(
            drone_id, "landmarks", f"/drone{drone_id}/landmarks", SCENE_UPDATE_SCHEMA, t_s
        )
        entities = []
        for item in landmarks:
            get = field_getter(item)
            marker_id = int(get("marker_id"))
            x, y, z, yaw, pitch, roll = (float(v) for v in get("pose"))
            known = bool(get("known", False))
            colour = rgba((0.1, 0.1, 0.1) if known else (0.85, 0.1, 0.1))
            thin = cube(pose_json(x, y, z, yaw, pitch, roll), 0.02, 0.253, 0.253, colour)
            entity = scene_entity(f"drone{drone_id}/marker{marker_id}", sec, nsec, cubes=[thin])
            entity["metadata"] = [
                {"key": "marker_id", "value": str(marker_id)},
                {"key": "known", "value": "true" if known else "false"},
                {"key": "observations", "value": str(int(get("observations", 0) or 0))},
            ]
            entities.append(entity)
        self._write(channel_id, ns, json_bytes({"deletions": [], "entities": entities}))

    def obstacles(self, drone_id: int, t_s: float, poles: Iterable[Any]) -> None:
        """The poles a drone plans around (``imavctl.messages.PoleObstacle`` or dicts with
        name, center_xy, radius_m, known): cylinders, black known / red mapped."""
        channel_id, t_s, ns, sec, nsec = self._stamped(
            drone_id, "obstacles", f"/drone{drone_id}/obstacles", SCENE_UPDATE_SCHEMA, t_s
        )
        entities = []
        for item in poles:
            get = field_getter(item)
            name = str(get("name"))
            cx, cy = (float(v) for v in get("center_xy"))
            radius = float(get("radius_m"))
            known = bool(get("known", False))
            colour = rgba((0.1, 0.1, 0.1) if known else (0.85, 0.1, 0.1), 0.7)
            pole = cylinder(pose_json(cx, cy, 1.5), 2 * radius, 3.0, colour)
            entity = scene_entity(f"drone{drone_id}/pole/{name}", sec, nsec, cylinders=[pole])
            entity["metadata"] = [
                {"key": "name", "value": name},
                {"key": "known", "value": "true" if known else "false"},
                {"key": "radius_m", "value": repr(radius)},
            ]
            entities.append(entity)
        self._write(channel_id, ns, json_bytes({"deletions": [], "entities": entities}))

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
