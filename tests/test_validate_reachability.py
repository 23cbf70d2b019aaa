"""validate uses the planner: a leg must be flyable on the roadmap (E306), beyond the wall rules."""

import math

from imavctl.arena.model import Arena
from imavctl.dsl.compiler import compile_mission


def _ring_arena() -> Arena:
    """A goal at (4, 4) ringed by 8 poles 0.79 m apart (gaps 0.39 m < the 1.0 m the drone needs)."""
    poles = [
        {
            "name": f"R{k}",
            "center": [4.0 + math.cos(k * math.pi / 4), 4.0 + math.sin(k * math.pi / 4)],
            "radius_m": 0.2,
        }
        for k in range(8)
    ]
    return Arena.model_validate(
        {
            "name": "ring",
            "bounds": {"x_min": 0.0, "x_max": 8.0, "y_min": 0.0, "y_max": 8.0},
            "poles": poles,
            "pads": [{"name": "pad1", "x": 1.0, "y": 1.0}],
        }
    )


MISSION = 'mission "ring" in arena "ring"\ntake-off\ngoto (4.0, 4.0)\nland\n'


def test_a_goal_enclosed_by_poles_is_unreachable_with_a_located_error():
    result = compile_mission(MISSION, arena=_ring_arena(), file_name="ring.imav")
    codes = [d.code for d in result.errors]
    assert codes == ["E306"]
    d = result.errors[0]
    assert d.span.line == 3 and d.span.col == 6
    assert "R" in d.message  # names the blocking pole
    assert "imavctl plan" in d.hint


def test_the_same_goal_is_reachable_once_the_ring_has_a_gap():
    arena = _ring_arena()
    open_ring = arena.model_copy(
        update={"poles": [p for p in arena.poles if p.name not in ("R4", "R5")]}
    )
    result = compile_mission(MISSION, arena=open_ring, file_name="ring.imav")
    assert result.valid, [d.message for d in result.errors]


def test_a_leg_through_the_small_window_is_rejected_naming_it(imav_arena):
    text = (
        'mission "w" in arena "imav2013"\ntake-off\ngoto (6.35, -2.0) facing 90 deg\n'
        "goto (6.35, 2.0) facing 90 deg\nland\n"
    )
    result = compile_mission(text, arena=imav_arena, file_name="w.imav")
    assert [d.code for d in result.errors] == ["E303"]
    assert "small_window" in result.errors[0].message and "big_window" in result.errors[0].hint


def test_lap_waypoints_nearer_than_the_keep_out_get_a_swarm_warning(imav_arena):
    text = (
        'mission "t" in arena "imav2013"\ntake-off\ngoto (1.2, -3.0) facing 90 deg\ngoto (-0.3, 1.7)\n'
        "laps for 30 s:\n    (-0.3, 1.7)\n    (-0.3, 2.7)\n    (-0.3, 4.7)\nland\n"
    )
    result = compile_mission(text, arena=imav_arena, file_name="t.imav")
    assert result.valid  # a warning, not an error: one drone flies it fine
    warnings = [d for d in result.warnings if d.code == "W504"]
    assert [(d.span.line, d.span.col) for d in warnings] == [(7, 5)]
    assert "1.00 m" in warnings[0].message and "1.50 m" in warnings[0].message


def test_the_first_leg_is_checked_from_every_pad(lab_arena):
    # a screen across the whole room at x 4.8 cuts pad 3 (5.5, 1.2) off from the first point;
    # pads 1 and 2 are on the free side, so only that drone's leg is a problem
    arena = lab_arena.model_copy(
        update={
            "walls": [
                *lab_arena.walls,
                type(lab_arena.walls[0]).model_validate(
                    {"name": "screen", "start": [4.8, 0.0], "end": [4.8, 5.0], "thickness_m": 0.1}
                ),
            ]
        }
    )
    text = 'mission "p" in arena "lab-small"\ntake-off\ngoto (0.6, 1.5)\nland\n'
    result = compile_mission(text, arena=arena, file_name="p.imav")
    messages = [d.message for d in result.errors]
    assert len(messages) == 1 and "pad 3 (pad3)" in messages[0] and "screen" in messages[0]


def test_a_pole_that_blocks_the_way_to_a_window_is_named_not_the_wall(imav_arena):
    """A pole in front of the big window: the straight line enters the wall, the pole blocks."""
    extra = imav_arena.poles[0].model_copy(
        update={"name": "Q", "center": (1.77, -0.5), "radius_m": 0.3, "marker_ids": []}
    )
    blocked = imav_arena.model_copy(update={"poles": [*imav_arena.poles, extra]})
    text = (
        'mission "q" in arena "imav2013"\ntake-off\ngoto (0.5, -2.0) facing 90 deg\n'
        "goto (0.5, 2.0) facing 90 deg\nland\n"
    )
    result = compile_mission(text, arena=blocked, file_name="q.imav")
    assert [d.code for d in result.errors] == ["E306"], [d.message for d in result.errors]
    assert "pole Q" in result.errors[0].message
    assert "window_wall" not in result.errors[0].message
