"""The localization EKF's compiled predict and correct against the textbook oracles
(tests/oracles/ekf.py: finite-difference Jacobians, per-marker gates, the dense Joseph update), and
P symmetric positive definite over random predict / correct sequences."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import ekf as oracle

from imavctl.agent.localization import (
    Localization,
    LocalizationConfig,
    observation_covariance,
    process_noise,
)
from imavctl.agent.localization_model import process_variances
from imavctl.geometry import compose, inverse
from imavctl.messages import MarkerObservation, MarkerObservations, OdometryEstimate
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import GeometricMarkerSensor

DT = 1.0 / 30.0
seeds = st.integers(0, 2**32 - 1)


def odom_at(t, pose):
    return OdometryEstimate(
        time_s=t,
        pose=tuple(float(v) for v in pose),
        velocity_mps=(0.0, 0.0, 0.0),
        yaw_rate_radps=0.0,
    )


def _process_variances(increment, cfg):
    var = np.empty(6)
    process_variances(np.asarray(increment, dtype=float), process_noise(cfg), var)
    return var


def random_filter(arena, rng, n_mapped):
    """A filter at a random pose with n_mapped mapped markers and a random SPD covariance."""
    unknown = [m for m in arena.markers if not m.known][:n_mapped]
    drone = np.array(
        [
            *rng.uniform([0.5, 0.5, 1.0], [8.0, 10.0, 2.0]),
            rng.uniform(-math.pi, math.pi),
            rng.normal(0, 0.05),
            rng.normal(0, 0.05),
        ]
    )
    loc = Localization(arena, tuple(drone))
    n = 6 + 6 * len(unknown)
    loc.x = np.concatenate([drone] + [np.array(m.pose) + rng.normal(0, 0.02, 6) for m in unknown])
    loc.x = oracle._wrap_poses(loc.x)
    loc.slots = {m.id: 6 + 6 * k for k, m in enumerate(unknown)}
    a = rng.normal(0, 1, (n, n)) * rng.uniform(0.001, 0.05, n)
    loc.P = a @ a.T + np.diag(rng.uniform(1e-6, 1e-3, n))
    return loc


@settings(max_examples=60, deadline=None)
@given(seed=seeds, n_mapped=st.integers(0, 6))
def test_predict_equals_the_textbook_ekf(imav_arena, seed, n_mapped):
    rng = np.random.default_rng(seed)
    loc = random_filter(imav_arena, rng, n_mapped)
    prev = np.array([*rng.uniform(-5, 5, 3), rng.uniform(-3, 3), *rng.normal(0, 0.05, 2)])
    step = np.array([*rng.normal(0, 0.05, 3), rng.normal(0, 0.3), *rng.normal(0, 0.01, 2)])
    cur = compose(prev, step)
    cfg = loc.config
    x_ref, P_ref = oracle.localization_predict(
        loc.x, loc.P, prev, cur, lambda inc: _process_variances(inc, cfg)
    )
    loc.predict(odom_at(0.0, prev))
    loc.predict(odom_at(DT, cur))
    np.testing.assert_allclose(loc.x, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(loc.P, P_ref, rtol=0, atol=1e-7 * np.abs(P_ref).max())
    np.testing.assert_allclose(loc.P, loc.P.T, rtol=0, atol=1e-15 * np.abs(loc.P).max())


@settings(max_examples=60, deadline=None)
@given(seed=seeds, n_mapped=st.integers(0, 6), n_obs=st.integers(1, 6), noise=st.floats(0, 0.3))
def test_correct_equals_the_textbook_ekf(imav_arena, seed, n_mapped, n_obs, noise):
    """Random states, random views of known and mapped markers (noise large enough that some are
    gated out): the same gate statistics, state and covariance as the dense oracle."""
    rng = np.random.default_rng(seed)
    loc = random_filter(imav_arena, rng, n_mapped)
    ids = [m.id for m in imav_arena.markers if m.known][:6] + list(loc.slots)
    chosen = rng.choice(ids, size=min(n_obs, len(ids)), replace=False)
    items, views = [], []
    cfg = loc.config
    for mid in chosen:
        mid = int(mid)
        z = compose(inverse(loc.x[:6]), np.array(imav_arena.marker_by_id[mid].pose))
        z = z + rng.normal(0, noise, 6) * np.array([0.3, 0.3, 0.3, 1.0, 1.0, 1.0])
        items.append(
            MarkerObservation(mid, tuple(float(v) for v in z), float(np.linalg.norm(z[:3])))
        )
        known = loc.known.get(mid)
        R = oracle.observation_covariance(z, loc.sizes.get(mid, cfg.default_marker_size_m), cfg)
        views.append((z, known, None if known is not None else loc.slots[mid], R))
    x_ref, P_ref, nis_ref = oracle.localization_correct(loc.x, loc.P, views, cfg.gate_chi2)
    used_before = loc.markers_used
    loc.correct(MarkerObservations(0.0, tuple(items)))
    np.testing.assert_allclose(loc.last_nis, nis_ref, rtol=1e-5, atol=1e-6)
    used = sum(n <= cfg.gate_chi2 for n in nis_ref)
    assert loc.markers_used - used_before == used
    np.testing.assert_allclose(loc.x, x_ref, rtol=0, atol=1e-7)
    np.testing.assert_allclose(loc.P, P_ref, rtol=0, atol=1e-6 * np.abs(P_ref).max())


def test_observation_covariance_equals_the_outer_product_form():
    cfg = LocalizationConfig()
    rng = np.random.default_rng(3)
    for _ in range(200):
        z = np.r_[
            rng.uniform(-5, 5, 3),
            rng.uniform(-math.pi, math.pi),
            rng.uniform(-1.3, 1.3),
            rng.uniform(-3, 3),
        ]
        size = rng.uniform(0.1, 0.5)
        np.testing.assert_allclose(
            observation_covariance(z, size, cfg),
            oracle.observation_covariance(z, size, cfg),
            rtol=1e-12,
            atol=1e-15,
        )


def lap(n_steps, phase):
    """An ellipse through the pole area, yaw weaving around the tangent."""
    th = 2 * math.pi * np.arange(n_steps) / 1800 - math.pi / 2 + phase
    x, y = 4.0 + 2.0 * np.cos(th), 6.0 + 3.6 * np.sin(th)
    yaw = np.arctan2(3.6 * np.cos(th), -2.0 * np.sin(th)) + 0.6 * np.sin(3 * th)
    z = 1.4 + 0.1 * np.sin(2 * th)
    return np.stack([x, y, z, yaw, np.full_like(x, 0.02), np.full_like(x, -0.01)], axis=1)


@settings(max_examples=10, deadline=None)
@given(seed=seeds, phase=st.floats(0.0, 2 * math.pi), flips=st.booleans())
def test_covariance_stays_symmetric_positive_definite_over_a_flight(imav_arena, seed, phase, flips):
    """300 frames of a lap from a random start, odometry with a random scale error and noise, the
    geometric sensor's frames (some views flipped, so they are gated out and markers
    re-initialised): P stays symmetric positive definite and the angles wrapped."""
    rng = np.random.default_rng(seed)
    sensor = GeometricMarkerSensor(imav_arena, CameraModel())
    truth = lap(300, phase)
    loc = Localization(imav_arena, tuple(truth[0]))
    odom = truth[0].copy()
    scale = rng.uniform(0.95, 1.05)
    seen = 0  # marker views the sensor gave (some starts look away from every marker)
    for k in range(len(truth)):
        if k:
            inc = compose(inverse(truth[k - 1]), truth[k])
            inc[:3] *= scale
            inc += rng.normal(0.0, 1e-3, 6) * [1, 1, 1, 3, 0.1, 0.1]
            odom = compose(odom, inc)
        loc.predict(odom_at(k * DT, odom))
        obs = sensor.observe(tuple(truth[k]), rng, k * DT)
        seen += len(obs.observations)
        if flips and rng.random() < 0.2:
            obs = MarkerObservations(
                obs.time_s,
                tuple(
                    MarkerObservation(
                        o.marker_id,
                        (*o.pose_in_drone[:3], o.pose_in_drone[3] + 0.7, *o.pose_in_drone[4:]),
                        o.range_m,
                    )
                    for o in obs.observations
                ),
            )
        loc.correct(obs)
        P = loc.P
        np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-13 * np.abs(P).max())
        assert np.linalg.eigvalsh(P).min() > 0.0
        poses = loc.x.reshape(-1, 6)
        assert np.all((poses[:, 3:] >= -math.pi) & (poses[:, 3:] < math.pi))
    assert loc.markers_used > 0 or seen == 0
