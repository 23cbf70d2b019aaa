"""A silent agent's drone stays an obstacle until the platform's failsafe has landed it (sim).

Before, the others forgot a silent drone 15 s after its last pose while it still hovered for
another 7 s, and flew into it (`--fault silent:2@T` collided for T = 41-44 and 50).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from imavctl.dsl.compiler import load_mission
from imavctl.runtime.faults import parse_fault
from imavctl.runtime.lockstep import SimOptions, run_simulation

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.parametrize("silent_at_s", [36, 41, 44, 50])
def test_a_silent_drone_never_becomes_an_unseen_obstacle(silent_at_s):
    graph, arena = load_mission(ROOT / "examples" / "short.imav")
    options = SimOptions(drones=3, faults=[parse_fault(f"silent:2@{silent_at_s}", 3)])
    report = run_simulation(graph, arena, options).report
    assert report["collisions"] == 0, report["collision_events"]
    assert report["drone_drone_collisions"] == 0
    silent = report["per_drone"][1]
    assert silent["silenced"] and silent["final_flight_mode"] == "landed"
