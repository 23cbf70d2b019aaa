"""Platforms a fleet file may name, and how to open each one's Driver.

``PLATFORMS`` maps a platform name ("ardrone2", "tello", "mavlink") to a ``PlatformInfo``: the port names its
fleet entries may set, the navdata rate its driver should see, the battery needed to take off, its
own failsafe (what the drone does without its ground station) and ``open_driver``. The drivers are
imported when a driver is opened, so a missing optional dependency only matters to its platform.

"sim" is the simulated World of ``imavctl run --drones N``: it has no driver to open (the World
process serves its drones); a fleet of real drones names real platforms. A plug-in adds its
platform to ``PLATFORMS``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from imavctl.errors import UsageError
from imavctl.platform.ardrone import ARDRONE_VIDEO_LAG_S, LINK_LOSS_FAILSAFE, LinkLossFailsafe
from imavctl.platform.camera import FRONT_CAMERA, CameraModel
from imavctl.platform.driver import Driver
from imavctl.platform.mavlink import COMPANION_CAMERA
from imavctl.platform.tello import TELLO_CAMERA, TELLO_LINK_LOSS, TELLO_VIDEO_LAG_S

COMPANION_VIDEO_LAG_S = 0.05
"""A MAVLink drone's companion camera (a USB/CSI camera read on the companion computer): how much
older a frame is than the telemetry read with it (s). An assumption, about one and a half frame
periods at 30 fps (exposure, transfer, the driver's buffer); no measurement of ours [ref §8.5]."""

DriverFactory = Callable[..., Driver]
"""(address, ports by name, clock[, settings=...]) -> an open Driver; ``settings`` (the fleet
entry's platform table, ``FleetDrone.driver_settings``) is passed only when there is one."""


@dataclass(frozen=True)
class PlatformInfo:
    """What the runtime and the pre-flight checks need to know of one platform."""

    name: str
    port_names: tuple[str, ...]
    """Keys a fleet entry's ``ports`` table may have (anything else is an error)."""
    navdata_hz: float
    """Navdata rate the driver should receive (Hz)."""
    failsafe: str
    """What the drone itself does on link loss, low battery or a silent ground station."""
    takeoff_battery_min_pct: float = 30.0
    """Below this charge (%) the pre-flight check fails: no take-off."""
    link_loss: LinkLossFailsafe | None = LINK_LOSS_FAILSAFE
    """The same as a model the agent plans with: after a link lost for good, when the drone
    stands on the floor. None when the platform is not known to land by itself (then the
    drone, and a silent neighbour, stay obstacles at their last pose until the run ends)."""
    video_lag_s: float = 0.0
    """How much older a camera frame is than the navdata arriving with it (s): the agent moves
    each marker view to the present by the odometry's motion over it (``AgentConfig.video_lag_s``)."""
    make_driver: DriverFactory | None = field(default=None, compare=False)
    """Opens the platform's driver (importing its module then); None: no driver to open."""
    camera: CameraModel = FRONT_CAMERA
    """The platform's front camera (its mounting and default intrinsics; a fleet entry's
    calibration file replaces the intrinsics)."""

    def open_driver(
        self,
        address: str,
        ports: Mapping[str, int],
        clock: Callable[[], float] = time.monotonic,
        settings: Any = None,
    ) -> Driver:
        """Open a driver to the drone at ``address`` (it connects on construction); ``settings``
        is the fleet entry's platform table (``FleetDrone.driver_settings``), if any."""
        make = self.make_driver
        if make is None:
            raise UsageError(
                f"platform {self.name!r} has no driver to open",
                hint="platform 'sim' drones are flown by `imavctl run --drones N` (the World)",
            )
        if settings is not None:
            return make(address, ports, clock, settings=settings)
        return make(address, ports, clock)


def _ardrone2(address: str, ports: Mapping[str, int], clock: Callable[[], float]) -> Driver:
    from imavctl.platform import ardrone_protocol as proto
    from imavctl.platform.ardrone_driver import ArdroneDriver

    return ArdroneDriver(
        address,
        at_port=int(ports.get("at", proto.AT_PORT)),
        navdata_port=int(ports.get("navdata", proto.NAVDATA_PORT)),
        video_port=int(ports.get("video", proto.VIDEO_PORT)),
        clock=clock,
    )


def _tello(address: str, ports: Mapping[str, int], clock: Callable[[], float]) -> Driver:
    from imavctl.platform.tello_driver import TelloDriver

    kwargs: dict[str, Any] = {f"{name}_port": int(port) for name, port in ports.items()}
    return TelloDriver(address, clock=clock, **kwargs)


def _mavlink(
    address: str, ports: Mapping[str, int], clock: Callable[[], float], settings: Any = None
) -> Driver:
    from imavctl.platform.mavlink_driver import open_mavlink_driver

    return open_mavlink_driver(address, ports, clock, settings)


PLATFORMS: dict[str, PlatformInfo] = {
    "sim": PlatformInfo(
        name="sim",
        port_names=(),
        navdata_hz=30.0,
        failsafe="the World's AR Drone failsafe: hover after 2 s without commands, land 20 s later",
    ),
    "ardrone2": PlatformInfo(
        name="ardrone2",
        port_names=("at", "navdata", "video"),
        navdata_hz=15.0,  # demo navdata rate
        failsafe=(
            "firmware: no AT command for 50 ms -> hover (watchdog); no command for 2 s -> "
            "link lost, hover, then land; battery low (VBAT_LOW) -> land"
        ),
        video_lag_s=ARDRONE_VIDEO_LAG_S,  # [ref §8.1]
        make_driver=_ardrone2,
    ),
    "tello": PlatformInfo(
        name="tello",
        port_names=("state", "video"),
        navdata_hz=10.0,  # the SDK's state string
        failsafe=("firmware: rc stops -> hover; no command for 15 s -> land; battery low -> land"),
        link_loss=TELLO_LINK_LOSS,  # lands 15 s after the last command [ref §6.1]
        video_lag_s=TELLO_VIDEO_LAG_S,  # an assumption [ref §8.2]
        make_driver=_tello,
        camera=TELLO_CAMERA,
    ),
    "mavlink": PlatformInfo(
        name="mavlink",
        port_names=("mavlink", "video"),
        navdata_hz=30.0,  # LOCAL_POSITION_NED, asked at 30 Hz
        failsafe=(
            "autopilot: set-points stop for COM_OF_LOSS_T (PX4) / GUID_TIMEOUT (ArduPilot) -> "
            "its offboard-loss action (hold, then land as configured); GCS heartbeat lost -> "
            "its data-link failsafe (NAV_DLL_ACT / FS_GCS_ENABLE); battery low -> land"
        ),
        # the action is the vehicle's parameters' (it may hold forever [ref §7.1, §7.3])
        link_loss=None,
        video_lag_s=COMPANION_VIDEO_LAG_S,  # an assumption [ref §8.5]
        make_driver=_mavlink,
        camera=COMPANION_CAMERA,
    ),
}


def platform_info(name: str) -> PlatformInfo:
    """The platform called ``name``; a UsageError listing the known ones otherwise."""
    info = PLATFORMS.get(name)
    if info is None:
        raise UsageError(
            f"unknown platform {name!r}", hint="known platforms: " + ", ".join(sorted(PLATFORMS))
        )
    return info
