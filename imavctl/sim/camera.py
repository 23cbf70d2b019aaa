"""The simulated front camera of a SimDriver: geometric marker sensor or rendered frames.

``geometric`` (default, fast) returns MarkerObservations made like a camera makes them (corners
projected, pixel noise, PnP); ``render`` returns a 640x360 grayscale frame that the agent's real
ArUco MarkerDetector processes, as it would a real drone's frames.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from imavctl.messages import MarkerObservations
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import other_drones_as_spheres
from imavctl.sim.world import World

CameraMode = Literal["geometric", "render"]


class SimCamera:
    def __init__(
        self,
        world: World,
        drone_index: int,
        mode: CameraMode,
        rng: np.random.Generator,
        camera: CameraModel | None = None,
    ):
        self.world = world
        self.drone_index = drone_index
        self.mode = mode
        self.rng = rng
        self.camera = camera or CameraModel()
        self.blind_until_s = -1.0
        self.blind_from_s = float("inf")
        if mode == "render":
            from imavctl.sim.camera_render import CameraRenderer

            self._renderer = CameraRenderer(world.arena, self.camera)
        else:
            from imavctl.sim.marker_sensor import GeometricMarkerSensor

            self._sensor = GeometricMarkerSensor(world.arena, self.camera)
        self._drone_radius_m = world.arena.drone.radius_m

    def capture(self, now_s: float) -> np.ndarray | MarkerObservations | None:
        pose = self.world.truth_pose(self.drone_index)
        if self.blind_from_s <= now_s < self.blind_until_s:
            return MarkerObservations(now_s, ()) if self.mode == "geometric" else None
        yaw_rate = float(self.world.truth_yaw_rate(self.drone_index))
        if self.mode == "render":
            return self._renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self.rng)
        return self._sensor.observe(
            pose, self.rng, now_s, occluders=self._other_drones(), yaw_rate_radps=yaw_rate
        )

    def _other_drones(self) -> np.ndarray | None:
        """Other airborne drones as spheres [x, y, z, r]: they hide markers behind them."""
        return other_drones_as_spheres(
            self.world.truth_array(), self.drone_index, self._drone_radius_m
        )


class CameraDriver:
    """A Driver that adds a simulated camera to a SimDriver (all other calls pass through)."""

    def __init__(self, driver, camera: SimCamera):
        self._driver = driver
        self._camera = camera

    def navdata(self):
        return self._driver.navdata()

    def send_command(self, command) -> None:
        self._driver.send_command(command)

    def send_mode(self, command) -> None:
        self._driver.send_mode(command)

    def link_ok(self) -> bool:
        return self._driver.link_ok()

    def camera(self):
        if not self._driver.link_ok():
            return None
        return self._camera.capture(self._camera.world.time_s)

    def __getattr__(self, name):
        return getattr(self._driver, name)
