"""Odometry EKF: frames, modes, and consistency (NEES) on simulated flights (the model against
its oracles: tests/test_pose_estimator_oracle.py).

Consistency test (what it tests): 20 drones fly the same scripted command sequence (take-off, 28 s
of pitch/roll/yaw/climb commands, hover) in one World, each with its own noise streams and pad
heading. The sensors are the default SensorNoise without the two errors the filter cannot know
(flow scale error and magnetometer drift), and the EKF's noise is matched to them (values below).
Every second from t = 3 s, the NEES of (x, y, yaw) is averaged over the 20 drones and over time;
it must lie in the two-sided 95 % band of chi2(3 * 20) / 20 = [2.02, 4.17] (the time average of
correlated samples has mean 3 and a spread no larger than one sample's, so the band is a fair test).
With the defaults (original noise values, all sensor errors on) the filter must not be
overconfident (NEES below the upper band) and the drift is measured and bounded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.agent.pose_estimator import OdometryConfig, PoseEstimator
from imavctl.arena.model import Pad
from imavctl.geometry import wrap_angle
from imavctl.messages import DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.sim.config import SensorNoise, SimConfig
from imavctl.sim.driver import SimDriver
from imavctl.sim.world import World

SCRIPT = [
    (1.0, ModeCommand.TAKE_OFF, None),
    (5.0, ModeCommand.MOVE, DroneCommand(pitch_cmd=0.15)),
    (10.0, None, DroneCommand(pitch_cmd=0.1, yaw_rate_cmd=0.5)),
    (12.0, None, DroneCommand(roll_cmd=-0.15, climb_rate_cmd=0.2)),
    (14.0, None, DroneCommand(roll_cmd=-0.15)),
    (17.0, None, DroneCommand(pitch_cmd=-0.2, yaw_rate_cmd=-0.3)),
    (22.0, None, DroneCommand(pitch_cmd=0.1, roll_cmd=0.1, climb_rate_cmd=-0.2)),
    (24.0, None, DroneCommand(pitch_cmd=0.1, roll_cmd=0.1)),
    (30.0, None, DroneCommand()),
    (33.0, ModeCommand.HOVER, None),
]
FLY_START, FLY_END = 5.5, 33.0

MATCHED_SIM = SimConfig(noise=SensorNoise(flow_scale_std=0.0, yaw_drift_rw_rad_per_sqrt_s=0.0))
MATCHED_EKF = OdometryConfig(
    meas_tilt_std_rad=0.005,
    meas_yaw_std_rad=0.01,
    meas_z_std_m=0.015,
    meas_flow_std_mps=0.03,  # = SensorNoise
    initial_xy_std_m=0.002,  # the sim puts the drone exactly on its pad
    process_xy_std_m=0.0005,
    process_vxy_std_mps=0.003,
    process_yaw_std_rad=0.0005,
    hover_command_std=0.02,  # what the simulated on-board hover loop commands, roughly
)


def chi2_quantile(p: float, dof: int) -> float:
    """Wilson-Hilferty approximation (error < 0.1 % at 60 dof)."""
    z = {0.025: -1.959964, 0.975: 1.959964}[p]
    k = 2.0 / (9.0 * dof)
    return dof * (1.0 - k + z * math.sqrt(k)) ** 3


def fly(
    lab_arena, m: int, seed: int, sim: SimConfig, odo: OdometryConfig, t_end: float = 36.0
) -> dict:
    pads = [Pad(name=f"p{k}", x=1.0 + k % 5, y=1.0 + k // 5, yaw_deg=37.0 * k) for k in range(m)]
    world = World(lab_arena.model_copy(update={"pads": pads}), m, seed, sim)
    drivers = [SimDriver(world, i) for i in range(m)]
    estimators = [PoseEstimator(odo) for _ in range(m)]
    for i, pad in enumerate(pads):
        estimators[i].start(
            0.0, drivers[i].navdata(), (pad.x, pad.y, 0.0, math.radians(pad.yaw_deg), 0.0, 0.0)
        )
    script = list(SCRIPT)
    out: dict[str, list] = {"t": [], "nees": [], "err": [], "verr": []}
    next_sample = 3.0
    while world.time_s < t_end:
        while script and world.time_s >= script[0][0] - 1e-9:
            _, mode, cmd = script.pop(0)
            for d in drivers:
                if mode is not None:
                    d.send_mode(mode)
                if cmd is not None:
                    d.send_command(cmd)
        world.step()
        for i, d in enumerate(drivers):
            nav = d.navdata()
            if nav is not None:
                estimators[i].step(world.time_s, nav, d.last_command)
        if world.time_s >= next_sample:
            next_sample += 1.0
            nees, err, verr = [], [], []
            for i, est in enumerate(estimators):
                e = est.estimate()
                truth = world.truth_pose(i)
                d = np.array(
                    [e.pose[0] - truth[0], e.pose[1] - truth[1], wrap_angle(e.pose[3] - truth[3])]
                )
                cov = e.covariance_xyz_yaw[np.ix_([0, 1, 3], [0, 1, 3])]
                nees.append(float(d @ np.linalg.solve(cov, d)))
                err.append(d)
                verr.append(np.array(e.velocity_mps) - np.array(world.truth_velocity(i)))
            out["t"].append(world.time_s)
            out["nees"].append(nees)
            out["err"].append(err)
            out["verr"].append(verr)
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def matched_flight(lab_arena):
    return fly(lab_arena, 20, 1, MATCHED_SIM, MATCHED_EKF)


@pytest.fixture(scope="module")
def default_flight(lab_arena):
    return fly(lab_arena, 10, 2, SimConfig(), OdometryConfig())


def test_nees_within_chi2_band_on_simulated_flight(matched_flight):
    nees = matched_flight["nees"]
    m = nees.shape[1]
    lo, hi = chi2_quantile(0.025, 3 * m) / m, chi2_quantile(0.975, 3 * m) / m
    assert (lo, hi) == pytest.approx((2.02, 4.17), abs=0.01)
    mean_nees = float(nees.mean())
    assert lo < mean_nees < hi, f"mean NEES {mean_nees:.2f} outside [{lo:.2f}, {hi:.2f}]"
    # no single second is wildly off either (a sign error or a missing Jacobian term shows up here)
    assert nees.mean(axis=1).max() < 2 * hi


def test_matched_filter_tracks_velocity_and_position(matched_flight):
    t = matched_flight["t"]
    flying = (t > FLY_START) & (t < FLY_END)
    verr = matched_flight["verr"][flying]
    rms_h = float(np.sqrt(np.mean(verr[:, :, :2] ** 2)))
    rms_z = float(np.sqrt(np.mean(verr[:, :, 2] ** 2)))
    assert rms_h < 0.015  # measured ~0.007 m/s
    assert rms_z < 0.03
    final_xy = float(np.sqrt(np.mean(np.sum(matched_flight["err"][-1, :, :2] ** 2, axis=1))))
    assert (
        0.005 < final_xy < 0.15
    )  # odometry drifts (measured ~0.04 m over the ~30 m flight), never zero


def test_default_filter_is_conservative_and_drift_is_bounded(default_flight):
    nees = default_flight["nees"]
    m = nees.shape[1]
    hi = chi2_quantile(0.975, 3 * m) / m
    assert (
        float(nees.mean()) < hi
    )  # not overconfident (measured ~0.4: the original's Q is generous)
    t = default_flight["t"]
    flying = (t > FLY_START) & (t < FLY_END)
    verr = default_flight["verr"][flying]
    assert float(np.sqrt(np.mean(verr[:, :, :2] ** 2))) < 0.03  # measured ~0.016 m/s
    final_xy = float(np.sqrt(np.mean(np.sum(default_flight["err"][-1, :, :2] ** 2, axis=1))))
    # flow scale error 2 % and yaw drift: a few tens of cm after the flight (measured ~0.3 m)
    assert 0.05 < final_xy < 0.8
    yaw_rms = math.degrees(float(np.sqrt(np.mean(default_flight["err"][:, :, 2] ** 2))))
    assert yaw_rms < 3.0


# ----------------------------------------------------------------------------------- unit tests
def nav(
    t=0.0, mode=FlightMode.LANDED, yaw=0.0, z=0.0, vx=0.0, vy=0.0, pitch=0.0, roll=0.0
) -> Navdata:
    return Navdata(t, mode, roll, pitch, yaw, z, vx, vy, 90.0)


def test_start_on_pad_aligns_yaw_and_origin():
    est = PoseEstimator()
    e = est.start(2.0, nav(2.0, yaw=-2.5), (6.8, -3.5, 0.0, math.pi / 2, 0.0, 0.0))
    assert e.pose[:4] == pytest.approx((6.8, -3.5, 0.0, math.pi / 2))
    assert e.time_s == 2.0
    assert e.covariance_xyz_yaw.shape == (4, 4)
    # later magnetometer readings are shifted by the same offset
    est.step(2.1, nav(2.1, mode=FlightMode.HOVERING, yaw=-2.5 + 0.3, z=0.7), DroneCommand())
    for k in range(60):
        e = est.step(
            2.1 + k / 30,
            nav(2.1 + k / 30, mode=FlightMode.HOVERING, yaw=-2.5 + 0.3, z=0.7),
            DroneCommand(),
        )
    assert e.pose[3] == pytest.approx(math.pi / 2 + 0.3, abs=0.01)


def test_step_before_start_raises():
    with pytest.raises(RuntimeError):
        PoseEstimator().step(0.0, None, DroneCommand())


def test_landed_estimate_does_not_drift_and_averages_the_offset():
    est = PoseEstimator()
    rng = np.random.default_rng(0)
    est.start(0.0, nav(0.0, yaw=1.0 + 0.05 * rng.standard_normal()), (1.0, 2.0, 0.0, 0.0, 0.0, 0.0))
    for k in range(1, 300):
        e = est.step(
            k / 30,
            nav(k / 30, yaw=1.0 + 0.05 * rng.standard_normal(), vx=0.03 * rng.standard_normal()),
            DroneCommand(pitch_cmd=1.0),
        )  # commands do nothing on the floor
    assert e.pose[:2] == pytest.approx((1.0, 2.0), abs=1e-3)
    assert e.pose[3] == 0.0
    assert wrap_angle(est._yaw_offset + 1.0) == pytest.approx(0.0, abs=4 * 0.05 / math.sqrt(300))


def test_prediction_follows_commands_only_when_flying():
    est = PoseEstimator()
    est.start(0.0, nav(0.0, mode=FlightMode.FLYING, z=1.0), (0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    for k in range(1, 91):  # 3 s of pitch 0.3 without measurements
        e = est.step(k / 30, None, DroneCommand(pitch_cmd=0.3))
    assert e.velocity_mps[0] > 0.5 and abs(e.velocity_mps[1]) < 1e-6  # forward = +x at yaw 0
    assert e.pose[4] == pytest.approx(0.3 * est.config.vehicle.pitch_rad_per_cmd, rel=1e-3)
    est = PoseEstimator()
    est.start(0.0, nav(0.0, mode=FlightMode.HOVERING, z=1.0), (0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    for k in range(1, 91):
        e = est.step(k / 30, None, DroneCommand(pitch_cmd=0.3))
    assert abs(e.velocity_mps[0]) < 1e-9


def test_long_gaps_are_sub_stepped_equally():
    a, b = PoseEstimator(), PoseEstimator()
    for est in (a, b):
        est.start(0.0, nav(0.0, mode=FlightMode.FLYING, z=1.0), (0.0, 0.0, 1.0, 0.3, 0.0, 0.0))
    cmd = DroneCommand(pitch_cmd=0.2, roll_cmd=0.1, yaw_rate_cmd=0.4, climb_rate_cmd=0.1)
    ea = a.step(0.099, None, cmd)
    for t in (0.033, 0.066, 0.099):
        eb = b.step(t, None, cmd)
    assert ea.pose == pytest.approx(eb.pose, abs=1e-12)
    np.testing.assert_allclose(ea.covariance_xyz_yaw, eb.covariance_xyz_yaw, atol=1e-12)


def test_flow_above_limit_is_rejected_and_yaw_innovation_wraps():
    est = PoseEstimator()
    est.start(0.0, nav(0.0, yaw=3.1), (0.0, 0.0, 0.0, 3.1, 0.0, 0.0))
    est.step(1 / 30, nav(1 / 30, mode=FlightMode.HOVERING, z=0.7, vx=3.0), DroneCommand())
    assert est.rejected_flow == 1
    for k in range(2, 60):  # the magnetometer crosses +-pi: the estimate must follow, not spin
        e = est.step(
            k / 30,
            nav(k / 30, mode=FlightMode.HOVERING, yaw=wrap_angle(3.1 + 0.1), z=0.7),
            DroneCommand(),
        )
    assert wrap_angle(e.pose[3] - (3.2 - 2 * math.pi)) == pytest.approx(0.0, abs=0.02)
