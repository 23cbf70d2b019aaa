"""The Driver protocol: navdata in; attitude/yaw-rate/climb commands and mode commands out.

The simulated driver is the first implementation; a real AR Drone (or any platform with an
attitude-level autopilot) fits behind the same three methods.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from imavctl.messages import DroneCommand, MarkerObservations, ModeCommand, Navdata


class Driver(Protocol):
    def navdata(self) -> Navdata | None:
        """The latest navdata, or None if nothing new arrived since the last call."""

    def send_command(self, command: DroneCommand) -> None:
        """Set the attitude/rate command (used only in FLYING)."""

    def send_mode(self, command: ModeCommand) -> None:
        """Take off, land, hover, move, emergency, reset."""

    def link_ok(self) -> bool:
        """False while the link to the drone is lost (navdata stale)."""

    def camera(self) -> np.ndarray | MarkerObservations | None:
        """The latest front-camera frame (grayscale, for the MarkerDetector), or marker
        observations already made by a simulated camera+detector (the geometric sensor), or None."""
