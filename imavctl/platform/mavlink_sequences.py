"""The MAVLink driver's command sequences: COMMAND_LONG with its ACK, and take-off and landing.

``MavlinkSequences`` is the base of ``MavlinkDriver`` (``platform/mavlink_driver.py``, which
adds the link: its threads, telemetry and set-point stream). It sends COMMAND_LONG and waits for
the COMMAND_ACK (three tries), and runs the mode thread's sequences per autopilot [ref §7.1],
[ref §7.3]: PX4 take-off streams zero set-points for a second, switches to OFFBOARD, arms and
climbs on its own distance sensor; ArduPilot switches to GUIDED, arms and sends
MAV_CMD_NAV_TAKEOFF; landing is PX4 MAV_CMD_NAV_LAND or ArduPilot mode LAND.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from imavctl.messages import FlightMode, ModeCommand
from imavctl.platform import mavlink as mav
from imavctl.platform.link import ModeKeepingDriver
from imavctl.platform.mavlink_vehicle import MavlinkCounters, VehicleState

log = logging.getLogger("imavctl.mavlink")

_COMMAND_TIMEOUT_S = 1.5  # a COMMAND_LONG unanswered this long is sent again (3 tries)
_PRESTREAM_S = 1.1  # PX4 v1.14+: the set-point signal must be there for > 1 s before OFFBOARD


class MavlinkSequences(ModeKeepingDriver):
    """COMMAND_LONG / COMMAND_ACK and the take-off and land sequences of one vehicle at ``url``."""

    def __init__(
        self,
        url: str,
        link_timeout_s: float,
        clock: Callable[[], float],
    ) -> None:
        super().__init__(f"mavlink-{url}", link_timeout_s, clock)
        self.url = url
        self.vehicle = mav.MAVLINK_VEHICLE
        self.counters = MavlinkCounters()
        self.state = VehicleState()
        self._climb_mps = 0.0  # the PX4 take-off's climb set-point
        self._stream = False  # the streamer sends (PX4: from before OFFBOARD)
        self._acks: dict[int, int] = {}
        self._ack_event = threading.Condition(self._lock)

    def _send(self, name: str, *args: Any) -> bool:
        """``conn.mav.<name>_send(*args)``; False if the socket refused (the link's own)."""
        raise NotImplementedError

    def _on_ack(self, command: int, result: int) -> None:
        """A COMMAND_ACK: wakes the sender waiting for it, counted by command and result."""
        with self._lock:
            self._acks[command] = result
            self._ack_event.notify_all()
        key = f"{command}:{result}"
        self.counters.command_acks[key] = self.counters.command_acks.get(key, 0) + 1

    def _command_long(self, command: int, *params: float, wait: bool = True) -> int | None:
        """Send COMMAND_LONG (params padded to 7) and, with ``wait``, its COMMAND_ACK result
        (None: no answer after three tries)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(3 if wait else 1):
            with self._lock:
                self._acks.pop(command, None)
                target = (self.state.system_id, self.state.component_id)
            self._send("command_long", target[0], target[1], command, attempt, *p)
            if not wait:
                return None
            with self._lock:
                self._ack_event.wait_for(
                    lambda: command in self._acks or self._stop.is_set(), _COMMAND_TIMEOUT_S
                )
                if command in self._acks:
                    return self._acks[command]
        return None

    def _wait(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            with self._lock:
                if condition():
                    return True
            time.sleep(0.02)
        with self._lock:
            return condition()

    def _set_mode(self, custom_mode: int) -> bool:
        params = mav.set_mode_params(self.state.autopilot, custom_mode)
        result = self._command_long(mav.MAV_CMD_DO_SET_MODE, *params)
        return result == mav.MAV_RESULT_ACCEPTED and self._wait(
            lambda: self.state.custom_mode == custom_mode, 3.0
        )

    def _arm(self) -> bool:
        result = self._command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        return result == mav.MAV_RESULT_ACCEPTED and self._wait(lambda: self.state.armed, 3.0)

    def _send_land(self) -> bool:
        if self.state.autopilot == mav.PX4:
            result = self._command_long(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan)
            return result == mav.MAV_RESULT_ACCEPTED
        return self._set_mode(mav.COPTER_LAND)

    def _take_off(self) -> bool:
        v = self.vehicle
        if self.state.autopilot == mav.PX4:
            with self._lock:
                self._climb_mps = 0.0
                self._stream = True
            time.sleep(_PRESTREAM_S)  # the set-point stream first, then OFFBOARD
            if not (self._set_mode(mav.PX4_OFFBOARD) and self._arm()):
                return False
            with self._lock:
                self._climb_mps = v.takeoff_climb_mps
            reached = self._wait(
                lambda: (
                    (navdata := self._navdata.peek()) is not None
                    and navdata.altitude_m >= v.takeoff_height_m - 0.05
                ),
                4.0 * v.takeoff_height_m / v.takeoff_climb_mps + 5.0,
            )
            with self._lock:
                self._climb_mps = 0.0
                if reached and self._mode is FlightMode.TAKING_OFF:
                    self._mode = FlightMode.FLYING if self._move else FlightMode.HOVERING
            return reached
        if not (self._set_mode(mav.COPTER_GUIDED) and self._arm()):
            return False
        result = self._command_long(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, v.takeoff_height_m)
        if result != mav.MAV_RESULT_ACCEPTED:
            return False
        with self._lock:
            self._stream = True  # ArduPilot: set-points only after the take-off (see _on_local..)
        return self._wait(lambda: self._mode is not FlightMode.TAKING_OFF, 30.0)

    def _mode_loop(self) -> None:
        while (command := self._next_mode_command()) is not None:
            if command is ModeCommand.TAKE_OFF:
                ok = self._take_off()
                with self._lock:
                    if not ok and self._mode is FlightMode.TAKING_OFF:
                        armed = self.state.armed
                        self._mode = FlightMode.LANDING if armed else FlightMode.LANDED
                        self._stream = armed and self._stream
                if not ok:
                    self.counters.mode_commands_failed += 1
                    log.warning("MAVLink %s: take-off failed (%s)", self.url, self.state.mode)
                    with self._lock:
                        armed = self.state.armed
                    if armed:
                        self._send_land()
            elif command is ModeCommand.LAND and not self._send_land():
                self.counters.mode_commands_failed += 1
