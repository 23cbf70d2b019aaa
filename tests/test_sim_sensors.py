"""Sensor noise statistics against the configured SensorNoise (tolerances: std within 10 %, 15 % for drift)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.geometry import wrap_angle
from imavctl.messages import FlightMode
from imavctl.sim.config import SensorNoise
from imavctl.sim.sensors import DroneSensors

N = 6000
POSE = (1.0, 2.0, 1.2, 0.7, 0.05, -0.03)
VEL = (0.4, -0.2, 0.0)


def samples(noise: SensorNoise, seed: int = 0, velocity=VEL):
    sensors = DroneSensors(noise, np.random.SeedSequence(seed))
    out = [sensors.sample(k / 30.0, FlightMode.FLYING, POSE, velocity, 77.0) for k in range(N)]
    return sensors, out


def test_attitude_altitude_flow_noise_std_within_10_percent():
    noise = SensorNoise()
    sensors, nav = samples(noise)
    pitch = np.array([n.pitch_rad for n in nav]) - POSE[4]
    roll = np.array([n.roll_rad for n in nav]) - POSE[5]
    alt = np.array([n.altitude_m for n in nav]) - POSE[2]
    c, s = math.cos(POSE[3]), math.sin(POSE[3])
    fwd, left = c * VEL[0] + s * VEL[1], -s * VEL[0] + c * VEL[1]
    fx = np.array([n.vx_body_mps for n in nav]) - fwd * sensors.flow_scale
    fy = np.array([n.vy_body_mps for n in nav]) - left * sensors.flow_scale
    for err, std in (
        (pitch, noise.attitude_std_rad),
        (roll, noise.attitude_std_rad),
        (alt, noise.altitude_std_m),
        (fx, noise.flow_std_mps),
        (fy, noise.flow_std_mps),
    ):
        assert abs(err.mean()) < 4 * std / math.sqrt(N)
        assert err.std() == pytest.approx(std, rel=0.10)
    assert all(n.battery_pct == 77.0 and n.mode is FlightMode.FLYING for n in nav[:10])


def test_yaw_white_noise_and_offset():
    noise = SensorNoise(yaw_drift_rw_rad_per_sqrt_s=0.0)
    sensors, nav = samples(noise, seed=3)
    err = np.array([wrap_angle(n.yaw_rad - POSE[3] - sensors.yaw_offset_rad) for n in nav])
    assert err.std() == pytest.approx(noise.yaw_std_rad, rel=0.10)
    assert abs(err.mean()) < 4 * noise.yaw_std_rad / math.sqrt(N)
    offsets = [DroneSensors(noise, np.random.SeedSequence(s)).yaw_offset_rad for s in range(400)]
    assert max(offsets) <= math.pi and min(offsets) >= -math.pi
    assert np.std(offsets) == pytest.approx(
        2 * math.pi / math.sqrt(12), rel=0.10
    )  # uniform on +-pi


def test_yaw_drift_is_a_random_walk_with_configured_rate():
    noise = SensorNoise(yaw_std_rad=0.0, yaw_offset_max_rad=0.0)
    finals = []
    for seed in range(300):
        sensors = DroneSensors(noise, np.random.SeedSequence(seed))
        for k in range(61):  # one sample a second for 60 s (the walk is exact at any sampling)
            nav = sensors.sample(float(k), FlightMode.HOVERING, POSE, VEL, 50.0)
        finals.append(wrap_angle(nav.yaw_rad - POSE[3]))
    expected = noise.yaw_drift_rw_rad_per_sqrt_s * math.sqrt(60.0)
    assert np.std(finals) == pytest.approx(expected, rel=0.15)


def test_flow_scale_error_per_drone():
    noise = SensorNoise(flow_std_mps=0.0)
    scales = []
    for seed in range(400):
        sensors, nav = DroneSensors(noise, np.random.SeedSequence(seed)), None
        nav = sensors.sample(0.0, FlightMode.FLYING, (0, 0, 1, 0, 0, 0), (1.0, 0.0, 0.0), 50.0)
        assert nav.vx_body_mps == pytest.approx(sensors.flow_scale)
        assert nav.vy_body_mps == pytest.approx(0.0, abs=1e-12)
        scales.append(sensors.flow_scale)
    assert np.mean(scales) == pytest.approx(1.0, abs=4 * noise.flow_scale_std / 20)
    assert np.std(scales) == pytest.approx(noise.flow_scale_std, rel=0.10)


def test_flow_is_in_the_yaw_rotated_body_frame():
    noise = SensorNoise(flow_std_mps=0.0, flow_scale_std=0.0)
    sensors = DroneSensors(noise, np.random.SeedSequence(1))
    nav = sensors.sample(
        0.0, FlightMode.FLYING, (0, 0, 1, math.pi / 2, 0, 0), (0.0, 0.5, 0.0), 50.0
    )
    assert nav.vx_body_mps == pytest.approx(0.5) and nav.vy_body_mps == pytest.approx(
        0.0, abs=1e-12
    )
    nav = sensors.sample(
        0.1, FlightMode.FLYING, (0, 0, 1, math.pi / 2, 0, 0), (0.5, 0.0, 0.0), 50.0
    )
    assert nav.vy_body_mps == pytest.approx(-0.5)  # moving +x world while facing +y = to the right


def test_altitude_never_negative_and_same_seed_same_stream():
    noise = SensorNoise()
    a = DroneSensors(noise, np.random.SeedSequence(9))
    b = DroneSensors(noise, np.random.SeedSequence(9))
    c = DroneSensors(noise, np.random.SeedSequence(10))
    landed = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    na = [a.sample(k / 30, FlightMode.LANDED, landed, (0, 0, 0), 90.0) for k in range(200)]
    nb = [b.sample(k / 30, FlightMode.LANDED, landed, (0, 0, 0), 90.0) for k in range(200)]
    nc = [c.sample(k / 30, FlightMode.LANDED, landed, (0, 0, 0), 90.0) for k in range(200)]
    assert min(n.altitude_m for n in na) == 0.0
    assert na == nb
    assert na != nc


def test_same_seed_same_stream_through_block_refills_and_repeated_times():
    """Two drones with one seed give identical navdata over random poses and times (repeated and
    backward times too), through several refills of every noise block; another seed differs."""
    a, b, c = (DroneSensors(SensorNoise(), np.random.SeedSequence(s)) for s in (4, 4, 5))
    rng = np.random.default_rng(1)
    t = 0.0
    for k in range(1500):
        t += 0.0 if k % 97 == 0 else (-0.01 if k % 89 == 0 else 1.0 / 30.0)
        pose = tuple(rng.uniform(-3.0, 3.0, 6))
        vel = tuple(rng.uniform(-1.0, 1.0, 3))
        na = a.sample(t, FlightMode.FLYING, pose, vel, 50.0)
        assert na == b.sample(t, FlightMode.FLYING, pose, vel, 50.0)
        assert na != c.sample(t, FlightMode.FLYING, pose, vel, 50.0)


def test_noise_channels_are_independent_and_white():
    """The six noise channels, normalised by their configured std: no correlation between
    channels nor between any channel and any channel of the next sample (|r| < 4.5 / sqrt(N), N samples)."""
    noise = SensorNoise(yaw_drift_rw_rad_per_sqrt_s=0.0)
    sensors, nav = samples(noise, seed=11)
    c, s = math.cos(POSE[3]), math.sin(POSE[3])
    fwd, left = c * VEL[0] + s * VEL[1], -s * VEL[0] + c * VEL[1]
    channels = np.array(
        [
            [n.roll_rad - POSE[5] for n in nav],
            [n.pitch_rad - POSE[4] for n in nav],
            [wrap_angle(n.yaw_rad - POSE[3] - sensors.yaw_offset_rad) for n in nav],
            [n.altitude_m - POSE[2] for n in nav],
            [n.vx_body_mps - fwd * sensors.flow_scale for n in nav],
            [n.vy_body_mps - left * sensors.flow_scale for n in nav],
        ]
    )
    bound = 4.5 / math.sqrt(N)
    r = np.corrcoef(channels)
    assert np.all(np.abs(r[np.triu_indices(6, 1)]) < bound), r
    lagged = np.corrcoef(channels[:, :-1], channels[:, 1:])[:6, 6:]  # sample n vs sample n+1
    assert np.all(np.abs(lagged) < bound), lagged


def test_a_zero_or_backward_time_step_does_not_advance_the_yaw_drift():
    noise = SensorNoise(yaw_std_rad=0.0, yaw_offset_max_rad=0.0, yaw_drift_rw_rad_per_sqrt_s=0.1)
    sensors = DroneSensors(noise, np.random.SeedSequence(2))
    first = sensors.sample(5.0, FlightMode.FLYING, POSE, VEL, 50.0)
    assert first.yaw_rad == pytest.approx(POSE[3], abs=1e-15)  # no drift before a time step
    drifted = sensors.sample(6.0, FlightMode.FLYING, POSE, VEL, 50.0).yaw_rad
    assert drifted != first.yaw_rad
    for t in (6.0, 6.0, 5.5):
        assert sensors.sample(t, FlightMode.FLYING, POSE, VEL, 50.0).yaw_rad == drifted


def test_pair_is_two_nexts_across_a_block_boundary():
    from imavctl.sim.sensors import NormalStream

    a, b = (
        NormalStream(np.random.default_rng(3), block=5),
        NormalStream(np.random.default_rng(3), block=5),
    )
    a.next(), b.next()  # odd offset: every 3rd pair straddles a refill
    for _ in range(20):
        assert a.pair() == (b.next(), b.next())
