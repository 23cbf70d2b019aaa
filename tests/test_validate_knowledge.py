"""validate's flight checks: the knowledge replay (E307, E308/W506, W507), the battery budget
(E309) and the swarm prediction of `imavctl validate --drones N`."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.cli.validate import _prediction_ok
from imavctl.dsl.battery import battery_diagnostics, per_drone_durations
from imavctl.dsl.compiler import compile_mission
from imavctl.dsl.knowledge import ODOMETRY_DRIFT_FRACTION
from imavctl.planning.visibility import MarkerVisibility
from imavctl.platform.ardrone import ARDRONE_BATTERY, BatteryBudget
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import GeometricMarkerSensor

ROOT = Path(__file__).resolve().parents[1]
BROKEN = ROOT / "examples" / "broken"


def codes(text: str, arena) -> list[str]:
    return [d.code for d in compile_mission(text, arena=arena).diagnostics]


def test_the_simulator_sensor_is_the_visibility_model(imav_arena):
    """One source: the sensor's visibility is MarkerVisibility's, mask for mask."""
    sensor = GeometricMarkerSensor(imav_arena, CameraModel())
    model = MarkerVisibility(imav_arena, CameraModel())
    assert isinstance(sensor, MarkerVisibility)
    rng = np.random.default_rng(3)
    for _ in range(50):
        pose = (rng.uniform(0, 9), rng.uniform(-3, 14), 1.5, rng.uniform(-math.pi, math.pi), 0, 0)
        assert np.array_equal(sensor.visible(pose)[0], model.visible(pose)[0])


def test_window_markers_seen_in_front_of_the_window_not_behind_the_wall(imav_arena):
    model = MarkerVisibility(imav_arena, CameraModel())
    ids = [m.id for m in imav_arena.markers]
    in_front = model.visible((1.8, -3.0, 1.5, math.pi / 2, 0.0, 0.0))[0]
    assert {1, 2, 3, 4} <= {ids[k] for k in np.flatnonzero(in_front)}
    from_pad_1 = model.visible((6.8, -3.5, 0.7, math.pi / 2, 0.0, 0.0))[0]
    assert not {1, 2, 3, 4} & {ids[k] for k in np.flatnonzero(from_pad_1)}


def test_unknown_window_is_an_error_and_the_hint_fixes_it(imav_arena):
    text = (BROKEN / "unknown_pole_warning.imav").read_text()
    result = compile_mission(text, arena=imav_arena)
    e307 = [d for d in result.diagnostics if d.code == "E307"]
    assert len(e307) == 1 and e307[0].span.line == 7 and "big_window" in e307[0].message
    suggested = re.search(r"`(goto \(.*?\) facing -?\d+ deg)`", e307[0].hint or "")
    assert suggested, e307[0].hint
    fixed = text.replace("goto (1.8, 1.7)", f"{suggested.group(1)}\ngoto (1.8, 1.7)")
    assert "E307" not in codes(fixed, imav_arena)


def test_landing_leg_blind_towards_c5_and_the_hinted_yaw(imav_arena):
    text = (BROKEN / "landing_leg_blind.imav").read_text()
    result = compile_mission(text, arena=imav_arena)
    e308 = [d for d in result.diagnostics if d.code == "E308"]
    assert len(e308) == 1 and "C5" in e308[0].message
    blind = float(re.search(r"land ([\d.]+) m towards", e308[0].message).group(1))
    assert blind > 1.0  # above the error threshold
    facing = re.search(r"`(facing -?\d+ deg)`", e308[0].hint).group(1)
    fixed = text.replace("land in landing zone", f"land in landing zone {facing}")
    assert not {"E308", "W506"} & set(codes(fixed, imav_arena))


def test_short_blind_stretch_is_a_warning(imav_arena):
    result = compile_mission((BROKEN / "short_blind_leg.imav").read_text(), arena=imav_arena)
    assert result.valid
    w = [d for d in result.diagnostics if d.code == "W506"]
    assert w and float(re.search(r"([\d.]+) m towards", w[0].message).group(1)) <= 1.0


def test_drift_warning_follows_the_tolerance(imav_arena):
    text = (BROKEN / "no_marker_in_view.imav").read_text()
    result = compile_mission(text, arena=imav_arena)
    [w] = [d for d in result.diagnostics if d.code == "W507"]
    stretch = float(re.search(r"flies ([\d.]+) m from", w.message).group(1))
    assert stretch > 0.4 / ODOMETRY_DRIFT_FRACTION
    loose = text.replace(
        "take-off\n",
        f"tolerance {stretch * ODOMETRY_DRIFT_FRACTION + 0.1:.2f} m, 20 deg\ntake-off\n",
        1,
    )
    assert "W507" not in codes(loose, imav_arena)


def test_the_imav_mission_has_no_flight_findings(imav_arena):
    result = compile_mission(ROOT / "missions" / "imav2013.imav", arena=imav_arena)
    assert result.valid and result.diagnostics == []


def test_battery_budget(imav_arena):
    text = (BROKEN / "battery_reserve.imav").read_text()
    result = compile_mission(text, arena=imav_arena)
    assert [d.code for d in result.diagnostics] == ["E309"]
    shorter = compile_mission(text.replace("laps for 7 min", "laps for 4 min"), arena=imav_arena)
    assert shorter.valid
    durations = per_drone_durations(shorter.graph, imav_arena)
    assert len(durations) == len(imav_arena.pads)
    assert max(durations) <= ARDRONE_BATTERY.usable_s
    # a battery of exactly the worst drone's need, no reserve: still enough; one second less: not
    worst = max(durations)
    assert not battery_diagnostics(
        shorter.graph, imav_arena, budget=BatteryBudget(flight_time_s=worst, reserve_fraction=0.0)
    )
    assert battery_diagnostics(
        shorter.graph,
        imav_arena,
        budget=BatteryBudget(flight_time_s=worst - 1, reserve_fraction=0.0),
    )


def test_summary_json_has_the_estimate_per_drone(imav_arena):
    result = CliRunner().invoke(
        app, ["validate", str(ROOT / "missions" / "imav2013.imav"), "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)["summary"]
    assert len(summary["per_drone_duration_s"]) == len(imav_arena.pads)
    assert summary["battery_usable_s"] == ARDRONE_BATTERY.usable_s
    assert "prediction" not in json.loads(result.stdout)


def test_prediction_verdict():
    ok = {"seed": 1, "completed": True, "collisions": 0}
    assert _prediction_ok([ok, {**ok, "seed": 2}])
    assert not _prediction_ok([ok, {**ok, "collisions": 1}])
    assert not _prediction_ok([ok, {**ok, "completed": False}])


def test_the_prediction_names_drones_whose_estimate_drifted_past_the_tolerance(monkeypatch):
    """validate --drones: a drone whose position estimate was ever farther from the truth than
    the mission's tolerance is named (the warehouse example's first version, five drones: 0.5-1.2
    m, where the swarm's yields and detours flew it blind; the replay flies each drone alone)."""
    from rich.console import Console

    import imavctl.cli.validate as validate_cli

    per = [{"id": 1, "localization_max_m": 0.33}, {"id": 2, "localization_max_m": 0.52}]
    per.append({"id": 3, "localization_max_m": None})  # no estimate (never flew)
    assert validate_cli.drifted(per, 0.4) == [
        {"drone": 2, "localization_max_m": 0.52, "tolerance_m": 0.4}
    ]
    assert validate_cli.drifted(per, 0.6) == []
    console = Console(record=True, width=400)
    monkeypatch.setattr(validate_cli, "stdout", console)
    seed = {"seed": 8, "completed": True, "collisions": 0, "makespan_s": 400.0}
    seed |= {"waiting_fraction": 0.1, "min_separation_m": 1.0, "stuck": []}
    validate_cli._print_prediction([{**seed, "drift": validate_cli.drifted(per, 0.4)}], 5)
    text = console.export_text()
    assert "seed 8: drone 2's position estimate was up to 0.52 m from the truth" in text
    assert "--drones 5 --seed 8" in text and "drone 1's" not in text


