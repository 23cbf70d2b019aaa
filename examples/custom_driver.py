"""How a new platform plugs into imavctl: a minimal working Driver, flown by the real Agent.

Run it: ``python examples/custom_driver.py`` (flies a short mission on examples/lab_small.toml).

A platform needs two things (imavctl/platform/driver.py):

1. A ``Driver``: navdata in (attitude, yaw, altitude, body-frame speeds, mode, battery), camera
   frames in, link state, and flight/mode commands out. ``control_level`` says what a
   ``DroneCommand`` means to the autopilot: ``ATTITUDE`` (normalized pitch, roll, yaw rate and
   climb rate, as the AR Drone and the Tello take them) or ``VELOCITY`` (PX4/ArduPilot offboard).
2. An ``ObservationSource`` for the markers the localization corrects with:
   - a drone with a camera: leave ``observation_source=None`` and the Agent runs its ArUco
     detector on ``driver.frame()`` (``FrameDetectorSource``, built by ``observation_source``
     below);
   - in the simulator: ``imavctl.sim.camera.GeometricMarkerSource`` (markers without pixels),
     which the runtime passes in;
   - no camera at all (this drone): no source; the agent flies on odometry
     (``AgentConfig(use_localization=False)``).

The drone here is a point mass with its own few lines of physics: first-order tilt, yaw rate and
climb rate responses to attitude-level commands, tilt accelerating it against linear drag, and
the flight modes an AR Drone has (take-off, own hover, flying, landing, emergency). Time is
virtual: the loop steps the physics at 200 Hz and the agent whenever it is due.
"""

from __future__ import annotations

import math
from pathlib import Path

from imavctl.agent.agent import Agent
from imavctl.agent.agent_config import AgentConfig
from imavctl.agent.marker_detector import FrameDetectorSource, MarkerDetector
from imavctl.arena import load_arena
from imavctl.arena.model import Arena
from imavctl.dsl.compiler import compile_mission
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.messages import (
    CameraFrame,
    DroneCommand,
    FlightMode,
    ModeCommand,
    Navdata,
    PoseShare,
)
from imavctl.platform.driver import ControlLevel, Driver, ObservationSource

HERE = Path(__file__).resolve().parent

MISSION = """
mission "custom-driver" in arena "lab-small"
altitude 1.0 m
tolerance 0.3 m, 15 deg

take-off
climb to 1.0 m facing 90 deg
goto (2.1, 1.2) facing 90 deg
land
"""

