"""Drivers give frames, ObservationSources give markers: the simulator's, the detector's, run's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.agent.marker_detector import FrameDetectorSource, MarkerDetector
from imavctl.messages import CameraFrame, MarkerObservations, ModeCommand
from imavctl.platform.driver import ControlLevel, Driver, ObservationSource
from imavctl.runtime.zenoh_driver import RemoteDetections
from imavctl.sim.camera import GeometricMarkerSource, RenderedCamera
from imavctl.sim.driver import SimDriver, sim_drone
from imavctl.sim.world import World

# facing the big window's markers from 3 m in front of them (imav2013 arena)
FACING_WINDOW = (1.8, -3.0, 1.5, math.pi / 2, 0.0, 0.0)


def _place(world: World, i: int, pose) -> None:
    world.dynamics.state[i, :6] = pose


def test_geometric_mode_has_no_frames_and_a_marker_source(imav_arena):
    world = World(imav_arena, 2, 0)
    drone = sim_drone(world, 0, "geometric", 7)
    driver: Driver = drone.driver
    source: ObservationSource = drone.observation_source
    assert driver.platform == "sim" and driver.control_level is ControlLevel.ATTITUDE
    assert driver.frame() is None
    _place(world, 0, FACING_WINDOW)
    seen = source.observe(world.time_s)
    assert isinstance(seen, MarkerObservations) and len(seen.observations) >= 2
    assert drone.camera is source
    source.set_blind(0.0, 1.0)  # blind: an image without markers
    assert source.observe(world.time_s) == MarkerObservations(world.time_s, ())
    source.set_blind(math.inf, -math.inf)
    drone.driver.set_link(False)  # lost link: no image at all
    assert source.observe(world.time_s) is None


def test_render_mode_delivers_frames_and_the_detector_finds_the_markers(imav_arena):
    world = World(imav_arena, 1, 0)
    drone = sim_drone(world, 0, "render", 7)
    assert drone.observation_source is None and isinstance(drone.camera, RenderedCamera)
    _place(world, 0, FACING_WINDOW)
    frame = drone.driver.frame()
    assert isinstance(frame, CameraFrame) and frame.time_s == world.time_s
    assert frame.image.shape == (360, 640) and frame.image.dtype == np.uint8
    detector = MarkerDetector.for_arena(imav_arena)
    seen = FrameDetectorSource(drone.driver, detector).observe(5.0)
    assert seen is not None and seen.time_s == world.time_s  # stamped with the frame's time
    geometric = GeometricMarkerSource(world, 0, np.random.default_rng(0)).observe(0.0)
    assert geometric is not None
    assert {o.marker_id for o in seen.observations} == {o.marker_id for o in geometric.observations}
    drone.camera.set_blind(0.0, 1.0)
    assert drone.driver.frame() is None
    assert FrameDetectorSource(drone.driver, detector).observe(0.0) is None  # no frame, no image
    drone.camera.set_blind(math.inf, -math.inf)
    drone.driver.set_link(False)
    assert drone.driver.frame() is None


def test_sim_driver_without_camera_and_mode_commands(imav_arena):
    world = World(imav_arena, 1, 0)
    driver = SimDriver(world, 0)
    assert driver.camera is None and driver.frame() is None
    driver.send_mode(ModeCommand.TAKE_OFF)
    world.step()
    assert driver.navdata() is not None
    driver.close()


class _Stub:
    def __init__(self, answers):
        self.answers = list(answers)

    def observe(self, now_s: float) -> MarkerObservations | None:
        return self.answers.pop(0)


def test_remote_detections_hand_over_each_message_once_then_fall_back():
    empty = MarkerObservations(1.0, ())
    remote = RemoteDetections()
    assert remote.observe(0.0) is None
    remote.put(empty)
    assert remote.observe(0.0) is empty
    assert remote.observe(0.0) is None
    local = MarkerObservations(2.0, ())
    remote.fallback = _Stub([local, None])
    assert remote.observe(0.0) is local
    assert remote.observe(0.0) is None
    remote.put(empty)
    assert remote.observe(0.0) is empty  # the drone's own detections first


@pytest.mark.parametrize("mode", ["geometric", "render"])
def test_sim_drone_is_deterministic(imav_arena, mode):
    def seen(seed):
        world = World(imav_arena, 1, 0)
        drone = sim_drone(world, 0, mode, seed)
        _place(world, 0, FACING_WINDOW)
        if drone.observation_source is not None:
            return [o.pose_in_drone for o in drone.observation_source.observe(0.0).observations]
        return drone.driver.frame().image.tobytes()

    assert seen(3) == seen(3)
    assert seen(3) != seen(4)  # the noise is drawn from the seed
