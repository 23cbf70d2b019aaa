"""examples/custom_driver.py: a platform the simulator knows nothing of, flown by the real Agent."""

from __future__ import annotations

import importlib.util
import math
import sys

import pytest

from imavctl.dsl.compiler import compile_mission
from imavctl.messages import FlightMode, ModeCommand
from imavctl.platform.driver import ControlLevel, Driver


@pytest.fixture(scope="module")
def example(root):
    spec = importlib.util.spec_from_file_location(
        "custom_driver", root / "examples" / "custom_driver.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["custom_driver"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_agent_takes_off_flies_to_the_goal_and_lands(example, lab_arena):
    result = compile_mission(example.MISSION, arena=lab_arena)
    assert result.graph is not None, result.diagnostics
    agent, drone = example.fly(lab_arena, result.graph, limit_s=120.0)
    assert agent.mission_completed and agent.finished
    assert drone.mode is FlightMode.LANDED and drone.z == 0.0
    texts = [text for _, text in agent.events]
    assert any("take_off done" in t for t in texts) and any("land done" in t for t in texts)
    # it flew from pad 1 to the goal (2.1, 1.2), more than a metre away, and landed there: within
    # the mission's 0.3 m tolerance plus what the landing drifts
    pad = lab_arena.pad_for(0)
    assert math.dist((pad.x, pad.y), (2.1, 1.2)) > 1.0
    assert math.dist((drone.x, drone.y), (2.1, 1.2)) < 0.45
    assert agent.localization is None  # no camera: flown on odometry alone


def test_the_driver_fits_the_protocol(example):
    drone = example.PointMassDrone(0.0, 0.0, 0.0)
    driver: Driver = example.PointMassDriver(drone)
    assert driver.control_level is ControlLevel.ATTITUDE and driver.platform == "point-mass"
    assert driver.frame() is None and driver.link_ok()
    first = driver.navdata()
    assert first is not None and first.mode is FlightMode.LANDED
    assert driver.navdata() is None  # not due again before 1/30 s
    driver.send_mode(ModeCommand.TAKE_OFF)
    for _ in range(200 * 4):
        drone.step(0.005)
    assert drone.mode is FlightMode.HOVERING and drone.z == pytest.approx(0.7, abs=0.01)
