"""Quadrotor dynamics of every drone, stepped together as one (N, 12) array, plus the flight modes.

``FleetDynamics`` holds the fleet's true state, flight modes, battery and past states, turns
commands into the model's references and mode commands into transitions, and advances every
drone with one call of the compiled kernel (imavctl/sim/fleet_kernel.py: the identified model of
[ref §5.1] and what the scripted modes do each tick).

Flight modes (with our additions marked; [ref §4.8]):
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

from imavctl.jit import warmup
from imavctl.messages import DroneCommand, FlightMode, ModeCommand
from imavctl.platform.ardrone import N_STATE, YAW, VehicleModel, X, Y, Z
from imavctl.sim.air import AirField
from imavctl.sim.battery import B_LOW_LAND_PCT, B_ON, battery_params
from imavctl.sim.config import SimConfig
from imavctl.sim.fleet_kernel import (
    M_EMERGENCY,
    M_FLYING,
    M_HOVERING,
    M_LANDED,
    M_LANDING,
    M_TAKING_OFF,
    FleetArrays,
    FleetParams,
    fleet_ticks,
    linear_block,
    params_record,
)
from imavctl.sim.realism import RealismProfile, ideal_profile

_MODE_CODE = {
    FlightMode.LANDED: M_LANDED,
    FlightMode.TAKING_OFF: M_TAKING_OFF,
    FlightMode.HOVERING: M_HOVERING,
    FlightMode.FLYING: M_FLYING,
    FlightMode.LANDING: M_LANDING,
    FlightMode.EMERGENCY: M_EMERGENCY,
}
_CODE_MODE = {code: mode for mode, code in _MODE_CODE.items()}


def _clip(v: float, m: float) -> float:
    return -m if v < -m else (m if v > m else v)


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
    return (  # commands are normalized to [-1, 1]
        _clip(kp * _clip(cmd.pitch_cmd, 1.0), mp),
        _clip(kr * _clip(cmd.roll_cmd, 1.0), mr),
        _clip(ky * _clip(cmd.yaw_rate_cmd, 1.0), my),
        _clip(kc * _clip(cmd.climb_rate_cmd, 1.0), mc),
    )


class FleetDynamics:
    """Ground-truth state and flight modes of N drones; ``step(dt_s)`` advances all of them.

    ``rngs`` holds one Generator per drone for the hover drift, so a drone's motion does not
    depend on how many other drones fly. ``realism`` (None: ideal) adds the air (drawn from
    ``air_seed``, shared by all drones) and the battery model; ``history_ticks`` is the length of
    the ring buffer of past states (``past_row``) the delayed sensors read.
    """

    _BLOCK = 256  # hover-noise samples drawn per refill (per drone)
    _FLOOR_HYSTERESIS_M = 0.02

    def __init__(
        self,
        config: SimConfig,
        start_xy_yaw: list[tuple[float, float, float]],
        rngs: list[np.random.Generator],
        realism: RealismProfile | None = None,
        air_seed: np.random.SeedSequence | None = None,
        drone_radius_m: float = 0.3,
        history_ticks: int = 1,
    ):
        if len(rngs) != len(start_xy_yaw):
            raise ValueError("one generator per drone is required")
        if history_ticks < 1:
            raise ValueError("history_ticks must be >= 1")
        self.config = config
        self.realism = realism or ideal_profile()
        self.n = n = len(start_xy_yaw)
        r = self.realism
        # the kernel's arrays; state, battery_pct, drain_factor and thrust_to_weight are public
        # attributes too (the same arrays)
        self._arrays = k = FleetArrays(
            state=np.zeros((n, N_STATE)),
            codes=np.full(n, M_LANDED, dtype=np.int64),  # self.modes for the kernel
            ref_fly=np.zeros((n, 4)),
            z_hold=np.zeros(n),
            drift=np.zeros((n, 3)),
            noise=np.zeros((n, self._BLOCK, 3)),
            move_after_takeoff=np.zeros(n, dtype=np.int64),
            on_floor=np.zeros(n, dtype=np.int64),
            floor_contacts=np.zeros(n, dtype=np.int64),  # self.floor_contacts for the kernel
            battery_pct=np.full(n, config.battery_initial_pct),
            drain_factor=np.ones(n),
            thrust_to_weight=np.full(n, r.battery.thrust_to_weight_full),
            air_out=np.zeros((n, 4)),
            # past states: row = [state (12), mode code, battery %], the latest at _hist_k - 1
            hist=np.zeros((history_ticks, n, N_STATE + 2)),
        )
        self.state = k.state
        self.battery_pct = k.battery_pct
        self.drain_factor = k.drain_factor
        self.thrust_to_weight = k.thrust_to_weight
        for i, (x, y, yaw) in enumerate(start_xy_yaw):
            self.state[i, X], self.state[i, Y], self.state[i, YAW] = x, y, yaw
        self.modes: list[FlightMode] = [FlightMode.LANDED] * n
        self.floor_contacts = [0] * n
        self._rngs = rngs
        self._noise_k = self._BLOCK
        self._dt = -1.0
        self.time_s = 0.0  # the air field's clock (advanced only while the air is on)
        self.air = AirField(
            r.air, air_seed or np.random.SeedSequence(0), drone_radius_m, config.vehicle.g_mps2
        )
        self._battery_params = battery_params(r.battery, r.air.downwash.induced_speed_mps)
        # what fleet_ticks takes: plain tuples (see there)
        self._kernel_arrays = (tuple(k), tuple(self.air.arrays))
        self._hist_k = 0
        self._fill_history()
        m, lim, noise = config.vehicle, config.limits, config.noise
        self._gains = _reference_gains(m, lim)
        # the kernel's constants; the tick-dependent ones (dt, drift) are set by _set_dt
        self._params = FleetParams(
            dt_s=0.0,
            drift_decay=0.0,
            drift_vx_std=0.0,
            drift_vy_std=0.0,
            drift_yaw_rate_std=0.0,
            hover_brake=1.0 / (config.hover_brake_time_s * m.ktr * m.g_mps2),
            hover_altitude_gain_per_s=config.hover_altitude_gain_per_s,
            tilt_max_rad=lim.euler_angle_max_rad,
            yaw_rate_max_radps=lim.control_yaw_radps,
            vz_max_mps=lim.control_vz_max_mps,
            altitude_max_m=lim.altitude_max_m,
            g_mps2=m.g_mps2,
            ktr=m.ktr,
            ki=m.ki,
            ci=m.ci,
            takeoff_speed_mps=config.takeoff_height_m / config.takeoff_duration_s,
            takeoff_height_m=config.takeoff_height_m,
            landing_speed_mps=config.landing_speed_mps,
            floor_hysteresis_m=self._FLOOR_HYSTERESIS_M,
            drain_flying_pct_per_min=noise.battery_drain_flying_pct_per_min,
            drain_idle_pct_per_min=noise.battery_drain_idle_pct_per_min,
            air_on=float(self.air.enabled),
            air_drag_rate_per_s=self.air.drag_rate_per_s,
            battery_on=float(self._battery_params[B_ON]),
        )

    # ----------------------------------------------------------------------------- inputs
    def check_command(self, i: int, cmd: DroneCommand) -> None:
        """ValueError if ``cmd`` has a non-finite value."""
        values = (cmd.pitch_cmd, cmd.roll_cmd, cmd.yaw_rate_cmd, cmd.climb_rate_cmd)
        if not all(map(math.isfinite, values)):
            raise ValueError(f"drone {i}: non-finite command {cmd}")

    def set_command(self, i: int, cmd: DroneCommand) -> None:
        self.check_command(i, cmd)
        self._arrays.ref_fly[i] = _references(self._gains, cmd)

    def apply_mode(self, i: int, cmd: ModeCommand) -> FlightMode:
        """Apply a mode command (transitions of [ref §4.8]); returns the resulting mode."""
        mode = self.modes[i]
        new = mode
        if cmd is ModeCommand.EMERGENCY:
            new = FlightMode.EMERGENCY
        elif cmd is ModeCommand.RESET:
            if mode is FlightMode.EMERGENCY and self.state[i, Z] <= 0.0:
                new = FlightMode.LANDED
        elif cmd is ModeCommand.TAKE_OFF:
            # refused at or below the firmware's low level (or empty)
            if (
                mode is FlightMode.LANDED
                and self.battery_pct[i] > self._battery_params[B_LOW_LAND_PCT]
            ):
                new = FlightMode.TAKING_OFF
                self._arrays.move_after_takeoff[i] = False
        elif cmd is ModeCommand.LAND:
            if mode in (FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING):
                new = FlightMode.LANDING
        elif cmd is ModeCommand.HOVER:
            if mode is FlightMode.FLYING:
                new = FlightMode.HOVERING
            elif mode is FlightMode.TAKING_OFF:
                self._arrays.move_after_takeoff[i] = False
        elif cmd is ModeCommand.MOVE:
            if mode is FlightMode.HOVERING:
                new = FlightMode.FLYING
            elif mode is FlightMode.TAKING_OFF:
                self._arrays.move_after_takeoff[i] = True
        if new is not mode:
            self._enter(i, new)
        return new

    # ----------------------------------------------------------------------------- history
    def _fill_history(self) -> None:
        """Every row of the ring buffer = the current state (the past before the first tick)."""
        hist = self._arrays.hist
        hist[:, :, :N_STATE] = self.state
        hist[:, :, N_STATE] = self._arrays.codes
        hist[:, :, N_STATE + 1] = self.battery_pct

    def past_row(self, i: int, ticks_ago: int) -> NDArray[np.float64]:
        """Drone i's ``[state (12), mode code, battery %]`` at the end of the tick ``ticks_ago``
        ticks before the last one (0: the last tick's end; clamped to the buffer's length and to
        the start of the run). A view: copy it to keep it."""
        n_hist = self._arrays.hist.shape[0]
        k = min(max(ticks_ago, 0), n_hist - 1)
        return self._arrays.hist[(self._hist_k - 1 - k) % n_hist, i]

    @staticmethod
    def mode_of_code(code: float) -> FlightMode:
        return _CODE_MODE[int(code)]

    def _enter(self, i: int, mode: FlightMode) -> None:
        s = self.state[i]
        if mode is FlightMode.HOVERING:
            self._arrays.z_hold[i] = s[Z]
        elif mode is FlightMode.LANDED:
            yaw = s[YAW]
            s[Z:] = 0.0
            s[YAW] = yaw
        self.modes[i] = mode
        self._arrays.codes[i] = _MODE_CODE[mode]

    def set_drain_factor(self, i: int, factor: float) -> None:
        if not (math.isfinite(factor) and factor >= 0.0):
            raise ValueError("battery drain factor must be finite and >= 0")
        self.drain_factor[i] = factor

    # ----------------------------------------------------------------------------- physics
    def _refill_noise(self) -> None:
        for i, rng in enumerate(self._rngs):
            self._arrays.noise[i] = rng.standard_normal((self._BLOCK, 3))
        self._noise_k = 0

    def _set_dt(self, dt_s: float) -> None:
        a, b = linear_block(self.config.vehicle, dt_s)
        self._a_t, self._b_t = a.T.copy(), b.T.copy()
        cfg = self.config
        decay = math.exp(-dt_s / cfg.hover_drift_tau_s)
        w = math.sqrt(1.0 - decay * decay)
        self._params = self._params._replace(
            dt_s=dt_s,
            drift_decay=decay,
            drift_vx_std=cfg.hover_drift_speed_std_mps * w,
            drift_vy_std=cfg.hover_drift_speed_std_mps * w,
            drift_yaw_rate_std=cfg.hover_yaw_drift_std_radps * w,
        )
        self._params_array = params_record(self._params)
        self._dt = dt_s

    def step(self, dt_s: float, ticks: int = 1) -> None:
        """Advance every drone by ``ticks`` physics ticks of dt_s (1/200 s by default).

        One compiled call runs all the ticks (``fleet_ticks``); several ticks per call are the same
        as that many calls (the lockstep loop batches the ticks where no agent is due).
        """
        if dt_s <= 0.0 or ticks <= 0:
            return
        if dt_s != self._dt:
            self._set_dt(dt_s)
        air = self.air
        while ticks > 0:
            if self._noise_k >= self._BLOCK:
                self._refill_noise()
            m = min(ticks, self._BLOCK - self._noise_k)
            fleet_arrays, air_arrays = self._kernel_arrays
            changed = fleet_ticks(
                fleet_arrays,
                self._noise_k,
                m,
                self._a_t,
                self._b_t,
                self._params_array,
                self.time_s,
                air_arrays,
                self._battery_params,
                self._hist_k,
            )
            self._hist_k = (self._hist_k + m) % self._arrays.hist.shape[0]
            if air.enabled:  # the air's clock, advanced as World.step advances its own
                t = self.time_s
                for _ in range(m):
                    t += dt_s
                self.time_s = t
            self._noise_k += m
            ticks -= m
            if changed & 1:
                self.modes[:] = [_CODE_MODE[c] for c in self._arrays.codes.tolist()]
            if changed & 2:
                self.floor_contacts[:] = self._arrays.floor_contacts.tolist()


@warmup
def _warm_up() -> None:
    """Compile (or load) fleet_ticks with the argument types FleetDynamics passes."""
    fleet = FleetDynamics(SimConfig(), [(0.0, 0.0, 0.0)], [np.random.default_rng(0)])
    fleet.step(SimConfig().physics_dt_s)
