"""ArUco detector on rendered frames: recovers each visible marker's pose from a known pose."""

import math

import numpy as np
import pytest

from imavctl.agent.marker_detector import MarkerDetector
from imavctl.geometry import compose, inverse, pose_difference
from imavctl.platform.camera import CameraModel
from imavctl.sim.camera_render import CameraRenderer
from imavctl.sim.marker_sensor import GeometricMarkerSensor

POSES = [
    (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0),  # pad 1: small window markers, 3.5 m
    (1.7, -2.0, 1.5, math.pi / 2, 0.0, 0.0),  # big window marker + P2 through the window
    (4.0, 1.5, 1.4, math.pi / 2, 0.02, -0.01),  # unknown poles C6, C8
    (3.6, 2.6, 1.4, math.atan2(4.0, 2.4), 0.0, 0.0),  # C8 two faces, C7 behind
    (2.5, 5.0, 1.2, math.radians(150.0), 0.0, 0.03),
    (5.5, 9.5, 1.6, math.radians(-60.0), -0.02, 0.0),
]


@pytest.fixture(scope="module")
def setup(imav_arena):
    cam = CameraModel()
    return (
        CameraRenderer(imav_arena, cam),
        MarkerDetector(cam, 0.253),
        GeometricMarkerSensor(imav_arena, cam),
    )


def test_known_pose_recovery(setup, imav_arena):
    renderer, detector, sensor = setup
    checked = 0
    worst = []
    for k, pose in enumerate(POSES):
        frame = renderer.render(pose, rng=np.random.default_rng(k))
        obs = detector.detect(frame, now_s=float(k))
        assert obs.time_s == float(k)
        found = {o.marker_id: o for o in obs.observations}
        assert set(found) <= set(imav_arena.marker_by_id), "no stray ids"
        # Every marker the geometric model calls well visible (< 4 m, facing < 50 deg) is detected.
        mask, _ = sensor.visible(pose)[:2]
        for mid in sensor.ids[mask]:
            m = imav_arena.marker_by_id[int(mid)]
            truth = compose(inverse(np.array(pose)), np.array(m.pose))
            r = np.linalg.norm(truth[:3])
            normal = np.array(
                [
                    math.cos(truth[3]) * math.cos(truth[4]),
                    math.sin(truth[3]) * math.cos(truth[4]),
                    -math.sin(truth[4]),
                ]
            )
            cos_f = -float(normal @ truth[:3]) / r  # facing: marker normal against the ray back
            if r < 4.0 and cos_f > math.cos(math.radians(50)):
                assert int(mid) in found, (k, int(mid))
        for mid, o in found.items():
            truth = compose(inverse(np.array(pose)), np.array(imav_arena.marker_by_id[mid].pose))
            r = float(np.linalg.norm(truth[:3]))
            e = pose_difference(np.array(o.pose_in_drone), truth)
            assert np.linalg.norm(e[:3]) < 0.03 * r, (k, mid)  # measured <= 1.3 % of range
            if r < 4.0:
                assert abs(e[3]) < math.radians(5.0), (k, mid)  # measured <= 2.7 deg
                assert abs(e[5]) < math.radians(1.0), (k, mid)
            assert o.range_m == pytest.approx(r, rel=0.03)
            checked += 1
            worst.append((np.linalg.norm(e[:3]) / r, math.degrees(abs(e[3]))))
    assert checked >= 12
    print(
        "checked",
        checked,
        "worst pos/range",
        max(w[0] for w in worst),
        "worst yaw deg",
        max(w[1] for w in worst),
    )


def test_occluded_marker_not_detected(setup):
    renderer, detector, _ = setup
    obs = detector.detect(renderer.render((4.2, 2.6, 1.4, math.atan2(4.0, 1.8), 0.0, 0.0)), 0.0)
    ids = [o.marker_id for o in obs.observations]
    assert 37 in ids and 33 not in ids  # C7's marker is behind pole C8


def test_fast_yaw_blur_loses_markers(setup):
    renderer, detector, _ = setup
    pose = (6.8, -3.5, 1.5, math.pi / 2, 0.0, 0.0)
    assert len(detector.detect(renderer.render(pose), 0.0).observations) == 4
    assert len(detector.detect(renderer.render(pose, yaw_rate_radps=4.0), 0.0).observations) == 0
