"""Simulator dynamics vs the analytic responses of the identified model [ref §5.1] and the modes [ref §4.8]."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from oracles import quadrotor

from imavctl.arena.model import Pad
from imavctl.messages import DroneCommand, FlightMode, ModeCommand
from imavctl.platform.ardrone import (
    PITCH,
    ROLL,
    VX,
    VY,
    VZ,
    YAW,
    YAW_RATE,
    X,
    Y,
    Z,
    second_order_zoh,
)
from imavctl.sim.config import SimConfig, VehicleModel
from imavctl.sim.dynamics import FleetDynamics
from imavctl.sim.world import World

QUIET = SimConfig(hover_drift_speed_std_mps=0.0, hover_yaw_drift_std_radps=0.0)
DT = QUIET.physics_dt_s


def with_pads(arena, n: int):
    """The arena with n take-off pads on a 1 m grid (the sim ignores walls, so overlap is harmless)."""
    pads = [Pad(name=f"p{k}", x=1.0 + k % 5, y=1.0 + k // 5, yaw_deg=30.0 * k) for k in range(n)]
    return arena.model_copy(update={"pads": pads})


def flying_world(arena, config=QUIET, seed=1, n=1) -> World:
    world = World(arena, n, seed, config)
    for i in range(n):
        world.mode(i, ModeCommand.TAKE_OFF)
    for _ in range(round(4.0 / DT)):  # 3 s take-off + 1 s hover to settle
        world.step()
    for i in range(n):
        assert world.flight_mode(i) is FlightMode.HOVERING
        world.mode(i, ModeCommand.MOVE)
        assert world.flight_mode(i) is FlightMode.FLYING
    return world


def record(world: World, column: int, seconds: float, i: int = 0) -> np.ndarray:
    out = [world.dynamics.state[i, column]]
    for _ in range(round(seconds / DT)):
        world.step()
        out.append(world.dynamics.state[i, column])
    return np.array(out)


def crossing_time(values: np.ndarray, level: float) -> float:
    """First time (linear interpolation between ticks) the series crosses ``level``."""
    k = int(np.argmax(values >= level))
    assert k > 0
    frac = (level - values[k - 1]) / (values[k] - values[k - 1])
    return (k - 1 + frac) * DT


def second_order_step(t: np.ndarray, gain: float, wn: float, zeta: float) -> np.ndarray:
    sigma, wd = zeta * wn, wn * math.sqrt(1 - zeta * zeta)
    return gain * (1 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t)))


@pytest.mark.parametrize(
    "field, column, pole",
    [("pitch_cmd", PITCH, 24.607), ("roll_cmd", ROLL, 15.317)],
)
def test_tilt_first_order_time_constant_within_5_percent(lab_arena, field, column, pole):
    world = flying_world(lab_arena)
    world.command(0, DroneCommand(**{field: 0.3}))
    tilt = record(world, column, 1.0)
    model = VehicleModel()
    gain = model.pitch_rad_per_cmd if column == PITCH else model.roll_rad_per_cmd
    target = 0.3 * gain
    assert tilt[-1] == pytest.approx(target, rel=1e-3)
    assert math.degrees(0.3 * model.pitch_rad_per_cmd) == pytest.approx(7.1, abs=0.05)
    tau = crossing_time(tilt, tilt[0] + (1 - math.exp(-1)) * (target - tilt[0]))
    assert tau == pytest.approx(1.0 / pole, rel=0.05)


def test_tilt_clamped_to_euler_angle_max(lab_arena):
    world = flying_world(lab_arena)
    world.command(0, DroneCommand(pitch_cmd=1.0, roll_cmd=-1.0))
    pitch = record(world, PITCH, 0.6)
    assert pitch.max() == pytest.approx(0.21, abs=1e-4)  # 1.0 cmd would be 23.7 deg unclamped
    assert world.dynamics.state[0, ROLL] == pytest.approx(-0.21, abs=1e-4)


@pytest.mark.parametrize(
    "field, column, cmd",
    [
        ("yaw_rate_cmd", YAW_RATE, 0.5),
        ("climb_rate_cmd", VZ, 0.5),
        ("yaw_rate_cmd", YAW_RATE, -0.8),
    ],
)
def test_second_order_channels_match_analytic_step(lab_arena, field, column, cmd):
    world = flying_world(lab_arena)
    start = world.dynamics.state[0, column]
    world.command(0, DroneCommand(**{field: cmd}))
    y = record(world, column, 2.0) - start
    model = VehicleModel()
    if column == YAW_RATE:
        gain, (wn, zeta) = cmd * model.yaw_rate_radps_per_cmd, model.yaw_rate_wn_zeta
        assert abs(gain) == pytest.approx(abs(cmd) * math.radians(93.0), rel=0.01)
    else:
        gain, (wn, zeta) = cmd * model.climb_gain_mps, model.climb_wn_zeta
    analytic = second_order_step(np.arange(len(y)) * DT, gain, wn, zeta)
    assert np.max(np.abs(y - analytic)) < 0.01 * abs(gain)
    overshoot = np.max(np.abs(y)) / abs(gain) - 1.0
    assert overshoot == pytest.approx(math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), abs=0.003)
    # damping from the reference's Tw/zeta
    assert zeta == pytest.approx(0.754 if column == YAW_RATE else 0.44037, abs=1e-3)


def test_second_order_zoh_integral_is_exact():
    # q (the yaw / z integral) after a step from rest equals the analytic integral of the response.
    wn, zeta, dt = math.sqrt(14.598), 3.3651 / (2 * math.sqrt(14.598)), 0.3
    *_, qy, _qyd, qr = second_order_zoh(wn, zeta, dt)
    t = np.linspace(0.0, dt, 20001)
    numeric = np.trapezoid(second_order_step(t, 1.0, wn, zeta), t)
    assert qr == pytest.approx(numeric, rel=1e-6)
    assert qy == pytest.approx(
        np.trapezoid(second_order_step(t, -1.0, wn, zeta) + 1.0, t), rel=1e-6
    )


def test_steady_speed_from_drag_law_within_2_percent_and_signs(lab_arena):
    model = VehicleModel()
    tilt = 0.3 * model.pitch_rad_per_cmd  # 7.1 deg
    # g sin(theta) = ki (v + ci) v
    v_ss = (-model.ci + math.sqrt(model.ci**2 + 4 * model.g_mps2 * math.sin(tilt) / model.ki)) / 2
    assert v_ss == pytest.approx(model.steady_speed_mps(tilt))
    world = flying_world(lab_arena)
    yaw = world.truth_pose(0)[3]
    world.command(0, DroneCommand(pitch_cmd=0.3))
    for _ in range(int(15 / DT)):
        world.step()
    vx, vy, _ = world.truth_velocity(0)
    forward = math.cos(yaw) * vx + math.sin(yaw) * vy
    left = -math.sin(yaw) * vx + math.cos(yaw) * vy
    assert forward == pytest.approx(v_ss, rel=0.02)  # positive pitch accelerates forward
    assert abs(left) < 0.01
    # At the full 23.7 deg of the reference the drag law gives about 4 m/s.
    assert model.steady_speed_mps(model.pitch_rad_per_cmd) == pytest.approx(4.04, abs=0.02)

    world = flying_world(lab_arena)
    world.command(0, DroneCommand(roll_cmd=0.3))  # right side down -> accelerates to -y body
    for _ in range(int(15 / DT)):
        world.step()
    vx, vy, _ = world.truth_velocity(0)
    left = -math.sin(yaw) * vx + math.cos(yaw) * vy
    assert left == pytest.approx(-model.steady_speed_mps(0.3 * model.roll_rad_per_cmd), rel=0.02)


def test_yaw_rate_positive_turns_ccw(lab_arena):
    world = flying_world(lab_arena)
    yaw0 = world.truth_pose(0)[3]
    world.command(0, DroneCommand(yaw_rate_cmd=0.2))
    for _ in range(int(1.0 / DT)):
        world.step()
    assert 0.1 < (world.truth_pose(0)[3] - yaw0) < 0.35


def test_takeoff_reaches_0_7_m_in_3_s_linearly(lab_arena):
    world = World(lab_arena, 1, 3, QUIET)
    world.mode(0, ModeCommand.TAKE_OFF)
    z = record(world, 2, 3.5)
    assert z[round(1.5 / DT)] == pytest.approx(0.35, abs=1e-6)
    assert z[round(3.0 / DT)] == pytest.approx(0.7, abs=1e-6)
    assert z[round(3.0 / DT) - 2] < 0.7
    assert world.flight_mode(0) is FlightMode.HOVERING
    assert abs(z[-1] - 0.7) < 1e-3


def test_move_during_takeoff_flies_after_it(lab_arena):
    world = World(lab_arena, 1, 3, QUIET)
    world.mode(0, ModeCommand.TAKE_OFF)
    world.step()
    world.mode(0, ModeCommand.MOVE)
    assert world.flight_mode(0) is FlightMode.TAKING_OFF
    for _ in range(int(3.1 / DT)):
        world.step()
    assert world.flight_mode(0) is FlightMode.FLYING


def test_landing_descends_at_0_5_mps(lab_arena):
    world = flying_world(lab_arena)
    world.mode(0, ModeCommand.LAND)
    assert world.flight_mode(0) is FlightMode.LANDING
    z = record(world, 2, 1.0)
    rate = (z[0] - z[-1]) / 1.0
    assert rate == pytest.approx(0.5, rel=1e-3)
    for _ in range(int(0.5 / DT)):
        world.step()
    assert world.flight_mode(0) is FlightMode.LANDED
    assert world.truth_pose(0)[2] == 0.0
    assert world.truth_velocity(0) == (0.0, 0.0, 0.0)


def test_hover_drifts_a_little_over_30_s(lab_arena):
    world = World(with_pads(lab_arena, 8), 8, 11)  # default config: drift on
    for i in range(8):
        world.mode(i, ModeCommand.TAKE_OFF)
    for _ in range(int(3.0 / DT) + 1):
        world.step()
    start = world.truth_array().copy()
    max_tilt = 0.0
    for _ in range(int(30.0 / DT)):
        world.step()
        max_tilt = max(max_tilt, float(np.abs(world.truth_array()[:, 4:6]).max()))
    end = world.truth_array()
    drift = np.hypot(end[:, 0] - start[:, 0], end[:, 1] - start[:, 1])
    assert all(world.flight_mode(i) is FlightMode.HOVERING for i in range(8))
    assert np.all(drift > 0.01) and np.all(drift < 0.6)  # not frozen, a few tens of cm at most
    assert 0.05 < float(np.sqrt(np.mean(drift**2))) < 0.4
    assert np.all(np.abs(end[:, 2] - 0.7) < 0.02)
    assert math.degrees(max_tilt) < 0.5


def test_commands_ignored_while_hovering(lab_arena):
    a, b = World(lab_arena, 1, 5), World(lab_arena, 1, 5)
    for w in (a, b):
        w.mode(0, ModeCommand.TAKE_OFF)
    a.command(0, DroneCommand(pitch_cmd=1.0, yaw_rate_cmd=1.0, climb_rate_cmd=1.0))
    for _ in range(int(6.0 / DT)):
        a.step()
        b.step()
    np.testing.assert_array_equal(a.truth_array(), b.truth_array())
    # and the stored command acts as soon as the drone flies
    a.mode(0, ModeCommand.MOVE)
    for _ in range(int(0.5 / DT)):
        a.step()
    assert a.dynamics.state[0, PITCH] == pytest.approx(0.21, abs=1e-3)


def test_emergency_falls_then_reset_lands(lab_arena):
    world = flying_world(lab_arena)
    world.mode(0, ModeCommand.EMERGENCY)
    assert world.mode(0, ModeCommand.RESET) is FlightMode.EMERGENCY  # still in the air
    z = record(world, 2, 0.6)
    fall_time = crossing_time(-z, -1e-12)
    assert fall_time == pytest.approx(math.sqrt(2 * 0.7 / 9.81), abs=2 * DT)
    assert world.truth_velocity(0) == (0.0, 0.0, 0.0)
    assert world.mode(0, ModeCommand.TAKE_OFF) is FlightMode.EMERGENCY
    assert world.mode(0, ModeCommand.RESET) is FlightMode.LANDED


def test_floor_contact_is_counted_and_clamped(lab_arena):
    world = flying_world(lab_arena)
    world.command(0, DroneCommand(climb_rate_cmd=-1.0))
    z = record(world, 2, 3.0)
    assert z.min() == 0.0
    assert world.floor_contacts(0) == 1
    assert world.flight_mode(0) is FlightMode.FLYING


def test_empty_battery_lands_and_refuses_take_off(lab_arena):
    world = World(lab_arena, 1, 2, QUIET)
    world.set_battery_drain_factor(0, 1000.0)  # 8 %/min x 1000: empty in ~0.75 s of flight
    world.mode(0, ModeCommand.TAKE_OFF)
    for _ in range(int(1.0 / DT)):
        world.step()
    assert world.battery_pct(0) == 0.0
    assert world.flight_mode(0) is FlightMode.LANDING
    for _ in range(int(2.0 / DT)):
        world.step()
    assert world.flight_mode(0) is FlightMode.LANDED
    assert world.mode(0, ModeCommand.TAKE_OFF) is FlightMode.LANDED


def test_battery_drain_rates(lab_arena):
    world = World(lab_arena, 2, 2, QUIET)
    world.mode(0, ModeCommand.TAKE_OFF)
    for _ in range(int(60.0 / DT)):
        world.step()
    assert world.battery_pct(0) == pytest.approx(100.0 - 8.0, abs=1e-6)
    assert world.battery_pct(1) == pytest.approx(100.0 - 0.3, abs=1e-6)


def test_non_finite_command_rejected(lab_arena):
    world = World(lab_arena, 1, 2)
    with pytest.raises(ValueError):
        world.command(0, DroneCommand(pitch_cmd=float("nan")))


_cmd = st.floats(min_value=-1.5, max_value=1.5, allow_nan=False)


@settings(max_examples=25, deadline=None)
@example(
    [(0.0, 0.0, 0.0, -1.0, 300), (0.0, 0.0, 0.0, 1.0, 300)]
)  # unclamped this peaks at 1.39 m/s
@given(
    st.lists(
        st.tuples(_cmd, _cmd, _cmd, _cmd, st.integers(min_value=1, max_value=300)),
        min_size=1,
        max_size=6,
    )
)
def test_responses_never_exceed_driver_limits(lab_arena, segments):
    """Any command sequence (even out of [-1, 1]): |tilt| <= 0.21 rad, |yaw rate| <= 1.75 rad/s, |vz| <= 1 m/s."""
    world = World(lab_arena, 1, 0, QUIET)
    dyn = world.dynamics
    dyn._enter(0, FlightMode.FLYING)  # start flying at 1.5 m without the take-off
    dyn.state[0, 2] = 1.5
    worst = np.zeros(4)
    for pitch, roll, yaw, climb, ticks in segments:
        world.command(0, DroneCommand(pitch, roll, yaw, climb))
        for _ in range(ticks):
            world.step()
            s = dyn.state[0]
            worst = np.maximum(worst, np.abs([s[PITCH], s[ROLL], s[YAW_RATE], s[VZ]]))
    assert worst[0] <= 0.21 + 1e-12 and worst[1] <= 0.21 + 1e-12
    assert worst[2] <= 1.75 + 1e-12
    assert worst[3] <= 1.0 + 1e-12


def _every_mode_inputs(f: FleetDynamics, tick: int, cmds: list[DroneCommand]) -> None:
    """The inputs of the every-mode scenario at ``tick`` (7 drones): take-offs, moves, a landing,
    an emergency, a hover and an emptied battery, plus saturating commands every 7 ticks."""
    for i in range(7):
        if tick == 10 * i:
            f.apply_mode(i, ModeCommand.TAKE_OFF)
        if tick == int((4.0 + 0.5 * i) / DT):
            f.apply_mode(i, ModeCommand.MOVE)
        if tick == int(25.0 / DT) and i in (1, 2):
            f.apply_mode(i, ModeCommand.LAND if i == 1 else ModeCommand.EMERGENCY)
        if tick == int(30.0 / DT) and i == 3:
            f.apply_mode(i, ModeCommand.HOVER)
    if tick == int(20.0 / DT):
        f.set_drain_factor(4, 1e4)
    if tick % 7 == 0:
        for i in range(7):
            f.set_command(i, cmds[i])


def _every_mode_commands(rng: np.random.Generator) -> list[DroneCommand]:
    return [
        DroneCommand(*(rng.uniform(-1.3, 1.3, 4) if i != 5 else (0.0, 0.0, 0.0, -1.0)))
        for i in range(7)
    ]


def _fleet7() -> FleetDynamics:
    return FleetDynamics(
        SimConfig(),
        [(1.0 + k, 2.0, 0.3 * k) for k in range(7)],
        [np.random.default_rng(k) for k in range(7)],
    )


def test_batched_ticks_equal_single_ticks():
    """step(dt, k) is k calls of step(dt), bit for bit: mode changes inside a batch (take-off end,
    landing, empty battery) and hover-noise refills across a batch included."""
    single, batched = _fleet7(), _fleet7()
    rng = np.random.default_rng(5)
    ticks = int(40.0 / DT)
    inputs_at = sorted(
        {10 * i for i in range(7)}
        | {int((4.0 + 0.5 * i) / DT) for i in range(7)}
        | {int(25.0 / DT), int(30.0 / DT), int(20.0 / DT)}
        | set(range(0, ticks, 7))
    )
    changes = 0
    for start, stop in zip(inputs_at, [*inputs_at[1:], ticks]):
        if start % 7 == 0:
            cmds = _every_mode_commands(rng)
        for f in (single, batched):
            _every_mode_inputs(f, start, cmds)
        before = list(batched.modes)
        for _ in range(stop - start):
            single.step(DT)
        batched.step(DT, stop - start)
        changes += before != batched.modes
        assert batched.modes == single.modes, start
        assert np.array_equal(batched.state, single.state), start
    assert np.array_equal(batched.battery_pct, single.battery_pct)
    assert batched.floor_contacts == single.floor_contacts and sum(single.floor_contacts) > 0
    assert changes >= 5  # the batches really contained mode changes


_segment = st.tuples(
    st.tuples(
        st.floats(-1.2, 1.2),  # pitch: beyond 0.5 the tilt saturates at 0.21 rad
        st.floats(-1.2, 1.2),
        st.floats(-0.9, 0.9),  # yaw rate and climb stay below their caps (no state clamp)
        st.floats(-0.7, 0.7),
    ),
    st.floats(0.2, 2.0),
)


@settings(max_examples=15, deadline=None)
@example([((0.0, -1.0, 0.0, 0.0), 1.0), ((0.0, 1.0, 0.0, 0.0), 0.25)])  # a full roll reversal
@given(st.lists(_segment, min_size=1, max_size=5))
def test_flight_matches_a_textbook_integration_of_the_model(lab_arena, segments):
    """FLYING under any command sequence: the 200 Hz ZOH/semi-implicit kernel against RK4 of the
    continuous model at 1 ms (tests/oracles/quadrotor.py), to physical tolerances."""
    world = World(lab_arena, 1, 0, QUIET)
    dyn = world.dynamics
    dyn._enter(0, FlightMode.FLYING)
    dyn.state[0, Z] = 3.0  # far from the floor and the ceiling
    start = dyn.state[0].copy()
    segments = [(cmd, round(duration / DT) * DT) for cmd, duration in segments]
    expected = quadrotor.fly(QUIET.vehicle, QUIET.limits, start, segments)
    for (cmd, duration), want in zip(segments, expected):
        world.command(0, DroneCommand(*cmd))
        world.step(DT, round(duration / DT))
        got = dyn.state[0]
        elapsed = world.time_s
        # The kernel accelerates on the tilt at the start of each 5 ms tick: a lag of half a tick
        # on up to ~8 m/s^2 (a full tilt reversal), so speeds agree to 3 cm/s and positions to
        # 2 cm per 10 s flown; attitude and rates (exact ZOH) to 0.3 deg and 0.3 deg/s.
        assert np.abs(got[[X, Y, Z]] - want[[X, Y, Z]]).max() < 0.02 * max(1.0, elapsed / 10.0)
        d_yaw = math.remainder(got[YAW] - want[YAW], 2 * math.pi)
        assert abs(d_yaw) < math.radians(0.3)
        assert np.abs(got[[PITCH, ROLL]] - want[[PITCH, ROLL]]).max() < math.radians(0.3)
        assert abs(got[YAW_RATE] - want[YAW_RATE]) < math.radians(0.3)
        assert np.abs(got[[VX, VY, VZ]] - want[[VX, VY, VZ]]).max() < 0.03
