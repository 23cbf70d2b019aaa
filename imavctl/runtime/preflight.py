"""Pre-flight checks of a fleet of real (or emulated) drones, before any motor starts.

For each drone of the fleet file its driver is opened (the drone stays on the ground: no take-off,
no command but the drivers' own keep-alive) and, over ``window_s`` of listening from the first
decoded frame on (a rate below its threshold is measured again, up to ``MAX_WINDOWS`` windows, and
the best window is reported: a host or WiFi stall of a moment is not a drone fault):

1. **link**: the driver's ``link_ok()`` within ``LINK_WAIT_S``;
2. **navdata rate**: navdata packets per second, at least ``RATE_FRACTION`` of the platform's rate;
3. **battery**: the last navdata's charge, at least the platform's take-off minimum;
4. **calibration**: the fleet entry names a calibration file, and it is for the frames' size;
5. **frames**: decoded front-camera frames per second, at least ``MIN_FRAME_HZ``;
6. **autopilot** (drivers that report one, e.g. MAVLink): the autopilot's own pre-arm state:
   disarmed, every sensor it enabled healthy (SYS_STATUS), and its estimator holding a local
   position (when it reports its estimator);
7. **localized on its pad**: the arena's markers seen in those frames (the agent's ArUco detector
   and PnP), each giving the drone's position from the marker's known position and the marker's
   offset in the drone's frame (the drone level and heading the pad's way, as it is placed); their
   median is within ``PAD_TOLERANCE_M`` of the drone's own pad (a drone on the wrong pad, turned
   the wrong way, or a calibration that gives wrong ranges fails here). When no marker of the
   arena is in view from the ground (the IMAV 2013 arena from pads 1 and 2: the markers hang
   above the grounded camera's field of view) the check cannot decide and warns instead; put a
   marker in view of each pad to make it decisive.

Every check prints what was measured and the threshold. ``run_preflight`` returns the results;
``imavctl preflight`` prints them and exits 1 if any failed; ``imavctl run --fleet`` runs them
first and arms only after the operator confirms.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from imavctl.agent.marker_detector import FrameSizeError, MarkerDetector
from imavctl.arena.model import Arena
from imavctl.errors import ImavError
from imavctl.platform.calibration import CameraCalibration, load_calibration
from imavctl.platform.driver import Driver
from imavctl.platform.fleet import Fleet, FleetDrone
from imavctl.platform.registry import platform_info

LINK_WAIT_S = 10.0  # a driver connecting (Tello: SDK mode, first state datagram)
WINDOW_S = 3.0  # listening window for the rates
RATE_FRACTION = 0.7  # navdata rate at least this fraction of the platform's
MIN_FRAME_HZ = 5.0
MAX_WINDOWS = 3  # a rate below its threshold is measured again, up to this many windows
PAD_TOLERANCE_M = 0.5  # horizontal distance of the marker fix to the pad centre


@dataclass
class Check:
    name: str
    ok: bool
    measured: str
    threshold: str
    warning: bool = False
    """Passed, but could not be decided (printed as a warning, not a failure)."""


@dataclass
class DroneChecks:
    drone_id: int
    platform: str
    address: str
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.checks) and all(c.ok for c in self.checks)


DriverOpener = Callable[[FleetDrone], Driver]


def open_fleet_driver(drone: FleetDrone) -> Driver:
    """The drone's driver from the platform registry (it connects on construction)."""
    info = platform_info(drone.platform)
    return info.open_driver(drone.address, drone.ports, settings=drone.driver_settings)


