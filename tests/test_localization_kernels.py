"""Localization's output caching and the correct kernel's singular gate (the maths against the
oracles: tests/test_localization_oracle.py)."""

import math

import numpy as np

from imavctl.agent.localization import Localization
from imavctl.agent.localization_model import OBSERVATION_ROW_FLOATS, ObservationModel, correct
from imavctl.messages import OdometryEstimate
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import GeometricMarkerSensor

DT = 1.0 / 30.0


def _odom(t, pose):
    return OdometryEstimate(
        time_s=t,
        pose=tuple(float(v) for v in pose),
        velocity_mps=(0.0, 0.0, 0.0),
        yaw_rate_radps=0.0,
    )


def test_estimate_reuses_the_landmarks_until_the_map_changes(imav_arena):
    truth = np.array([5.9, 0.6, 1.4, math.pi / 2, 0.0, 0.0])
    sensor = GeometricMarkerSensor(imav_arena, CameraModel())
    rng = np.random.default_rng(0)
    loc = Localization(imav_arena, tuple(truth))
    loc.predict(_odom(0.0, truth))
    loc.correct(sensor.observe(tuple(truth), rng, 0.0))  # maps 37, corrects with 9
    first = loc.estimate(0.0)
    loc.predict(_odom(DT, truth + np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])))
    second = loc.estimate(DT)
    assert (
        second.landmarks is first.landmarks and second.pose != first.pose
    )  # predict: map unchanged
    loc.correct(sensor.observe(tuple(truth), rng, 2 * DT))
    third = loc.estimate(2 * DT)
    assert third.landmarks is not first.landmarks
    for built, fresh in zip(third.landmarks, loc._build_landmarks(), strict=True):
        assert (built.marker_id, built.pose, built.known, built.observations) == (
            fresh.marker_id,
            fresh.pose,
            fresh.known,
            fresh.observations,
        )
        assert (built.covariance is None) == (fresh.covariance is None)
        if built.covariance is not None:
            assert np.array_equal(built.covariance, fresh.covariance)
    mapped = next(lm for lm in third.landmarks if lm.marker_id == 37)
    assert mapped.observations == loc.obs_count[37] == 2
    assert mapped.pose == tuple(loc.x[loc.slots[37] : loc.slots[37] + 6].tolist())


def test_correct_kernel_gates_against_the_prior_and_reports_singular_gates_as_inf():
    """A zero prior covariance with an observation of zero R cannot happen with the model's floors;
    fed to the kernel directly it gives an infinite statistic (rejected), as numpy's gate did."""
    x = np.array([1.0, 2.0, 1.5, 0.0, 0.0, 0.0])
    P = np.zeros((6, 6))
    obs = np.zeros((1, OBSERVATION_ROW_FLOATS))
    obs[0, :6] = (2.0, 0.0, 0.0, math.pi, 0.0, 0.0)
    obs[0, 6:12] = (3.0, 2.0, 1.5, math.pi, 0.0, 0.0)
    obs[0, 12:] = (0.253, -1.0)
    zero_noise = tuple(ObservationModel(0.0, 0.0, 0.0, 0.0, 0.0, 1.0))  # all sigmas zero
    nis = np.empty(1)
    assert correct(x, P, obs, zero_noise, 16.81, nis, np.empty((0, 6, 6))) == 0
    assert nis[0] == math.inf and np.array_equal(x, [1.0, 2.0, 1.5, 0.0, 0.0, 0.0])
