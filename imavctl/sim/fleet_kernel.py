"""The fleet physics kernel: every drone's identified model and scripted flight modes, tick by
tick, as one compiled function (``fleet_ticks``) over (N, ...) arrays, and its constants.

The model is the identified AR Drone 2.0 model of the original [ref §5.1], in our FLU/world frame:
pitch and roll follow first-order lags, yaw rate and vertical speed second-order responses (all
linear, integrated exactly with a zero-order hold, so step responses match the analytic ones at any
dt), and the horizontal speed obeys ``a = ktr (g R(yaw) [sin(pitch), -sin(roll)] - ki (|v|+ci) v)``.

Sign check (FLU, R = Rz Ry Rx): the thrust axis is R e_z; Ry(pitch) e_z = (sin(pitch), 0, cos(pitch)),
so pitch > 0 (nose down) pushes forward; Rx(roll) e_z = (0, -sin(roll), cos(roll)), so roll > 0
(right side down) pushes to -y body (right). The body vector is rotated into the world by Rz(yaw).

What each flight mode does, and the fleet's state the kernel advances, are in
imavctl/sim/dynamics.py (``FleetDynamics``, its only caller).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from imavctl.geometry import wrap_angle_k
from imavctl.jit import njit
from imavctl.platform.ardrone import (
    N_STATE,
    PITCH,
    ROLL,
    VX,
    VY,
    VZ,
    VZ_ACC,
    YAW,
    YAW_ACC,
    YAW_RATE,
    VehicleModel,
    X,
    Y,
    Z,
    first_order_zoh,
    second_order_zoh,
)
from imavctl.sim.air import AirArrays, air_tick
from imavctl.sim.battery import B_LOW_LAND_PCT, battery_tick

Array = NDArray[np.float64]

# State columns: the identified model's layout (imavctl.platform.ardrone); the linear block is
# the contiguous columns z .. yaw_acc.
# Reference inputs of the linear block (physical units, after gains and clamps).
U_PITCH, U_ROLL, U_YAW_RATE, U_VZ = range(4)

# Flight modes as small ints for the kernel (FleetDynamics.modes stays the list of FlightMode).
M_LANDED, M_TAKING_OFF, M_HOVERING, M_FLYING, M_LANDING, M_EMERGENCY = range(6)


class FleetParams(NamedTuple):
    """The constants of ``fleet_ticks`` (SI units), from the SimConfig and the tick length."""

    dt_s: float
    drift_decay: float  # hover drift (Ornstein-Uhlenbeck): decay per tick, then noise weights
    drift_vx_std: float
    drift_vy_std: float
    drift_yaw_rate_std: float
    hover_brake: float  # tilt reference (rad) per m/s of velocity error in the drone's own hover
    hover_altitude_gain_per_s: float
    tilt_max_rad: float
    yaw_rate_max_radps: float
    vz_max_mps: float
    altitude_max_m: float
    g_mps2: float
    ktr: float
    ki: float
    ci: float
    takeoff_speed_mps: float
    takeoff_height_m: float
    landing_speed_mps: float
    floor_hysteresis_m: float
    drain_flying_pct_per_min: float
    drain_idle_pct_per_min: float
    air_on: float  # 1.0: the air (sim/air.py) acts; 0.0: still air, the kernel skips it
    air_drag_rate_per_s: float
    battery_on: float  # 1.0: the LiPo model (sim/battery.py); 0.0: constant drain rates


class FleetArrays(NamedTuple):
    """The fleet's arrays ``fleet_ticks`` advances in place or reads, one row per drone."""

    state: Array  # (N, 12) the true state (platform layout)
    codes: NDArray[np.int64]  # (N,) flight modes M_*
    ref_fly: Array  # (N, 4) clamped references of the last command
    z_hold: Array  # (N,) hover altitude (m)
    drift: Array  # (N, 3) hover set-point: vx, vy (world, m/s), yaw rate (rad/s)
    noise: Array  # (N, B, 3) unit normals of the hover drift, used in turn
    move_after_takeoff: NDArray[np.int64]  # (N,) 1: FLYING once the take-off ends
    on_floor: NDArray[np.int64]  # (N,) 1 while touching the floor
    floor_contacts: NDArray[np.int64]  # (N,) floor contacts counted
    battery_pct: Array  # (N,) charge (%)
    drain_factor: Array  # (N,) battery drain multiplier
    thrust_to_weight: Array  # (N,) the pack's thrust-to-weight ratio (battery model)
    air_out: Array  # (N, 4) scratch: the tick's air (sim/air.py)
    hist: Array  # (L, N, 14) ring buffer of each tick's end: state, mode code, charge


