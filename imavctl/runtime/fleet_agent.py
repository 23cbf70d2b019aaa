"""An agent's link to its real drone in ``imavctl run --fleet`` (and ``imavctl agent --fleet``).

The fleet entry of the agent's id names the platform, address, ports, camera calibration and pad;
``open_fleet_link`` opens the platform's driver (``imavctl.platform.registry``) stamped with the
mission clock, and the agent's marker observations come from the ArUco detector on the driver's
decoded frames with the drone's own calibration (undistorting raw corners when it has distortion;
frames of another size are refused and counted). The same ``Agent`` flies; only the driver differs.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from imavctl.agent.marker_detector import FrameDetectorSource, MarkerDetector
from imavctl.arena.model import Arena
from imavctl.errors import UsageError
from imavctl.platform.calibration import load_calibration
from imavctl.platform.driver import Driver
from imavctl.platform.fleet import FleetDrone, load_fleet
from imavctl.platform.registry import platform_info

log = logging.getLogger("imavctl.agent")


class FleetRejects:
    """What the link to a real drone dropped, by reason, for the agent's status (as a
    ``RejectCounter``): malformed navdata and undecodable video (the driver's counters), frames
    the detector refused (not the calibration's size)."""

    def __init__(self, driver: Driver, entry: FleetDrone, source: FrameDetectorSource):
        self.driver = driver
        self.entry = entry
        self.source = source
        self._size_error_logged = False

    def counts(self) -> dict[str, int]:
        counters = getattr(self.driver, "counters", None)
        out = {
            "navdata malformed": int(getattr(counters, "navdata_malformed", 0)),
            "video undecodable": int(getattr(counters, "decode_errors", 0)),
            "frame size not the calibration's": self.source.frames_rejected,
        }
        if self.source.first_error is not None and not self._size_error_logged:
            self._size_error_logged = True
            log.error("drone %d: %s", self.entry.id, self.source.first_error)
        return {reason: n for reason, n in out.items() if n}

    @property
    def count(self) -> int:
        return sum(self.counts().values())


@dataclass
class FleetLink:
    """A real drone's driver (the platform's own), its marker source and its fleet entry."""

    driver: Driver
    source: FrameDetectorSource
    entry: FleetDrone
    rejects: FleetRejects


def open_fleet_link(
    fleet_path: Path, drone_id: int, arena: Arena, clock: Callable[[], float]
) -> FleetLink:
    """Open drone ``drone_id``'s driver and its marker source (see the module docstring).

    Raises
    ------
    ConfigError, UsageError
        A bad fleet file, no entry for this id, no calibration, a driver that cannot connect.
    """
    fleet = load_fleet(fleet_path, arena_pads=len(arena.pads))
    entry = next((d for d in fleet.drones if d.id == drone_id), None)
    if entry is None:
        raise UsageError(f"{fleet_path} has no drone {drone_id}")
    info = platform_info(entry.platform)
    if entry.camera is None:
        raise UsageError(
            f"{fleet_path}: drone {drone_id} has no camera calibration",
            hint="imavctl calibrate ... --out cam.toml, then camera = 'cam.toml' in the fleet file",
        )
    calibration = load_calibration(entry.camera)
    camera = calibration.camera_model(info.camera)
    driver = info.open_driver(entry.address, entry.ports, clock, entry.driver_settings)
    detector = MarkerDetector.for_arena(arena, camera, undistort=calibration.has_distortion)
    source = FrameDetectorSource(driver, detector)
    return FleetLink(driver, source, entry, FleetRejects(driver, entry, source))
