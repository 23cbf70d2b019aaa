"""Property tests over generated arenas and missions (tests/generators.py): validate never
raises, every diagnostic is located, and the legs of a valid mission are planner-reachable."""

from __future__ import annotations

import random

from generators import KINDS, mutate, random_arena, random_mission
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imavctl.arena.model import layout_problems
from imavctl.dsl.compiler import compile_mission
from imavctl.planning.reachability import check_leg

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS), drones=st.integers(1, 7))
def test_generated_missions_validate_and_their_legs_are_reachable(seed, kind, drones):
    rng = random.Random(seed)
    arena = random_arena(rng, kind)
    assert layout_problems(arena) == []
    text = random_mission(rng, arena, drones)
    result = compile_mission(text, arena=arena)
    assert result.valid, (text, [d.message for d in result.diagnostics])
    assert result.graph is not None
    pad = arena.pads[0]
    pos = (pad.x, pad.y)
    for move in result.graph.flat_moves():
        if move.keep_xy:
            continue
        end = (move.target[0], move.target[1])
        leg = check_leg(arena, pos, end)
        assert leg.reachable, (text, pos, end, leg.detail)
        pos = end


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(KINDS),
    edits=st.integers(1, 4),
)
def test_validate_never_raises_and_every_diagnostic_is_located(seed, kind, edits):
    rng = random.Random(seed)
    arena = random_arena(rng, kind)
    text = random_mission(rng, arena)
    for _ in range(edits):
        text = mutate(rng, text)
    result = compile_mission(text, arena=arena)
    n_lines = max(1, len(result.source.replace("\r\n", "\n").split("\n")))
    for d in result.diagnostics:
        assert d.span is not None, d
        assert 1 <= d.span.line <= n_lines and d.span.col >= 1, d
        assert d.hint is None or len(d.hint) < 600
        assert len(d.message) < 600
    assert result.valid == (result.graph is not None)
