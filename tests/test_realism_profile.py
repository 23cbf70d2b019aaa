"""The realism profile (imavctl/sim/realism.py): built-in profiles, TOML overrides, key-path errors."""

from __future__ import annotations

import math

import pytest

from imavctl.errors import ConfigError, UsageError
from imavctl.sim.realism import (
    PLATFORM_DELAYS,
    ideal_profile,
    load_realism,
    real_profile,
)


def test_ideal_switches_every_effect_off():
    p = ideal_profile()
    assert p.name == "ideal"
    assert not (p.delays.enabled or p.air.enabled or p.battery.enabled or p.camera.enabled)
    assert p.delay_s("command") == 0.0 and p.delay_s("video") == 0.0


def test_real_has_the_platform_figures():
    p = real_profile()
    assert p.name == "real" and p.delays.enabled
    assert p.delay_s("command") == PLATFORM_DELAYS["ardrone2"].command_uplink_s
    tello = real_profile("tello")
    assert tello.delay_s("video") == PLATFORM_DELAYS["tello"].video_s
    assert tello.battery.low_battery_land_pct < p.battery.low_battery_land_pct
    assert load_realism("real") == p and load_realism("ideal") == ideal_profile()


def test_downwash_speed_is_the_momentum_theory_figure():
    # sqrt(m g / (2 rho A)): 0.42 kg, four 0.1 m rotors, air 1.2 kg/m^3 (the field's description)
    area_m2 = 4 * math.pi * 0.1**2
    assert math.sqrt(0.42 * 9.81 / (2.0 * 1.2 * area_m2)) == pytest.approx(
        real_profile().air.downwash.induced_speed_mps, abs=0.05
    )


def test_toml_overrides_one_effect(tmp_path):
    f = tmp_path / "no-gusts.toml"
    f.write_text("[air.gusts]\nenabled = false\n[delays]\nvideo_s = 0.2\n")
    p = load_realism(f)
    assert p.name == "no-gusts"
    assert not p.air.gusts.enabled and p.air.draft.enabled and p.air.enabled
    assert p.delays.video_s == 0.2 and p.delays.navdata_s == real_profile().delays.navdata_s
    g = tmp_path / "only-delays.toml"
    g.write_text('base = "ideal"\n[delays]\nenabled = true\n')
    q = load_realism(g)
    assert q.delays.enabled and not q.air.enabled and not q.battery.enabled


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[air.gusts]\nrate_per_min = -1\n", "air.gusts.rate_per_min"),
        ("[air.draft]\nspeed_stdev = 0.1\n", "air.draft.speed_stdev"),
        ("[battery]\ncells = 'three'\n", "battery.cells"),
        ('base = "windy"\n', "base"),
    ],
)
def test_errors_name_the_key_path(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_realism(f)
    assert key in str(info.value)


def test_unknown_name_is_a_clear_error():
    with pytest.raises(UsageError, match="ideal, real"):
        load_realism("realistic")
