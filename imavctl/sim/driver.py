"""SimDriver: the Driver protocol on top of the simulated World (time read from world.time_s).

Frames come from a ``RenderedCamera`` when one is given (``--camera render``); with the geometric
sensor the driver has no frames and the agent gets a ``GeometricMarkerSource`` instead.
Navdata is sampled when due (every 1/navdata_hz of world time, phase kept so the long-run rate
is exact). A link fault (``set_link(False)``) stops navdata and drops commands; like the AR Drone's
firmware watchdog, a FLYING drone that loses its link falls back to its own hover.

With the World's realism profile delays on, the driver delays what it delivers and accepts, so
the agent sees what a real link gives it: a navdata sample received at t describes the drone
at t - d_navdata (stamped t), and a command sent at t acts at t + d_command.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from imavctl.messages import CameraFrame, DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.platform.driver import ControlLevel
from imavctl.sim.camera import CameraMode, GeometricMarkerSource, RenderedCamera
from imavctl.sim.marker_sensor import MarkerSensorConfig
from imavctl.sim.realism import CameraRealism
from imavctl.sim.world import World


class SimDriver:
    """The Driver of drone ``drone_index`` of ``world`` (an AR Drone: attitude-level commands).

    Parameters
    ----------
    world : World
        The simulated world; the driver reads its clock (``world.time_s``, s).
    drone_index : int
        Index of the drone in the world (0-based; the agent's drone id is ``drone_index + 1``).
    navdata_hz : float
        Navdata rate in Hz of world time.
    camera : RenderedCamera, optional
        Source of the frames ``frame()`` returns; None: no frames (geometric sensor).
    """

    platform = "sim"
    control_level = ControlLevel.ATTITUDE

    def __init__(
        self,
        world: World,
        drone_index: int,
        navdata_hz: float = 30.0,
        camera: RenderedCamera | None = None,
    ):
        if not navdata_hz > 0.0:
            raise ValueError("navdata_hz must be > 0")
        if not 0 <= drone_index < world.n_drones:
            raise ValueError(f"drone_index {drone_index} out of range (world has {world.n_drones})")
        self.world = world
        self.drone_index = drone_index
        self.camera = camera
        self.period_s = 1.0 / navdata_hz
        self._next_due_s = world.time_s
        self._link = True
        self.commands_dropped = 0
        self.last_command = DroneCommand()
        self.navdata_delay_s = world.realism.delay_s("navdata")
        self.command_delay_s = world.realism.delay_s("command")

    def navdata(self) -> Navdata | None:
        if not self._link:
            return None
        now = self.world.time_s
        if now + 1e-9 < self._next_due_s:
            return None
        self._next_due_s += self.period_s
        if self._next_due_s <= now:  # fell behind by more than a period: resynchronise
            self._next_due_s = now + self.period_s
        return self.world.navdata(self.drone_index, now, self.navdata_delay_s)

    def frame(self) -> CameraFrame | None:
        """The camera's frame now (None without a camera, while blind or the link is down)."""
        if self.camera is None or not self._link:
            return None
        return self.camera.frame(self.world.time_s)

    def send_command(self, command: DroneCommand) -> None:
        if not self._link:
            self.commands_dropped += 1
            return
        self.last_command = command
        self.world.command(self.drone_index, command, self.command_delay_s)

    def send_mode(self, command: ModeCommand) -> None:
        if not self._link:
            self.commands_dropped += 1
            return
        self.world.mode(self.drone_index, command, self.command_delay_s)

    def link_ok(self) -> bool:
        return self._link

    def close(self) -> None:
        """Nothing to release: the world belongs to the runtime."""

    def set_link(self, ok: bool) -> None:
        """Fault hook: lose (False) or restore (True) the link."""
        if self._link and not ok and self.world.flight_mode(self.drone_index) is FlightMode.FLYING:
            self.world.mode(self.drone_index, ModeCommand.HOVER)
        if ok and not self._link:
            self._next_due_s = self.world.time_s
        self._link = ok


class SimDrone(NamedTuple):
    """What the runtime wires into drone i's agent in a simulation."""

    driver: SimDriver
    observation_source: GeometricMarkerSource | None
    """None: the agent's own detector over the driver's frames (render mode)."""
    camera: RenderedCamera | GeometricMarkerSource
    """Where the "blind" fault acts."""


def sim_drone(
    world: World,
    drone_index: int,
    mode: CameraMode,
    seed: np.random.SeedSequence | int,
    camera_realism: CameraRealism | None = None,
) -> SimDrone:
    """Drone ``drone_index``'s driver and camera in ``mode``, the camera's noise seeded by ``seed``;
    ``camera_realism`` (a realism profile's ``camera``) picks the corner model or the frames'
    effects (None: the ideal camera)."""
    rng = np.random.default_rng(seed)
    navdata_hz = world.realism.navdata_hz(world.config.navdata_hz)
    if mode == "render":
        effects = None if camera_realism is None else camera_realism.render_effects()
        camera = RenderedCamera(world, drone_index, rng, effects=effects)
        return SimDrone(
            SimDriver(world, drone_index, navdata_hz=navdata_hz, camera=camera), None, camera
        )
    driver = SimDriver(world, drone_index, navdata_hz=navdata_hz)
    corners = None if camera_realism is None else camera_realism.active_corner_model()
    config = None if corners is None else MarkerSensorConfig(corner_model=corners)
    source = GeometricMarkerSource(world, drone_index, rng, link_ok=driver.link_ok, config=config)
    return SimDrone(driver, source, source)
