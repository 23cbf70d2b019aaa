"""The fleet file: which real (or emulated) drone each agent of ``imavctl run --fleet`` flies.

TOML, validated by pydantic (unknown keys rejected, errors name the key path)::

    [[drones]]
    id = 1                      # the agent's drone id (1..N, each once)
    platform = "tello"          # ardrone2 | tello | mavlink (imavctl.platform.registry)
    address = "192.168.1.21"    # the drone's IPv4 address
    ports = { state = 0, video = 0 }   # optional, the platform's port names (0: OS-chosen)
    camera = "cam-tello-1.toml" # camera calibration (imavctl calibrate), relative to this file
    pad = 1                     # take-off pad number in the arena (1-based)

    [drones.emulator]           # optional: how `imavctl emulate` fakes this drone
    seed = 1

A ``platform = "mavlink"`` drone (PX4 / ArduPilot) may add a ``[drones.mavlink]`` table: ``url``
(the connection, default ``udpout://<address>:<ports.mavlink or 14550>``; ``serial:///dev/ttyAMA0:
921600`` on a companion computer wired to the autopilot), ``video`` (the companion camera: a V4L2
device index such as "0", a device path, or a stream URL; default ``tcp://<address>:<ports.video>``
when the ports name one, else no camera) and ``autopilot`` ("px4", "ardupilot" or "auto": the
driver refuses a vehicle whose heartbeat says otherwise).

Paths are resolved against the fleet file's folder. A top-level ``arena = "imav2013"`` (a name,
found as a mission header's arena is, or a TOML path) is the arena ``emulate`` and ``preflight``
use; ``run`` flies the mission's arena.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from imavctl.config import FiniteFloat, StrictModel, load_model
from imavctl.errors import ConfigError
from imavctl.platform.registry import PLATFORMS


class EmulatorSettings(StrictModel):
    """How ``imavctl emulate`` runs this drone's emulator (ignored by ``run`` and ``preflight``)."""

    seed: int = Field(default=0, ge=0, description="seed of the emulated drone's simulator")
    video_fps: FiniteFloat | None = Field(
        default=None, ge=0.0, description="video frame rate (Hz); default the emulator's"
    )
    battery_pct: FiniteFloat | None = Field(
        default=None, ge=0.0, le=100.0, description="initial battery charge (%)"
    )
    autopilot: Literal["px4", "ardupilot"] | None = Field(
        default=None, description="the emulated autopilot of a mavlink drone (default px4)"
    )


class MavlinkSettings(StrictModel):
    """How the driver reaches a PX4 / ArduPilot vehicle and its companion camera."""

    url: str | None = Field(
        default=None,
        description="MAVLink connection URL (udp://, udpout://, tcp://, serial://); default "
        "udpout://<address>:<ports.mavlink or 14550>",
    )
    video: str | None = Field(
        default=None,
        description="companion camera: a V4L2 index ('0'), a device path or a stream URL; "
        "default tcp://<address>:<ports.video> when the ports name one",
    )
    autopilot: Literal["auto", "px4", "ardupilot"] = Field(
        default="auto", description="the autopilot expected (its heartbeat must say so)"
    )