def check_drone(
    drone: FleetDrone,
    arena: Arena,
    opener: DriverOpener = open_fleet_driver,
    window_s: float = WINDOW_S,
) -> DroneChecks:
    """All the checks of one drone (see the module docstring); never raises for a drone fault."""
    info = platform_info(drone.platform)
    result = DroneChecks(drone.id, drone.platform, drone.address)
    add = result.checks.append
    calibration: CameraCalibration | None = None
    calibration_error = ""
    if drone.camera is not None:
        try:
            calibration = load_calibration(drone.camera)
        except ImavError as error:
            calibration_error = str(error)
    link_within = f"up within {LINK_WAIT_S:.0f} s"
    try:
        driver = opener(drone)
    except (ImavError, OSError) as error:
        add(Check("link", False, f"cannot connect: {error}", link_within))
        return result
    try:
        deadline = time.monotonic() + LINK_WAIT_S
        while not driver.link_ok() and time.monotonic() < deadline:
            time.sleep(0.02)
        link = driver.link_ok()
        add(Check("link", link, "up" if link else f"down after {LINK_WAIT_S:.0f} s", link_within))
        if not link:
            return result
        counters = getattr(driver, "counters", None)
        frames: list[Any] = []
        # the stream's first frame can wait for a key frame: the rates are counted from it on
        navdata, _n, _k = _listen(driver, frames, LINK_WAIT_S, until_frame=True)
        want = RATE_FRACTION * info.navdata_hz

        def margin(window: tuple[float, float, int, float]) -> float:
            """How far the worse of the two rates is from its threshold (>= 1: both pass)."""
            return min(window[0] / want, window[1] / MIN_FRAME_HZ)

        best: tuple[float, float, int, float] | None = None  # (navdata Hz, frame Hz, n, s)
        windows = 0
        while windows < MAX_WINDOWS and (best is None or margin(best) < 1.0):
            # a transient stall (the host, the WiFi) is measured again, up to MAX_WINDOWS
            windows += 1
            packets0 = getattr(counters, "navdata_packets", None)
            start = time.monotonic()
            latest, polled, counted = _listen(driver, frames, window_s)
            navdata = latest or navdata
            elapsed = time.monotonic() - start
            packets1 = getattr(counters, "navdata_packets", None)
            packets = (
                packets1 - packets0 if packets0 is not None and packets1 is not None else polled
            )
            window = (packets / elapsed, counted / elapsed, counted, elapsed)
            if best is None or margin(window) > margin(best):
                best = window
        assert best is not None
        rate, frame_hz, counted, elapsed = best
        of = f", best of {windows} windows" if windows > 1 else ""
        add(Check("navdata rate", rate >= want, f"{rate:.1f} Hz{of}", f">= {want:.1f} Hz"))
        battery = navdata.battery_pct if navdata is not None else None
        add(
            Check(
                "battery",
                battery is not None and battery >= info.takeoff_battery_min_pct,
                "no navdata" if battery is None else f"{battery:.0f} %",
                f">= {info.takeoff_battery_min_pct:.0f} %",
            )
        )
        size = (
            f"{frames[-1].image.shape[1]}x{frames[-1].image.shape[0]} px" if frames else "no frame"
        )
        if calibration is None:
            measured = calibration_error or "no camera calibration in the fleet file"
            add(Check("calibration", False, measured, "a calibration for the frame size"))
        else:
            expected = f"{calibration.width_px}x{calibration.height_px} px"
            add(
                Check(
                    "calibration",
                    bool(frames) and size == expected,
                    f"frames {size}",
                    f"{expected} ({drone.camera.name if drone.camera else ''})",
                )
            )
        add(
            Check(
                "frames decoded",
                frame_hz >= MIN_FRAME_HZ,
                f"{counted} in {elapsed:.1f} s ({frame_hz:.1f} Hz{of})",
                f">= {MIN_FRAME_HZ:.0f} Hz",
            )
        )
        prearm = getattr(driver, "prearm_state", None)
        if callable(prearm):
            add(_autopilot_check(prearm()))
        add(_pad_check(drone, arena, calibration, frames))
    finally:
        driver.close()
    return result


def _listen(
    driver: Driver, frames: list[Any], duration_s: float, until_frame: bool = False
) -> tuple[Any, int, int]:
    """Poll the driver for ``duration_s`` (or, with ``until_frame``, until its first frame),
    appending each frame to ``frames``; returns (the last navdata or None, navdata polled,
    frames got)."""
    navdata, polled, counted = None, 0, 0
    end = time.monotonic() + duration_s
    while time.monotonic() < end and not (until_frame and counted):
        item = driver.navdata()
        if item is not None:
            navdata, polled = item, polled + 1
        frame = driver.frame()
        if frame is not None:
            frames.append(frame)
            counted += 1
        time.sleep(0.002)
    return navdata, polled, counted


