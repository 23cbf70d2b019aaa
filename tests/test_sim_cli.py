"""End-to-end runs of `imavctl sim` through the CLI and the lockstep runtime."""

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.dsl.compiler import load_mission
from imavctl.runtime.lockstep import SimOptions, run_simulation

runner = CliRunner()

REQUIRED_KEYS = {
    "schema_version",
    "mission",
    "arena",
    "seed",
    "drones",
    "sim_time_s",
    "wall_time_s",
    "real_time_factor",
    "collisions",
    "min_separation_m",
    "per_drone",
}
PER_DRONE_KEYS = {
    "id",
    "mission_completed",
    "completion_time_s",
    "rms_cross_track_m",
    "rms_horizontal_m",
    "rms_vertical_m",
    "rms_yaw_deg",
    "localization_rms_m",
    "localization_yaw_rms_deg",
    "time_waiting_s",
    "conflicts",
    "replans",
    "min_obstacle_clearance_m",
    "collisions",
    "odometry_rms_m",
}


pytestmark = pytest.mark.slow  # every test here flies a simulation (tens of seconds each)


def test_short_mission_completes_through_the_cli(root, tmp_path):
    result = runner.invoke(
        app,
        [
            "sim",
            str(root / "examples" / "short.imav"),
            "--drones",
            "1",
            "--seed",
            "1",
            "--json",
            "--out",
            str(tmp_path / "run"),
            "--no-record",
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["passed"] is True and report["verdict"].startswith("PASSED: 1 mission")
    assert report.keys() >= REQUIRED_KEYS
    drone = report["per_drone"][0]
    assert drone.keys() >= PER_DRONE_KEYS
    assert drone["mission_completed"] is True and report["timed_out"] is False
    assert report["collisions"] == 0
    assert drone["min_obstacle_clearance_m"] > 0.0
    # localized flight: the estimate stays near the truth while odometry alone drifts more
    assert drone["localization_rms_m"] < 0.15
    assert drone["odometry_rms_m"] > drone["localization_rms_m"]
    # the paper's Table 1 measured 0.12-0.20 m RMS cross-track error on real drones
    assert drone["rms_cross_track_m"] < 0.3
    assert (tmp_path / "run" / "report.json").exists()
    assert json.loads((tmp_path / "run" / "report.json").read_text())["per_drone"][0][
        "mission_completed"
    ]


def _strip_wall_time(report):
    return {k: v for k, v in report.items() if k not in ("wall_time_s", "real_time_factor")}


def test_same_seed_same_report_different_seed_different_flight(root):
    graph, arena = load_mission(root / "examples" / "lab_short.imav")
    a = run_simulation(
        graph, arena, SimOptions(drones=2, seed=3, duration_s=25.0, stagger_s=5.0)
    ).report
    b = run_simulation(
        graph, arena, SimOptions(drones=2, seed=3, duration_s=25.0, stagger_s=5.0)
    ).report
    c = run_simulation(
        graph, arena, SimOptions(drones=2, seed=4, duration_s=25.0, stagger_s=5.0)
    ).report
    assert _strip_wall_time(a) == _strip_wall_time(b)
    assert a["per_drone"][0]["rms_cross_track_m"] != c["per_drone"][0]["rms_cross_track_m"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["missing.imav"], "cannot read"),
        (["examples/short.imav", "--fault", "crash:1"], "unknown fault kind"),
        (["examples/short.imav", "--drones", "9"], "add [[pads]]"),
        (["examples/short.imav", "--camera", "lidar"], "--camera"),
    ],
)
def test_bad_input_is_a_located_usage_error_not_a_traceback(root, args, needle, monkeypatch):
    monkeypatch.chdir(root)
    result = runner.invoke(app, ["sim", *args, "--no-record", "--duration", "1"])
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert "Traceback" not in result.output


def test_invalid_mission_exits_1_with_its_location(root, tmp_path):
    bad = tmp_path / "bad.imav"
    bad.write_text(
        'mission "x" in arena "imav2013"\ntake-off\ngoto (6.35, 2.0) looking at P9\nland\n'
    )
    result = runner.invoke(
        app, ["sim", str(bad), "--arena", str(root / "arenas" / "imav2013.toml"), "--no-record"]
    )
    assert result.exit_code == 1
    assert "bad.imav:3:" in result.output


