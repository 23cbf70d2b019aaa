"""The in-flight safety net: a drone without progress for `stuck timeout` says why and lands."""

from __future__ import annotations

from pathlib import Path

import pytest

from imavctl.dsl.compiler import compile_mission

ROOT = Path(__file__).resolve().parents[1]
HEAD = 'mission "t" in arena "imav2013"\n'


def test_stuck_timeout_setting(imav_arena):
    graph = compile_mission(HEAD + "take-off\ngoto (4, -2)\nland\n", arena=imav_arena).graph
    assert graph is not None and graph.settings.stuck_timeout_s == 60.0
    text = HEAD + "stuck timeout 20 s\ntake-off\ngoto (4, -2)\nland\n"
    assert compile_mission(text, arena=imav_arena).graph.settings.stuck_timeout_s == 20.0
    bad = compile_mission(HEAD + "stuck timeout 1 s\ntake-off\nland\n", arena=imav_arena)
    assert [d.code for d in bad.diagnostics] == ["E208"]
    assert "stuck timeout 1 s is outside 5..600 s" in bad.diagnostics[0].message


@pytest.mark.slow
def test_a_drone_with_no_path_reports_and_lands(imav_arena):
    """The issue's hover: the first goto crosses the wall through a window the drone never saw
    (validate says E307; compiled here without the flight checks to fly it anyway)."""
    from imavctl.runtime.lockstep import SimOptions, run_simulation

    text = (ROOT / "examples" / "broken" / "unknown_pole_warning.imav").read_text()
    text = text.replace("take-off\n", "stuck timeout 10 s\ntake-off\n", 1)
    result = compile_mission(text, arena=imav_arena, flight_checks=False)
    assert result.valid and [d.code for d in result.diagnostics] == ["W501"]
    report = run_simulation(result.graph, imav_arena, SimOptions(drones=1, seed=1)).report
    [drone] = report["per_drone"]
    assert drone["stuck"] and drone["stuck"].startswith("stuck at task 2: no path from (")
    assert "to (1.80, 1.70) because" in drone["stuck"]
    assert any("stuck at task 2" in str(e) for e in drone["events"])
    assert not drone["mission_completed"] and drone["final_state"] == "landed"
    assert report["collisions"] == 0 and not report["all_missions_completed"]
    assert report["sim_time_s"] < 100.0  # it landed instead of hovering to the safety timeout
