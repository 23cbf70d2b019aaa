"""The air the simulated drones fly in: indoor drafts, gusts, downwash and ground effect.

``AirField`` turns an ``AirConfig`` ([ref §8.4]) and the sim seed into the constant arrays of
``air_tick``, the one compiled function that gives every drone's air velocity for one physics
tick (the dynamics kernel calls it once a tick):

- drafts: per axis a sum of ``modes`` travelling plane waves of the horizontal position and time,
  ``w_c = a_c sqrt(2/K) sum_k cos(k_ck . (x, y) - omega_ck t + phi_ck)``: standard deviation
  ``a_c``, bounded by ``a_c sqrt(2 K)``, smooth, the same for every drone at the same place;
- gusts: 1-cosine pulses of the whole hall's air, ``peak (1 - cos(2 pi s / T)) / 2`` over
  ``s in [0, T)``, at Poisson times drawn once (a table for ``GUST_HORIZON_S``);
- downwash: under each airborne neighbour, within its radius horizontally and ``depth_m``
  vertically, a downward flow ``v_i exp(-dz / L)``;
- ground effect: the extra upward acceleration ``g (1 / (1 - (R / 4 h)^2) - 1)`` (Cheeseman-
  Bennett), h limited to at least R / 2.

The output per drone is ``[wx, wy, wz, az]``: the air velocity (m/s, world frame) and an extra
vertical acceleration (m/s^2, the ground effect). Deterministic for a seed; drone i's air does not
depend on its index (only on where it is).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from imavctl.jit import njit
from imavctl.sim.realism import AirConfig

Array = NDArray[np.float64]

# Layout of AirField.params (one float64 vector for the kernel).
(
    P_DRAFT_ON,
    P_GUST_ON,
    P_GUST_DURATION_S,
    P_DOWNWASH_ON,
    P_INDUCED_MPS,
    P_DECAY_M,
    P_DEPTH_M,
    P_RADIUS_M,
    P_GROUND_ON,
    P_ROTOR_RADIUS_M,
    P_G_MPS2,
) = range(11)
N_PARAMS = 11

GUST_HORIZON_S = 4 * 3600.0  # gusts are drawn for this long (s); none after it

# Flight-mode codes of the dynamics kernel that are airborne (TAKING_OFF .. LANDING).
_AIRBORNE_MIN, _AIRBORNE_MAX = 1, 4


class AirArrays(NamedTuple):
    """What ``air_tick`` reads: the draft's waves (``draft_k`` (3, K, 2) wave vectors in rad/m,
    ``draft_omega`` and ``draft_phase`` (3, K) in rad/s and rad, ``draft_amp`` (3,) in m/s), the
    gust table (G, 4) ``[start_s, cos, sin, peak_mps]``, the gust cursor (1,) (its state) and
    ``params`` (the P_* layout)."""

    draft_k: Array
    draft_omega: Array
    draft_phase: Array
    draft_amp: Array
    gusts: Array
    cursor: NDArray[np.int64]
    params: Array


class AirField:
    """The constant arrays of ``air_tick`` for one run (``arrays``).

    Parameters
    ----------
    config : AirConfig
        Which effects and their figures; ``config.enabled`` False switches all of them off.
    seed : numpy.random.SeedSequence
        Draws the draft's directions, frequencies and phases and the gust table.
    drone_radius_m : float
        Downwash cylinder radius when the config gives none (m).
    g_mps2 : float
        Gravity (m/s^2).
    """

    def __init__(
        self,
        config: AirConfig,
        seed: np.random.SeedSequence,
        drone_radius_m: float,
        g_mps2: float = 9.81,
    ):
        self.config = config
        draft_ss, gust_ss = seed.spawn(2)
        on = config.enabled
        d = config.draft
        k_modes = d.modes
        rng = np.random.default_rng(draft_ss)
        heading = rng.uniform(0.0, 2.0 * math.pi, (3, k_modes))
        wavenumber = 2.0 * math.pi / d.length_scale_m * rng.uniform(0.5, 1.5, (3, k_modes))
        draft_k = np.ascontiguousarray(
            np.stack([wavenumber * np.cos(heading), wavenumber * np.sin(heading)], axis=-1)
        )
        draft_omega = 2.0 * math.pi / d.time_scale_s * rng.uniform(0.5, 1.5, (3, k_modes))
        draft_phase = rng.uniform(0.0, 2.0 * math.pi, (3, k_modes))
        std = np.array([1.0, 1.0, d.vertical_fraction]) * d.speed_std_mps
        draft_amp = std * math.sqrt(2.0 / k_modes)
        self.draft_bound_mps = std * math.sqrt(2.0 * k_modes)
        g = config.gusts
        rng = np.random.default_rng(gust_ss)
        rows: list[tuple[float, float, float, float]] = []
        if g.rate_per_min > 0.0:
            t = 0.0
            mean_gap_s = 60.0 / g.rate_per_min
            while len(rows) < 100_000:
                t += float(rng.exponential(mean_gap_s))
                if t >= GUST_HORIZON_S:
                    break
                angle = float(rng.uniform(0.0, 2.0 * math.pi))
                rows.append((t, math.cos(angle), math.sin(angle), g.peak_speed_mps))
        gusts = np.array(rows, dtype=np.float64).reshape(-1, 4)
        w = config.downwash
        p = np.zeros(N_PARAMS)
        p[P_DRAFT_ON] = float(on and d.enabled and d.speed_std_mps > 0.0)
        p[P_GUST_ON] = float(on and g.enabled and len(rows) > 0)
        p[P_GUST_DURATION_S] = g.duration_s
        p[P_DOWNWASH_ON] = float(on and w.enabled and w.induced_speed_mps > 0.0)
        p[P_INDUCED_MPS] = w.induced_speed_mps
        p[P_DECAY_M] = w.decay_length_m
        p[P_DEPTH_M] = w.depth_m
        p[P_RADIUS_M] = w.radius_m if w.radius_m is not None else drone_radius_m
        p[P_GROUND_ON] = float(on and config.ground_effect.enabled)
        p[P_ROTOR_RADIUS_M] = config.ground_effect.rotor_radius_m
        p[P_G_MPS2] = g_mps2
        self.enabled = bool(p[P_DRAFT_ON] or p[P_GUST_ON] or p[P_DOWNWASH_ON] or p[P_GROUND_ON])
        self.drag_rate_per_s = config.drag_rate_per_s if self.enabled else 0.0
        cursor = np.zeros(1, dtype=np.int64)  # first gust not yet over (air_tick's state)
        self.arrays = AirArrays(draft_k, draft_omega, draft_phase, draft_amp, gusts, cursor, p)


@njit
def air_tick(out, state, codes, t_s, air):
    """out[i] = drone i's ``[wx, wy, wz, az]`` at ``t_s``: air velocity (m/s, world) and the
    ground effect's extra vertical acceleration (m/s^2). state is the dynamics' (N, 12) array
    (x, y, z in columns 0-2), codes its flight modes, air the ``AirArrays``; air.cursor[0] (the
    first gust not yet over) is advanced as t_s grows (t_s must not decrease between calls
    sharing a cursor)."""
    p, gusts, cursor, draft_k = air.params, air.gusts, air.cursor, air.draft_k
    n = state.shape[0]
    gx = 0.0
    gy = 0.0
    if p[P_GUST_ON] > 0.0:
        duration = p[P_GUST_DURATION_S]
        k = cursor[0]
        while k < gusts.shape[0] and gusts[k, 0] + duration <= t_s:
            k += 1
        cursor[0] = k
        while k < gusts.shape[0] and gusts[k, 0] <= t_s:
            s = (t_s - gusts[k, 0]) / duration
            speed = gusts[k, 3] * 0.5 * (1.0 - math.cos(2.0 * math.pi * s))
            gx += speed * gusts[k, 1]
            gy += speed * gusts[k, 2]
            k += 1
    for i in range(n):
        x = state[i, 0]
        y = state[i, 1]
        z = state[i, 2]
        w0 = gx
        w1 = gy
        w2 = 0.0
        if p[P_DRAFT_ON] > 0.0:
            for c in range(3):
                acc = 0.0
                for m in range(draft_k.shape[1]):
                    acc += math.cos(
                        draft_k[c, m, 0] * x
                        + draft_k[c, m, 1] * y
                        - air.draft_omega[c, m] * t_s
                        + air.draft_phase[c, m]
                    )
                if c == 0:
                    w0 += air.draft_amp[0] * acc
                elif c == 1:
                    w1 += air.draft_amp[1] * acc
                else:
                    w2 += air.draft_amp[2] * acc
        if p[P_DOWNWASH_ON] > 0.0:
            r2 = p[P_RADIUS_M] * p[P_RADIUS_M]
            for j in range(n):
                if j == i or codes[j] < _AIRBORNE_MIN or codes[j] > _AIRBORNE_MAX:
                    continue
                dz = state[j, 2] - z
                if dz <= 0.0 or dz >= p[P_DEPTH_M]:
                    continue
                dx = state[j, 0] - x
                dy = state[j, 1] - y
                if dx * dx + dy * dy < r2:
                    w2 -= p[P_INDUCED_MPS] * math.exp(-dz / p[P_DECAY_M])
        az = 0.0
        if p[P_GROUND_ON] > 0.0 and _AIRBORNE_MIN <= codes[i] <= _AIRBORNE_MAX:
            rotor = p[P_ROTOR_RADIUS_M]
            h = max(z, 0.5 * rotor)
            q = rotor / (4.0 * h)
            az = p[P_G_MPS2] * (1.0 / (1.0 - q * q) - 1.0)
        out[i, 0] = w0
        out[i, 1] = w1
        out[i, 2] = w2
        out[i, 3] = az
