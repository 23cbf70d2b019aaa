"""The ultrasonic altimeter's errors beyond white noise: the floor under the beam, the other
drones' pings, and the firmware's filtering of what it hears.

The AR Drone's navdata altitude is the firmware's estimate from a downward ultrasonic range
finder (and, higher up, a barometer), so it is the height above whatever the beam hits, not
above a flat floor ([ref §8.4]). ``Sonar`` turns a ``SonarConfig`` and the sim seed into the
error added to the true height of each navdata sample:

- floor clutter: the floor's relief under the beam (mats, cables, tape, the pads), a smooth
  random height field ``f(x, y)`` of standard deviation ``floor_std_m`` over
  ``floor_length_m``, the same floor for every drone; the sonar reads ``z - f``;
- crosstalk: each airborne neighbour within ``crosstalk_range_m`` horizontally is heard with
  probability ``crosstalk_prob`` per sample; its ping, not the drone's own echo, ends the
  measurement, so the reading is shorter than the true height, uniformly between
  ``min_range_m`` and it (the paper names this interference as what sets the drones' safety
  distance, [ref §2.6]);
- the firmware: the navdata reports a filtered altitude, not single echoes; the error reaches
  the navdata through a first-order low-pass of time constant ``firmware_time_constant_s``.

Deterministic for a seed; each drone draws its crosstalk from its own stream.
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.sim.realism import SonarConfig


class Sonar:
    """The altimeter errors of one run's drones (see the module docstring).

    Parameters
    ----------
    config : SonarConfig
        Which errors and their figures.
    seed : numpy.random.SeedSequence
        Draws the floor's relief and each drone's crosstalk stream.
    n_drones : int
        Drones in the run.
    """

    def __init__(self, config: SonarConfig, seed: np.random.SeedSequence, n_drones: int):
        self.config = config
        floor_ss, *drone_ss = seed.spawn(n_drones + 1)
        rng = np.random.default_rng(floor_ss)
        modes = 8
        heading = rng.uniform(0.0, 2.0 * math.pi, modes)
        wavenumber = 2.0 * math.pi / config.floor_length_m * rng.uniform(0.5, 1.5, modes)
        self._kx = (wavenumber * np.cos(heading)).tolist()
        self._ky = (wavenumber * np.sin(heading)).tolist()
        self._phase = rng.uniform(0.0, 2.0 * math.pi, modes).tolist()
        self._floor_amp = config.floor_std_m * math.sqrt(2.0 / modes)
        self._rngs = [np.random.default_rng(s) for s in drone_ss]
        self._filtered = [0.0] * n_drones
        self._last_s: list[float | None] = [None] * n_drones

    def floor_m(self, x: float, y: float) -> float:
        """The floor's height (m) under the beam at (x, y)."""
        if self._floor_amp == 0.0:
            return 0.0
        acc = 0.0
        for kx, ky, phase in zip(self._kx, self._ky, self._phase):
            acc += math.cos(kx * x + ky * y + phase)
        return self._floor_amp * acc

    def error_m(
        self, i: int, t_s: float, xyz: tuple[float, float, float], neighbours_xyz: list
    ) -> float:
        """The error (m) of drone i's navdata altitude at ``t_s`` over the true height
        ``xyz[2]``; ``neighbours_xyz`` are the other airborne drones' positions."""
        cfg = self.config
        x, y, z = xyz
        raw = -self.floor_m(x, y)
        if cfg.crosstalk_prob > 0.0 and z > cfg.min_range_m:
            rng = self._rngs[i]
            r2 = cfg.crosstalk_range_m * cfg.crosstalk_range_m
            for nx, ny, _ in neighbours_xyz:
                if (nx - x) ** 2 + (ny - y) ** 2 < r2 and rng.random() < cfg.crosstalk_prob:
                    heard = cfg.min_range_m + rng.random() * (z - cfg.min_range_m)
                    raw = min(raw, heard - z)
        last = self._last_s[i]
        self._last_s[i] = t_s
        tau = cfg.firmware_time_constant_s
        if last is None or tau <= 0.0:
            self._filtered[i] = raw
        else:
            alpha = 1.0 - math.exp(-max(t_s - last, 0.0) / tau)
            self._filtered[i] += alpha * (raw - self._filtered[i])
        return self._filtered[i]
