"""A fake platform for fleet tests: a Driver that streams navdata and a fixed frame at set rates."""

from __future__ import annotations

import time

import numpy as np

from imavctl.messages import CameraFrame, DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.platform.driver import ControlLevel


class FakeDriver:
    """Navdata every 1/``navdata_hz`` s and ``image`` every 1/``frame_hz`` s, on the wall clock."""

    platform = "fake"
    control_level = ControlLevel.ATTITUDE

    def __init__(
        self,
        image: np.ndarray | None,
        navdata_hz: float = 15.0,
        frame_hz: float = 10.0,
        battery_pct: float = 90.0,
        link: bool = True,
    ):
        self.image = image
        self.navdata_period_s = 1.0 / navdata_hz
        self.frame_period_s = 1.0 / frame_hz
        self.battery_pct = battery_pct
        self.link = link
        self.t0 = time.monotonic()
        self.navdata_sent = 0
        self.frames_sent = 0
        self.commands: list[DroneCommand] = []
        self.modes: list[ModeCommand] = []
        self.closed = False

    def navdata(self) -> Navdata | None:
        now = time.monotonic() - self.t0
        if not self.link or now < self.navdata_sent * self.navdata_period_s:
            return None
        self.navdata_sent += 1
        return Navdata(now, FlightMode.LANDED, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.battery_pct)

    def frame(self) -> CameraFrame | None:
        now = time.monotonic() - self.t0
        if self.image is None or not self.link or now < self.frames_sent * self.frame_period_s:
            return None
        self.frames_sent += 1
        return CameraFrame(now, self.image)

    def link_ok(self) -> bool:
        return self.link

    def send_command(self, command: DroneCommand) -> None:
        self.commands.append(command)

    def send_mode(self, command: ModeCommand) -> None:
        self.modes.append(command)

    def close(self) -> None:
        self.closed = True