# FleetParams as a one-record structured array for the kernel: fields by name there too, and a
# call types it by its dtype (a 24-field tuple argument is typed field by field on every call).
_PARAMS_DTYPE = np.dtype([(name, np.float64) for name in FleetParams._fields])


def params_record(params: FleetParams) -> NDArray[np.void]:
    """The FleetParams as the one-record array ``fleet_ticks`` takes."""
    return np.array([tuple(params)], dtype=_PARAMS_DTYPE)


def linear_block(model: VehicleModel, dt_s: float) -> tuple[Array, Array]:
    """(A 8x8, B 8x4) with ``lin1 = A lin0 + B u`` for lin = state[Z : YAW_ACC + 1], u the references."""
    a = np.zeros((8, 8))
    b = np.zeros((8, 4))
    o = Z  # offset of the block in the state
    ap = first_order_zoh(model.pitch_pole_per_s, dt_s)
    ar = first_order_zoh(model.roll_pole_per_s, dt_s)
    a[PITCH - o, PITCH - o], b[PITCH - o, U_PITCH] = ap, 1.0 - ap
    a[ROLL - o, ROLL - o], b[ROLL - o, U_ROLL] = ar, 1.0 - ar
    for q, y, yd, u, (wn, zeta) in (
        (YAW, YAW_RATE, YAW_ACC, U_YAW_RATE, model.yaw_rate_wn_zeta),
        (Z, VZ, VZ_ACC, U_VZ, model.climb_wn_zeta),
    ):
        p00, p01, p10, p11, g0, g1, qy, qyd, qr = second_order_zoh(wn, zeta, dt_s)
        q, y, yd = q - o, y - o, yd - o
        a[y, y], a[y, yd], a[yd, y], a[yd, yd] = p00, p01, p10, p11
        b[y, u], b[yd, u] = g0, g1
        a[q, q], a[q, y], a[q, yd], b[q, u] = 1.0, qy, qyd, qr
    return a, b


@njit(inline="always")
def _drift_tick(drift, noise, i, k, p):
    """One tick of drone i's hover set-point drift [vx, vy, yaw rate] (Ornstein-Uhlenbeck), with
    the unit normals noise[i, k]."""
    drift[i, 0] = drift[i, 0] * p.drift_decay + noise[i, k, 0] * p.drift_vx_std
    drift[i, 1] = drift[i, 1] * p.drift_decay + noise[i, k, 1] * p.drift_vy_std
    drift[i, 2] = drift[i, 2] * p.drift_decay + noise[i, k, 2] * p.drift_yaw_rate_std


@njit(inline="always")
def _tick_references(u, s, mode, ref_fly, drift, z_hold, i, p, tilt_max_rad):
    """u = drone i's references of the tick [pitch, roll rad, yaw rate rad/s, vz m/s], clamped
    (tilt to ``tilt_max_rad``): the last command's while FLYING, else its own hover (brake to the
    drift velocity, hold z_hold[i])."""
    if mode == M_FLYING:
        for c in range(4):
            u[c] = ref_fly[i, c]
    else:
        cy, sy = math.cos(s[YAW]), math.sin(s[YAW])
        dx, dy = drift[i, 0] - s[VX], drift[i, 1] - s[VY]  # velocity error, world frame
        forward = dx * cy - dy * -sy
        left = dx * -sy + dy * cy
        u[U_PITCH] = forward * p.hover_brake
        u[U_ROLL] = -left * p.hover_brake
        u[U_YAW_RATE] = drift[i, 2]
        u[U_VZ] = (z_hold[i] - s[Z]) * p.hover_altitude_gain_per_s
    u[U_PITCH] = min(max(u[U_PITCH], -tilt_max_rad), tilt_max_rad)
    u[U_ROLL] = min(max(u[U_ROLL], -tilt_max_rad), tilt_max_rad)
    u[U_YAW_RATE] = min(max(u[U_YAW_RATE], -p.yaw_rate_max_radps), p.yaw_rate_max_radps)
    u[U_VZ] = min(max(u[U_VZ], -p.vz_max_mps), p.vz_max_mps)
    u[U_VZ] = min(u[U_VZ], 2.0 * (p.altitude_max_m - s[Z]))  # soft ceiling


