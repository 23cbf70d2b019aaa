"""The battery model (sim/battery.py): published flight time, the firmware's low-battery
landing, drain by load, and the thrust margin the voltage sag takes away."""

from __future__ import annotations

import math

import pytest

from imavctl.messages import DroneCommand, FlightMode, ModeCommand
from imavctl.sim.battery import OCV_CELL_V, open_circuit_v
from imavctl.sim.realism import RealismProfile, ideal_profile, real_profile
from imavctl.sim.world import World

DT = 1.0 / 200.0


def battery_only(**battery) -> RealismProfile:
    real = real_profile()
    return ideal_profile().model_copy(
        update={"battery": real.battery.model_copy(update={"enabled": True, **battery})}
    )


def test_open_circuit_voltage_follows_the_curve():
    assert open_circuit_v(100.0, 3) == pytest.approx(3 * OCV_CELL_V[-1])
    assert open_circuit_v(0.0, 3) == pytest.approx(3 * OCV_CELL_V[0])
    assert open_circuit_v(55.0, 3) == pytest.approx(3 * (OCV_CELL_V[6] + OCV_CELL_V[7]) / 2)
    volts = [open_circuit_v(s, 3) for s in range(0, 101, 5)]
    assert volts == sorted(volts)


def test_hovering_until_the_firmware_lands_takes_the_published_flight_time(lab_arena):
    profile = battery_only()
    world = World(lab_arena, 1, 0, realism=profile)
    world.mode(0, ModeCommand.TAKE_OFF)
    tw = [float(world.dynamics.thrust_to_weight[0])]
    while world.flight_mode(0) not in (FlightMode.LANDING, FlightMode.LANDED):
        tw.append(float(world.dynamics.thrust_to_weight[0]))  # in flight
        world.step(DT, 2000)
        assert world.time_s < 20 * 60, "never landed"
    assert 10 * 60 <= world.time_s <= 12 * 60  # [ref §5.7] 10-12 min on the 1000 mAh pack
    assert world.battery_pct(0) == pytest.approx(profile.battery.low_battery_land_pct, abs=0.5)
    assert tw == sorted(tw, reverse=True) and tw[-1] < 0.85 * tw[0]  # the sag takes thrust
    # the firmware refuses a take-off at that level
    world.step(DT, 2000)
    assert world.flight_mode(0) is FlightMode.LANDED
    world.mode(0, ModeCommand.TAKE_OFF)
    assert world.flight_mode(0) is FlightMode.LANDED


def test_a_loaded_drone_drains_faster_than_a_hovering_one(lab_arena):
    worlds = [World(lab_arena, 1, 0, realism=battery_only()) for _ in range(2)]
    for k, world in enumerate(worlds):
        world.mode(0, ModeCommand.TAKE_OFF)
        world.step(DT, 800)
        if k == 1:
            world.mode(0, ModeCommand.MOVE)
        for _ in range(20):  # tilted and climbing (capped by the soft ceiling)
            world.command(0, DroneCommand(pitch_cmd=math.sin(_), climb_rate_cmd=0.5))
            world.step(DT, 200)
    hover, loaded = (100.0 - w.battery_pct(0) for w in worlds)
    assert loaded > 1.05 * hover > 0.0


def test_low_charge_leaves_less_thrust_to_climb(lab_arena):
    def climb_speed(charge_pct: float) -> float:
        world = World(lab_arena, 1, 0, realism=battery_only(thrust_to_weight_full=1.25))
        world.mode(0, ModeCommand.TAKE_OFF)
        world.step(DT, 800)
        world.dynamics.battery_pct[0] = charge_pct
        world.step(DT, 2)  # the pack's state at that charge
        world.mode(0, ModeCommand.MOVE)
        world.command(0, DroneCommand(climb_rate_cmd=1.0))
        world.step(DT, 60)
        return world.truth_velocity(0)[2]

    assert climb_speed(30.0) < 0.9 * climb_speed(100.0)


def test_ideal_keeps_the_constant_drain():
    world_real = real_profile().battery
    assert world_real.enabled and not ideal_profile().battery.enabled
