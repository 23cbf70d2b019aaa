"""Quadrotor dynamics of every drone, stepped together as one (N, 12) array, plus the flight modes.

The model is the identified AR Drone 2.0 model of the original (ref 6.2), in our FLU/world frame:
pitch and roll follow first-order lags, yaw rate and vertical speed second-order responses (all
linear, integrated exactly with a zero-order hold, so step responses match the analytic ones at any
dt), and the horizontal speed obeys ``a = ktr (g R(yaw) [sin(pitch), -sin(roll)] - ki (|v|+ci) v)``.

Sign check (FLU, R = Rz Ry Rx): the thrust axis is R e_z; Ry(pitch) e_z = (sin(pitch), 0, cos(pitch)),
so pitch > 0 (nose down) pushes forward; Rx(roll) e_z = (0, -sin(roll), cos(roll)), so roll > 0
(right side down) pushes to -y body (right). The body vector is rotated into the world by Rz(yaw).

Flight modes (ref 8.1, with our additions marked):
- LANDED: frozen on the floor (z 0, no attitude, no speed).
- TAKING_OFF: linear climb to takeoff_height_m in takeoff_duration_s, then HOVERING (FLYING if MOVE
  arrived meanwhile; HOVER cancels that).
- HOVERING: the drone's own hover: an internal velocity loop (through the same model) brakes to a
  slowly wandering drift velocity and holds the altitude where the hover began. Not frozen (ours).
- FLYING: the model driven by the last DroneCommand, from the current state. References are
  clamped to the driver limits, and the vertical speed and yaw rate themselves are capped there.
- LANDING: descends at landing_speed_mps (horizontal: the hover loop), LANDED at the floor.
- EMERGENCY (any mode, ours): motors cut, free fall keeping the horizontal speed, stops at the
  floor. RESET clears it once on the floor (-> LANDED); RESET is ignored in other modes.
- Battery empty while airborne (ours): LANDING; take-off is refused with an empty battery.
Commands are stored whenever they arrive but only act in FLYING. Touching the floor in FLYING or
HOVERING clamps z at 0 and counts a floor contact (a hard landing); walls are not modelled here.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from imavctl.geometry import wrap_angles
from imavctl.jit import njit, warmup
from imavctl.messages import DroneCommand, FlightMode, ModeCommand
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
from imavctl.sim.config import SimConfig

Array = NDArray[np.float64]

# State columns: the identified model's layout (imavctl.platform.ardrone).
LIN = slice(Z, YAW_ACC + 1)
# Reference inputs of the linear block (physical units, after gains and clamps).
U_PITCH, U_ROLL, U_YAW_RATE, U_VZ = range(4)

AIRBORNE = frozenset(
    {FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING, FlightMode.LANDING}
)
_AUTO_LAND = frozenset({FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING})
_HOVER_LOOP = frozenset({FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.LANDING})

# Flight modes as small ints for the kernel (FleetDynamics.modes stays the list of FlightMode).
M_LANDED, M_TAKING_OFF, M_HOVERING, M_FLYING, M_LANDING, M_EMERGENCY = range(6)
_MODE_CODE = {
    FlightMode.LANDED: M_LANDED,
    FlightMode.TAKING_OFF: M_TAKING_OFF,
    FlightMode.HOVERING: M_HOVERING,
    FlightMode.FLYING: M_FLYING,
    FlightMode.LANDING: M_LANDING,
    FlightMode.EMERGENCY: M_EMERGENCY,
}
_CODE_MODE = {code: mode for mode, code in _MODE_CODE.items()}
# Layout of the kernel's parameter vector (FleetDynamics._params).
(
    P_DT,
    P_OU_A,
    P_OU_B0,
    P_OU_B1,
    P_OU_B2,
    P_KBRAKE,
    P_ALT_GAIN,
    P_TILT_MAX,
    P_YAW_RATE_MAX,
    P_VZ_MAX,
    P_ALT_MAX,
    P_G,
    P_KTR,
    P_KI,
    P_CI,
    P_TAKEOFF_SPEED,
    P_TAKEOFF_HEIGHT,
    P_LANDING_SPEED,
    P_FLOOR_HYST,
    P_DRAIN_FLYING,
    P_DRAIN_IDLE,
) = range(21)
N_PARAMS = 21


def linear_block(model: VehicleModel, dt_s: float) -> tuple[Array, Array]:
    """(A 8x8, B 8x4) with ``lin1 = A lin0 + B u`` for lin = state[LIN] and u the references."""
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


def _clip(v: float, m: float) -> float:
    return -m if v < -m else (m if v > m else v)


def _unit(v: float) -> float:
    return -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)


def command_to_reference(
    model: VehicleModel, limits, cmd: DroneCommand
) -> tuple[float, float, float, float]:
    """Normalized command -> clamped physical references (pitch, roll rad; yaw rate rad/s; vz m/s)."""
    return _references(_reference_gains(model, limits), cmd)


def _reference_gains(model: VehicleModel, limits) -> tuple[float, ...]:
    """(gain, limit) per channel, flattened: what _references needs, read once from the config."""
    tilt = limits.euler_angle_max_rad
    return (
        model.pitch_rad_per_cmd,
        tilt,
        model.roll_rad_per_cmd,
        tilt,
        model.yaw_rate_radps_per_cmd,
        limits.control_yaw_radps,
        model.climb_gain_mps,
        limits.control_vz_max_mps,
    )


def _references(gains: tuple[float, ...], cmd: DroneCommand) -> tuple[float, float, float, float]:
    kp, mp, kr, mr, ky, my, kc, mc = gains
    return (
        _clip(kp * _unit(cmd.pitch_cmd), mp),
        _clip(kr * _unit(cmd.roll_cmd), mr),
        _clip(ky * _unit(cmd.yaw_rate_cmd), my),
        _clip(kc * _unit(cmd.climb_rate_cmd), mc),
    )


@njit
def _fleet_ticks(
    state,
    codes,
    ref_fly,
    z_hold,
    drift,
    noise,
    noise_k,
    n_ticks,
    a_t,
    b_t,
    params,
    on_floor,
    floor_contacts,
    battery_pct,
    drain_factor,
    move_after_takeoff,
):
    """``n_ticks`` physics ticks of every drone (FleetDynamics.step_numpy, the reference, is one).

    Drone by drone and tick by tick it does what the numpy step does for the fleet, mode
    transitions included (codes, z_hold and the LANDED reset are updated here, as ``_enter`` does);
    hover noise rows noise[:, noise_k + t] are used in turn. Returns 1 if any flight mode changed,
    2 added if a floor contact was counted (the caller then syncs its Python lists).
    """
    n = state.shape[0]
    dt = params[P_DT]
    ou_a = params[P_OU_A]
    kbrake = params[P_KBRAKE]
    tilt_max = params[P_TILT_MAX]
    yaw_rate_max = params[P_YAW_RATE_MAX]
    vz_max = params[P_VZ_MAX]
    g = params[P_G]
    ktr_dt = params[P_KTR] * dt
    two_pi = 2.0 * math.pi
    changed = 0
    prev = np.empty(N_STATE)
    lin = np.empty(8)
    u = np.empty(4)
    for t in range(n_ticks):
        k = noise_k + t
        for i in range(n):
            s = state[i]
            mode0 = codes[i]  # the mode at the start of the tick selects the branches
            for c in range(N_STATE):
                prev[c] = s[c]
            for c in range(3):
                drift[i, c] = drift[i, c] * ou_a + noise[i, k, c] * params[P_OU_B0 + c]
            cy, sy = math.cos(s[YAW]), math.sin(s[YAW])
            vx, vy = s[VX], s[VY]
            if mode0 == M_FLYING:
                for c in range(4):
                    u[c] = ref_fly[i, c]
            else:
                # hover loop: brake to the drift velocity (body frame: forward, left), hold altitude
                dx, dy = drift[i, 0] - vx, drift[i, 1] - vy
                forward = dx * cy - dy * -sy
                left = dx * -sy + dy * cy
                u[U_PITCH] = forward * kbrake
                u[U_ROLL] = -left * kbrake
                u[U_YAW_RATE] = drift[i, 2]
                u[U_VZ] = (z_hold[i] - s[Z]) * params[P_ALT_GAIN]
            u[U_PITCH] = min(max(u[U_PITCH], -tilt_max), tilt_max)
            u[U_ROLL] = min(max(u[U_ROLL], -tilt_max), tilt_max)
            u[U_YAW_RATE] = min(max(u[U_YAW_RATE], -yaw_rate_max), yaw_rate_max)
            u[U_VZ] = min(max(u[U_VZ], -vz_max), vz_max)
            u[U_VZ] = min(u[U_VZ], 2.0 * (params[P_ALT_MAX] - s[Z]))
            # horizontal: explicit in attitude, semi-implicit in position
            af, al = math.sin(s[PITCH]) * g, math.sin(s[ROLL]) * -g
            ax, ay = af * cy - al * sy, af * sy + al * cy
            drag = (math.hypot(vx, vy) + params[P_CI]) * params[P_KI]
            vx += (ax - drag * vx) * ktr_dt
            vy += (ay - drag * vy) * ktr_dt
            s[VX], s[VY] = vx, vy
            s[X] += dt * vx
            s[Y] += dt * vy
            for r in range(8):
                lin[r] = prev[Z + r]
            for j in range(8):
                acc_a = 0.0
                for r in range(8):
                    acc_a += lin[r] * a_t[r, j]
                acc_b = 0.0
                for r in range(4):
                    acc_b += u[r] * b_t[r, j]
                s[Z + j] = acc_a + acc_b
            s[VZ] = min(max(s[VZ], -vz_max), vz_max)
            s[YAW_RATE] = min(max(s[YAW_RATE], -yaw_rate_max), yaw_rate_max)
            s[YAW] = (s[YAW] + math.pi) % two_pi - math.pi  # float % as np.mod: the divisor's sign

            if mode0 == M_LANDED:
                for c in range(N_STATE):
                    s[c] = prev[c]
            elif mode0 == M_TAKING_OFF:
                h = params[P_TAKEOFF_HEIGHT]
                z = prev[Z] + params[P_TAKEOFF_SPEED] * dt
                s[VZ_ACC] = 0.0
                if z >= h:
                    s[Z], s[VZ] = h, 0.0
                    codes[i] = M_FLYING if move_after_takeoff[i] else M_HOVERING
                    z_hold[i] = h
                    changed |= 1
                else:
                    s[Z], s[VZ] = z, params[P_TAKEOFF_SPEED]
            elif mode0 == M_LANDING:
                v = params[P_LANDING_SPEED]
                z = prev[Z] - v * dt
                s[VZ_ACC] = 0.0
                if z <= 0.0:
                    codes[i] = M_LANDED
                    for c in range(Z, N_STATE):
                        if c != YAW:
                            s[c] = 0.0
                    changed |= 1
                else:
                    s[Z], s[VZ] = z, -v
            elif mode0 == M_EMERGENCY:
                for c in range(N_STATE):
                    s[c] = prev[c]
                if s[Z] > 0.0:
                    s[VZ] -= g * dt
                    s[VZ_ACC] = -g
                    s[X] += s[VX] * dt
                    s[Y] += s[VY] * dt
                    s[Z] += s[VZ] * dt
                if s[Z] <= 0.0:
                    s[Z] = 0.0
                    for c in range(VZ, N_STATE):
                        s[c] = 0.0
            if s[Z] < 0.0:  # a floor contact (only FLYING/HOVERING can get here)
                s[Z] = 0.0
                s[VZ] = max(0.0, s[VZ])
                s[VZ_ACC] = 0.0
                if not on_floor[i]:
                    floor_contacts[i] += 1
                    on_floor[i] = 1
                    changed |= 2
            if on_floor[i] and s[Z] > params[P_FLOOR_HYST]:
                on_floor[i] = 0

            airborne0 = mode0 in (M_TAKING_OFF, M_HOVERING, M_FLYING, M_LANDING)
            per_min = params[P_DRAIN_FLYING] if airborne0 else params[P_DRAIN_IDLE]
            b = battery_pct[i] - per_min / 60.0 * drain_factor[i] * dt
            battery_pct[i] = max(b, 0.0)
            m = codes[i]
            if airborne0 and battery_pct[i] <= 0.0 and (m in (M_TAKING_OFF, M_HOVERING, M_FLYING)):
                codes[i] = M_LANDING
                changed |= 1
    return changed


class FleetDynamics:
    """Ground-truth state and flight modes of N drones; ``step(dt_s)`` advances all of them.

    ``rngs`` holds one Generator per drone for the hover drift (the only randomness here), so a
    drone's motion does not depend on how many other drones fly.
    """

    _BLOCK = 256  # hover-noise samples drawn per refill (per drone)
    _FLOOR_HYSTERESIS_M = 0.02

    def __init__(
        self,
        config: SimConfig,
        start_xy_yaw: list[tuple[float, float, float]],
        rngs: list[np.random.Generator],
    ):
        if len(rngs) != len(start_xy_yaw):
            raise ValueError("one generator per drone is required")
        self.config = config
        self.n = len(start_xy_yaw)
        self.state = np.zeros((self.n, N_STATE))
        for i, (x, y, yaw) in enumerate(start_xy_yaw):
            self.state[i, X], self.state[i, Y], self.state[i, YAW] = x, y, yaw
        self.modes: list[FlightMode] = [FlightMode.LANDED] * self.n
        self._codes = np.full(self.n, M_LANDED, dtype=np.int64)  # self.modes for the kernel
        self.floor_contacts = [0] * self.n
        self._contacts = np.zeros(self.n, dtype=np.int64)  # self.floor_contacts for the kernel
        self._on_floor = np.zeros(self.n, dtype=np.int64)
        self._any_on_floor = False
        self.battery_pct = np.full(self.n, config.battery_initial_pct)
        self.drain_factor = np.ones(self.n)
        self._rngs = rngs
        self._ref_fly = np.zeros((self.n, 4))  # clamped references of the last command
        self._z_hold = np.zeros(self.n)
        self._drift = np.zeros((self.n, 3))  # hover set-point: vx, vy (world), yaw rate
        self._move_after_takeoff = np.zeros(self.n, dtype=np.int64)
        self._noise = np.zeros((self.n, self._BLOCK, 3))
        self._noise_k = self._BLOCK
        self._dt = -1.0
        self._masks_dirty = True
        m = config.vehicle
        self._ktr, self._ki, self._ci, self._g = m.ktr, m.ki, m.ci, m.g_mps2
        self._kbrake = 1.0 / (config.hover_brake_time_s * m.ktr * m.g_mps2)
        self._g_signs = np.array([m.g_mps2, -m.g_mps2])
        lim = config.limits
        self._ref_max = np.array(
            [
                lim.euler_angle_max_rad,
                lim.euler_angle_max_rad,
                lim.control_yaw_radps,
                lim.control_vz_max_mps,
            ]
        )
        self._takeoff_speed = config.takeoff_height_m / config.takeoff_duration_s
        self._gains = _reference_gains(m, lim)
        # Bounds of the linear block after a step: the vertical speed and yaw rate are capped at the
        # driver's limits, the other channels are free (one np.clip over the block, not two).
        self._lin_hi = np.full(YAW_ACC + 1 - Z, np.inf)
        self._lin_hi[VZ - Z], self._lin_hi[YAW_RATE - Z] = (
            lim.control_vz_max_mps,
            lim.control_yaw_radps,
        )
        self._lin_lo = -self._lin_hi
        noise = config.noise
        self._params = np.zeros(N_PARAMS)  # the kernel's constants (the dt-dependent ones: _set_dt)
        p = self._params
        p[P_KBRAKE], p[P_ALT_GAIN] = self._kbrake, config.hover_altitude_gain_per_s
        p[P_TILT_MAX], p[P_YAW_RATE_MAX], p[P_VZ_MAX] = (
            lim.euler_angle_max_rad,
            lim.control_yaw_radps,
            lim.control_vz_max_mps,
        )
        p[P_ALT_MAX], p[P_G], p[P_KTR], p[P_KI], p[P_CI] = (
            lim.altitude_max_m,
            m.g_mps2,
            m.ktr,
            m.ki,
            m.ci,
        )
        p[P_TAKEOFF_SPEED], p[P_TAKEOFF_HEIGHT] = self._takeoff_speed, config.takeoff_height_m
        p[P_LANDING_SPEED], p[P_FLOOR_HYST] = config.landing_speed_mps, self._FLOOR_HYSTERESIS_M
        p[P_DRAIN_FLYING], p[P_DRAIN_IDLE] = (
            noise.battery_drain_flying_pct_per_min,
            noise.battery_drain_idle_pct_per_min,
        )

    # ----------------------------------------------------------------------------- inputs
    def set_command(self, i: int, cmd: DroneCommand) -> None:
        isfinite = math.isfinite
        if not (
            isfinite(cmd.pitch_cmd)
            and isfinite(cmd.roll_cmd)
            and isfinite(cmd.yaw_rate_cmd)
            and isfinite(cmd.climb_rate_cmd)
        ):
            raise ValueError(f"drone {i}: non-finite command {cmd}")
        self._ref_fly[i] = _references(self._gains, cmd)

    def apply_mode(self, i: int, cmd: ModeCommand) -> FlightMode:
        """Apply a mode command (transitions of ref 8.1); returns the resulting mode."""
        mode = self.modes[i]
        new = mode
        if cmd is ModeCommand.EMERGENCY:
            new = FlightMode.EMERGENCY
        elif cmd is ModeCommand.RESET:
            if mode is FlightMode.EMERGENCY and self.state[i, Z] <= 0.0:
                new = FlightMode.LANDED
        elif cmd is ModeCommand.TAKE_OFF:
            if mode is FlightMode.LANDED and self.battery_pct[i] > 0.0:
                new = FlightMode.TAKING_OFF
                self._move_after_takeoff[i] = False
        elif cmd is ModeCommand.LAND:
            if mode in (FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING):
                new = FlightMode.LANDING
        elif cmd is ModeCommand.HOVER:
            if mode is FlightMode.FLYING:
                new = FlightMode.HOVERING
            elif mode is FlightMode.TAKING_OFF:
                self._move_after_takeoff[i] = False
        elif cmd is ModeCommand.MOVE:
            if mode is FlightMode.HOVERING:
                new = FlightMode.FLYING
            elif mode is FlightMode.TAKING_OFF:
                self._move_after_takeoff[i] = True
        if new is not mode:
            self._enter(i, new)
        return new

    def _enter(self, i: int, mode: FlightMode) -> None:
        s = self.state[i]
        if mode is FlightMode.HOVERING:
            self._z_hold[i] = s[Z]
        elif mode is FlightMode.LANDED:
            yaw = s[YAW]
            s[Z:] = 0.0
            s[YAW] = yaw
        self.modes[i] = mode
        self._codes[i] = _MODE_CODE[mode]
        self._masks_dirty = True

    def _refresh_masks(self) -> None:
        modes = self.modes
        self._codes[:] = [_MODE_CODE[m] for m in modes]  # modes may have been set directly (tests)
        self._fly_mask = np.array([m is FlightMode.FLYING for m in modes])[:, None]
        self._idx_frozen = [i for i, m in enumerate(modes) if m is FlightMode.LANDED]
        self._idx_takeoff = [i for i, m in enumerate(modes) if m is FlightMode.TAKING_OFF]
        self._idx_landing = [i for i, m in enumerate(modes) if m is FlightMode.LANDING]
        self._idx_emergency = [i for i, m in enumerate(modes) if m is FlightMode.EMERGENCY]
        self._idx_airborne = [i for i, m in enumerate(modes) if m in AIRBORNE]
        self._any_fly = bool(self._fly_mask.any())
        self._any_hover_loop = any(m in _HOVER_LOOP for m in modes)
        self._needs_prev = bool(
            self._idx_frozen or self._idx_takeoff or self._idx_landing or self._idx_emergency
        )
        noise = self.config.noise
        flying = np.array([m in AIRBORNE for m in modes])
        per_min = np.where(
            flying, noise.battery_drain_flying_pct_per_min, noise.battery_drain_idle_pct_per_min
        )
        self._drain_per_s = per_min / 60.0 * self.drain_factor
        self._masks_dirty = False

    def set_drain_factor(self, i: int, factor: float) -> None:
        if not (math.isfinite(factor) and factor >= 0.0):
            raise ValueError("battery drain factor must be finite and >= 0")
        self.drain_factor[i] = factor
        self._masks_dirty = True

    # ----------------------------------------------------------------------------- physics
    def _refill_noise(self) -> None:
        for i, rng in enumerate(self._rngs):
            self._noise[i] = rng.standard_normal((self._BLOCK, 3))
        self._noise_k = 0

    def _next_noise(self) -> Array:
        if self._noise_k >= self._BLOCK:
            self._refill_noise()
        k = self._noise_k
        self._noise_k = k + 1
        return self._noise[:, k, :]

    def _set_dt(self, dt_s: float) -> None:
        a, b = linear_block(self.config.vehicle, dt_s)
        self._a_t, self._b_t = a.T.copy(), b.T.copy()
        cfg = self.config
        self._ou_a = math.exp(-dt_s / cfg.hover_drift_tau_s)
        w = math.sqrt(1.0 - self._ou_a * self._ou_a)
        self._ou_b = np.array(
            [
                cfg.hover_drift_speed_std_mps * w,
                cfg.hover_drift_speed_std_mps * w,
                cfg.hover_yaw_drift_std_radps * w,
            ]
        )
        p = self._params
        p[P_DT], p[P_OU_A] = dt_s, self._ou_a
        p[P_OU_B0 : P_OU_B2 + 1] = self._ou_b
        self._dt = dt_s

    def step(self, dt_s: float, ticks: int = 1) -> None:
        """Advance every drone by ``ticks`` physics ticks of dt_s (1/200 s by default).

        One compiled call runs all the ticks (``_fleet_ticks``); several ticks per call are the same
        as that many calls (the lockstep loop batches the ticks where no agent is due).
        """
        if dt_s <= 0.0 or ticks <= 0:
            return
        if dt_s != self._dt:
            self._set_dt(dt_s)
        if self._masks_dirty:
            self._refresh_masks()
        while ticks > 0:
            if self._noise_k >= self._BLOCK:
                self._refill_noise()
            m = min(ticks, self._BLOCK - self._noise_k)
            changed = _fleet_ticks(
                self.state,
                self._codes,
                self._ref_fly,
                self._z_hold,
                self._drift,
                self._noise,
                self._noise_k,
                m,
                self._a_t,
                self._b_t,
                self._params,
                self._on_floor,
                self._contacts,
                self.battery_pct,
                self.drain_factor,
                self._move_after_takeoff,
            )
            self._noise_k += m
            ticks -= m
            if changed & 1:
                self.modes[:] = [_CODE_MODE[c] for c in self._codes.tolist()]
                self._masks_dirty = True
            if changed & 2:
                self.floor_contacts[:] = self._contacts.tolist()
                self._any_on_floor = True

    def step_numpy(self, dt_s: float) -> None:
        """One tick with numpy over the fleet: the readable reference of ``_fleet_ticks`` (tests)."""
        if dt_s <= 0.0:
            return
        if dt_s != self._dt:
            self._set_dt(dt_s)
        if self._masks_dirty:
            self._refresh_masks()
        s = self.state
        # Rows some modes overwrite need the start-of-tick state; skip the copy when all fly/hover.
        prev = s.copy() if self._needs_prev else s
        drift = self._drift
        drift *= self._ou_a
        drift += self._next_noise() * self._ou_b

        # Horizontal vectors as complex numbers x + iy: rotating by yaw is one multiply (fewer numpy
        # calls, which dominate at these array sizes).
        rot = np.exp(1j * s[:, YAW])
        vel = s[:, VX : VY + 1].view(np.complex128)[:, 0]  # live view of (vx, vy)
        if self._any_hover_loop:
            # Hover loop: tilt references that brake to the drift velocity, altitude hold, yaw wander.
            dv_body = (
                drift[:, 0:2].view(np.complex128)[:, 0] - vel
            ) * rot.conj()  # forward + i left
            u = np.empty((self.n, 4))
            # pitch = forward * kbrake, roll = -left * kbrake: the conjugate scaled, viewed as 2 floats
            u[:, U_PITCH : U_ROLL + 1] = (
                (dv_body.conj() * self._kbrake).view(np.float64).reshape(self.n, 2)
            )
            u[:, U_YAW_RATE] = drift[:, 2]
            u[:, U_VZ] = (self._z_hold - s[:, Z]) * self.config.hover_altitude_gain_per_s
            if self._any_fly:
                u = np.where(self._fly_mask, self._ref_fly, u)
            np.clip(u, -self._ref_max, self._ref_max, out=u)
        else:
            u = self._ref_fly.copy()  # already clamped (LANDED/EMERGENCY rows are overridden below)
        # Soft ceiling: no climbing above altitude_max (the driver's limit).
        np.minimum(u[:, U_VZ], 2.0 * (self.config.limits.altitude_max_m - s[:, Z]), out=u[:, U_VZ])

        # Horizontal: explicit in attitude (from the start of the tick), semi-implicit in position.
        # body accel = g (sin(pitch), -sin(roll)) as forward + i left, rotated into the world.
        accel = (np.sin(s[:, PITCH : ROLL + 1]) * self._g_signs).view(np.complex128)[:, 0] * rot
        drag = (np.abs(vel) + self._ci) * self._ki
        vel += (accel - drag * vel) * (self._ktr * dt_s)
        s[:, X : Y + 1] += dt_s * s[:, VX : VY + 1]
        lin = (
            prev[:, LIN] if prev is not s else s[:, LIN]
        )  # the product below reads it before the write
        # The references are clamped already; the clip also caps the vertical channel's overshoot
        # (zeta 0.44: a full-scale reversal would peak ~1.4 m/s) at the driver's limits.
        s[:, LIN] = np.clip(lin @ self._a_t + u @ self._b_t, self._lin_lo, self._lin_hi)
        s[:, YAW] = wrap_angles(s[:, YAW])

        for i in self._idx_frozen:
            s[i] = prev[i]
        if self._idx_takeoff:
            self._kinematic_takeoff(prev, dt_s)
        if self._idx_landing:
            self._kinematic_landing(prev, dt_s)
        for i in self._idx_emergency:
            self._fall(i, prev[i], dt_s)
        z_min = s[:, Z].min()
        if z_min < 0.0:
            self._floor(prev)
        if self._any_on_floor:
            for i in np.flatnonzero(self._on_floor & (s[:, Z] > self._FLOOR_HYSTERESIS_M)):
                self._on_floor[i] = False
            self._any_on_floor = bool(self._on_floor.any())

        b = self.battery_pct
        b -= self._drain_per_s * dt_s
        np.maximum(b, 0.0, out=b)
        if self._idx_airborne and b.min() <= 0.0:
            for i in self._idx_airborne:
                if b[i] <= 0.0 and self.modes[i] in _AUTO_LAND:
                    self._enter(i, FlightMode.LANDING)

    def _kinematic_takeoff(self, prev: Array, dt_s: float) -> None:
        h = self.config.takeoff_height_m
        for i in self._idx_takeoff:
            s = self.state[i]
            z = prev[i, Z] + self._takeoff_speed * dt_s
            s[VZ_ACC] = 0.0
            if z >= h:
                s[Z], s[VZ] = h, 0.0
                self._enter(
                    i, FlightMode.FLYING if self._move_after_takeoff[i] else FlightMode.HOVERING
                )
                self._z_hold[i] = h
            else:
                s[Z], s[VZ] = z, self._takeoff_speed

    def _kinematic_landing(self, prev: Array, dt_s: float) -> None:
        v = self.config.landing_speed_mps
        for i in self._idx_landing:
            s = self.state[i]
            z = prev[i, Z] - v * dt_s
            s[VZ_ACC] = 0.0
            if z <= 0.0:
                self._enter(i, FlightMode.LANDED)
            else:
                s[Z], s[VZ] = z, -v

    def _fall(self, i: int, prev: Array, dt_s: float) -> None:
        s = self.state[i]
        s[:] = prev
        if s[Z] <= 0.0:
            s[Z] = 0.0
            s[VZ:] = 0.0
            return
        s[VZ] -= self._g * dt_s
        s[VZ_ACC] = -self._g
        s[X] += s[VX] * dt_s
        s[Y] += s[VY] * dt_s
        s[Z] += s[VZ] * dt_s
        if s[Z] <= 0.0:
            s[Z] = 0.0
            s[VZ:] = 0.0

    def _floor(self, prev: Array) -> None:
        s = self.state
        for i in np.flatnonzero(s[:, Z] < 0.0):
            s[i, Z] = 0.0
            s[i, VZ] = max(0.0, s[i, VZ])
            s[i, VZ_ACC] = 0.0
            if not self._on_floor[i]:  # a new contact, not the same one grinding on
                self.floor_contacts[i] += 1
                self._contacts[i] += 1
                self._on_floor[i] = True
                self._any_on_floor = True


@warmup
def _warm_up() -> None:
    """Compile (or load) _fleet_ticks with the argument types FleetDynamics passes."""
    fleet = FleetDynamics(SimConfig(), [(0.0, 0.0, 0.0)], [np.random.default_rng(0)])
    fleet.step(SimConfig().physics_dt_s)
