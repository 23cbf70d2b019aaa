"""Wire format of every message that crosses a process boundary (Zenoh): compact, tagged JSON.

An envelope ``{"t": <type tag>, "v": <schema version>, "d": <payload>}``, UTF-8 JSON without
spaces, optionally with ``"s"``: the sender's sequence number (:func:`next_seq`, strictly
increasing within a process and larger than any earlier process's on this machine's clock), which
receivers use to reject replayed and out-of-order messages. Decoding is strict because a message comes from another process (maybe another machine,
maybe a bug): unknown types, versions or fields, wrong types, NaN/inf, out-of-range numbers and
oversized messages raise ``MessageError`` naming the field and the reason. Decoding never raises
anything else, whatever the bytes.
"""

from __future__ import annotations

import itertools
import json
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from imavctl.comms.fields import (
    ANGLE,
    DRONE_ID,
    MAX_ABS_POSITION_M,
    MAX_DRONE_ID,
    MAX_SEQ,
    MAX_TIME_S,
    POSITION,
    SPEED,
    TIME,
    UNIT,
    Check,
    boolean,
    check_fields,
    choice,
    field_error,
    integer,
    number,
    record,
    short_repr,
)
from imavctl.errors import MessageError
from imavctl.jsonsafe import jsonable
from imavctl.messages import (
    DroneCommand,
    FlightMode,
    MarkerObservation,
    MarkerObservations,
    ModeCommand,
    Navdata,
    PoseShare,
)

SCHEMA_VERSION = 1
MAX_MESSAGE_BYTES = 64 * 1024  # a status with 16 neighbours is ~2 KiB; anything huge is garbage
MAX_OBSERVATIONS = 128  # markers seen in one frame (the IMAV arena has 40)

ENVELOPE_KEYS = {"t", "v", "d", "s"}  # type, schema version, payload, sequence number (optional)
OPERATOR_COMMANDS = ("land", "emergency")
CONTROL_COMMANDS = ("start", "stop")

# ------------------------------------------------------------------------------------ message types

POSE_SPEC: dict[str, Check] = {
    "drone_id": DRONE_ID,
    "stamp_s": TIME,
    "seq": integer(0, MAX_SEQ),
    "x": POSITION,
    "y": POSITION,
    "z": POSITION,
    "yaw_rad": ANGLE,
    "in_system": boolean,
    "waiting": boolean,
    "goal_x": POSITION,
    "goal_y": POSITION,
    "uncertainty_m": number(0.0, MAX_ABS_POSITION_M),
}

NAVDATA_SPEC: dict[str, Check] = {
    "time_s": TIME,
    "mode": choice(tuple(m.value for m in FlightMode)),
    "roll_rad": ANGLE,
    "pitch_rad": ANGLE,
    "yaw_rad": ANGLE,
    "altitude_m": POSITION,
    "vx_body_mps": SPEED,
    "vy_body_mps": SPEED,
    "battery_pct": number(0.0, 100.0),
}

COMMAND_SPEC: dict[str, Check] = {
    "pitch_cmd": UNIT,
    "roll_cmd": UNIT,
    "yaw_rate_cmd": UNIT,
    "climb_rate_cmd": UNIT,
}

MODE_SPEC: dict[str, Check] = {"mode": choice(tuple(m.value for m in ModeCommand))}

OBSERVATION_SPEC: dict[str, Check] = {
    "marker_id": integer(0, 10**6),
    "pose_in_drone": lambda tag, name, v: _pose6(tag, name, v),
    "range_m": number(0.0, MAX_ABS_POSITION_M),
}


