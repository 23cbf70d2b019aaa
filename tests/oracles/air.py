"""Textbook air velocities for the simulator's air (an oracle for tests, never production).

Written from the model's definition in docs/reference.md §8.4, one drone and one effect at a
time, with plain Python loops: drafts as a sum of travelling cosine waves, gusts as 1-cosine
pulses, the downwash of each airborne neighbour above within its radius, and the
Cheeseman-Bennett ground-effect ratio.
"""

from __future__ import annotations

import math


def draft(k_vectors, omegas, phases, amplitudes, x: float, y: float, t: float) -> list[float]:
    """[wx, wy, wz]: per axis c, amplitude_c * sum_m cos(k_cm . (x, y) - omega_cm t + phi_cm)."""
    out = []
    for c in range(3):
        total = 0.0
        for m in range(len(omegas[c])):
            kx, ky = k_vectors[c][m]
            total += math.cos(kx * x + ky * y - omegas[c][m] * t + phases[c][m])
        out.append(amplitudes[c] * total)
    return out


def gust(table, duration_s: float, t: float) -> tuple[float, float]:
    """Sum of the pulses active at t: peak (1 - cos(2 pi s / T)) / 2 along each gust's direction."""
    gx = gy = 0.0
    for t0, dx, dy, peak in table:
        if t0 <= t < t0 + duration_s:
            speed = peak * (1.0 - math.cos(2.0 * math.pi * (t - t0) / duration_s)) / 2.0
            gx += speed * dx
            gy += speed * dy
    return gx, gy


def downwash(me, others, radius_m, depth_m, induced_mps, decay_m) -> float:
    """Vertical air speed at ``me`` (x, y, z) from the airborne ``others`` (x, y, z) above it."""
    w = 0.0
    for x, y, z in others:
        dz = z - me[2]
        if 0.0 < dz < depth_m and math.hypot(x - me[0], y - me[1]) < radius_m:
            w -= induced_mps * math.exp(-dz / decay_m)
    return w


def ground_effect_acc(height_m: float, rotor_radius_m: float, g: float = 9.81) -> float:
    """g (T_IGE / T_OGE - 1), T_IGE / T_OGE = 1 / (1 - (R / 4h)^2), h at least R / 2."""
    h = max(height_m, rotor_radius_m / 2.0)
    return g * (1.0 / (1.0 - (rotor_radius_m / (4.0 * h)) ** 2) - 1.0)
