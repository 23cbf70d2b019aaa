"""Obstacle detector: pole-centre rule, window opening with the 0.15 m offset, wall pieces."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import obstacles as oracle

from imavctl.agent.obstacle_detector import (
    REPUBLISH_TOLERANCE_M,
    WINDOW_EDGE_OFFSET_M,
    ObstacleDetector,
)
from imavctl.messages import Landmark


def _lm(arena, mid, dx=0.0, dy=0.0, dyaw=0.0):
    m = arena.marker_by_id[mid]
    p = m.pose
    return Landmark(
        mid,
        (p[0] + dx, p[1] + dy, p[2], p[3] + dyaw, p[4], p[5]),
        known=False,
        covariance=np.eye(6) * 1e-4,
    )


def test_pole_centre_rule_numbers(imav_arena):
    # One mapped marker of C5 (radius 0.2 m): the centre is 0.2 m behind it on its inward normal.
    def centre(pose):
        lm = Landmark(25, pose, known=False, covariance=np.eye(6) * 1e-4)
        out = ObstacleDetector(imav_arena).step(0.0, (lm,))
        return next(p for p in out.poles if p.name == "C5").center_xy

    # Marker facing +y (yaw 90 deg) at (3.3, 8.2): centre at (3.3, 8.0).
    assert centre((3.3, 8.2, 1.33, math.pi / 2, 0.0, 0.0)) == pytest.approx((3.3, 8.0), abs=1e-12)
    # Marker facing -x (yaw 180 deg) at (1.7, 6.2): centre at (1.9, 6.2).
    assert centre((1.7, 6.2, 1.33, math.pi, 0.0, 0.0)) == pytest.approx((1.9, 6.2), abs=1e-12)


def test_unknown_pole_mean_of_marker_estimates(imav_arena):
    det = ObstacleDetector(imav_arena)
    out = det.step(0.0, ())
    names = {p.name for p in out.poles}
    assert names == {"P1", "P2", "P3", "P4"}  # unknown poles absent until mapped
    # C5: south marker off by +0.04 m in x, north marker off by -0.02 m in x -> mean +0.01.
    lms = (_lm(imav_arena, 25, dx=0.04), _lm(imav_arena, 27, dx=-0.02))
    out = det.step(1.0, lms)
    c5 = next(p for p in out.poles if p.name == "C5")
    assert not c5.known and c5.markers_used == 2 and c5.radius_m == 0.2
    assert c5.center_xy == pytest.approx((3.31, 8.0), abs=1e-9)
    # With the exact markers every unknown pole lands on its truth centre (within 1 mm); a fresh
    # detector, since C5's 1 cm correction is below the republish tolerance (tested below).
    lms = tuple(_lm(imav_arena, mid) for mid in range(25, 41))
    out = ObstacleDetector(imav_arena).step(2.0, lms)
    for pole in imav_arena.poles:
        est = next(p for p in out.poles if p.name == pole.name)
        assert math.dist(est.center_xy, pole.center) < 1e-3


def _pieces(out, wall_name):
    return sorted(
        (round(p.start_xy[0], 3), round(p.end_xy[0], 3))
        for p in out.walls
        if p.name.startswith(wall_name)
    )


def test_window_opening_with_offset(imav_arena):
    det = ObstacleDetector(imav_arena)
    out = det.step(0.0, ())
    assert _pieces(out, "window_wall") == [(0.0, 8.0)]  # no window seen: one solid piece
    assert _pieces(out, "left_net") == [(-2.0, 0.0)] and _pieces(out, "right_net") == [(8.0, 10.0)]
    # Only the left edge of the big window seen: still closed.
    out = det.step(1.0, (_lm(imav_arena, 1),))
    assert _pieces(out, "window_wall") == [(0.0, 8.0)]
    # One marker of each edge (a lone pair member each): opens 0.8+0.15 .. 2.74-0.15.
    out = det.step(2.0, (_lm(imav_arena, 2), _lm(imav_arena, 3)))
    assert _pieces(out, "window_wall") == [(0.0, 0.95), (2.59, 8.0)]
    # Both windows, pairs averaged; small window's left pair 5.75 +0.02 and 5.75 -0.04 along x:
    # from = 5.74 + 0.15 = 5.89 (the same +0.15 as every left edge: the original used -0.15 here),
    # to = 6.95 - 0.15 = 6.80.
    lms = (
        *tuple(_lm(imav_arena, m) for m in (1, 2, 3, 4, 7, 8)),
        _lm(imav_arena, 5, dx=0.02),
        _lm(imav_arena, 6, dx=-0.04),
    )
    out = det.step(3.0, lms)
    assert _pieces(out, "window_wall") == [(0.0, 0.95), (2.59, 5.89), (6.8, 8.0)]
    for piece in out.walls:
        assert piece.thickness_m == 0.25 and piece.start_xy[1] == pytest.approx(0.125)
    # Once opened, a window stays open when its markers are no longer listed.
    out = det.step(4.0, ())
    assert _pieces(out, "window_wall") == [(0.0, 0.95), (2.59, 5.89), (6.8, 8.0)]


def test_known_window_open_from_start(lab_arena):
    det = ObstacleDetector(lab_arena)
    out = det.step(0.0, ())
    assert _pieces(out, "divider") == [(0.0, 1.5), (2.7, 4.0)]
    assert {p.name for p in out.poles} == {"A"}


def test_poles_from_a_localized_flight(imav_arena):
    """End to end: the localization loop maps unknown markers; their poles land near the truth."""
    from test_localization import fly, loop_path

    loc, _, _, _ = fly(imav_arena, loop_path(1800), seed=2)
    out = ObstacleDetector(imav_arena).step(60.0, loc.estimate(60.0).landmarks)
    mapped = [p for p in out.poles if not p.known]
    assert len(mapped) >= 3  # C6, C7, C8 are seen on this loop (measured: 3 of 4)
    for est in mapped:
        truth = imav_arena.pole_by_name[est.name].center
        assert math.dist(est.center_xy, truth) < 0.10, est.name  # measured <= 0.04 m


def test_refinements_below_the_tolerance_are_not_republished(imav_arena):
    det = ObstacleDetector(imav_arena)
    first = {p.name: p.center_xy for p in det.step(0.0, (_lm(imav_arena, 25),)).poles}["C5"]
    # 3 cm refinement: the planner keeps the published centre (no re-costing)
    nudged = {p.name: p.center_xy for p in det.step(1.0, (_lm(imav_arena, 25, dx=0.03),)).poles}[
        "C5"
    ]
    assert nudged == first
    # 8 cm: a real change, published
    moved = {p.name: p.center_xy for p in det.step(2.0, (_lm(imav_arena, 25, dx=0.08),)).poles}[
        "C5"
    ]
    assert moved[0] == pytest.approx(first[0] + 0.08)


_seen = st.lists(
    st.tuples(
        st.integers(min_value=1, max_value=44), st.floats(-0.12, 0.12), st.floats(-0.12, 0.12)
    ),
    max_size=20,
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_seen, min_size=1, max_size=8))
def test_outputs_follow_the_textbook_rules_within_the_republish_tolerance(imav_arena, frames):
    """Any sequence of mapped-marker sets (unknown ids ignored, errors around the 5 cm tolerance):
    at every step the published unknown poles are exactly those with a mapped marker, each within
    the republish tolerance of the oracle's exact centre; every window the oracle opens is open,
    its edges within the tolerance; a window stays open once opened; a repeated frame returns the
    same objects."""
    fast = ObstacleDetector(imav_arena)
    tol = REPUBLISH_TOLERANCE_M + 1e-9
    known_poles = {p.name for p in imav_arena.poles if p.known}
    ever_open = {w.name for _, w in imav_arena.windows if w.known}
    ids = set(imav_arena.marker_by_id)
    last = None
    for k, frame in enumerate(frames + frames[-1:]):  # the last frame twice: nothing changes
        lms = tuple(_lm(imav_arena, m, dx, dy) for m, dx, dy in frame if m in ids)
        out = fast.step(float(k), lms)
        poses = {lm.marker_id: lm.pose for lm in lms}
        centres = oracle.pole_centres(imav_arena, poses)
        edges = oracle.window_edges(imav_arena, poses, WINDOW_EDGE_OFFSET_M)
        assert out.time_s == float(k)
        mapped = {p.name: p for p in out.poles if p.name not in known_poles}
        assert set(mapped) == set(centres)
        for name, (cx, cy) in centres.items():
            assert math.dist(mapped[name].center_xy, (cx, cy)) <= tol * math.sqrt(2)
        ever_open |= set(edges)
        assert set(fast.open_windows) == ever_open
        for name, (start, stop) in edges.items():
            got = fast.open_windows[name]
            assert abs(got[0] - start) <= tol and abs(got[1] - stop) <= tol
        previous, last = last if k else None, out
    assert last.poles is previous.poles and last.walls is previous.walls  # the repeated frame
