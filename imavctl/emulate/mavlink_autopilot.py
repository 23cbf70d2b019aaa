"""The emulated PX4 / ArduPilot autopilot: its modes, arming, take-off, landing and failsafes.

``EmulatedAutopilot`` is the flight logic of ``emulate/mavlink.py``'s vehicle without its link:
it flies one simulated drone (``EmulatedDrone``) under control laws of its own
(``VelocityLoop``: PI on the estimated velocity in the heading frame -> the model's tilt;
``hold_velocity``: a proportional position hold), answers COMMAND_LONG (``_on_command``), takes velocity
set-points and vision estimates, keeps its local position estimate, and runs the failsafes, each
per flavour (``autopilot="px4"`` or ``"ardupilot"``) as the module doc of ``emulate/mavlink.py``
lists [ref §7.1], [ref §7.3]. Every method runs under the drone's lock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from imavctl.arena.model import Arena, Pad
from imavctl.emulate.base import PHYSICS_HZ, EmulatedDrone
from imavctl.geometry import body_to_world_xy, world_to_body_xy
from imavctl.messages import AIRBORNE_MODES, DroneCommand, FlightMode, ModeCommand
from imavctl.platform import mavlink as mav
from imavctl.platform.ardrone import DriverLimits
from imavctl.sim.config import SimConfig

MAVLINK_EMULATED_LIMITS = DriverLimits(
    euler_angle_max_rad=math.radians(20.0),  # chosen: a small PX4/ArduPilot quad tilts further
    control_vz_max_mps=1.0,
    control_yaw_radps=math.radians(100.0),
    altitude_max_m=10.0,
)
SETPOINT_LOSS_S = {mav.PX4: 1.0, mav.ARDUPILOT: 3.0}
"""Default set-point timeouts: PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT [ref §7.1], [ref §7.3]."""
LOW_BATTERY_PCT = 15.0
"""Below this charge (%) the autopilot refuses to arm, and lands."""
_VISION_GAIN = 0.5  # pull of one vision sample on the position estimate
_PRESTREAM_S = 1.0


# --- the control laws: a PI velocity loop and a position hold (chosen gains, not a real
# autopilot's tuning) ---

_KV_P, _KV_I = 0.8, 0.6  # velocity loop (tilt cmd per m/s, per m)
_KP_POS, _KP_Z = 1.0, 1.2  # position hold (1/s)
_HOLD_SPEED_MPS = 0.6
_HOLD_CLIMB_MPS = 0.5


def _clip1(value: float) -> float:
    return max(-1.0, min(1.0, value))


class VelocityLoop:
    """PI velocity loop in the heading frame, with its integrator state (clamped to +-1)."""

    def __init__(self) -> None:
        self._integ = [0.0, 0.0]

    def command(
        self,
        velocity_mps: tuple[float, float, float],
        yaw_rate_radps: float,
        measured_velocity_mps: Sequence[float],
        yaw_rad: float,
        limits: DriverLimits,
        dt_s: float,
    ) -> DroneCommand:
        """The model's command for a world-frame velocity set-point (ENU, m/s) and a yaw rate
        (rad/s, counter-clockwise), given the estimated velocity and the heading."""
        vx, vy, vz = velocity_mps
        evx, evy = vx - measured_velocity_mps[0], vy - measured_velocity_mps[1]
        e_fwd, e_left = world_to_body_xy(evx, evy, yaw_rad)
        integ = self._integ
        integ[0] = _clip1(integ[0] + e_fwd * dt_s)
        integ[1] = _clip1(integ[1] + e_left * dt_s)
        return DroneCommand(
            pitch_cmd=_clip1(_KV_P * e_fwd + _KV_I * integ[0]),
            roll_cmd=-_clip1(_KV_P * e_left + _KV_I * integ[1]),
            yaw_rate_cmd=_clip1(yaw_rate_radps / limits.control_yaw_radps),
            climb_rate_cmd=_clip1(vz / limits.control_vz_max_mps),
        )


def hold_velocity(
    hold_point_m: tuple[float, float, float], position_m: Sequence[float]
) -> tuple[float, float, float]:
    """The velocity (ENU, m/s) that brings the estimated position back to the hold point:
    proportional, horizontal speed limited to 0.6 m/s, climb to 0.5 m/s."""
    hx, hy, hz = hold_point_m
    vx, vy = _KP_POS * (hx - position_m[0]), _KP_POS * (hy - position_m[1])
    speed = math.hypot(vx, vy)
    if speed > _HOLD_SPEED_MPS:
        vx, vy = vx * _HOLD_SPEED_MPS / speed, vy * _HOLD_SPEED_MPS / speed
    vz = max(-_HOLD_CLIMB_MPS, min(_HOLD_CLIMB_MPS, _KP_Z * (hz - position_m[2])))
    return vx, vy, vz


class EmulatedAutopilot(EmulatedDrone):
    """The autopilot's state and logic on one simulated drone (parameters: ``MavlinkEmulator``)."""

    def __init__(
        self,
        arena: Arena,
        pad: Pad | int,
        *,
        autopilot: str,
        seed: int,
        setpoint_loss_s: float | None,
        hold_then_land_s: float,
        gcs_loss_s: float,
        battery_initial_pct: float,
    ):
        if autopilot not in (mav.PX4, mav.ARDUPILOT):
            raise ValueError(f"autopilot must be 'px4' or 'ardupilot', not {autopilot!r}")
        # the simulator flies a generic quad with the emulated autopilot's tilt and rate limits
        config = SimConfig(
            physics_hz=PHYSICS_HZ,
            takeoff_height_m=0.5,  # the model's own lift-off; the autopilot climbs on from there
            takeoff_duration_s=1.5,
            landing_speed_mps=0.5,
            battery_initial_pct=battery_initial_pct,
            limits=MAVLINK_EMULATED_LIMITS,
        )
        super().__init__(arena, pad, seed, config)
        self.autopilot = autopilot
        self.setpoint_loss_s = (
            SETPOINT_LOSS_S[autopilot] if setpoint_loss_s is None else setpoint_loss_s
        )
        self.hold_then_land_s = hold_then_land_s
        self.gcs_loss_s = gcs_loss_s
        self._rng = np.random.default_rng(seed)
        self._t0 = time.monotonic()
        # the autopilot's state
        self.armed = False
        self.custom_mode = mav.PX4_POSCTL if autopilot == mav.PX4 else mav.COPTER_STABILIZE
        self.failsafe: str | None = None
        """Why the autopilot took over ('setpoint loss', 'gcs loss', 'battery'), or None."""
        self._failsafe_since_s: float | None = None
        self._control = "idle"  # idle | velocity | hold | land | takeoff
        self._takeoff_target_m = 1.0
        self._hold_point = (0.0, 0.0, 0.0)
        self._setpoint = (0.0, 0.0, 0.0, 0.0)  # world vx, vy, vz (ENU), yaw rate ccw
        self._setpoint_s = -math.inf
        self._stream_start_s = -math.inf
        self._last_gcs_s = -math.inf
        self._velocity_loop = VelocityLoop()
        x, y, z, _yaw, _p, _r = self.world.truth_pose(0)
        self._est = [x, y, z]  # the local position estimate (world frame)
        self._est_velocity = (0.0, 0.0, 0.0)
        self.vision_received = 0
        self.last_vision_error_m = math.nan
        """Distance of the last vision position to the true position (m)."""
        self.setpoints_received = 0
        self.setpoints_refused = 0
        self.failsafe_events: list[tuple[float, str]] = []

    def _on_setpoint(self, msg: Any, now: float) -> None:
        """A velocity set-point (under the lock)."""
        if msg.type_mask & mav.TYPE_MASK_IGNORE_VELOCITY or msg.coordinate_frame not in (
            mav.MAV_FRAME_LOCAL_NED,
            mav.MAV_FRAME_BODY_NED,
            mav.MAV_FRAME_BODY_OFFSET_NED,
        ):
            self.setpoints_refused += 1
            return
        if now - self._setpoint_s > self.setpoint_loss_s:
            self._stream_start_s = now
        self._setpoint_s = now
        self.setpoints_received += 1
        yaw_rate = 0.0 if msg.type_mask & mav.TYPE_MASK_IGNORE_YAW_RATE else float(msg.yaw_rate)
        if msg.coordinate_frame == mav.MAV_FRAME_LOCAL_NED:
            vx, vy, vz = mav.ned_to_enu(msg.vx, msg.vy, msg.vz)
        else:  # heading frame: forward, right, down, turned by the vehicle's heading
            forward, left, up, _ = mav.body_ned_to_heading_flu(msg.vx, msg.vy, msg.vz, 0.0)
            vx, vy = body_to_world_xy(forward, left, self.world.truth_pose(0)[3])
            vz = up
        self._setpoint = (vx, vy, vz, -yaw_rate)
        if not self._in_offboard() or not self.armed:
            return
        mode = self.world.flight_mode(0)
        if self.failsafe == "setpoint loss":
            return  # the failsafe holds: only a new mode command gives the set-points back
        if mode is FlightMode.LANDED and self.autopilot == mav.PX4 and vz > 0.1:
            self._take_off(1.0)  # PX4: a climb set-point in OFFBOARD lifts it off
        elif mode in (FlightMode.HOVERING, FlightMode.FLYING) and self._control in (
            "velocity",
            "hold",
            "takeoff",
        ):
            self._control = "velocity"

    def _on_vision(self, msg: Any) -> None:
        x, y, z = mav.ned_to_enu(msg.x, msg.y, msg.z)
        if not all(math.isfinite(v) for v in (x, y, z)):
            return
        self.vision_received += 1
        tx, ty, tz = self.world.truth_pose(0)[:3]
        self.last_vision_error_m = math.dist((x, y, z), (tx, ty, tz))
        est = self._est
        est[0] += _VISION_GAIN * (x - est[0])
        est[1] += _VISION_GAIN * (y - est[1])

    def _in_offboard(self) -> bool:
        return self.custom_mode == mav.offboard_mode(self.autopilot)

    def _on_command(self, msg: Any, now: float) -> int:
        """The COMMAND_ACK result of one COMMAND_LONG (under the lock)."""
        cmd = msg.command
        mode = self.world.flight_mode(0)
        airborne = mode in AIRBORNE_MODES
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                return self._arm(now)
            if round(msg.param2) == mav.FORCE_DISARM_MAGIC:
                self.armed = False
                self._control = "idle"
                if airborne:
                    self.world.mode(0, ModeCommand.EMERGENCY)
                return mav.MAV_RESULT_ACCEPTED
            if airborne:
                return mav.MAV_RESULT_DENIED
            self.armed = False
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            return self._set_mode(msg, now, airborne)
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or airborne:
                return mav.MAV_RESULT_DENIED
            if self.autopilot == mav.ARDUPILOT:
                if self.custom_mode != mav.COPTER_GUIDED or not msg.param7 > 0.0:
                    return mav.MAV_RESULT_DENIED
                self._take_off(float(msg.param7))
            else:
                self.custom_mode = mav.PX4_TAKEOFF
                self._take_off(1.0)
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_LAND:
            if not airborne:
                return mav.MAV_RESULT_DENIED
            self._land(None)
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_UNSUPPORTED

    def _arm(self, now: float) -> int:
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if now - self._last_gcs_s > self.gcs_loss_s:
            return mav.MAV_RESULT_DENIED
        if self.world.battery_pct(0) < LOW_BATTERY_PCT:
            return mav.MAV_RESULT_DENIED
        if self.custom_mode == mav.land_mode(self.autopilot):
            return mav.MAV_RESULT_DENIED
        if self.world.flight_mode(0) is not FlightMode.LANDED:
            return mav.MAV_RESULT_DENIED
        if self.autopilot == mav.PX4 and self._in_offboard() and not self._streaming(now):
            return mav.MAV_RESULT_DENIED
        self.armed = True
        return mav.MAV_RESULT_ACCEPTED

    def _streaming(self, now: float) -> bool:
        return now - self._setpoint_s <= self.setpoint_loss_s

    def _set_mode(self, msg: Any, now: float, airborne: bool) -> int:
        if self.autopilot == mav.PX4:
            custom = mav.px4_custom_mode(round(msg.param2), round(msg.param3))
            # the emulated PX4 enters TAKEOFF through MAV_CMD_NAV_TAKEOFF only
            known = custom in mav.PX4_MODE_NAMES and custom != mav.PX4_TAKEOFF
        else:
            custom = round(msg.param2)
            known = custom in mav.COPTER_MODE_NAMES
        if not known:
            return mav.MAV_RESULT_UNSUPPORTED
        # PX4 enters OFFBOARD only with a set-point stream running for more than a second
        if (
            custom == mav.PX4_OFFBOARD
            and self.autopilot == mav.PX4
            and (not self._streaming(now) or now - self._stream_start_s < _PRESTREAM_S)
        ):
            return mav.MAV_RESULT_DENIED
        self.custom_mode = custom
        self.failsafe = None
        self._failsafe_since_s = None
        if custom == mav.land_mode(self.autopilot):
            if airborne:
                self._land(None)
        elif airborne and self.world.flight_mode(0) is not FlightMode.TAKING_OFF:
            self._hold_here()
            if custom == mav.offboard_mode(self.autopilot) and self._streaming(now):
                self._control = "velocity"
        return mav.MAV_RESULT_ACCEPTED

    def _take_off(self, height_m: float) -> None:
        self._takeoff_target_m = height_m
        self._control = "takeoff"
        self.world.mode(0, ModeCommand.TAKE_OFF)

    def _land(self, reason: str | None) -> None:
        self.custom_mode = mav.land_mode(self.autopilot)
        self._control = "land"
        if reason is not None:
            self.failsafe = reason
            self.failsafe_events.append((time.monotonic() - self._t0, f"{reason}: land"))
        self.world.mode(0, ModeCommand.LAND)

    def _hold_here(self) -> None:
        self._hold_point = (self._est[0], self._est[1], self._est[2])
        self._control = "hold"

    def _estimate(self, elapsed_s: float) -> None:
        """Dead reckoning of the local position on the measured velocity (under the lock)."""
        vx, vy, vz = self.world.truth_velocity(0)
        noise = self._rng.normal(0.0, 0.02, 2)
        self._est_velocity = (vx + noise[0], vy + noise[1], vz)
        z = self.world.truth_pose(0)[2]
        self._est[0] += self._est_velocity[0] * elapsed_s
        self._est[1] += self._est_velocity[1] * elapsed_s
        self._est[2] = z  # the downward range finder

    def _autopilot(self, now: float, elapsed_s: float) -> None:
        """Failsafes, then the control loop of the current mode (under the lock)."""
        world = self.world
        mode = world.flight_mode(0)
        if mode is FlightMode.EMERGENCY and world.truth_pose(0)[2] <= 0.0:
            world.mode(0, ModeCommand.RESET)
            mode = world.flight_mode(0)
        if mode is FlightMode.LANDED:
            if self.armed and self._control == "land":
                self.armed = False  # disarms itself on the ground
                self._control = "idle"
            return
        if mode not in AIRBORNE_MODES:
            return
        if mode is FlightMode.TAKING_OFF:
            return  # the model's own lift-off
        if self._control == "takeoff":
            self._hold_point = (self._est[0], self._est[1], self._takeoff_target_m)
            if world.truth_pose(0)[2] >= self._takeoff_target_m - 0.05:
                self._control = "hold"
                if self.autopilot == mav.PX4 and self.custom_mode == mav.PX4_TAKEOFF:
                    self.custom_mode = mav.PX4_HOLD
        if self._control != "land":
            self._failsafes(now)
        if self._control == "land":
            return
        if mode is FlightMode.HOVERING:
            world.mode(0, ModeCommand.MOVE)
        if self._control == "velocity":
            vx, vy, vz, yaw_rate = self._setpoint
        else:  # hold (and the climb of a take-off)
            vx, vy, vz = hold_velocity(self._hold_point, self._est)
            yaw_rate = 0.0
        command = self._velocity_loop.command(
            (vx, vy, vz),
            yaw_rate,
            self._est_velocity,
            world.truth_pose(0)[3],
            world.config.limits,
            elapsed_s,
        )
        world.command(0, command)

    def _failsafes(self, now: float) -> None:
        if now - self._last_gcs_s > self.gcs_loss_s:
            self._land("gcs loss")
            return
        if self.world.battery_pct(0) < LOW_BATTERY_PCT:
            self._land("battery")
            return
        if self._control == "velocity" and now - self._setpoint_s > self.setpoint_loss_s:
            self._hold_here()
            self.failsafe = "setpoint loss"
            self._failsafe_since_s = now
            self.failsafe_events.append((now, "setpoint loss: hold"))
            if self.autopilot == mav.PX4:
                self.custom_mode = mav.PX4_HOLD  # leaves OFFBOARD (COM_OBL_RC_ACT: hold)
        if (
            self.failsafe == "setpoint loss"
            and self._failsafe_since_s is not None
            and now - self._failsafe_since_s >= self.hold_then_land_s
        ):
            self._land("setpoint loss")
