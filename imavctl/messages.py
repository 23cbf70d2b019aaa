"""Frozen messages the agent modules exchange (units in field names; world frame unless noted).

Pose tuples are ``(x, y, z, yaw, pitch, roll)`` in metres and radians (see imavctl.geometry).
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
from enum import Enum
from typing import Any, TypeVar, dataclass_transform

import numpy as np

Pose6 = tuple[float, float, float, float, float, float]
Point3 = tuple[float, float, float]


class _Factory:
    """Default of a field with a default factory in the fast ``__init__``'s signature."""

    def __repr__(self) -> str:
        return "<factory>"


_FACTORY = _Factory()
_T = TypeVar("_T")


def fast_frozen_init(cls: type[_T]) -> type[_T]:
    """Give a frozen slots dataclass an ``__init__`` that sets each slot through its descriptor.

    The generated one calls ``object.__setattr__(self, name, value)`` per field (a global lookup,
    a method lookup and a name lookup each); messages are built at 20-30 Hz per module per agent,
    so that was ~2 % of a simulation. Same signature, defaults and default factories; the
    instances stay frozen (FrozenInstanceError on assignment).
    """
    namespace: dict[str, Any] = {"_MISSING": _FACTORY}
    params, body = [], []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        namespace[f"_set_{f.name}"] = cls.__dict__[f.name].__set__
        if f.default is not dataclasses.MISSING:
            namespace[f"_default_{f.name}"] = f.default
            params.append(f"{f.name}=_default_{f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            namespace[f"_factory_{f.name}"] = f.default_factory
            params.append(f"{f.name}=_MISSING")
            body.append(f"    if {f.name} is _MISSING: {f.name} = _factory_{f.name}()")
        else:
            params.append(f.name)
        body.append(f"    _set_{f.name}(self, {f.name})")
    exec(f"def __init__(self, {', '.join(params)}):\n" + "\n".join(body), namespace)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    setattr(cls, "__init__", init)  # noqa: B010 (assigning a method: mypy would refuse it)
    return cls


@dataclass_transform(frozen_default=True, field_specifiers=(field,))
def message(cls: type[_T]) -> type[_T]:
    """A message type: a frozen slots dataclass with the fast ``__init__`` (see above)."""
    return fast_frozen_init(dataclasses.dataclass(cls, frozen=True, slots=True))


class FlightMode(str, Enum):
    """The AR Drone's own flight modes [ref §4.8]."""

    LANDED = "landed"
    TAKING_OFF = "taking_off"
    HOVERING = "hovering"
    FLYING = "flying"
    LANDING = "landing"
    EMERGENCY = "emergency"


# The modes in which a drone is off the ground (scored for collisions and estimate errors).
AIRBORNE_MODES = frozenset(
    {FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING, FlightMode.LANDING}
)


class ModeCommand(str, Enum):
    TAKE_OFF = "take_off"
    LAND = "land"
    HOVER = "hover"  # the drone's own hover: controller commands ignored
    MOVE = "move"  # follow DroneCommand
    EMERGENCY = "emergency"
    RESET = "reset"


@message
class DroneCommand:
    """Normalized high-level commands in [-1, 1] (the AR Drone's interface).

    pitch_cmd > 0 tilts the nose down (accelerates forward); roll_cmd > 0 tilts the right side
    down (accelerates to the right, -y body); yaw_rate_cmd > 0 turns counter-clockwise (yaw grows);
    climb_rate_cmd > 0 climbs. 1.0 maps to the platform's limits (see SimDriverConfig).
    """

    pitch_cmd: float = 0.0
    roll_cmd: float = 0.0
    yaw_rate_cmd: float = 0.0
    climb_rate_cmd: float = 0.0


HOVER_COMMAND = DroneCommand()


@message
class VelocityCommand:
    """A velocity set-point, for a platform that closes its own velocity loop (PX4, ArduPilot).

    Heading frame FLU: the body's forward and left axes turned by yaw only (level), z up;
    yaw_rate_radps > 0 turns counter-clockwise. m/s and rad/s.
    """

    forward_mps: float = 0.0
    left_mps: float = 0.0
    up_mps: float = 0.0
    yaw_rate_radps: float = 0.0


@message
class Navdata:
    """What the drone reports (30 Hz by default). Attitude in the world ZYX convention."""

    time_s: float
    mode: FlightMode
    roll_rad: float
    pitch_rad: float
    yaw_rad: float  # magnetometer/gyro yaw: drifts slowly, has an arbitrary offset
    altitude_m: float  # ultrasonic, above the floor
    vx_body_mps: float  # optical flow, forward
    vy_body_mps: float  # optical flow, left
    battery_pct: float


@message
class OdometryEstimate:
    """Pose estimator output: world frame, origin and yaw aligned with the take-off pad."""

    time_s: float
    pose: Pose6
    velocity_mps: Point3  # world frame
    yaw_rate_radps: float
    covariance_xyz_yaw: np.ndarray = field(default_factory=lambda: np.zeros((4, 4)))


@message
class MarkerObservation:
    marker_id: int
    pose_in_drone: Pose6  # T_drone_marker, drone body frame (FLU) at the drone's centre
    range_m: float


@message
class MarkerObservations:
    time_s: float
    observations: tuple[MarkerObservation, ...]


@message
class CameraFrame:
    """One front-camera image as a driver delivers it, stamped with its capture time (s).

    ``image``: uint8, (H, W) grayscale or (H, W, 3) BGR (OpenCV's channel order).
    """

    time_s: float
    image: np.ndarray


@message
class Landmark:
    marker_id: int
    pose: Pose6
    known: bool
    covariance: np.ndarray | None = None  # 6x6 for mapped (unknown) markers
    observations: int = 0


@message
class LocalizationEstimate:
    time_s: float
    pose: Pose6
    covariance: np.ndarray  # 6x6
    landmarks: tuple[Landmark, ...] = ()
    markers_used: int = 0
    markers_rejected: int = 0


@message
class PoleObstacle:
    name: str
    center_xy: tuple[float, float]
    radius_m: float
    known: bool
    markers_used: int = 0


@message
class WallPiece:
    """A solid rectangle of wall: a segment with a thickness (metres)."""

    name: str
    start_xy: tuple[float, float]
    end_xy: tuple[float, float]
    thickness_m: float


@message
class Obstacles:
    """What the planner avoids besides other drones: known + mapped poles, wall pieces."""

    time_s: float
    poles: tuple[PoleObstacle, ...]
    walls: tuple[WallPiece, ...]


@message
class PoseShare:
    """The only thing agents share (as in the paper): who, when, where, and whether it is flying."""

    drone_id: int
    stamp_s: float
    seq: int
    x: float
    y: float
    z: float
    yaw_rad: float
    in_system: bool  # false while landed / after landing, as the original's isInTheSystem
    # intent, beyond the paper (deadlock-free deconfliction, agent/trajectory_planner.py): the
    # goal (x, y in m) the drone waits for (``waiting``: so the drone it waits on can yield) or,
    # not waiting, flies to (two drones heading for goals close together: one goes first); its
    # own x, y when it has none (the wire fields are the same as before: a pose from a sender
    # that shared a goal only while waiting reads as heading for (0, 0))
    waiting: bool = False
    goal_x: float = 0.0
    goal_y: float = 0.0
    # how far (m) the pose may be off while it is not trusted (after a step gap, until the
    # markers re-localize it: the firmware's hover moved the drone meanwhile); 0 when trusted
    uncertainty_m: float = 0.0


@message
class Neighbour:
    drone_id: int
    x: float
    y: float
    z: float
    last_heard_s: float
    online: bool  # false once silent longer than the timeout (kept during the grace time)
    waiting: bool = False  # its shared intent: waiting for the goal (goal_x, goal_y) in m
    goal_x: float = 0.0
    goal_y: float = 0.0
    uncertainty_m: float = 0.0  # its shared pose may be this far off (PoseShare.uncertainty_m)
    heading: bool = False  # not waiting, it flies to the goal (goal_x, goal_y) in m


@message
class MissionGoal:
    """The scheduler's current goal; ``point`` None means no move (take-off, hover, land, sleep)."""

    task_id: int
    kind: str
    point: Point3 | None
    look_at_point: tuple[float, float] | None = None
    look_at_yaw_rad: float | None = None


@message
class Trajectory:
    """Planner output: waypoints from the current pose to the goal. Empty means hover in place."""

    time_s: float
    waypoints: tuple[Point3, ...]
    goal: Point3 | None
    status: str = "planned"  # planned | no_path | waiting | replanning | idle
