"""The realism profile in the runs: `--realism` on the commands, the report's profile name, the
pose-sharing delay on the network (one short simulation)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.dsl.compiler import load_mission
from imavctl.runtime.lockstep import SimOptions, run_simulation
from imavctl.sim.realism import real_profile

runner = CliRunner()


@pytest.mark.parametrize(
    "command",
    [
        ["sim", "examples/short.imav", "--no-record", "--duration", "1"],
        ["validate", "examples/short.imav", "--drones", "1", "--seeds", "1"],
        ["sweep", "examples/short.imav", "--drones", "1", "--seeds", "1"],
    ],
)
def test_an_unknown_profile_is_a_usage_error_naming_the_choices(root, monkeypatch, command):
    monkeypatch.chdir(root)
    result = runner.invoke(app, [*command, "--realism", "windy"])
    assert result.exit_code == 2, result.output
    assert "ideal, real" in result.output and "Traceback" not in result.output


def test_a_real_run_records_its_profile_and_delays_the_shared_poses(root):
    graph, arena = load_mission(root / "examples" / "lab_short.imav")
    profile = real_profile()
    result = run_simulation(
        graph, arena, SimOptions(drones=2, seed=1, duration_s=6.0, stagger_s=0.0, realism=profile)
    )
    assert result.report["realism"] == "real"
    assert result.world.realism == profile
    # the agents compensate the video's lag behind the navdata (75 ms on the AR Drone)
    lag_s = profile.delays.video_s - profile.delays.navdata_s
    assert [a.config.video_lag_s for a in result.agents] == [pytest.approx(lag_s)] * 2
    assert all(a.video_lag is not None for a in result.agents)
    ideal = run_simulation(graph, arena, SimOptions(drones=1, seed=1, duration_s=0.5))
    assert ideal.report["realism"] == "ideal"
    assert ideal.agents[0].video_lag is None