# Close enough to an AR Drone for the default controller profile; a different vehicle would get
# its own profile (imavctl tune).
G_MPS2 = 9.81
TILT_RAD_PER_CMD, MAX_TILT_RAD = 0.41, 0.21
YAW_RATE_RADPS_PER_CMD, MAX_YAW_RATE_RADPS = 1.6, 1.75
CLIMB_MPS_PER_CMD, MAX_CLIMB_MPS = 0.97, 1.0
TILT_TAU_S = 0.05
YAW_RATE_TAU_S = 0.1
CLIMB_TAU_S = 0.3
ACCEL_GAIN = 2.0  # horizontal acceleration per g sin(tilt)
DRAG_PER_S = 2.0
TAKE_OFF_HEIGHT_M = 0.7
TAKE_OFF_SPEED_MPS = 0.25
LANDING_SPEED_MPS = 0.5
HOVER_BRAKE_S = 0.5


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class PointMassDrone:
    """The vehicle: position, yaw, tilt and speeds, stepped by ``step(dt_s)``."""

    def __init__(self, x_m: float, y_m: float, yaw_rad: float):
        self.time_s = 0.0
        self.x, self.y, self.z, self.yaw = x_m, y_m, 0.0, yaw_rad
        self.pitch = self.roll = 0.0
        self.vx = self.vy = self.vz = self.yaw_rate = 0.0
        self.mode = FlightMode.LANDED
        self.command = DroneCommand()
        self.hold_z_m = 0.0
        self.battery_pct = 100.0

    def set_mode(self, command: ModeCommand) -> None:
        m = self.mode
        if command is ModeCommand.EMERGENCY:
            self.mode = FlightMode.EMERGENCY
        elif command is ModeCommand.RESET and m is FlightMode.EMERGENCY and self.z <= 0.0:
            self.mode = FlightMode.LANDED
        elif command is ModeCommand.TAKE_OFF and m is FlightMode.LANDED:
            self.mode = FlightMode.TAKING_OFF
        elif command is ModeCommand.LAND and m in (
            FlightMode.TAKING_OFF,
            FlightMode.HOVERING,
            FlightMode.FLYING,
        ):
            self.mode = FlightMode.LANDING
        elif command is ModeCommand.HOVER and m is FlightMode.FLYING:
            self.mode, self.hold_z_m = FlightMode.HOVERING, self.z
        elif command is ModeCommand.MOVE and m is FlightMode.HOVERING:
            self.mode = FlightMode.FLYING

    def step(self, dt_s: float) -> None:
        self.time_s += dt_s
        mode = self.mode
        if mode is FlightMode.LANDED:
            return
        self.battery_pct = max(0.0, self.battery_pct - 8.0 / 60.0 * dt_s)
        if mode is FlightMode.EMERGENCY:  # motors off: fall, stop on the floor
            self.vz = self.vz - G_MPS2 * dt_s if self.z > 0.0 else 0.0
            self.z = max(0.0, self.z + self.vz * dt_s)
            return
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        if mode is FlightMode.FLYING:
            cmd = self.command
            pitch_ref = _clip(cmd.pitch_cmd * TILT_RAD_PER_CMD, MAX_TILT_RAD)
            roll_ref = _clip(cmd.roll_cmd * TILT_RAD_PER_CMD, MAX_TILT_RAD)
            yaw_rate_ref = _clip(cmd.yaw_rate_cmd * YAW_RATE_RADPS_PER_CMD, MAX_YAW_RATE_RADPS)
            vz_ref = _clip(cmd.climb_rate_cmd * CLIMB_MPS_PER_CMD, MAX_CLIMB_MPS)
        else:  # the autopilot's own hover: brake to rest (body frame), hold the altitude
            forward, left = c * self.vx + s * self.vy, -s * self.vx + c * self.vy
            brake = 1.0 / (HOVER_BRAKE_S * ACCEL_GAIN * G_MPS2)
            pitch_ref = _clip(-forward * brake, MAX_TILT_RAD)
            roll_ref = _clip(left * brake, MAX_TILT_RAD)
            yaw_rate_ref = 0.0
            vz_ref = _clip(self.hold_z_m - self.z, MAX_CLIMB_MPS)
        self.pitch += (pitch_ref - self.pitch) * dt_s / TILT_TAU_S
        self.roll += (roll_ref - self.roll) * dt_s / TILT_TAU_S
        self.yaw_rate += (yaw_rate_ref - self.yaw_rate) * dt_s / YAW_RATE_TAU_S
        self.vz += (vz_ref - self.vz) * dt_s / CLIMB_TAU_S
        # body FLU: pitch > 0 (nose down) pushes forward, roll > 0 (right side down) to the right
        a_forward = ACCEL_GAIN * G_MPS2 * math.sin(self.pitch)
        a_left = -ACCEL_GAIN * G_MPS2 * math.sin(self.roll)
        self.vx += (c * a_forward - s * a_left - DRAG_PER_S * self.vx) * dt_s
        self.vy += (s * a_forward + c * a_left - DRAG_PER_S * self.vy) * dt_s
        self.x += self.vx * dt_s
        self.y += self.vy * dt_s
        self.yaw = math.remainder(self.yaw + self.yaw_rate * dt_s, 2.0 * math.pi)
        if mode is FlightMode.TAKING_OFF:  # a scripted climb, as the AR Drone's firmware does
            self.vz = TAKE_OFF_SPEED_MPS
            if self.z + self.vz * dt_s >= TAKE_OFF_HEIGHT_M:
                self.mode, self.hold_z_m, self.vz = FlightMode.HOVERING, TAKE_OFF_HEIGHT_M, 0.0
        elif mode is FlightMode.LANDING:
            self.vz = -LANDING_SPEED_MPS
        self.z = max(0.0, self.z + self.vz * dt_s)
        if mode is FlightMode.LANDING and self.z <= 0.0:
            self.mode = FlightMode.LANDED
            self.pitch = self.roll = self.vx = self.vy = self.vz = self.yaw_rate = 0.0


