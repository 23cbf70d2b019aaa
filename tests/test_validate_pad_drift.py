"""validate's W508: a pad or landing spot nearer a wall, pole or the bounds than the take-off /
landing drift plus half the drone's size (a draft carries a climbing or descending drone
sideways: the firmware's hover holds a velocity, not the pad)."""

from __future__ import annotations

from pathlib import Path

import pytest

from imavctl.arena.model import Arena
from imavctl.config import parse_model
from imavctl.dsl.checks import TAKE_OFF_DRIFT_M, point_checker
from imavctl.dsl.compiler import compile_mission

ROOT = Path(__file__).resolve().parents[1]
LAB = (ROOT / "examples" / "lab_short.imav").read_text()


def _moved(lab_arena, pad_xy=None, spot_xy=None) -> Arena:
    data = lab_arena.model_dump(mode="json")
    if pad_xy is not None:
        data["pads"][0]["x"], data["pads"][0]["y"] = pad_xy
    if spot_xy is not None:
        data["landing_zone"]["spots"][0] = list(spot_xy)
    return parse_model(Arena, data, "lab.toml")


def _w508(arena):
    result = compile_mission(LAB, arena=arena)
    return result, [d for d in result.diagnostics if d.code == "W508"]


def test_the_bundled_examples_keep_their_pads_and_spots_clear(lab_arena, imav_arena):
    for text, arena in (
        (LAB, lab_arena),
        ((ROOT / "missions" / "imav2013.imav").read_text(), imav_arena),
    ):
        assert "W508" not in [d.code for d in compile_mission(text, arena=arena).diagnostics]


def test_a_pad_by_the_wall_is_a_located_warning_with_a_hint(lab_arena):
    result, [w] = _w508(_moved(lab_arena, pad_xy=(0.6, 1.0)))
    assert not w.is_error and result.graph is not None  # a warning: the mission still compiles
    assert w.span is not None and LAB.splitlines()[w.span.line - 1] == "take-off"
    assert "pad pad1 (0.6, 1) is 0.6 m from arena boundary" in w.message
    need = TAKE_OFF_DRIFT_M + lab_arena.drone.size_m / 2
    assert w.hint is not None and f"move it {need - 0.6:g} m further" in w.hint


def test_a_landing_spot_by_a_pole_is_located_at_the_land(lab_arena):
    pole = lab_arena.pole_by_name["B"]
    _, [w] = _w508(_moved(lab_arena, spot_xy=(pole.center[0], pole.center[1] + 0.6)))
    assert w.span is not None and LAB.splitlines()[w.span.line - 1].startswith("land in")
    assert "landing spot 1" in w.message and "from pole B" in w.message


@pytest.mark.parametrize("extra_m, warned", [(-0.01, True), (0.0, False)])
def test_the_threshold_is_the_drift_plus_half_the_drone(lab_arena, extra_m, warned):
    need = TAKE_OFF_DRIFT_M + lab_arena.drone.size_m / 2
    arena = _moved(lab_arena, pad_xy=(need + extra_m, 1.0))
    assert point_checker(arena).clearance((need + extra_m, 1.0))[1] == "arena boundary"
    assert bool(_w508(arena)[1]) is warned


def _pads_apart(lab_arena, dist_m: float, size_m: float | None = None) -> Arena:
    """The lab with pad2 ``dist_m`` east of pad1 (and a drone of ``size_m``)."""
    data = lab_arena.model_dump(mode="json")
    first = data["pads"][0]
    data["pads"][1]["x"], data["pads"][1]["y"] = first["x"] + dist_m, first["y"]
    if size_m is not None:
        data["drone"]["size_m"] = size_m
    return parse_model(Arena, data, "lab.toml")


def _w510(arena):
    return [d for d in compile_mission(LAB, arena=arena).diagnostics if d.code == "W510"]


@pytest.mark.parametrize(("size_m", "warned"), [(0.18, False), (0.30, False), (0.52, True)])
def test_pads_0_9_m_apart_warn_for_an_ar_drone_only(lab_arena, size_m, warned):
    """W510's figure is the take-off drift plus the drone's size: 0.68 m for a Tello-sized
    0.18 m drone and 0.80 m for the lab's, both clean at 0.9 m; 1.02 m for the AR Drone."""
    found = _w510(_pads_apart(lab_arena, 0.9, size_m))
    assert bool(found) is warned
    if warned:
        [w] = found
        assert not w.is_error and w.span is not None
        assert LAB.splitlines()[w.span.line - 1] == "take-off"
        assert "pads pad1 (1, 0.5) and pad2 (1.9, 0.5) are 0.9 m apart" in w.message
        assert w.hint is not None and "move pads[0] or [1] at least 0.12 m further apart" in w.hint


@pytest.mark.parametrize(("extra_m", "warned"), [(-0.01, True), (0.0, False)])
def test_the_pad_threshold_is_the_drift_plus_the_drone(lab_arena, extra_m, warned):
    need = TAKE_OFF_DRIFT_M + lab_arena.drone.size_m
    assert bool(_w510(_pads_apart(lab_arena, need + extra_m))) is warned
