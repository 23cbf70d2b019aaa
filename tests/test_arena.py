import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from imavctl.arena.geometry import ObstacleSet, known_windows, obstacles_from_arena
from imavctl.arena.model import Arena, load_arena
from imavctl.config import parse_model
from imavctl.errors import ConfigError


def test_imav_arena_matches_the_reference(imav_arena):
    a = imav_arena
    assert len(a.markers) == 40
    assert {m.size_m for m in a.markers} == {0.253}
    assert sorted(p.name for p in a.poles if p.known) == ["P1", "P2", "P3", "P4"]
    assert sorted(p.name for p in a.poles if not p.known) == ["C5", "C6", "C7", "C8"]
    assert all(not a.marker_by_id[i].known for i in range(25, 41))
    assert all(a.marker_by_id[i].known for i in range(9, 25))
    assert a.pole_by_name["P1"].center == (6.8, 3.2)
    # pole centre = mean of its 4 markers [ref §3.4]
    for pole in a.poles:
        xs = [a.marker_by_id[i].x for i in pole.marker_ids]
        ys = [a.marker_by_id[i].y for i in pole.marker_ids]
        assert math.isclose(sum(xs) / 4, pole.center[0], abs_tol=1e-9)
        assert math.isclose(sum(ys) / 4, pole.center[1], abs_tol=1e-9)
    big = {w.name: w for _, w in a.windows}["big_window"]
    small = {w.name: w for _, w in a.windows}["small_window"]
    assert math.isclose(big.width_m, 1.64, abs_tol=1e-9) and math.isclose(
        small.width_m, 0.90, abs_tol=1e-9
    )
    assert a.drone.inflation_radius_m == pytest.approx(0.50)
    assert len(a.pads) >= 7
    assert (a.pads[0].x, a.pads[0].y) == (6.8, -3.5)
    assert known_windows(a) == set()


def test_pads_and_landing_spots_are_farther_apart_than_the_drone_keep_out(imav_arena, lab_arena):
    from imavctl.planning import PlannerConfig

    for arena in (imav_arena, lab_arena):
        keep_out = PlannerConfig().keepout_m(
            arena.drone.inflation_radius_m, arena.drone.neighbour_radius_m
        )
        pads = [(p.x, p.y) for p in arena.pads]
        for group in (pads, arena.landing_zone.spots):
            for i in range(len(group)):
                for j in range(i + 1, len(group)):
                    assert math.dist(group[i], group[j]) > keep_out


def test_pads_and_spots_are_free_of_inflated_obstacles(imav_arena, lab_arena):
    for arena in (imav_arena, lab_arena):
        obstacles = obstacles_from_arena(arena)
        points = [(p.x, p.y) for p in arena.pads] + list(arena.landing_zone.spots)
        assert (obstacles.clearance(points) > arena.drone.inflation_radius_m).all()


def test_small_window_too_narrow_big_window_fits(imav_arena):
    obstacles = obstacles_from_arena(imav_arena)
    r = imav_arena.drone.inflation_radius_m
    big, _, _ = obstacles.segment_clearance((1.77, -1.0), (1.77, 1.0))
    small, _, name = obstacles.segment_clearance((6.35, -1.0), (6.35, 1.0))
    assert big > r and small < r
    assert "window_wall" in name


def test_agent_a_priori_map_has_closed_unknown_windows(imav_arena):
    a_priori = obstacles_from_arena(
        imav_arena, include_unknown_poles=False, open_windows=known_windows(imav_arena)
    )
    clearance, _, _ = a_priori.segment_clearance((1.77, -1.0), (1.77, 1.0))
    assert clearance < 0  # solid until the windows are mapped
    assert "C5" not in a_priori.names


def _arena_dict(lab_arena):
    return lab_arena.model_dump(mode="json")


def test_unknown_key_is_rejected_with_its_path(lab_arena):
    data = _arena_dict(lab_arena)
    data["poles"][1]["radius"] = 0.2
    with pytest.raises(ConfigError) as err:
        parse_model(Arena, data, "lab.toml")
    assert "poles[1] (B).radius" in str(err.value)
    assert "unknown key" in str(err.value)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_numbers_are_rejected(lab_arena, bad):
    data = _arena_dict(lab_arena)
    data["poles"][0]["center"] = [bad, 1.0]
    with pytest.raises(ConfigError) as err:
        parse_model(Arena, data, "lab.toml")
    assert "poles[0] (A).center" in str(err.value)


def test_marker_on_missing_obstacle_is_rejected(lab_arena):
    data = _arena_dict(lab_arena)
    data["markers"][0]["on"] = "nowhere"
    with pytest.raises(ConfigError, match="not a pole, window or wall"):
        parse_model(Arena, data, "lab.toml")


def test_invalid_toml_gives_line_and_column(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\n[bounds\n')
    with pytest.raises(ConfigError) as err:
        load_arena(path)
    assert err.value.where.line == 2


def test_second_arena_is_not_imav(lab_arena):
    assert lab_arena.name == "lab-small"
    assert lab_arena.drone.inflation_radius_m == pytest.approx(0.30)
    obstacles = obstacles_from_arena(lab_arena)
    door, _, _ = obstacles.segment_clearance((2.1, 1.5), (2.1, 2.5))
    assert door > lab_arena.drone.inflation_radius_m


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-30, 30, allow_nan=False),
    y=st.floats(-30, 30, allow_nan=False),
    seed=st.integers(0, 2**31 - 1),
    bounded=st.booleans(),
)
@example(x=0.0, y=0.0, seed=0, bounded=False)
def test_point_clearance_is_clearance_of_the_point_to_the_bit(x, y, seed, bounded):
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-math.pi, math.pi, size=3)
    rects = np.column_stack(
        [
            rng.uniform(-10, 10, (3, 2)),
            rng.uniform(0.01, 5, (3, 2)),
            np.cos(angles),
            np.sin(angles),
        ]
    )
    circles = np.column_stack([rng.uniform(-10, 10, (2, 2)), rng.uniform(0.05, 2, 2)])
    bounds = (-8.0, 9.0, -7.0, 6.0) if bounded else None
    for obs in (
        ObstacleSet(circles=circles, rects=rects, bounds=bounds),
        ObstacleSet(bounds=bounds),  # nothing, or the bounds alone
    ):
        want = float(obs.clearance(np.array([[x, y]]))[0])
        assert obs.point_clearance(x, y) == want
