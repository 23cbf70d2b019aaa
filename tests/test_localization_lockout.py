"""Localization lock-out: an estimate off by more than its covariance allows, with known markers in
view, grows its covariance until they pass the gate and pull it back."""

import math

import numpy as np

from imavctl.agent.localization import Localization, LocalizationConfig
from imavctl.geometry import compose, inverse
from imavctl.messages import MarkerObservation, MarkerObservations


def _frames(loc, arena, truth, count, marker_id=13):
    z = compose(inverse(truth), np.array(arena.marker_by_id[marker_id].pose))
    for k in range(count):
        loc.correct(MarkerObservations(k / 30.0, (MarkerObservation(marker_id, tuple(z), 2.0),)))


def test_an_estimate_locked_out_by_its_own_covariance_relocalizes(imav_arena):
    truth = np.array([1.2, 1.0, 1.5, math.pi / 2, 0.0, 0.0])
    off = truth + np.array([0.5, 0.0, 0.0, math.radians(-4.0), 0.0, 0.0])
    loc = Localization(imav_arena, tuple(off))  # 5 cm and 2 deg of std: 0.5 m off is 10 sigma
    _frames(loc, imav_arena, truth, 14)
    assert loc.markers_used == 0  # every frame gated out: locked out ...
    _frames(loc, imav_arena, truth, 60)
    assert loc.markers_used > 0  # ... until the covariance grew enough
    assert math.hypot(*(loc.x[:2] - truth[:2])) < 0.05


def test_no_relocalization_while_known_markers_pass(imav_arena):
    truth = np.array([1.2, 1.0, 1.5, math.pi / 2, 0.0, 0.0])
    loc = Localization(imav_arena, tuple(truth))
    _frames(loc, imav_arena, truth, 60)
    assert loc.markers_rejected == 0 and loc.known_reject_streak == 0


def test_without_the_rule_the_estimate_stays_locked_out(imav_arena):
    # the rule's counterfactual: a streak that never ends leaves the estimate where it was
    truth = np.array([1.2, 1.0, 1.5, math.pi / 2, 0.0, 0.0])
    off = truth + np.array([0.5, 0.0, 0.0, math.radians(-4.0), 0.0, 0.0])
    loc = Localization(
        imav_arena, tuple(off), LocalizationConfig(relocalize_after_rejections=10**6)
    )
    _frames(loc, imav_arena, truth, 74)
    assert loc.markers_used == 0
    assert math.hypot(*(loc.x[:2] - truth[:2])) > 0.45