def _pose6(tag: str, name: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != 6:
        raise field_error(tag, name, "must be a list of 6 numbers [x, y, z, yaw, pitch, roll]")
    checks = (POSITION, POSITION, POSITION, ANGLE, ANGLE, ANGLE)
    return tuple(check(tag, f"{name}[{i}]", v) for i, (check, v) in enumerate(zip(checks, value)))


def _observations(tag: str, name: str, value: Any) -> tuple[MarkerObservation, ...]:
    if not isinstance(value, list):
        raise field_error(tag, name, "must be a list")
    if len(value) > MAX_OBSERVATIONS:
        raise field_error(tag, name, f"has {len(value)} observations, more than {MAX_OBSERVATIONS}")
    out = []
    for i, item in enumerate(value):
        fields = check_fields(f"{tag}.{name}[{i}]", item, OBSERVATION_SPEC)
        out.append(
            MarkerObservation(fields["marker_id"], fields["pose_in_drone"], fields["range_m"])
        )
    return tuple(out)


CAMERA_SPEC: dict[str, Check] = {"time_s": TIME, "observations": _observations}

OPERATOR_SPEC: dict[str, Check] = {"command": choice(OPERATOR_COMMANDS)}

CLOCK_SPEC: dict[str, Check] = {
    "time_s": TIME,  # world (mission) time when sent
    "running": boolean,
    "stopping": boolean,
    "n_drones": integer(0, MAX_DRONE_ID + 1),
}

CONTROL_SPEC: dict[str, Check] = {"command": choice(CONTROL_COMMANDS)}

STATUS_SPEC: dict[str, Check] = {"status": record({"drone_id": DRONE_ID})}
SUMMARY_SPEC: dict[str, Check] = {
    "drone_id": DRONE_ID,
    "pid": integer(0, 2**31),
    "summary": record({}),
}
WORLD_REPORT_SPEC: dict[str, Check] = {"report": record({})}


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    """From the operator (live view keys or another tool) to one agent or all: land | emergency."""

    command: str


@dataclass(frozen=True, slots=True)
class WorldClock:
    """The world's heartbeat: its mission time; agents derive their clock from it (any machine)."""

    time_s: float
    running: bool
    stopping: bool = False
    n_drones: int = 0


@dataclass(frozen=True, slots=True)
class WorldControl:
    """From the launcher to the world: start the clock once every agent is up; stop at the end."""

    command: str


@dataclass(frozen=True, slots=True)
class AgentStatusMessage:
    """An agent's status (``AgentStatus.to_dict()``), at 5 Hz, for the live view."""

    status: dict[str, Any]


@dataclass(frozen=True, slots=True)
class AgentSummaryMessage:
    """An agent's final summary (``imavctl.agent.status.agent_summary``) and its process id, for
    the report."""

    drone_id: int
    pid: int
    summary: dict[str, Any]


@dataclass(frozen=True, slots=True)
class WorldReportMessage:
    """The world's ground-truth summary (collisions, minimum separation, truth paths)."""

    report: dict[str, Any]


def _enc_record(obj: Any) -> dict[str, Any]:
    return {name: jsonable(getattr(obj, name)) for name in obj.__dataclass_fields__}


def _dc(cls: type) -> Callable[[dict[str, Any]], Any]:
    return lambda fields: cls(**fields)


def _enc_dc(obj: Any) -> dict[str, Any]:
    return {name: getattr(obj, name) for name in obj.__dataclass_fields__}


def _enc_camera(obj: MarkerObservations) -> dict[str, Any]:
    return {
        "time_s": obj.time_s,
        "observations": [
            {
                "marker_id": o.marker_id,
                "pose_in_drone": [float(v) for v in o.pose_in_drone],
                "range_m": o.range_m,
            }
            for o in obj.observations
        ],
    }


# tag -> (python type, spec, encoder, constructor)
_TYPES: dict[
    str,
    tuple[type, dict[str, Check], Callable[[Any], dict[str, Any]], Callable[[dict[str, Any]], Any]],
] = {
    "pose": (PoseShare, POSE_SPEC, _enc_dc, _dc(PoseShare)),
    "navdata": (
        Navdata,
        NAVDATA_SPEC,
        lambda n: {**_enc_dc(n), "mode": FlightMode(n.mode).value},
        lambda f: Navdata(**{**f, "mode": FlightMode(f["mode"])}),
    ),
    "cmd": (DroneCommand, COMMAND_SPEC, _enc_dc, _dc(DroneCommand)),
    "mode": (
        ModeCommand,
        MODE_SPEC,
        lambda m: {"mode": ModeCommand(m).value},
        lambda f: ModeCommand(f["mode"]),
    ),
    "camera": (MarkerObservations, CAMERA_SPEC, _enc_camera, _dc(MarkerObservations)),
    "operator": (OperatorCommand, OPERATOR_SPEC, _enc_dc, _dc(OperatorCommand)),
    "clock": (WorldClock, CLOCK_SPEC, _enc_dc, _dc(WorldClock)),
    "control": (WorldControl, CONTROL_SPEC, _enc_dc, _dc(WorldControl)),
    "status": (AgentStatusMessage, STATUS_SPEC, _enc_record, _dc(AgentStatusMessage)),
    "summary": (AgentSummaryMessage, SUMMARY_SPEC, _enc_record, _dc(AgentSummaryMessage)),
    "world_report": (WorldReportMessage, WORLD_REPORT_SPEC, _enc_record, _dc(WorldReportMessage)),
}
_TAG_OF: dict[type, str] = {cls: tag for tag, (cls, *_rest) in _TYPES.items()}


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not allowed")


_SEQ = itertools.count(time.time_ns() // 1000)  # microseconds: a restarted sender goes on higher
_SEQ_LOCK = threading.Lock()


def next_seq() -> int:
    """The next sequence number of this process (thread-safe)."""
    with _SEQ_LOCK:
        return next(_SEQ)


def encode_seq(message: Any) -> bytes:
    """``encode`` with this process's next sequence number in the envelope."""
    return encode(message, next_seq())


def encode(message: Any, seq: int | None = None) -> bytes:
    """Bytes for ``message`` (one of the types above). Raises MessageError if it would not decode.

    ``seq``: the sender's sequence number, carried in the envelope (``"s"``)."""
    tag = _TAG_OF.get(type(message))
    if tag is None:
        raise MessageError(f"cannot encode a {type(message).__name__}: not a wire message type")
    _cls, spec, encoder, _build = _TYPES[tag]
    payload = encoder(message)
    try:
        check_fields(tag, payload, spec)  # never put on the wire what the receiver would reject
        envelope: dict[str, Any] = {"t": tag, "v": SCHEMA_VERSION, "d": payload}
        if seq is not None:
            if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= MAX_SEQ:
                raise ValueError(f"sequence number {seq!r} is not an integer in [0, 2^53]")
            envelope["s"] = seq
        data = json.dumps(envelope, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise MessageError(f"cannot encode {tag} message: {exc}") from None
    raw = data.encode("utf-8")
    if len(raw) > MAX_MESSAGE_BYTES:
        raise MessageError(f"{tag} message is {len(raw)} bytes, more than {MAX_MESSAGE_BYTES}")
    return raw


def decode(raw: bytes | bytearray | memoryview, expect: str | None = None) -> Any:
    """The message in ``raw``; ``expect`` (a type tag) also rejects messages of any other type."""
    return decode_seq(raw, expect)[0]


def decode_seq(
    raw: bytes | bytearray | memoryview, expect: str | None = None
) -> tuple[Any, int | None]:
    """(message, sender's sequence number or None) from ``raw``."""
    try:
        return _decode(raw, expect)
    except MessageError:
        raise
    except Exception as exc:
        raise MessageError(f"malformed message: {type(exc).__name__}: {exc}"[:300]) from None


def _decode(raw: Any, expect: str | None) -> tuple[Any, int | None]:
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise MessageError(f"malformed message: expected bytes, got {type(raw).__name__}")
    raw = bytes(raw)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise MessageError(f"malformed message: {len(raw)} bytes, more than {MAX_MESSAGE_BYTES}")
    try:
        text = raw.decode("utf-8")
        envelope = json.loads(text, parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise MessageError(f"malformed message: not valid JSON ({str(exc)[:80]})") from None
    if not isinstance(envelope, dict) or not {"t", "v", "d"} <= set(envelope) <= ENVELOPE_KEYS:
        raise MessageError(
            'malformed message: must be an object with exactly the keys "t", "v" and "d" (and "s")'
        )
    seq = envelope.get("s")
    if seq is not None and (
        isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= MAX_SEQ
    ):
        raise MessageError('malformed message: sequence number "s" must be an integer in [0, 2^53]')
    tag = envelope["t"]
    if not isinstance(tag, str) or tag not in _TYPES:
        raise MessageError(f"malformed message: unknown type tag {short_repr(tag)}")
    if expect is not None and tag != expect:
        raise MessageError(f"malformed message: expected a {expect} message, got {tag}")
    version = envelope["v"]
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise MessageError(
            f"malformed {tag} message: schema version {short_repr(version)}, this build speaks {SCHEMA_VERSION}",
            hint="run the same imavctl version on every machine",
        )
    _cls, spec, _enc, build = _TYPES[tag]
    return build(check_fields(tag, envelope["d"], spec)), seq


def message_types() -> dict[str, type]:
    """Tag -> Python type of every wire message (for docs and tests)."""
    return {tag: entry[0] for tag, entry in _TYPES.items()}


# ---- camera frames (``imav/<swarm>/<id>/frame``, `imavctl run --camera render`) ----------------
# Binary, not JSON: a 640x360 frame is ~30 KB as JPEG (quality 90; a real AR Drone's video is
# lossy H.264 too; measured: the same 4 markers detected, poses within 1 mm of the raw frame's).
# Layout: magic b"IMF1", float64 time_s, uint16 width, uint16 height (little endian), then JPEG.
FRAME_MAGIC = b"IMF1"
FRAME_HEADER = "<4sdHH"
FRAME_JPEG_QUALITY = 90
MAX_FRAME_BYTES = 2 * 1024 * 1024
MAX_FRAME_SIDE_PX = 4096


def encode_frame(time_s: float, image: Any) -> bytes:
    """A grayscale uint8 frame and its capture time as one binary message."""
    import cv2  # lazily: every process imports the codec, only camera-in-the-loop runs need OpenCV
    import numpy as np

    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
        raise MessageError("a frame must be a 2-D uint8 (grayscale) array")
    height, width = image.shape
    if not (0 < width <= MAX_FRAME_SIDE_PX and 0 < height <= MAX_FRAME_SIDE_PX):
        raise MessageError(f"a {width}x{height} frame is outside 1..{MAX_FRAME_SIDE_PX} px")
    if not math.isfinite(time_s) or not 0.0 <= time_s <= MAX_TIME_S:
        raise MessageError(f"frame time {time_s!r} is not a time")
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, FRAME_JPEG_QUALITY])
    if not ok:
        raise MessageError("the frame could not be JPEG-encoded")
    raw = struct.pack(FRAME_HEADER, FRAME_MAGIC, float(time_s), width, height) + jpeg.tobytes()
    if len(raw) > MAX_FRAME_BYTES:
        raise MessageError(f"frame message is {len(raw)} bytes, more than {MAX_FRAME_BYTES}")
    return raw


def decode_frame(raw: bytes | bytearray | memoryview) -> tuple[float, Any]:
    """(time_s, grayscale uint8 image) from ``raw``; only MessageError escapes, whatever the bytes."""
    try:
        import cv2
        import numpy as np

        if not isinstance(raw, (bytes, bytearray, memoryview)):
            raise MessageError(f"malformed frame: expected bytes, got {type(raw).__name__}")
        raw = bytes(raw)
        size = struct.calcsize(FRAME_HEADER)
        if len(raw) > MAX_FRAME_BYTES:
            raise MessageError(f"malformed frame: {len(raw)} bytes, more than {MAX_FRAME_BYTES}")
        if len(raw) <= size or raw[:4] != FRAME_MAGIC:
            raise MessageError(
                "malformed frame: no IMF1 header (not a camera frame, or another version)"
            )
        _magic, time_s, width, height = struct.unpack_from(FRAME_HEADER, raw)
        if not math.isfinite(time_s) or not 0.0 <= time_s <= MAX_TIME_S:
            raise MessageError(f"malformed frame: time {time_s!r}")
        if not (0 < width <= MAX_FRAME_SIDE_PX and 0 < height <= MAX_FRAME_SIDE_PX):
            raise MessageError(f"malformed frame: size {width}x{height}")
        image = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8, offset=size), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise MessageError("malformed frame: the JPEG data does not decode")
        if image.shape != (height, width):
            raise MessageError(
                f"malformed frame: header says {width}x{height}, the image is {image.shape[1]}x{image.shape[0]}"
            )
        return time_s, image
    except MessageError:
        raise
    except Exception as exc:
        raise MessageError(f"malformed frame: {type(exc).__name__}: {exc}"[:300]) from None