def _autopilot_check(state: dict[str, Any]) -> Check:
    """The autopilot's own pre-arm state (a MAVLink driver's ``prearm_state``)."""
    healthy = bool(state.get("sensors_healthy"))
    armed = bool(state.get("armed"))
    estimator = state.get("estimator_ok")
    sensors = (
        "sensors healthy"
        if healthy
        else f"unhealthy sensors 0x{state.get('unhealthy_sensors', 0):x}"
    )
    if estimator is None:
        position = "estimator not reported"
    else:
        position = "local position" if estimator else "NO local position"
    measured = (
        f"{state.get('autopilot') or 'unknown'} in {state.get('mode')}, "
        f"{'ARMED' if armed else 'disarmed'}, {sensors}, {position}"
    )
    return Check(
        "autopilot",
        healthy and not armed and estimator is not False,
        measured,
        "disarmed, every enabled sensor healthy (SYS_STATUS), a local position estimate",
        warning=estimator is None,
    )


def _pad_check(
    drone: FleetDrone, arena: Arena, calibration: CameraCalibration | None, frames: list
) -> Check:
    """The drone's position from the markers it sees, against its pad."""
    pad = arena.pad_for(drone.pad_index)
    threshold = f"within {PAD_TOLERANCE_M:.2f} m of pad {drone.pad} ({pad.x:.2f}, {pad.y:.2f})"
    if calibration is None or not frames:
        return Check("localized on its pad", False, "no calibrated frames", threshold)
    detector = MarkerDetector.for_arena(
        arena, calibration.camera_model(), undistort=calibration.has_distortion
    )
    markers = {m.id: m for m in arena.markers}
    cos_yaw, sin_yaw = math.cos(math.radians(pad.yaw_deg)), math.sin(math.radians(pad.yaw_deg))
    xs: list[float] = []
    ys: list[float] = []
    for frame in frames[-10:]:
        try:
            observations = detector.detect(frame.image, frame.time_s)
        except FrameSizeError as error:
            return Check("localized on its pad", False, str(error), threshold)
        for obs in observations.observations:
            marker = markers.get(obs.marker_id)
            if marker is None:
                continue
            # on the ground: level, heading the pad's way; the marker's position minus its offset
            # in the drone's frame turned to the world (a single marker's PnP orientation is too
            # noisy at several metres to carry the position)
            fx, fy = obs.pose_in_drone[0], obs.pose_in_drone[1]
            xs.append(marker.x - (cos_yaw * fx - sin_yaw * fy))
            ys.append(marker.y - (sin_yaw * fx + cos_yaw * fy))
    if not xs:
        # the IMAV arena's markers hang above a grounded front camera's view from pads 1-2: the
        # agent localizes after its take-off; a marker in view of each pad makes this decisive
        return Check(
            "localized on its pad",
            True,
            "no marker of the arena in view from the ground: not checked",
            threshold,
            warning=True,
        )
    x, y = statistics.median(xs), statistics.median(ys)
    distance = math.hypot(x - pad.x, y - pad.y)
    return Check(
        "localized on its pad",
        distance <= PAD_TOLERANCE_M,
        f"({x:.2f}, {y:.2f}) from {len(xs)} marker fixes, {distance:.2f} m off",
        threshold,
    )


def run_preflight(
    fleet: Fleet,
    arena: Arena,
    opener: DriverOpener = open_fleet_driver,
    window_s: float = WINDOW_S,
) -> list[DroneChecks]:
    """The checks of every drone of ``fleet``, in id order."""
    return [
        check_drone(drone, arena, opener, window_s)
        for drone in sorted(fleet.drones, key=lambda d: d.id)
    ]


def checklist_lines(results: list[DroneChecks]) -> list[str]:
    """The printed checklist: one block per drone, one line per check."""
    lines = []
    for drone in results:
        verdict = "READY" if drone.ok else "NOT READY"
        lines.append(f"drone {drone.drone_id} ({drone.platform} at {drone.address}): {verdict}")
        for check in drone.checks:
            mark = "FAIL" if not check.ok else "warn" if check.warning else "ok  "
            lines.append(f"  [{mark}] {check.name}: {check.measured} (needs {check.threshold})")
    return lines
