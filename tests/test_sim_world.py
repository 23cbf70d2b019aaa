"""World API, determinism, and the SimDriver (navdata rate, link faults)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.errors import ConfigError
from imavctl.messages import DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.platform.driver import Driver
from imavctl.sim.driver import SimDriver
from imavctl.sim.world import World

DT = 1.0 / 200.0


def scripted(world: World, seconds: float = 8.0) -> tuple[np.ndarray, list[Navdata]]:
    """Take off, fly a command pattern, sample navdata at 30 Hz; return the truth history and navdata."""
    for i in range(world.n_drones):
        world.mode(i, ModeCommand.TAKE_OFF)
    truths, navs = [], []
    for k in range(int(seconds / DT)):
        t = k * DT
        if k == int(3.5 / DT):
            for i in range(world.n_drones):
                world.mode(i, ModeCommand.MOVE)
                world.command(i, DroneCommand(pitch_cmd=0.2, yaw_rate_cmd=0.3 * math.sin(t)))
        world.step()
        truths.append(world.truth_array().copy())
        if k % 7 == 0:
            navs.append(world.navdata(0, world.time_s))
    return np.array(truths), navs


def test_drones_start_landed_on_their_pads(imav_arena):
    world = World(imav_arena, 3, 0)
    for i in range(3):
        pad = imav_arena.pads[i]
        x, y, z, yaw, _pitch, _roll = world.truth_pose(i)
        assert (x, y, z) == (pad.x, pad.y, 0.0)
        assert yaw == pytest.approx(math.radians(pad.yaw_deg))
        assert world.flight_mode(i) is FlightMode.LANDED
        assert world.battery_pct(i) == 100.0


def test_too_many_drones_for_the_pads_is_a_config_error(lab_arena):
    with pytest.raises(ConfigError, match="pads"):
        World(lab_arena, len(lab_arena.pads) + 1, 0)


def test_same_seed_identical_different_seed_different(imav_arena):
    ta, na = scripted(World(imav_arena, 2, 42))
    tb, nb = scripted(World(imav_arena, 2, 42))
    tc, nc = scripted(World(imav_arena, 2, 43))
    np.testing.assert_array_equal(ta, tb)
    assert na == nb
    assert not np.array_equal(ta, tc)
    assert na != nc


def test_drone_stream_does_not_depend_on_fleet_size(imav_arena):
    t1, n1 = scripted(World(imav_arena, 1, 7))
    t3, n3 = scripted(World(imav_arena, 3, 7))
    # Same random streams; only BLAS rounding differs with the array size (~1e-14).
    np.testing.assert_allclose(t1[:, 0], t3[:, 0], rtol=0, atol=1e-9)
    for a, b in zip(n1, n3, strict=True):
        assert a.time_s == b.time_s
        assert (a.yaw_rad, a.vx_body_mps, a.altitude_m) == pytest.approx(
            (b.yaw_rad, b.vx_body_mps, b.altitude_m), abs=1e-9
        )


def test_truth_array_is_a_live_read_only_view(imav_arena):
    world = World(imav_arena, 2, 0)
    view = world.truth_array()
    assert view.shape == (2, 6)
    with pytest.raises(ValueError):
        view[0, 0] = 1.0
    world.mode(1, ModeCommand.TAKE_OFF)
    world.step()
    assert view[1, 2] == pytest.approx(0.7 / 3.0 * DT)
    assert world.time_s == pytest.approx(DT)


def test_sim_driver_fits_the_protocol_and_delivers_30_hz(imav_arena):
    world = World(imav_arena, 1, 0)
    driver: Driver = SimDriver(world, 0, navdata_hz=30.0)
    got = []
    for _ in range(int(10.0 / DT)):
        world.step()
        nav = driver.navdata()
        if nav is not None:
            got.append(nav.time_s)
        assert driver.navdata() is None  # nothing new right after a sample
    assert len(got) == pytest.approx(300, abs=1)
    gaps = np.diff(got)
    assert gaps.max() <= 1 / 30 + DT + 1e-9 and gaps.min() >= 1 / 30 - DT - 1e-9
    assert got[-1] <= world.time_s


def test_sim_driver_link_fault_drops_navdata_and_commands(imav_arena):
    world = World(imav_arena, 1, 0)
    driver = SimDriver(world, 0)
    driver.send_mode(ModeCommand.TAKE_OFF)
    for _ in range(int(3.2 / DT)):
        world.step()
    driver.send_mode(ModeCommand.MOVE)
    driver.send_command(DroneCommand(pitch_cmd=0.2))
    assert world.flight_mode(0) is FlightMode.FLYING
    driver.set_link(False)
    assert not driver.link_ok()
    assert world.flight_mode(0) is FlightMode.HOVERING  # the firmware's link-loss hover
    driver.send_mode(ModeCommand.MOVE)
    driver.send_command(DroneCommand(pitch_cmd=-0.5))
    assert driver.commands_dropped == 2
    assert world.flight_mode(0) is FlightMode.HOVERING
    for _ in range(20):
        world.step()
        assert driver.navdata() is None
    driver.set_link(True)
    assert driver.link_ok() and driver.navdata() is not None


def test_camera_occluders_are_the_other_airborne_drones_in_index_order(imav_arena):
    from imavctl.sim.camera import GeometricMarkerSource

    world = World(imav_arena, 5, 3)
    for i in (0, 2, 3):
        world.mode(i, ModeCommand.TAKE_OFF)
    for _ in range(200):  # 1 s: the three are above 0.05 m
        world.step()
    cam = GeometricMarkerSource(world, 2, np.random.default_rng(0))
    spheres = cam.other_drones()
    truth = world.truth_array()
    expected = [k for k in range(5) if k != 2 and truth[k, 2] > 0.05]
    assert expected == [0, 3]
    np.testing.assert_array_equal(spheres[:, :3], truth[expected, :3])
    assert np.all(spheres[:, 3] == imav_arena.drone.radius_m)
    assert GeometricMarkerSource(world, 1, np.random.default_rng(0)).other_drones().shape == (3, 4)
    alone = GeometricMarkerSource(World(imav_arena, 2, 3), 0, np.random.default_rng(0))
    assert alone.other_drones() is None


def test_camera_frame_in_one_call_equals_pose_plus_occluders(imav_arena):
    """GeometricMarkerSource.observe (the fleet's poses, one kernel for occluders and visibility)
    gives what the sensor gives from the drone's pose with other_drones() as occluders: the same
    detections from the same noise, the generator left in the same state."""
    from imavctl.sim.camera import GeometricMarkerSource

    world = World(imav_arena, 5, 3)
    rng = np.random.default_rng(11)
    state = world.dynamics.state
    hidden = 0
    for trial in range(40):
        state[:, :6] = 0.0
        state[:, 0] = rng.uniform(-0.5, 9.0, 5)
        state[:, 1] = rng.uniform(-4.5, 11.0, 5)
        state[:, 2] = np.where(rng.random(5) < 0.8, rng.uniform(0.3, 2.0, 5), 0.0)
        state[:, 3] = rng.uniform(-np.pi, np.pi, 5)
        state[:, 4:6] = rng.normal(0.0, 0.05, (5, 2))
        if trial % 2:  # the others lined up in front of drone 0's camera
            yaw = state[0, 3]
            for k in range(1, 5):
                state[k, :3] = state[0, :3] + k * 0.6 * np.array([np.cos(yaw), np.sin(yaw), 0.0])
        for i in range(5):
            cam = GeometricMarkerSource(world, i, np.random.default_rng(trial))
            expected_rng = np.random.default_rng(trial)
            sensor = cam._sensor
            expected = sensor.observe(
                world.truth_pose(i), expected_rng, world.time_s, cam.other_drones()
            )
            assert cam.observe(world.time_s) == expected
            assert cam.rng.bit_generator.state == expected_rng.bit_generator.state
            alone = sensor.observe(world.truth_pose(i), np.random.default_rng(trial), 0.0)
            hidden += len(alone.observations) - len(expected.observations)
    assert hidden > 0  # the occluders hid markers in some frames