@njit(inline="always")
def _model_tick(s, prev, u, a_t, b_t, p, air, up_acc_max):
    """The identified model over one tick from ``prev`` (the state at the tick's start; s starts
    equal to it) driven by u. Horizontal: explicit in attitude, semi-implicit in position; the
    linear channels (z .. yaw_acc) by the exact ZOH step ``lin1 = A lin0 + B u`` (a_t = A^T,
    b_t = B^T), with the vertical speed and yaw rate capped at the driver's limits.

    With the air on (p.air_on), air = [wx, wy, wz, az]: the drag acts on the speed relative to
    the air, and the vertical air speed (through the drag rate) and az push the vertical speed.
    up_acc_max caps the vertical speed's rise over the tick (m/s^2; the battery's thrust margin,
    inf without it)."""
    cy, sy = math.cos(s[YAW]), math.sin(s[YAW])
    vx, vy = s[VX], s[VY]
    af, al = math.sin(s[PITCH]) * p.g_mps2, math.sin(s[ROLL]) * -p.g_mps2  # body forward, left
    ax, ay = af * cy - al * sy, af * sy + al * cy
    ktr_dt = p.ktr * p.dt_s
    if p.air_on > 0.0:
        rvx, rvy = vx - air[0], vy - air[1]  # airspeed
        drag = (math.hypot(rvx, rvy) + p.ci) * p.ki
        vx += (ax - drag * rvx) * ktr_dt
        vy += (ay - drag * rvy) * ktr_dt
    else:
        drag = (math.hypot(vx, vy) + p.ci) * p.ki
        vx += (ax - drag * vx) * ktr_dt
        vy += (ay - drag * vy) * ktr_dt
    s[VX], s[VY] = vx, vy
    s[X] += p.dt_s * vx
    s[Y] += p.dt_s * vy
    for j in range(8):
        acc_a = 0.0
        for r in range(8):
            acc_a += prev[Z + r] * a_t[r, j]
        acc_b = 0.0
        for r in range(4):
            acc_b += u[r] * b_t[r, j]
        s[Z + j] = acc_a + acc_b
    if p.air_on > 0.0:
        s[VZ] += (p.air_drag_rate_per_s * air[2] + air[3]) * p.dt_s
    if s[VZ] > prev[VZ] + up_acc_max * p.dt_s:  # not enough thrust left to accelerate so
        s[VZ] = prev[VZ] + up_acc_max * p.dt_s
        s[VZ_ACC] = min(s[VZ_ACC], up_acc_max)
    s[VZ] = min(max(s[VZ], -p.vz_max_mps), p.vz_max_mps)
    s[YAW_RATE] = min(max(s[YAW_RATE], -p.yaw_rate_max_radps), p.yaw_rate_max_radps)
    s[YAW] = wrap_angle_k(s[YAW])


@njit(inline="always")
def _scripted_modes_tick(s, prev, mode, move_after_takeoff, p, air):
    """What LANDED, TAKING_OFF, LANDING and EMERGENCY do to the tick's state instead of (or after)
    the model; returns the mode after the tick. With the air on, the ground effect (air[3])
    slows the landing's descent by the thrust ratio it gives."""
    dt = p.dt_s
    if mode == M_LANDED:
        for c in range(N_STATE):
            s[c] = prev[c]
    elif mode == M_TAKING_OFF:  # linear climb to the take-off height
        z = prev[Z] + p.takeoff_speed_mps * dt
        s[VZ_ACC] = 0.0
        if z >= p.takeoff_height_m:
            s[Z], s[VZ] = p.takeoff_height_m, 0.0
            return M_FLYING if move_after_takeoff else M_HOVERING
        s[Z], s[VZ] = z, p.takeoff_speed_mps
    elif mode == M_LANDING:  # linear descent to the floor
        speed = p.landing_speed_mps
        if p.air_on > 0.0:
            speed /= 1.0 + air[3] / p.g_mps2
        z = prev[Z] - speed * dt
        s[VZ_ACC] = 0.0
        if z <= 0.0:
            for c in range(Z, N_STATE):
                if c != YAW:
                    s[c] = 0.0
            return M_LANDED
        s[Z], s[VZ] = z, -speed
    elif mode == M_EMERGENCY:  # motors cut: free fall keeping the horizontal speed
        for c in range(N_STATE):
            s[c] = prev[c]
        if s[Z] > 0.0:
            s[VZ] -= p.g_mps2 * dt
            s[VZ_ACC] = -p.g_mps2
            s[X] += s[VX] * dt
            s[Y] += s[VY] * dt
            s[Z] += s[VZ] * dt
        if s[Z] <= 0.0:
            s[Z] = 0.0
            for c in range(VZ, N_STATE):
                s[c] = 0.0
    return mode


