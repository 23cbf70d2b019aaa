"""Trajectory controller and its profile: saturations, cascade, state machine, closed loop."""

from __future__ import annotations

import tomllib

import pytest
import tomli_w

from imavctl.agent.controller_profile import ControllerProfile, load_controller_profile
from imavctl.errors import ConfigError


def test_packaged_default_profile_equals_model_defaults_and_reference_numbers():
    profile = load_controller_profile(None)
    assert profile == ControllerProfile()
    sat = profile.saturations
    assert (sat.v_at_max_mps, sat.v_ct_max_mps, sat.vxy_max_mps) == (0.525, 0.175, 0.70)
    assert (sat.pitch_max_cmd, sat.roll_max_cmd, sat.yaw_rate_max_cmd, sat.climb_max_cmd) == (0.30, 0.30, 0.75, 1.0)
    assert (profile.speed.kp, profile.speed.ki, profile.speed.kd) == (0.322, 0.322, 0.0699)
    assert profile.altitude.kp == pytest.approx(0.665) and profile.altitude.kd == pytest.approx(0.175)
    assert profile.trajectory.checkpoint_clearance_m == 0.5


def test_profile_roundtrips_through_tomli_w(tmp_path):
    changed = ControllerProfile().model_copy(update={"name": "tuned"})
    path = tmp_path / "p.toml"
    path.write_text(tomli_w.dumps(changed.model_dump()), encoding="utf-8")
    assert load_controller_profile(path) == changed
    assert tomllib.loads(path.read_text())["saturations"]["v_at_max_mps"] == 0.525


def test_profile_unknown_key_names_the_key_path(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[saturations]\npitch_max_cmdd = 0.3\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_controller_profile(path)
    assert "saturations.pitch_max_cmdd" in str(info.value)