class FleetDrone(StrictModel):
    """One drone of the fleet."""

    id: int = Field(ge=1, le=99, description="drone id (the agent's)")
    platform: str = Field(description="platform name: " + ", ".join(sorted(PLATFORMS)))
    address: str = Field(description="the drone's IPv4 address")
    ports: dict[str, Annotated[int, Field(ge=0, le=65535)]] = Field(
        default_factory=dict, description="the platform's ports"
    )
    camera: Path | None = Field(default=None, description="camera calibration TOML")
    pad: int = Field(ge=1, description="take-off pad number (1-based)")
    emulator: EmulatorSettings | None = None
    mavlink: MavlinkSettings | None = None

    @field_validator("platform")
    @classmethod
    def _known_platform(cls, name: str) -> str:
        if name not in PLATFORMS:
            raise ValueError(f"unknown platform {name!r} (known: {', '.join(sorted(PLATFORMS))})")
        return name

    @field_validator("address")
    @classmethod
    def _ipv4(cls, address: str) -> str:
        try:
            ipaddress.IPv4Address(address)
        except ValueError:
            raise ValueError(f"{address!r} is not an IPv4 address") from None
        return address

    @model_validator(mode="after")
    def _platform_ports(self) -> FleetDrone:
        allowed = PLATFORMS[self.platform].port_names
        unknown = sorted(set(self.ports) - set(allowed))
        if unknown:
            raise ValueError(
                f"ports {unknown} are not ports of platform {self.platform!r} "
                f"(it has: {', '.join(allowed) or 'none'})"
            )
        if self.mavlink is not None and self.platform != "mavlink":
            raise ValueError(f"a [mavlink] table on a {self.platform!r} drone (only 'mavlink')")
        return self

    @property
    def driver_settings(self) -> MavlinkSettings | None:
        """The platform's own settings table (``mavlink``), for its driver factory."""
        if self.platform == "mavlink":
            return self.mavlink or MavlinkSettings()
        return None

    @property
    def pad_index(self) -> int:
        """0-based index of the pad in the arena's list."""
        return self.pad - 1


class Fleet(StrictModel):
    """Every drone of a run, each with its own platform, address, camera and pad."""

    arena: str | None = Field(
        default=None,
        description="the arena flown (a name found as a mission header's, or a TOML path); "
        "`run` uses the mission's, `emulate` and `preflight` this one",
    )
    drones: list[FleetDrone] = Field(min_length=1, max_length=32)

    @model_validator(mode="after")
    def _unique(self) -> Fleet:
        ids = [d.id for d in self.drones]
        if sorted(ids) != list(range(1, len(ids) + 1)):
            raise ValueError(f"drone ids must be 1..{len(ids)}, each once (got {ids})")
        pads = [d.pad for d in self.drones]
        if len(set(pads)) != len(pads):
            raise ValueError(f"two drones on the same pad (pads {pads})")
        # one address per drone, unless both name different fixed ports (emulators on one host)
        seen: dict[str, FleetDrone] = {}
        for drone in self.drones:
            other = seen.get(drone.address)
            if other is not None and not _distinct_ports(other.ports, drone.ports):
                raise ValueError(
                    f"drones {other.id} and {drone.id} share the address {drone.address} "
                    "(give each its own address, or different non-zero ports)"
                )
            seen[drone.address] = drone
        return self

    @property
    def platforms(self) -> list[str]:
        return sorted({d.platform for d in self.drones})


def _distinct_ports(a: dict[str, int], b: dict[str, int]) -> bool:
    """True if every port both name is fixed (non-zero) and differs."""
    common = set(a) & set(b)
    return bool(common) and all(a[n] != 0 and b[n] != 0 and a[n] != b[n] for n in common)


def load_fleet(path: Path, arena_pads: int | None = None) -> Fleet:
    """Read and check a fleet file; camera paths become relative to the file's folder.

    Parameters
    ----------
    path : Path
        The fleet TOML file.
    arena_pads : int, optional
        Number of take-off pads of the arena flown: each drone's pad must be one of them.

    Raises
    ------
    ConfigError
        Unreadable file, unknown key, bad value (naming its key path), a pad the arena lacks, a
        missing camera file.
    """
    fleet = load_model(Fleet, path, "fleet file")
    drones = []
    for k, drone in enumerate(fleet.drones):
        where = f"drones[{k}] (id {drone.id})"
        if arena_pads is not None and drone.pad > arena_pads:
            raise ConfigError(
                f"{path}: {where}.pad: pad {drone.pad}, but the arena has {arena_pads} pads"
            )
        camera = drone.camera
        if camera is not None and not camera.is_absolute():
            camera = (path.parent / camera).resolve()
        if camera is not None and not camera.is_file():
            raise ConfigError(f"{path}: {where}.camera: no calibration file {camera}")
        drones.append(drone.model_copy(update={"camera": camera}))
    return fleet.model_copy(update={"drones": drones})
