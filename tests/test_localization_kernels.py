"""The compiled localization kernels against the numpy reference (Localization._predict_reference,
_correct_reference): same states, covariances, gate statistics and bookkeeping to ~1e-9, on a
flown lap (mapping, re-observation, gating, re-initialisation) and on random states."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.agent.localization import (
    Localization,
    LocalizationConfig,
    _correct_kernel,
    _lu_factor,
    _lu_solve,
    _obs_config_array,
    _obs_cov_k,
    observation_covariance,
)
from imavctl.geometry import compose, inverse
from imavctl.messages import MarkerObservation, MarkerObservations, OdometryEstimate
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


def _assert_same_filter(fast, ref, tol=1e-9):
    assert fast.slots == ref.slots
    assert (fast.markers_used, fast.markers_rejected) == (ref.markers_used, ref.markers_rejected)
    assert fast.obs_count == ref.obs_count and fast.reject_streak == ref.reject_streak
    np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=tol * max(1.0, np.abs(ref.x).max()))
    np.testing.assert_allclose(fast.P, ref.P, rtol=0, atol=tol * np.abs(ref.P).max())
    np.testing.assert_allclose(fast.last_nis, ref.last_nis, rtol=tol, atol=tol)
    np.testing.assert_allclose(fast.P, fast.P.T, rtol=0, atol=1e-15)


def _lap(n_steps):
    th = 2 * math.pi * np.arange(n_steps) / n_steps - math.pi / 2
    x, y = 4.0 + 2.0 * np.cos(th), 6.0 + 3.6 * np.sin(th)
    yaw = np.arctan2(3.6 * np.cos(th), -2.0 * np.sin(th)) + 0.6 * np.sin(3 * th)
    z = 1.4 + 0.1 * np.sin(2 * th)
    return np.stack([x, y, z, yaw, np.full_like(x, 0.02), np.full_like(x, -0.01)], axis=1)


def test_kernels_equal_the_numpy_reference_on_a_flown_lap(imav_arena):
    """One lap (40 s) with drifting odometry and the geometric sensor; 25 views of a mapped
    marker are flipped by 40 deg (the gate rejects them and, 15 in a row, re-initialises it)."""
    truth = _lap(1200)
    sensor = GeometricMarkerSensor(imav_arena, CameraModel())
    rng = np.random.default_rng(11)
    fast = Localization(imav_arena, tuple(truth[0]))
    ref = Localization(imav_arena, tuple(truth[0]))
    flips, reinits, target = 0, [], None
    remove = fast._remove_landmark
    fast._remove_landmark = lambda mid: (reinits.append(mid), remove(mid))
    for k in range(len(truth)):
        odom = truth[k] + np.array([0.012 * k / 30, -0.004 * k / 30, 0.0, 0.003 * k / 30, 0.0, 0.0])
        obs = sensor.observe(tuple(truth[k]), rng, k * DT)
        if k >= 300 and flips < 25:  # flipped views: rejected, re-mapped
            items = list(obs.observations)
            for i, o in enumerate(items):
                if target is None and o.marker_id in fast.slots and o.range_m < 3.5:
                    target = o.marker_id
                if o.marker_id == target:
                    z = list(o.pose_in_drone)
                    z[3] += math.radians(40.0)
                    items[i] = MarkerObservation(o.marker_id, tuple(z), o.range_m)
                    flips += 1
            obs = MarkerObservations(obs.time_s, tuple(items))
        fast.predict(_odom(k * DT, odom))
        ref._predict_reference(_odom(k * DT, odom))
        fast.correct(obs)
        ref._correct_reference(obs)
        _assert_same_filter(fast, ref)
        est = fast.estimate(k * DT)
        assert est.pose == tuple(fast.x[:6].tolist()) and np.array_equal(
            est.covariance, fast.P[:6, :6]
        )
        mapped = [lm for lm in est.landmarks if not lm.known]
        assert [lm.marker_id for lm in mapped] == sorted(fast.slots)
        for lm in mapped:  # the estimate's landmarks are the state's, exactly
            pose, cov = fast.landmark_pose(lm.marker_id)
            assert lm.pose == tuple(pose.tolist()) and np.array_equal(lm.covariance, cov)
            assert lm.observations == fast.obs_count[lm.marker_id]
    assert fast.markers_used > 200 and fast.markers_rejected > 20 and len(fast.slots) >= 3
    assert flips == 25 and len(reinits) >= 1, (flips, reinits)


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
    assert mapped.pose == tuple(loc.landmark_pose(37)[0].tolist())


def _random_filter(imav_arena, rng, n_mapped):
    """A filter at a random pose with n_mapped mapped markers and a random SPD covariance."""
    unknown = [m for m in imav_arena.markers if not m.known][:n_mapped]
    drone = np.array(
        [
            *rng.uniform([0.5, 0.5, 1.0], [8.0, 10.0, 2.0]),
            rng.uniform(-math.pi, math.pi),
            rng.normal(0, 0.05),
            rng.normal(0, 0.05),
        ]
    )
    loc = Localization(imav_arena, tuple(drone))
    n = 6 + 6 * len(unknown)
    loc.x = np.concatenate([drone] + [np.array(m.pose) + rng.normal(0, 0.02, 6) for m in unknown])
    loc.slots = {m.id: 6 + 6 * k for k, m in enumerate(unknown)}
    a = rng.normal(0, 1, (n, n)) * rng.uniform(0.001, 0.05, n)
    loc.P = a @ a.T + np.diag(rng.uniform(1e-6, 1e-3, n))
    return loc


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_mapped=st.integers(0, 8),
    n_obs=st.integers(1, 6),
    noise=st.floats(0.0, 0.3),
)
def test_property_correct_kernel_equals_reference_on_random_states(
    imav_arena, seed, n_mapped, n_obs, noise
):
    """Random states and covariances, random views of known and mapped markers (noise large
    enough that some are gated out), one correct: kernel and reference agree to 1e-9."""
    rng = np.random.default_rng(seed)
    fast = _random_filter(imav_arena, rng, n_mapped)
    ref = _random_filter(imav_arena, np.random.default_rng(seed), n_mapped)
    ids = [m.id for m in imav_arena.markers if m.known][:6] + list(fast.slots)
    chosen = rng.choice(ids, size=min(n_obs, len(ids)), replace=False)
    items = []
    for mid in chosen:
        z = compose(inverse(fast.x[:6]), np.array(imav_arena.marker_by_id[int(mid)].pose))
        z = z + rng.normal(0, noise, 6) * np.array([0.3, 0.3, 0.3, 1.0, 1.0, 1.0])
        items.append(
            MarkerObservation(int(mid), tuple(float(v) for v in z), float(np.linalg.norm(z[:3])))
        )
    obs = MarkerObservations(0.0, tuple(items))
    fast.correct(obs)
    ref._correct_reference(obs)
    _assert_same_filter(fast, ref)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_mapped=st.integers(0, 8), steps=st.integers(1, 5))
def test_property_predict_kernel_equals_reference_on_random_states(
    imav_arena, seed, n_mapped, steps
):
    rng = np.random.default_rng(seed)
    fast = _random_filter(imav_arena, rng, n_mapped)
    ref = _random_filter(imav_arena, np.random.default_rng(seed), n_mapped)
    odom = np.array([*rng.uniform(-5, 5, 3), *rng.uniform(-4, 4, 3) * [1.0, 0.1, 0.1]])
    for k in range(steps + 1):
        fast.predict(_odom(k * DT, odom))
        ref._predict_reference(_odom(k * DT, odom))
        odom = compose(
            odom, np.array([*rng.normal(0, 0.05, 3), rng.normal(0, 0.3), *rng.normal(0, 0.01, 2)])
        )
    np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=1e-12 * max(1.0, np.abs(ref.x).max()))
    np.testing.assert_allclose(fast.P, ref.P, rtol=0, atol=1e-12 * np.abs(ref.P).max())


def test_observation_covariance_kernel_equals_the_python_form():
    cfg = LocalizationConfig()
    c = _obs_config_array(cfg)
    rng = np.random.default_rng(5)
    out = np.empty((6, 6))
    for _ in range(300):
        z = np.r_[
            rng.uniform(-6, 6, 3), rng.uniform(-4, 4), rng.uniform(-1.3, 1.3), rng.uniform(-4, 4)
        ]
        size = rng.uniform(0.1, 0.5)
        _obs_cov_k(z, size, c, out)
        ref = observation_covariance(z, size, cfg)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("n", [1, 6, 13, 30])
def test_lu_solve_equals_numpy_solve(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        a = rng.normal(size=(n, n))
        b = rng.normal(size=(n, 4))
        lu, piv, x = a.copy(), np.empty(n, dtype=np.int64), b.copy()
        assert _lu_factor(lu, piv)
        _lu_solve(lu, piv, x)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)
    singular = np.ones((n, n))
    singular[0, 0] = 0.0 if n == 1 else 1.0
    assert not _lu_factor(singular, np.empty(n, dtype=np.int64))


def test_correct_kernel_gates_against_the_prior_and_reports_singular_gates_as_inf():
    """A zero prior covariance with an observation of zero R cannot happen with the model's floors;
    fed to the kernel directly it gives an infinite statistic (rejected), as numpy's gate did."""
    x = np.array([1.0, 2.0, 1.5, 0.0, 0.0, 0.0])
    P = np.zeros((6, 6))
    obs = np.zeros((1, 14))
    obs[0, :6] = (2.0, 0.0, 0.0, math.pi, 0.0, 0.0)
    obs[0, 6:12] = (3.0, 2.0, 1.5, math.pi, 0.0, 0.0)
    obs[0, 12:] = (0.253, -1.0)
    zero_noise = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # all sigmas zero
    nis = np.empty(1)
    assert _correct_kernel(x, P, obs, zero_noise, 16.81, nis, np.empty((0, 6, 6))) == 0
    assert nis[0] == math.inf and np.array_equal(x, [1.0, 2.0, 1.5, 0.0, 0.0, 0.0])
