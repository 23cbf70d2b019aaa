"""Navdata of one drone from its ground truth plus noise (the original simulator had none, ref 8.1).

Each sensor draws from its own Generator, spawned from the drone's SeedSequence in a fixed order
(constants, attitude, magnetometer yaw, ultrasonic, optical flow), so changing one sensor's use of
randomness does not shift another's stream. Normals are drawn in blocks (one numpy call per 256
samples) because a numpy call costs ~1 us and navdata is sampled per drone at 30 Hz.
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.agent.messages import FlightMode, Navdata
from imavctl.geometry import wrap_angle
from imavctl.sim.config import SensorNoise


class NormalStream:
    """Standard normals from one Generator, drawn in blocks and handed out as Python floats."""

    def __init__(self, rng: np.random.Generator, block: int = 256):
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._k = 0

    def next(self) -> float:
        if self._k >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._k = 0
        value = self._buf[self._k]
        self._k += 1
        return value


class DroneSensors:
    """Attitude, magnetometer yaw, ultrasonic altitude, optical flow and battery of one drone.

    - attitude: truth + N(0, attitude_std_rad) on pitch and roll;
    - yaw: truth + offset (uniform +-yaw_offset_max_rad, fixed per drone) + drift (random walk,
      yaw_drift_rw_rad_per_sqrt_s, advanced by the time between samples) + N(0, yaw_std_rad), wrapped;
    - altitude: truth z + N(0, altitude_std_m), never below 0;
    - optical flow: horizontal velocity in the yaw-rotated body frame (forward, left) times a per-drone
      scale 1 + N(0, flow_scale_std), + N(0, flow_std_mps) per axis;
    - battery: the World's truth, no noise.
    """

    def __init__(self, noise: SensorNoise, seed: np.random.SeedSequence):
        constants, attitude, yaw, altitude, flow = (np.random.default_rng(s) for s in seed.spawn(5))
        self.noise = noise
        self.yaw_offset_rad = float(constants.uniform(-noise.yaw_offset_max_rad, noise.yaw_offset_max_rad))
        self.flow_scale = 1.0 + noise.flow_scale_std * float(constants.standard_normal())
        self.yaw_drift_rad = 0.0
        self._attitude = NormalStream(attitude)
        self._yaw = NormalStream(yaw)
        self._altitude = NormalStream(altitude)
        self._flow = NormalStream(flow)
        self._last_s: float | None = None

    def sample(
        self,
        now_s: float,
        mode: FlightMode,
        pose: tuple[float, float, float, float, float, float] | list[float],
        velocity_world: tuple[float, float, float] | list[float],
        battery_pct: float,
    ) -> Navdata:
        n = self.noise
        _, _, z, yaw, pitch, roll = pose
        if self._last_s is not None and now_s > self._last_s:
            self.yaw_drift_rad += n.yaw_drift_rw_rad_per_sqrt_s * math.sqrt(now_s - self._last_s) * self._yaw.next()
        self._last_s = now_s
        vx, vy = velocity_world[0], velocity_world[1]
        c, s = math.cos(yaw), math.sin(yaw)
        forward, left = c * vx + s * vy, -s * vx + c * vy
        a = self._attitude
        f = self._flow
        return Navdata(
            time_s=now_s,
            mode=mode,
            roll_rad=roll + n.attitude_std_rad * a.next(),
            pitch_rad=pitch + n.attitude_std_rad * a.next(),
            yaw_rad=wrap_angle(yaw + self.yaw_offset_rad + self.yaw_drift_rad + n.yaw_std_rad * self._yaw.next()),
            altitude_m=max(0.0, z + n.altitude_std_m * self._altitude.next()),
            vx_body_mps=forward * self.flow_scale + n.flow_std_mps * f.next(),
            vy_body_mps=left * self.flow_scale + n.flow_std_mps * f.next(),
            battery_pct=battery_pct,
        )