def test_batched_physics_ticks_give_the_same_run_as_tick_by_tick(root):
    """The lockstep loop steps the quiet ticks (no agent due, no sample) in one call: the report,
    to the last bit, and the progress calls are those of the tick-by-tick loop, through a whole
    mission (launches, the end when every agent is done)."""
    graph, arena = load_mission(root / "examples" / "lab_short.imav")
    runs = []
    for batch in (True, False):
        calls: list[tuple[float, float]] = []
        options = SimOptions(drones=2, seed=3, stagger_s=2.5, batch_ticks=batch)
        report = run_simulation(
            graph, arena, options, lambda now, done, calls=calls: calls.append((now, done))
        ).report
        runs.append((_strip_wall_time(report), calls))
    (batched, batched_calls), (plain, plain_calls) = runs
    assert plain["all_missions_completed"] and plain_calls
    assert batched == plain
    assert batched_calls == plain_calls
    # the progress: the share of the tasks done, never back, 100 % when the run completes
    shares = [done for _, done in plain_calls]
    assert shares == sorted(shares) and 0.0 <= shares[0] < 0.5 and shares[-1] == 1.0


def test_a_mission_cut_short_fails_with_exit_1_and_says_which_drone_and_why(root, tmp_path):
    result = runner.invoke(
        app,
        [
            "sim",
            str(root / "examples" / "short.imav"),
            "--duration",
            "5",
            "--no-record",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert result.exit_code == 1, result.output
    last = result.output.strip().splitlines()[-1]
    assert last == "FAILED: drone 1: mission not completed (stopped by --duration at 5.0 s)"
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["passed"] is False and report["verdict"] == last
    assert report["per_drone"][0]["completion_time_s"] is None
    assert report["all_missions_completed"] is False


def test_the_tracking_channel_and_the_report_agree(root, tmp_path):
    """The table's RMS tracking errors are the RMS of the recorded tracking samples of the
    mission phase: recomputed from run.mcap alone they are the same numbers."""
    from imavctl.analysis.log_metrics import recompute_metrics
    from imavctl.analysis.metrics import PHASE_TAKE_OFF, SCORED_PHASE
    from imavctl.record.reader import read_run

    graph, arena = load_mission(root / "examples" / "lab_short.imav")
    options = SimOptions(drones=2, seed=3, stagger_s=2.5, record_path=tmp_path / "run.mcap")
    report = run_simulation(graph, arena, options).report
    run = read_run(tmp_path)
    recomputed = {row["id"]: row for row in recompute_metrics(run)}
    for entry in report["per_drone"]:
        again = recomputed[entry["id"]]
        for key in ("rms_cross_track_m", "rms_horizontal_m", "rms_vertical_m", "rms_yaw_deg"):
            assert again[key] == pytest.approx(entry[key], rel=1e-9), key
        phases = [row["phase"] for row in run.drones[entry["id"]].tracking.rows]
        assert phases[0] == PHASE_TAKE_OFF  # the climb after take-off is not scored
        assert entry["tracking_samples"] == phases.count(SCORED_PHASE) > 0


def test_an_agent_that_fell_silent_fails_the_run(root):
    graph, arena = load_mission(root / "examples" / "lab_short.imav")
    from imavctl.analysis.verdict import verdict
    from imavctl.runtime.faults import parse_fault

    options = SimOptions(
        drones=2, seed=3, stagger_s=2.5, faults=[parse_fault("silent:2@8", 2)], timeout_s=200.0
    )
    report = run_simulation(graph, arena, options).report
    drone2 = report["per_drone"][1]
    assert drone2["silenced"] and not drone2["mission_completed"]
    assert report["all_missions_completed"] is False
    assert drone2["completion_time_s"] is None
    result = verdict(report)
    assert not result.passed and "drone 2: mission not completed (its agent fell silent" in (
        result.line
    )


@pytest.mark.process
def test_a_second_run_with_the_derived_data_cache_filled_flies_the_same(root, tmp_path):
    """The first `sim` after an install (or an edit) computes the leg checks and the knowledge
    replay, which cost the arena's true poles on the roadmap; later ones read them from the
    cache. The flight must not depend on which happened: the IMAV drone maps its first unknown
    pole within 20 s, and a cost cached for the true pole once stood in for its estimate."""
    env = {**os.environ, "PYTHONPATH": str(root), "IMAVCTL_CACHE_DIR": str(tmp_path / "cache")}
    command = [sys.executable, "-m", "imavctl", "sim", str(root / "missions" / "imav2013.imav")]
    options = ["--drones", "1", "--seed", "1", "--realism", "ideal", "--duration", "20", "--json"]
    reports = []
    for run in ("empty", "filled"):
        done = subprocess.run(
            [*command, *options, "--no-record", "--out", str(tmp_path / run)],
            capture_output=True,
            text=True,
            env=env,
            timeout=900,
        )
        assert done.returncode == 1, done.stderr  # stopped by --duration: not completed
        reports.append(_strip_wall_time(json.loads(done.stdout)))
    for report in reports:
        report.pop("run_dir", None)
    assert reports[0] == reports[1]