def test_too_many_drones_is_a_usage_error():
    result = CliRunner().invoke(
        app, ["validate", str(ROOT / "examples" / "short.imav"), "--drones", "9"]
    )
    assert result.exit_code == 2
    assert "take-off pads" in result.output


@pytest.mark.slow
@pytest.mark.process
def test_swarm_prediction_flies_the_mission():
    result = CliRunner().invoke(
        app,
        [
            "validate",
            str(ROOT / "examples" / "short.imav"),
            "--drones",
            "1",
            "--seeds",
            "1",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    prediction = json.loads(result.stdout)["prediction"]
    [seed] = prediction["seeds"]
    assert prediction["ok"] and seed["completed"] and seed["collisions"] == 0
    assert seed["makespan_s"] > 0
    assert seed["drift"] == []  # one drone on the IMAV arena keeps its estimate within 0.4 m


def test_waits_where_no_marker_is_in_view_warn_and_the_warehouse_markers_cure_them():
    """W509: with only the two racks' markers (the warehouse as first written), drones waiting
    for the bay's end, or in front of and behind the high window, hover with no marker in view
    from any heading; the walls' markers of arenas/warehouse.toml give each of those a view (and
    the path its corrections: no W507 either)."""
    from imavctl.arena import load_arena

    arena = load_arena(ROOT / "arenas" / "warehouse.toml")
    walls = {w.name for w in arena.walls}
    racks_only = arena.model_copy(
        update={"markers": [mk for mk in arena.markers if mk.on not in walls]}
    )
    mission = ROOT / "examples" / "warehouse.imav"
    lines = mission.read_text().splitlines()
    blind = compile_mission(mission, arena=racks_only).diagnostics
    waits = {lines[d.span.line - 1].split()[0] for d in blind if d.code == "W509" and d.span}
    assert "bay_end" in waits, [d.message for d in blind]
    assert "W507" in [d.code for d in blind]
    found = [d.code for d in compile_mission(mission, arena=arena).diagnostics]
    assert "W509" not in found and "W507" not in found
