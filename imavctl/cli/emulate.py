"""``imavctl emulate``: one emulated drone per fleet entry, on its loopback address, until Ctrl-C.

Each emulator speaks its platform's real wire protocol on real sockets and flies the project's
simulator (``imavctl.emulate``); ``imavctl run MISSION --fleet FLEET.toml`` (or ``preflight``)
then flies them through the real drivers, exactly as it would fly the drones themselves.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from imavctl.cli.common import cli_errors, stdout
from imavctl.errors import UsageError

EmulatorFactory = Callable[[Any, Any], tuple[Any, str]]
"""(arena, FleetDrone) -> (an emulator with close(), where it listens)."""


def _settings(drone: Any, battery_keyword: str | None = None) -> dict[str, Any]:
    """The fleet entry's emulator settings as keyword arguments: seed, video_fps and, for an
    emulator that takes it at construction, the battery level as ``battery_keyword``."""
    settings = drone.emulator
    kwargs: dict[str, Any] = {"seed": settings.seed if settings else 0}
    if settings is not None and settings.video_fps is not None:
        kwargs["video_fps"] = settings.video_fps
    if battery_keyword and settings is not None and settings.battery_pct is not None:
        kwargs[battery_keyword] = settings.battery_pct
    return kwargs


def _ardrone2(arena: Any, drone: Any) -> tuple[Any, str]:
    from imavctl.emulate.ardrone import ArdroneEmulator
    from imavctl.platform import ardrone_protocol as proto

    settings = drone.emulator
    emulator = ArdroneEmulator(
        arena,
        drone.pad_index,
        host=drone.address,
        at_port=drone.ports.get("at", proto.AT_PORT),
        navdata_port=drone.ports.get("navdata", proto.NAVDATA_PORT),
        video_port=drone.ports.get("video", proto.VIDEO_PORT),
        **_settings(drone),
    )
    if settings is not None and settings.battery_pct is not None:
        emulator.set_battery_pct(settings.battery_pct)
    where = (
        f"AT udp {drone.address}:{emulator.at_port}, navdata udp {drone.address}:"
        f"{emulator.navdata_port}, video tcp {drone.address}:{emulator.video_port}"
    )
    return emulator, where


def _tello(arena: Any, drone: Any) -> tuple[Any, str]:
    from imavctl.emulate.tello import TelloEmulator

    kwargs = _settings(drone, "battery_initial_pct")
    emulator = TelloEmulator(arena, drone.pad_index, drone.address, **kwargs)
    return emulator, f"SDK commands udp {drone.address}:{emulator.command_port}"


def _mavlink(arena: Any, drone: Any) -> tuple[Any, str]:
    from imavctl.emulate.mavlink import MavlinkEmulator
    from imavctl.platform import mavlink as mav

    settings = drone.emulator
    kwargs = _settings(drone, "battery_initial_pct")
    if settings is not None and settings.autopilot is not None:
        kwargs["autopilot"] = settings.autopilot
    emulator = MavlinkEmulator(
        arena,
        drone.pad_index,
        drone.address,
        port=drone.ports.get("mavlink", mav.DEFAULT_PORT),
        video_port=drone.ports.get("video"),
        **kwargs,
    )
    where = f"{emulator.autopilot} MAVLink udp {drone.address}:{emulator.port}"
    if emulator.video_port is not None:
        where += f", camera tcp {drone.address}:{emulator.video_port}"
    return emulator, where


EMULATORS: dict[str, EmulatorFactory] = {
    "ardrone2": _ardrone2,
    "tello": _tello,
    "mavlink": _mavlink,
}
"""Platform name -> emulator factory (tests add fakes)."""


@cli_errors
def emulate(
    fleet: Path = typer.Option(..., "--fleet", help="The fleet file (TOML)."),
    arena: Path | None = typer.Option(
        None, "--arena", help="Arena TOML (default: the fleet file's arena)."
    ),
    fault: list[str] = typer.Option(
        [],
        "--fault",
        help="Pull a drone's link (repeatable): link:D@T0-T1 = drone D (fleet id) sends nothing "
        "and hears nothing from T0 to T1 s after its take-off; its firmware's failsafe acts.",
    ),
    truth: Path | None = typer.Option(
        None,
        "--truth",
        help="Write each drone's true pose (JSON lines, 10 Hz: wall time, id, x, y, z, mode).",
    ),
) -> None:
    """Start one emulated drone per fleet entry on its (loopback) address; run until Ctrl-C."""
    import json

    from imavctl.cli.preflight import load_fleet_and_arena
    from imavctl.runtime.faults import EmulatorLinkPulls, parse_faults

    fleet_model, arena_model = load_fleet_and_arena(fleet, arena)
    ids = sorted(d.id for d in fleet_model.drones)
    faults = parse_faults(fault, max(ids))
    for f in faults:
        if f.kind != "link" or f.drone not in ids:
            raise UsageError(
                f"--fault {f.spec}: emulate takes link:D@T0-T1 faults of the fleet's drones",
                hint=f"fleet ids: {ids}",
            )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    emulators = start_emulators(fleet_model, arena_model, print_line=_print)
    by_id = dict(zip(ids, emulators, strict=True))
    pulls = EmulatorLinkPulls(faults, by_id)
    truth_file = open(truth, "w", encoding="utf-8") if truth else None  # noqa: SIM115
    try:
        _print(f"{len(emulators)} emulated drone(s) running; Ctrl-C stops them")
        modes: dict[int, str] = {}  # drone id -> its last printed flight mode
        while not stop.is_set():
            pulls.poll(time.monotonic())
            while pulls.log:
                _print(pulls.log.pop(0))
            now = time.time()
            for drone_id, emulator in by_id.items():
                mode = emulator.flight_mode.value
                if modes.get(drone_id) != mode:
                    # what the firmware did, on the console: a landing nobody commanded shows
                    _print(f"drone {drone_id}: {mode}{_own_landings(emulator)}")
                    modes[drone_id] = mode
                if truth_file is not None:
                    x, y, z = emulator.truth_pose()[:3]
                    row = {"t": now, "id": drone_id, "x": x, "y": y, "z": z, "mode": mode}
                    truth_file.write(json.dumps(row) + "\n")
            if truth_file is not None:
                truth_file.flush()
            time.sleep(0.1)
    finally:
        if truth_file is not None:
            truth_file.close()
        for emulator in emulators:
            emulator.close()


def _own_landings(emulator: Any) -> str:
    """The firmware's own landings so far (the Tello counts them), for the mode-change line."""
    counts = [
        f"{label} {getattr(emulator, name)}"
        for name, label in (
            ("auto_landings", "no-command landings"),
            ("low_battery_landings", "low-battery landings"),
        )
        if getattr(emulator, name, 0)
    ]
    return f" ({', '.join(counts)})" if counts else ""


def _print(text: str) -> None:
    stdout.print(text, markup=False, highlight=False)
    stdout.file.flush()


def start_emulators(fleet: Any, arena: Any, print_line: Callable[[str], None] = _print) -> list:
    """One emulator per drone of ``fleet`` (closed again if one fails to start)."""
    started: list[Any] = []
    try:
        for drone in sorted(fleet.drones, key=lambda d: d.id):
            factory = EMULATORS.get(drone.platform)
            if factory is None:
                raise UsageError(
                    f"drone {drone.id}: no emulator for platform {drone.platform!r}",
                    hint="emulated platforms: " + ", ".join(sorted(EMULATORS)),
                )
            try:
                emulator, where = factory(arena, drone)
            except OSError as error:
                raise UsageError(
                    f"drone {drone.id}: cannot listen on {drone.address}: {error}",
                    hint="another emulator (or a drone's program) already uses these ports",
                ) from None
            started.append(emulator)
            print_line(f"drone {drone.id} ({drone.platform}, pad {drone.pad}) listening: {where}")
    except BaseException:
        for emulator in started:
            emulator.close()
        raise
    return started
