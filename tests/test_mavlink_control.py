"""Control level as a platform property: the cascade stops at the loop the platform closes.

A velocity-level platform (PX4, ArduPilot) gets the position loop's velocity reference
(``TrajectoryController.step_velocity``) and the agent's localized pose for its estimator
(``send_vision`` at the odometry rate). The agent test flies the real Agent on a point mass with a
perfect-ish velocity loop, on a virtual clock.
"""

from __future__ import annotations

import importlib.util
import math
import sys

import numpy as np
import pytest

from imavctl.agent.agent import Agent
from imavctl.agent.agent_config import AgentConfig
from imavctl.agent.controller_profile import (
    CONTROLLER_LOOPS,
    ControllerProfile,
    load_controller_profile,
)
from imavctl.agent.trajectory_controller import TrajectoryController
from imavctl.dsl.compiler import compile_mission
from imavctl.messages import DroneCommand, FlightMode, MarkerObservations, VelocityCommand
from imavctl.platform.driver import ControlLevel

VELOCITY_TAU_S = 0.3  # the point mass's own velocity loop


@pytest.fixture(scope="module")
def example(root):
    spec = importlib.util.spec_from_file_location(
        "custom_driver_for_velocity", root / "examples" / "custom_driver.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["custom_driver_for_velocity"] = module
    spec.loader.exec_module(module)
    return module


def test_profile_says_which_loops_it_tunes():
    profile = load_controller_profile(None)
    assert profile.control_level == "attitude"
    assert profile.tuned_loops == ("position", "speed", "yaw", "altitude")
    velocity = ControllerProfile(control_level="velocity")
    assert "speed" not in velocity.tuned_loops
    assert set(CONTROLLER_LOOPS) == set(ControlLevel)


def test_step_velocity_is_the_position_loop_reference():
    """Holding a point 1 m to the east (+x) and 0.5 m above, facing north (yaw pi/2): the
    velocity reference points east, which in the heading frame is to the right (left < 0), the
    climb is up, and a yaw error to the left (counter-clockwise) turns left."""
    profile = ControllerProfile()
    controller = TrajectoryController(profile)
    controller.hold((1.0, 0.0, 1.5, math.pi / 2 + 0.2, 0.0, 0.0))
    cmd = controller.step_velocity(
        0.0, (0.0, 0.0, 1.0, math.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.0), None
    )
    vrx, vry, _ = controller.reference.velocity_ref_mps
    assert vrx > 0.0 and vry == pytest.approx(0.0, abs=1e-12)
    assert cmd.forward_mps == pytest.approx(0.0, abs=1e-9)
    assert cmd.left_mps == pytest.approx(-vrx)
    assert math.hypot(cmd.forward_mps, cmd.left_mps) <= profile.saturations.vxy_max_mps + 1e-12
    assert cmd.up_mps > 0.0 and cmd.yaw_rate_radps > 0.0
    # the same step's attitude-level commands share the loops above the speed loop
    attitude = TrajectoryController(profile)
    attitude.hold((1.0, 0.0, 1.5, math.pi / 2 + 0.2, 0.0, 0.0))
    drone = attitude.step(0.0, (0.0, 0.0, 1.0, math.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.0), None)
    tr = profile.trajectory
    assert cmd.up_mps == pytest.approx(drone.climb_rate_cmd * tr.climb_rate_per_cmd_mps)
    assert cmd.yaw_rate_radps == pytest.approx(drone.yaw_rate_cmd * tr.yaw_rate_per_cmd_radps)
    assert drone.roll_cmd > 0.0  # the attitude cascade tilts right for the same reference


class _NoMarkers:
    def observe(self, now_s: float) -> MarkerObservations:
        return MarkerObservations(now_s, ())


def test_agent_flies_a_velocity_platform_and_feeds_its_vision(example, lab_arena):
    base_drone, base_driver = example.PointMassDrone, example.PointMassDriver

    class VelocityDrone(base_drone):
        velocity = VelocityCommand()

        def step(self, dt_s: float) -> None:
            if self.mode is not FlightMode.FLYING:
                super().step(dt_s)
                return
            self.time_s += dt_s
            v = self.velocity
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            k = dt_s / VELOCITY_TAU_S
            self.vx += (c * v.forward_mps - s * v.left_mps - self.vx) * k
            self.vy += (s * v.forward_mps + c * v.left_mps - self.vy) * k
            self.vz += (v.up_mps - self.vz) * k
            self.yaw_rate += (v.yaw_rate_radps - self.yaw_rate) * k
            self.x += self.vx * dt_s
            self.y += self.vy * dt_s
            self.z = max(0.0, self.z + self.vz * dt_s)
            self.yaw = math.remainder(self.yaw + self.yaw_rate * dt_s, 2.0 * math.pi)

    class VelocityDriver(base_driver):
        platform = "velocity-point-mass"
        control_level = ControlLevel.VELOCITY

        def __init__(self, drone):
            super().__init__(drone)
            self.vision: list[float] = []
            self.attitude_commands = 0

        def send_command(self, command: DroneCommand) -> None:
            self.attitude_commands += 1

        def send_velocity(self, command: VelocityCommand) -> None:
            self.drone.velocity = command

        def send_vision(self, time_s, pose, covariance) -> None:
            assert np.asarray(covariance).shape == (6, 6) and len(pose) == 6
            self.vision.append(self.drone.time_s)

    result = compile_mission(example.MISSION, arena=lab_arena)
    assert result.graph is not None, result.diagnostics
    pad = lab_arena.pad_for(0)
    drone = VelocityDrone(pad.x, pad.y, math.radians(pad.yaw_deg))
    driver = VelocityDriver(drone)
    agent = Agent(
        1,
        lab_arena,
        result.graph,
        driver,
        example.NoNeighbours(),
        AgentConfig(),
        observation_source=_NoMarkers(),
    )
    assert agent.velocity_driver is driver
    dt_s = 1.0 / 200.0
    while drone.time_s < 120.0 and not agent.finished:
        drone.step(dt_s)
        if drone.time_s + 1e-9 >= agent.next_due_s:
            agent.step(drone.time_s)
    assert agent.mission_completed and drone.mode is FlightMode.LANDED
    assert math.dist((drone.x, drone.y), (2.1, 1.2)) < 0.45
    assert driver.attitude_commands == 0 and agent.last_command == DroneCommand()
    # the vision estimates went out at the odometry rate (30 Hz) from take-off to landing
    times = driver.vision
    assert len(times) > 100
    rate_hz = (len(times) - 1) / (times[-1] - times[0])
    assert rate_hz >= 20.0
    assert max(np.diff(times)) < 0.1  # no gap: PX4 fuses only samples < 200 ms apart
