"""Tuning cache, library API and the ``imavctl tune`` command."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from imavctl.agent.controller_profile import load_controller_profile
from imavctl.cli.main import app
from imavctl.tuning.api import build_spec, predict, spec_key, tune
from imavctl.tuning.legs import Leg
from imavctl.tuning.problem import evaluate
from imavctl.tuning.spec import TuneConstraints, TuneSpec, profile_params

runner = CliRunner()
BASE = load_controller_profile().model_dump(mode="json")


def _small_spec(**cons) -> TuneSpec:
    return TuneSpec(
        base=BASE,
        legs=[Leg(length_m=4.3, turn_deg=-90.0, yaw_change_deg=90.0)],
        constraints=TuneConstraints(**cons),
    )


def test_cache_hit_returns_the_same_result(tmp_path):
    spec = _small_spec()
    first = tune(spec, cache_dir=tmp_path)
    assert first.success and not first.cached
    assert (tmp_path / f"{first.key}.json").exists()
    second = tune(spec, cache_dir=tmp_path)
    assert second.cached
    assert second.tuned_values == first.tuned_values
    assert second.profile == first.profile
    assert second.predicted_tuned["legs_time_s"] == pytest.approx(
        first.predicted_tuned["legs_time_s"], abs=1e-12
    )
    fresh = tune(spec, cache_dir=tmp_path, use_cache=False)
    assert not fresh.cached
    for name, value in first.tuned_values.items():
        assert fresh.tuned_values[name] == pytest.approx(
            value, abs=2e-4
        )  # deterministic up to 1e-4 rounding


def test_cache_key_follows_the_inputs(tmp_path):
    a, b = _small_spec(), _small_spec(max_blur_px=2.0)
    assert spec_key(a.model_dump(mode="json")) == spec_key(_small_spec().model_dump(mode="json"))
    assert spec_key(a.model_dump(mode="json")) != spec_key(b.model_dump(mode="json"))
    assert len(spec_key(a.model_dump(mode="json"))) == 64


def test_corrupt_cache_entry_is_a_miss(monkeypatch, tmp_path):
    # without --cache-dir the entries are the "tune" kind of imavctl's cache directory
    monkeypatch.setenv("IMAVCTL_CACHE_DIR", str(tmp_path))
    spec = _small_spec(exposure_s=0.012)
    key = spec_key(spec.model_dump(mode="json"))
    entry = tmp_path / "tune" / f"{key}.json"
    entry.parent.mkdir()
    entry.write_text("{not json")
    result = tune(spec)
    assert not result.cached and result.success and result.cache_path == str(entry)
    assert json.loads(entry.read_text())["key"] == key


def test_predict_accepts_profiles_and_paths(tmp_path):
    by_none = predict()
    spec = build_spec()
    assert by_none["legs_time_s"] == pytest.approx(
        evaluate(profile_params(BASE), spec)["legs_time_s"]
    )
    assert by_none["legs_time_s"] == pytest.approx(65.0, abs=1.0)  # 8 legs of ~8.1 s at 0.525 m/s
    assert len(by_none["leg_times_s"]) == 8
    assert predict(load_controller_profile())["legs_time_s"] == by_none["legs_time_s"]


def test_cli_writes_a_profile_that_round_trips(tmp_path):
    out = tmp_path / "tuned.toml"
    args = ["tune", "--out", str(out), "--cache-dir", str(tmp_path / "cache"), "--json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    profile = load_controller_profile(out)
    assert profile.model_dump(mode="json") == data["profile"]
    assert profile.name == "imav2013-tuned" and "imavctl tune" in profile.source
    sat = profile.saturations
    assert sat.vxy_max_mps == pytest.approx(sat.v_at_max_mps + sat.v_ct_max_mps)
    assert sat.yaw_rate_max_cmd * 1.75 <= 3.0 / (564.4 * 0.010) + 1e-9
    # untouched sections are the default's
    assert profile.altitude.model_dump() == load_controller_profile().altitude.model_dump()
    assert data["predicted_tuned"]["legs_time_s"] < data["predicted_default"]["legs_time_s"]
    again = runner.invoke(app, args[:-1])
    assert again.exit_code == 0, again.output
    assert "cache hit" in again.output and "Constraints" in again.output
    # simulated next to predicted, from two sim reports
    rep_d, rep_t = tmp_path / "d.json", tmp_path / "t.json"
    rep_d.write_text(
        json.dumps({"per_drone": [{"completion_time_s": 100.0, "rms_cross_track_m": 0.1}]})
    )
    rep_t.write_text(
        json.dumps({"per_drone": [{"completion_time_s": 80.0, "rms_cross_track_m": 0.1}]})
    )
    both = runner.invoke(app, [*args, "--sim-default", str(rep_d), "--sim-tuned", str(rep_t)])
    assert both.exit_code == 0, both.output
    rows = json.loads(both.stdout)["comparison"]
    assert rows[0]["simulated_change"] == pytest.approx(-0.2)
    assert rows[0]["predicted_change"] == pytest.approx(
        (data["predicted_tuned"]["legs_time_s"] - data["predicted_default"]["legs_time_s"])
        / data["predicted_default"]["legs_time_s"]
    )
    bad = runner.invoke(app, [*args, "--sim-default", str(tmp_path / "nope.json")])
    assert bad.exit_code == 2 and "nope.json" in bad.output


def test_cli_with_a_mission_uses_its_legs(tmp_path, root):
    out = tmp_path / "m.toml"
    result = runner.invoke(
        app,
        [
            "tune",
            "--mission",
            str(root / "missions" / "imav2013.imav"),
            "--out",
            str(out),
            "--no-cache",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["spec"]["legs_source"].startswith("mission")
    assert len(data["spec"]["legs"]) >= 8
    assert data["cached"] is False and out.exists()


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["--mission", "/nonexistent/x.imav"], 2, "x.imav"),
        (["--max-yaw-rate", "-1"], 2, "--max-yaw-rate"),
        (["--max-speed", "0.1"], 1, "feasible"),
        (["--base", "/nonexistent/p.toml"], 2, "p.toml"),
    ],
)
def test_cli_errors_are_reported_without_traceback(tmp_path, args, code, text):
    result = runner.invoke(app, ["tune", "--out", str(tmp_path / "o.toml"), "--no-cache", *args])
    assert result.exit_code == code, result.output
    assert text in result.output and "error" in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "o.toml").exists()


def test_compare_with_simulation_rows():
    from imavctl.tuning import compare_with_simulation

    pd = {"legs_time_s": 80.0, "rms_cross_track_m": 0.02}
    pt = {"legs_time_s": 60.0, "rms_cross_track_m": 0.015}
    sim_d = {
        "per_drone": [
            {"completion_time_s": 100.0, "rms_cross_track_m": 0.09},
            {"completion_time_s": 110.0, "rms_cross_track_m": 0.11},
        ]
    }
    sim_t = {"per_drone": [{"completion_time_s": 84.0, "rms_cross_track_m": 0.1}]}
    rows = compare_with_simulation(pd, pt, sim_d, sim_t)
    assert rows[0]["predicted_change"] == pytest.approx(-0.25)
    assert rows[0]["simulated_default"] == pytest.approx(105.0)
    assert rows[0]["simulated_change"] == pytest.approx(-0.2)
    assert rows[1]["simulated_change"] == pytest.approx(0.0)
    assert compare_with_simulation(pd, pt)[0]["simulated_change"] is None


def test_simulate_flies_both_profiles_and_reports_predicted_next_to_simulated(root, tmp_path):
    out = tmp_path / "tuned.toml"
    result = CliRunner().invoke(
        app,
        [
            "tune",
            "--mission",
            str(root / "examples" / "lab_short.imav"),
            "--out",
            str(out),
            "--simulate",
            "1",
            "--json",
            "--cache-dir",
            str(tmp_path / "cache"),
        ],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    time_row = next(r for r in doc["comparison"] if r["metric"] == "time s")
    assert time_row["simulated_default"] > 0 and time_row["simulated_tuned"] > 0
    assert time_row["simulated_change"] == pytest.approx(
        (time_row["simulated_tuned"] - time_row["simulated_default"])
        / time_row["simulated_default"]
    )
    for label in ("default", "tuned"):
        safety = doc["simulated_safety"][label]
        assert safety["runs"] == 1 and safety["collisions"] == 0 and safety["completed"] == 1
