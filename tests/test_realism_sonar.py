"""The ultrasonic altimeter's errors (sim/sonar.py): the floor's relief, the neighbours' pings,
the firmware's low-pass; off in ``ideal``."""

from __future__ import annotations

import numpy as np

from imavctl.sim.realism import SonarConfig, ideal_profile, real_profile
from imavctl.sim.sonar import Sonar


def _sonar(**over) -> Sonar:
    return Sonar(SonarConfig(**over), np.random.SeedSequence(7), 3)


def test_floor_relief_has_its_spread_and_is_the_same_floor_for_every_drone():
    sonar = _sonar(floor_std_m=0.04, crosstalk_prob=0.0, firmware_time_constant_s=0.0)
    xy = np.random.default_rng(1).uniform(-20, 20, (4000, 2))
    floor = np.array([sonar.floor_m(x, y) for x, y in xy])
    assert 0.03 < floor.std() < 0.05
    # drone 0 and drone 2 read the same floor at the same place (no crosstalk, no filter)
    a = sonar.error_m(0, 0.0, (1.0, 2.0, 1.5), [])
    b = sonar.error_m(2, 0.0, (1.0, 2.0, 1.5), [])
    assert a == b == -sonar.floor_m(1.0, 2.0)
    # another fleet size keeps the floor
    other = Sonar(SonarConfig(floor_std_m=0.04), np.random.SeedSequence(7), 5)
    assert other.floor_m(3.0, -1.0) == sonar.floor_m(3.0, -1.0)


def test_a_neighbour_in_range_shortens_readings_one_far_away_does_not():
    cfg = {"floor_std_m": 0.0, "crosstalk_prob": 0.5, "firmware_time_constant_s": 0.0}
    sonar = _sonar(**cfg)
    near = [sonar.error_m(0, k / 15, (0.0, 0.0, 1.5), [(1.0, 0.0, 1.5)]) for k in range(400)]
    assert all(e <= 0.0 and e >= 0.25 - 1.5 for e in near)
    assert 0.35 < np.mean(np.array(near) < 0.0) < 0.65
    far = _sonar(**cfg)
    assert all(
        far.error_m(0, k / 15, (0.0, 0.0, 1.5), [(5.0, 0.0, 1.5)]) == 0.0 for k in range(100)
    )


def test_the_firmware_filter_smooths_single_echoes():
    raw = _sonar(floor_std_m=0.0, crosstalk_prob=0.3, firmware_time_constant_s=0.0)
    smooth = _sonar(floor_std_m=0.0, crosstalk_prob=0.3, firmware_time_constant_s=0.3)
    ea = [raw.error_m(0, k / 15, (0.0, 0.0, 1.5), [(0.5, 0.0, 1.5)]) for k in range(600)]
    eb = [smooth.error_m(0, k / 15, (0.0, 0.0, 1.5), [(0.5, 0.0, 1.5)]) for k in range(600)]
    assert np.mean(ea) == np.mean(ea)  # finite
    assert np.std(eb) < 0.6 * np.std(ea)
    assert abs(np.mean(eb) - np.mean(ea)) < 0.05  # the same mean shortening, smoothed


def test_ideal_has_no_sonar_errors_and_real_has_them():
    assert not ideal_profile().sonar.enabled
    assert real_profile().sonar.enabled
