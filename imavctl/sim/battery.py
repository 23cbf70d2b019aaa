"""The battery of a simulated drone: charge, voltage sag under load, and the thrust it leaves.

With ``BatteryConfig.enabled`` ([ref §8.4]) the pack is a LiPo of ``cells`` cells: its
open-circuit voltage follows the charge (a typical LiPo discharge curve, ``OCV_CELL_V``), it
sags by ``I R`` under the load current, and the current is the hover current scaled by the load
(thrust^1.5 from momentum theory, plus the climb power) and by 1 / voltage (constant power).
The thrust the motors can give scales with the loaded voltage squared, so the thrust-to-weight
ratio falls over the flight: ``battery_tick`` returns it, and the dynamics cap the tilt
(``acos(1 / tw)``) and the upward acceleration (``(tw cos(tilt) - 1) g``) with it.

Without it (the ``ideal`` profile) the charge drains at the constant rates of ``SensorNoise``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from imavctl.jit import njit
from imavctl.sim.realism import BatteryConfig

OCV_SOC_PCT = np.array([0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0])
"""Charge (%) of the points of the open-circuit voltage curve ([ref §8.4])."""
OCV_CELL_V = np.array([3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.10, 4.20])
"""Open-circuit voltage of one LiPo cell at those charges (V; a typical discharge curve)."""

# Layout of battery_params (one float64 vector for the kernel).
(
    B_ON,
    B_CELLS,
    B_CAPACITY_AH,
    B_HOVER_CURRENT_A,
    B_RESISTANCE_OHM,
    B_TW_FULL,
    B_LOW_LAND_PCT,
    B_V_FULL_HOVER,
    B_INDUCED_MPS,
) = range(9)
N_BATTERY_PARAMS = 9


def battery_params(config: BatteryConfig, induced_speed_mps: float) -> NDArray[np.float64]:
    """The kernel's constants of ``config`` (``induced_speed_mps``: the rotor's hover induced
    speed, m/s, for the climb power)."""
    p = np.zeros(N_BATTERY_PARAMS)
    p[B_ON] = float(config.enabled)
    p[B_CELLS] = config.cells
    p[B_CAPACITY_AH] = config.capacity_mah / 1000.0
    p[B_HOVER_CURRENT_A] = config.hover_current_a
    p[B_RESISTANCE_OHM] = config.internal_resistance_ohm
    p[B_TW_FULL] = config.thrust_to_weight_full
    p[B_LOW_LAND_PCT] = config.low_battery_land_pct if config.enabled else 0.0
    p[B_V_FULL_HOVER] = (
        config.cells * float(OCV_CELL_V[-1])
        - config.hover_current_a * config.internal_resistance_ohm
    )
    p[B_INDUCED_MPS] = max(induced_speed_mps, 0.1)
    return p


@njit(inline="always")
def open_circuit_v(soc_pct, cells):
    """Pack open-circuit voltage (V) at ``soc_pct`` (%), linear between the curve's points."""
    soc = min(max(soc_pct, 0.0), 100.0)
    k = 0
    while k < OCV_SOC_PCT.shape[0] - 2 and soc > OCV_SOC_PCT[k + 1]:
        k += 1
    f = (soc - OCV_SOC_PCT[k]) / (OCV_SOC_PCT[k + 1] - OCV_SOC_PCT[k])
    return cells * (OCV_CELL_V[k] + f * (OCV_CELL_V[k + 1] - OCV_CELL_V[k]))


@njit(inline="always")
def battery_tick(bp, soc_pct, pitch, roll, vz, airborne, drain_factor, idle_pct_per_s, dt_s):
    """One tick of the pack: returns (charge after the tick %, thrust-to-weight ratio available,
    loaded voltage V). On the ground it drains at ``idle_pct_per_s`` (%/s)."""
    if not airborne:
        v = open_circuit_v(soc_pct, bp[B_CELLS])
        return max(soc_pct - idle_pct_per_s * drain_factor * dt_s, 0.0), bp[B_TW_FULL], v
    c = max(math.cos(pitch) * math.cos(roll), 0.2)
    load = (1.0 / c) ** 1.5 + max(vz, 0.0) / bp[B_INDUCED_MPS]
    i0 = bp[B_HOVER_CURRENT_A] * load
    v = max(open_circuit_v(soc_pct, bp[B_CELLS]) - i0 * bp[B_RESISTANCE_OHM], 0.1)
    current = i0 * bp[B_V_FULL_HOVER] / v
    soc = soc_pct - current / (bp[B_CAPACITY_AH] * 3600.0) * 100.0 * drain_factor * dt_s
    ratio = v / bp[B_V_FULL_HOVER]
    return max(soc, 0.0), bp[B_TW_FULL] * ratio * ratio, v
