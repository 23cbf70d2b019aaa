"""The simulated front camera of drone i, in one of two modes (``CameraMode``).

``render``: ``RenderedCamera`` draws a 640x360 grayscale frame of the arena; the SimDriver delivers
it like a real drone's video, and the agent's own ArUco detector finds the markers in it.
``geometric`` (default, fast): ``GeometricMarkerSource`` is an ObservationSource that makes the
detections straight from the truth, the way a camera and detector would (corners projected, pixel
noise, PnP): the runtime gives it to the agent instead of the detector.

Both take a "blind" fault window (``set_blind``): no frame (render), or images without markers
(geometric). Both see the world as it was the realism profile's video delay ago (capture,
encoding, WiFi, decoding), stamped with the time they are delivered.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np

from imavctl.messages import CameraFrame, MarkerObservations
from imavctl.platform.camera import CameraModel
from imavctl.sim.marker_sensor import (
    GeometricMarkerSensor,
    MarkerSensorConfig,
    other_drones_as_spheres,
)
from imavctl.sim.realism import RenderEffects
from imavctl.sim.world import World

CameraMode = Literal["geometric", "render"]


class _DroneCamera:
    """What both camera modes hold: drone ``drone_index``'s camera in ``world`` (noise from
    ``rng``), its video delay, and the "blind" fault: it sees nothing in [from, until) (s of world
    time)."""

    def __init__(
        self, world: World, drone_index: int, rng: np.random.Generator, camera: CameraModel | None
    ) -> None:
        self.world = world
        self.drone_index = drone_index
        self.rng = rng
        self.camera = camera or CameraModel()
        self.delay_s = world.realism.delay_s("video")
        self.blind_from_s = math.inf
        self.blind_until_s = -math.inf

    def set_blind(self, from_s: float, until_s: float) -> None:
        self.blind_from_s, self.blind_until_s = from_s, until_s

    def blind(self, now_s: float) -> bool:
        return self.blind_from_s <= now_s < self.blind_until_s


class RenderedCamera(_DroneCamera):
    """Rendered frames of drone ``drone_index``'s front camera (noise drawn from ``rng``);
    ``effects`` adds the real frames' blur, exposure and H.264 artefacts (None: none)."""

    def __init__(
        self,
        world: World,
        drone_index: int,
        rng: np.random.Generator,
        camera: CameraModel | None = None,
        effects: RenderEffects | None = None,
    ):
        super().__init__(world, drone_index, rng, camera)
        # here, not at the top: the renderer needs OpenCV, which a geometric sim never loads
        from imavctl.sim.camera_render import CameraRenderer

        self._renderer = CameraRenderer(world.arena, self.camera, effects=effects)
        self._motion = effects is not None and effects.velocity_blur
        self._last: tuple[float, float, float] | None = None  # time, pitch, roll

    def frame(self, now_s: float) -> CameraFrame | None:
        """The frame of the truth the video delay ago, stamped ``now_s``; None while blind."""
        if self.blind(now_s):
            return None
        i, world, delay = self.drone_index, self.world, self.delay_s
        pose, yaw_rate = world.past_pose(i, delay), world.past_yaw_rate(i, delay)
        if not self._motion:
            image = self._renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self.rng)
            return CameraFrame(now_s, image)
        # body rates: the yaw rate of the model, pitch and roll rates from the last frame (their
        # change in Euler angles is the body rate to first order at the small tilts flown)
        p_rate = q_rate = 0.0
        if self._last is not None and now_s > self._last[0]:
            dt = now_s - self._last[0]
            q_rate = (pose[4] - self._last[1]) / dt  # about +y (left): nose down is +pitch
            p_rate = (pose[5] - self._last[2]) / dt
        self._last = (now_s, pose[4], pose[5])
        image = self._renderer.render(
            pose,
            yaw_rate_radps=yaw_rate,
            rng=self.rng,
            rates_radps=(p_rate, q_rate, yaw_rate),
            velocity_mps=world.past_velocity(i, delay),
            time_s=now_s,
        )
        return CameraFrame(now_s, image)


class GeometricMarkerSource(_DroneCamera):
    """ObservationSource: the geometric marker sensor on drone ``drone_index``'s true pose
    (``config``: its limits and corner model; None: the ideal 0.7 px sensor).

    ``link_ok`` (e.g. the SimDriver's): no observations while it is False, as no image would
    arrive over a lost link. Other airborne drones hide the markers behind them.
    """

    def __init__(
        self,
        world: World,
        drone_index: int,
        rng: np.random.Generator,
        camera: CameraModel | None = None,
        link_ok: Callable[[], bool] | None = None,
        config: MarkerSensorConfig | None = None,
    ):
        super().__init__(world, drone_index, rng, camera)
        self.link_ok = link_ok
        self._sensor = GeometricMarkerSensor(world.arena, self.camera, config)
        self._drone_radius_m = world.arena.drone.radius_m

    def observe(self, now_s: float) -> MarkerObservations | None:
        """Detections at the current truth (stamped with the world's time; ``now_s`` is the
        caller's clock, the same in lockstep); empty while blind, None while the link is down."""
        if self.link_ok is not None and not self.link_ok():
            return None
        world, i = self.world, self.drone_index
        t_s = world.time_s
        if self.blind(t_s):
            return MarkerObservations(t_s, ())
        delay = self.delay_s
        return self._sensor.observe_in_fleet(
            world.past_array(delay),
            i,
            self._drone_radius_m,
            self.rng,
            t_s,
            yaw_rate_radps=world.past_yaw_rate(i, delay),
        )

    def other_drones(self) -> np.ndarray | None:
        """Other airborne drones as spheres [x, y, z, r]: they hide markers behind them."""
        return other_drones_as_spheres(
            self.world.past_array(self.delay_s), self.drone_index, self._drone_radius_m
        )