@njit
def fleet_ticks(fleet_arrays, noise_k, n_ticks, a_t, b_t, params, t0_s, air_arrays, bp, hist_k):
    """``n_ticks`` physics ticks of every drone.

    The fleet's arrays (``FleetArrays``) are advanced in place: state and codes, with z_hold,
    drift, on_floor / floor_contacts and battery_pct; hover noise rows noise[i, noise_k + t] are
    used in turn; params holds the FleetParams (one record). The air (sim/air.py: its
    ``AirArrays``, the tick's air in air_out) acts when params.air_on, from the clock t0_s at the
    first tick (advanced by dt a tick, as World.step does); the battery model (sim/battery.py,
    constants bp, thrust_to_weight out) when params.battery_on. Each tick's end state, mode code
    and charge go to the ring buffer hist, row (hist_k + t) % L. Returns 1 if any flight mode
    changed, 2 added if a floor contact was counted (the caller then syncs its Python lists).
    """
    # Both array sets cross the call as plain tuples and are named here: numba types a
    # NamedTuple argument field by field in Python on every call (about 0.5 us a field), a plain
    # tuple of arrays on its fast path.
    fleet, air = FleetArrays(*fleet_arrays), AirArrays(*air_arrays)
    p = params[0]
    state, codes, hist = fleet.state, fleet.codes, fleet.hist
    on_floor, battery_pct, tw = fleet.on_floor, fleet.battery_pct, fleet.thrust_to_weight
    changed = 0
    prev = np.empty(N_STATE)
    u = np.empty(4)
    n_hist = hist.shape[0]
    t_s = t0_s
    idle_pct_per_s = p.drain_idle_pct_per_min / 60.0
    for t in range(n_ticks):
        if p.air_on > 0.0:
            air_tick(fleet.air_out, state, codes, t_s, air)
        for i in range(state.shape[0]):
            s = state[i]
            mode0 = codes[i]  # the mode at the start of the tick selects the branches
            for c in range(N_STATE):
                prev[c] = s[c]
            tilt_max = p.tilt_max_rad
            up_acc_max = math.inf
            if p.battery_on > 0.0:  # the thrust margin the pack still gives
                tw_i = tw[i]
                tilt_max = min(tilt_max, math.acos(1.0 / tw_i) if tw_i > 1.0 else 0.0)
                up_acc_max = (tw_i * math.cos(s[PITCH]) * math.cos(s[ROLL]) - 1.0) * p.g_mps2
            _drift_tick(fleet.drift, fleet.noise, i, noise_k + t, p)
            _tick_references(u, s, mode0, fleet.ref_fly, fleet.drift, fleet.z_hold, i, p, tilt_max)
            air_i = fleet.air_out[i]
            _model_tick(s, prev, u, a_t, b_t, p, air_i, up_acc_max)
            mode = _scripted_modes_tick(s, prev, mode0, fleet.move_after_takeoff[i], p, air_i)
            if mode != mode0:
                codes[i] = mode
                if mode0 == M_TAKING_OFF:
                    fleet.z_hold[i] = p.takeoff_height_m
                changed |= 1
            if s[Z] < 0.0:  # a floor contact (only FLYING/HOVERING can get here)
                s[Z] = 0.0
                s[VZ] = max(0.0, s[VZ])
                s[VZ_ACC] = 0.0
                if not on_floor[i]:  # a new contact, not the same one grinding on
                    fleet.floor_contacts[i] += 1
                    on_floor[i] = 1
                    changed |= 2
            if on_floor[i] and s[Z] > p.floor_hysteresis_m:
                on_floor[i] = 0
            airborne0 = mode0 in (M_TAKING_OFF, M_HOVERING, M_FLYING, M_LANDING)
            low_pct = 0.0
            if p.battery_on > 0.0:
                battery_pct[i], tw[i], _ = battery_tick(
                    bp,
                    battery_pct[i],
                    prev[PITCH],
                    prev[ROLL],
                    prev[VZ],
                    airborne0,
                    fleet.drain_factor[i],
                    idle_pct_per_s,
                    p.dt_s,
                )
                low_pct = bp[B_LOW_LAND_PCT]
            else:
                per_min = p.drain_flying_pct_per_min if airborne0 else p.drain_idle_pct_per_min
                b = battery_pct[i] - per_min / 60.0 * fleet.drain_factor[i] * p.dt_s
                battery_pct[i] = max(b, 0.0)
            if (
                airborne0
                and battery_pct[i] <= low_pct
                and mode in (M_TAKING_OFF, M_HOVERING, M_FLYING)
            ):  # empty, or at the firmware's low-battery level: it lands by itself
                codes[i] = M_LANDING
                changed |= 1
            row = hist[(hist_k + t) % n_hist, i]
            for c in range(N_STATE):
                row[c] = s[c]
            row[N_STATE] = codes[i]
            row[N_STATE + 1] = battery_pct[i]
        t_s += p.dt_s
    return changed
