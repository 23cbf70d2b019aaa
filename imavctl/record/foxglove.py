"""Foxglove's JSON schemas (the subset imavctl writes) and the builders of those messages.

Pure functions and constants, no I/O: the schemas the recorder registers (names are what
Foxglove matches), the per-drone colours the plots share, poses as ``foxglove.Pose`` JSON,
scene entities and the arena drawn as a ``foxglove.SceneUpdate``. ``recorder`` writes them,
``reader`` reads the channel kinds and log levels back.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from typing import Any

from imavctl.arena.model import Arena
from imavctl.jsonsafe import jsonable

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


# --- builders -------------------------------------------------------------------------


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


def json_bytes(obj: Any) -> bytes:
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        return json.dumps(jsonable(obj), allow_nan=False, separators=(",", ":")).encode()


def pose_json(
    x: float, y: float, z: float, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0
) -> dict:
    qx, qy, qz, qw = quaternion_zyx(yaw, pitch, roll)
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def rgba(rgb: Sequence[float], a: float = 1.0) -> dict:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


def cube(pose: dict, x: float, y: float, z: float, color: dict) -> dict:
    """A foxglove CubePrimitive of size x, y, z (m)."""
    return {"pose": pose, "size": {"x": x, "y": y, "z": z}, "color": color}


def cylinder(pose: dict, diameter: float, height: float, color: dict) -> dict:
    """An upright foxglove CylinderPrimitive (m)."""
    size = {"x": diameter, "y": diameter, "z": height}
    return {"pose": pose, "size": size, "bottom_scale": 1.0, "top_scale": 1.0, "color": color}


def line_strip(points: Sequence[Sequence[float]], thickness_m: float, color: dict) -> dict:
    """A foxglove LinePrimitive through ``points`` (x, y, z in m), in world coordinates."""
    return {
        "type": LINE_STRIP,
        "pose": pose_json(0.0, 0.0, 0.0),
        "thickness": thickness_m,
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": z} for x, y, z in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def scene_entity(entity_id: str, sec: int, nsec: int, **primitives: list) -> dict:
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


def field_getter(item: Any) -> Callable[..., Any]:
    """``get(key, default)`` on a dict or on an object's attributes (messages or dicts)."""
    if isinstance(item, dict):
        return item.get
    return lambda key, default=None: getattr(item, key, default)


def pose_in_frame_bytes(
    ns: int, x: float, y: float, z: float, yaw: float, pitch: float, roll: float
) -> bytes:
    sec, nsec = divmod(ns, 1_000_000_000)
    if math.isfinite(x + y + z + yaw + pitch + roll):
        qx, qy, qz, qw = quaternion_zyx(yaw, pitch, roll)
        return (_POSE_TEMPLATE % (sec, nsec, x, y, z, qx, qy, qz, qw)).encode()
    # keep the file valid JSON: non-finite values become null (read back as NaN)
    return json_bytes(
        {
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": "world",
            "pose": pose_json(x, y, z, yaw, pitch, roll),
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
            pose = pose_json(cx, cy, 0.5 * (z0 + z1), yaw)
            cubes.append(cube(pose, b - a, wall.thickness_m, z1 - z0, rgba(colour, alpha)))
    for pole in arena.poles:
        pose = pose_json(pole.center[0], pole.center[1], pole.height_m / 2)
        tint = rgba(black if pole.known else red, 0.9)
        cylinders.append(cylinder(pose, 2 * pole.radius_m, pole.height_m, tint))
        texts.append(
            {
                "pose": pose_json(pole.center[0], pole.center[1], pole.height_m + 0.2),
                "billboard": True,
                "font_size": 14.0,
                "scale_invariant": True,
                "color": rgba((1, 1, 1)),
                "text": pole.name,
            }
        )
    for marker in arena.markers:
        x, y, z, yaw, pitch, roll = marker.pose
        tint = rgba((0.95, 0.95, 0.95) if marker.known else (1.0, 0.75, 0.75))
        pose = pose_json(x, y, z, yaw, pitch, roll)
        cubes.append(cube(pose, 0.01, marker.size_m, marker.size_m, tint))
    for pad in arena.pads:
        cylinders.append(
            cylinder(pose_json(pad.x, pad.y, 0.005), 0.6, 0.01, rgba((0.2, 0.6, 0.2), 0.6))
        )
    zone = arena.landing_zone
    if zone is not None:
        pose = pose_json(zone.center[0], zone.center[1], 0.005)
        cubes.append(cube(pose, zone.size[0], zone.size[1], 0.01, rgba((0.2, 0.4, 0.9), 0.3)))
    bounds = arena.bounds
    corners = [
        (bounds.x_min, bounds.y_min),
        (bounds.x_max, bounds.y_min),
        (bounds.x_max, bounds.y_max),
        (bounds.x_min, bounds.y_max),
        (bounds.x_min, bounds.y_min),
    ]
    bounds_line = line_strip([(x, y, 0.0) for x, y in corners], 0.03, rgba((0.3, 0.3, 0.3)))
    entity = scene_entity(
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