class PointMassDriver:
    """The Driver of a ``PointMassDrone``: navdata at ``navdata_hz`` of the drone's clock."""

    platform = "point-mass"
    control_level = ControlLevel.ATTITUDE

    def __init__(self, drone: PointMassDrone, navdata_hz: float = 30.0):
        self.drone = drone
        self.period_s = 1.0 / navdata_hz
        self._next_s = 0.0

    def navdata(self) -> Navdata | None:
        d = self.drone
        if d.time_s + 1e-9 < self._next_s:
            return None
        self._next_s += self.period_s
        c, s = math.cos(d.yaw), math.sin(d.yaw)
        return Navdata(
            time_s=d.time_s,
            mode=d.mode,
            roll_rad=d.roll,
            pitch_rad=d.pitch,
            yaw_rad=d.yaw,
            altitude_m=d.z,
            vx_body_mps=c * d.vx + s * d.vy,
            vy_body_mps=-s * d.vx + c * d.vy,
            battery_pct=d.battery_pct,
        )

    def frame(self) -> CameraFrame | None:
        return None  # this drone has no camera

    def link_ok(self) -> bool:
        return True

    def send_command(self, command: DroneCommand) -> None:
        self.drone.command = command

    def send_mode(self, command: ModeCommand) -> None:
        self.drone.set_mode(command)

    def close(self) -> None:
        pass


class NoNeighbours:
    """A Bus for a drone flying alone: its pose goes nowhere, nothing arrives."""

    def publish(self, message: PoseShare) -> None:
        pass

    def receive(self, now_s: float) -> list[PoseShare]:
        return []


def observation_source(driver: Driver, arena: Arena, has_camera: bool) -> ObservationSource | None:
    """The marker observations of a platform: its frames through the ArUco detector if it has a
    camera (the Agent's default, spelled out), else none."""
    if has_camera:
        return FrameDetectorSource(driver, MarkerDetector.for_arena(arena))
    return None


def fly(
    arena: Arena, graph: TaskGraph, limit_s: float = 300.0, physics_hz: float = 200.0
) -> tuple[Agent, PointMassDrone]:
    """Fly ``graph`` with one Agent on a point-mass drone on pad 1 until it is done (or limit_s)."""
    pad = arena.pad_for(0)
    drone = PointMassDrone(pad.x, pad.y, math.radians(pad.yaw_deg))
    driver = PointMassDriver(drone)
    source = observation_source(driver, arena, has_camera=False)
    agent = Agent(
        1,
        arena,
        graph,
        driver,
        NoNeighbours(),
        AgentConfig(use_localization=source is not None),
        observation_source=source,
    )
    dt_s = 1.0 / physics_hz
    while drone.time_s < limit_s and not agent.finished:
        drone.step(dt_s)
        if drone.time_s + 1e-9 >= agent.next_due_s:
            agent.step(drone.time_s)
    driver.close()
    return agent, drone


def main() -> None:
    arena = load_arena(HERE / "lab_small.toml")
    result = compile_mission(MISSION, arena=arena, file_name="custom_driver.py")
    if result.graph is None:
        raise SystemExit("\n".join(str(d) for d in result.diagnostics))
    agent, drone = fly(arena, result.graph)
    print(f"mission completed: {agent.mission_completed} at {agent.completion_time_s} s")
    print(f"landed at ({drone.x:.2f}, {drone.y:.2f}) m, mode {drone.mode.value}")
    for t_s, text in agent.events:
        print(f"{t_s:7.2f} s  {text}")


if __name__ == "__main__":
    main()
