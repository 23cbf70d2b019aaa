"""Link delays on the virtual clock (sim/delays.py, World, SimDriver, cameras): a command sent
at t acts at t + d; a sample received at t shows the drone at t - d; "ideal" changes nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.messages import DroneCommand, FlightMode, ModeCommand
from imavctl.sim.camera import GeometricMarkerSource
from imavctl.sim.config import SensorNoise, SimConfig
from imavctl.sim.delays import DelayLine
from imavctl.sim.driver import sim_drone
from imavctl.sim.realism import RealismProfile, ideal_profile, real_profile
from imavctl.sim.world import World

DT = 1.0 / 200.0
QUIET = SimConfig(
    noise=SensorNoise(
        attitude_std_rad=0,
        yaw_std_rad=0,
        yaw_drift_rw_rad_per_sqrt_s=0,
        yaw_offset_max_rad=0,
        altitude_std_m=0,
        flow_std_mps=0,
        flow_scale_std=0,
    )
)


def delays_only(**delays) -> RealismProfile:
    """Delays on (these values), every other effect off."""
    ideal = ideal_profile()
    return ideal.model_copy(
        update={"delays": real_profile().delays.model_copy(update={"enabled": True, **delays})}
    )


def flying(world: World, seconds: float = 4.0) -> None:
    world.mode(0, ModeCommand.TAKE_OFF)
    world.step(DT, round(seconds / DT))
    world.mode(0, ModeCommand.MOVE)
    assert world.flight_mode(0) is FlightMode.FLYING


def test_delay_line_is_fifo_fixed_size_and_exact():
    line: DelayLine[str] = DelayLine(2)
    line.push(0.1, "a")
    line.push(0.1, "b")
    with pytest.raises(OverflowError):
        line.push(0.2, "c")
    assert list(line.pop_due(0.0999)) == []
    assert list(line.pop_due(0.1)) == ["a", "b"] and not line
    line.push(0.3, "c")
    with pytest.raises(ValueError):
        line.push(0.2, "d")
    assert line.next_due_s() == 0.3 and len(line) == 1


@pytest.mark.parametrize("batched", [False, True])
def test_a_command_sent_at_t_acts_at_t_plus_d(lab_arena, batched):
    d = 0.075
    world = World(lab_arena, 1, 0, QUIET, delays_only(command_uplink_s=d))
    flying(world)
    t_sent = world.time_s
    ref0 = world.dynamics._arrays.ref_fly[0].copy()
    world.command(0, DroneCommand(pitch_cmd=0.5), delay_s=d)
    ticks = round(d / DT)
    if batched:
        world.step(DT, ticks - 1)  # one batch ending a tick early: not yet there
    else:
        for _ in range(ticks - 1):
            world.step(DT)
            assert np.array_equal(world.dynamics._arrays.ref_fly[0], ref0)
    assert np.array_equal(world.dynamics._arrays.ref_fly[0], ref0)
    world.step(DT)
    assert world.time_s == pytest.approx(t_sent + d)
    assert not np.array_equal(world.dynamics._arrays.ref_fly[0], ref0)


def test_batched_ticks_give_the_same_flight_as_tick_by_tick_with_every_effect(lab_arena):
    worlds = [World(lab_arena, 2, 3, realism=real_profile()) for _ in range(2)]
    for k, world in enumerate(worlds):
        for i in range(2):
            world.mode(i, ModeCommand.TAKE_OFF, delay_s=0.075)
        for step in range(40):
            for i in range(2):
                world.command(i, DroneCommand(pitch_cmd=0.3 * math.sin(step)), delay_s=0.075)
            if k == 0:
                world.step(DT, 20)
            else:
                for _ in range(20):
                    world.step(DT)
    assert worlds[0].time_s == worlds[1].time_s
    assert np.array_equal(worlds[0].dynamics.state, worlds[1].dynamics.state)
    assert worlds[0].dynamics.battery_pct.tolist() == worlds[1].dynamics.battery_pct.tolist()


def test_a_mode_command_arrives_late_too(lab_arena):
    world = World(lab_arena, 1, 0, realism=delays_only())
    assert world.mode(0, ModeCommand.TAKE_OFF, delay_s=0.05) is FlightMode.LANDED
    world.step(DT, 9)
    assert world.flight_mode(0) is FlightMode.LANDED
    world.step(DT)
    assert world.flight_mode(0) is FlightMode.TAKING_OFF


def test_navdata_shows_the_drone_as_it_was_d_ago(lab_arena):
    d = 0.025
    world = World(lab_arena, 1, 0, QUIET, delays_only(navdata_s=d))
    world.mode(0, ModeCommand.TAKE_OFF)  # climbs linearly: z tells the time
    heights = {}
    for k in range(1, 200):
        world.step(DT)
        heights[k] = world.truth_pose(0)[2]
        if k > 10:
            nav = world.navdata(0, world.time_s, delay_s=d)
            assert nav.time_s == world.time_s  # stamped on arrival, as a real driver does
            assert nav.altitude_m == pytest.approx(heights[k - round(d / DT)], abs=1e-12)
    assert world.navdata(0, world.time_s).altitude_m == pytest.approx(heights[199], abs=1e-12)


def test_the_driver_and_camera_use_the_profile(lab_arena):
    world = World(lab_arena, 2, 0, realism=real_profile())
    drone = sim_drone(world, 0, "geometric", 1)
    delays = real_profile().delays
    assert drone.driver.command_delay_s == delays.command_uplink_s
    assert drone.driver.navdata_delay_s == delays.navdata_s
    assert drone.driver.period_s == pytest.approx(1.0 / delays.navdata_hz)
    assert isinstance(drone.camera, GeometricMarkerSource)
    assert drone.camera.delay_s == delays.video_s
    ideal = sim_drone(World(lab_arena, 1, 0), 0, "geometric", 1)
    assert ideal.driver.command_delay_s == 0.0 and ideal.driver.navdata_delay_s == 0.0
    assert ideal.driver.period_s == pytest.approx(1.0 / 30.0)


def test_the_camera_sees_the_past(lab_arena):
    d = real_profile().delays.video_s
    world = World(lab_arena, 1, 0, realism=delays_only(video_s=d))
    world.mode(0, ModeCommand.TAKE_OFF)
    world.step(DT, 100)
    before = world.truth_pose(0)
    world.step(DT, round(d / DT))
    assert world.past_pose(0, d) == pytest.approx(before, abs=1e-12)
    assert world.past_pose(0, 0.0) == world.truth_pose(0)
    assert world.past_array(d)[0].tolist() == pytest.approx(list(before), abs=1e-12)


def test_ideal_world_equals_the_world_without_a_profile(lab_arena):
    a = World(lab_arena, 2, 5)
    b = World(lab_arena, 2, 5, realism=ideal_profile())
    for world in (a, b):
        for i in range(2):
            world.mode(i, ModeCommand.TAKE_OFF)
        world.step(DT, 800)
        for i in range(2):
            world.mode(i, ModeCommand.MOVE)
            world.command(i, DroneCommand(pitch_cmd=0.4, roll_cmd=-0.2, climb_rate_cmd=0.3))
        world.step(DT, 800)
    assert np.array_equal(a.dynamics.state, b.dynamics.state)
    assert a.dynamics.battery_pct.tolist() == b.dynamics.battery_pct.tolist()
    assert a.navdata(1, a.time_s) == b.navdata(1, b.time_s)
