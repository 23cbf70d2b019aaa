"""Navdata of one drone from its ground truth plus noise (the original simulator had none, [ref §4.8]).

Each sensor draws from its own Generator, spawned from the drone's SeedSequence in a fixed order
(constants, attitude, magnetometer yaw, ultrasonic, optical flow), so changing one sensor's use of
randomness does not shift another's stream. Normals are drawn in blocks (one numpy call per 256
samples): a numpy call per sample would cost more than the sample itself at 30 Hz per drone.
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.geometry import world_to_body_xy, wrap_angle
from imavctl.messages import FlightMode, Navdata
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

    def pair(self) -> tuple[float, float]:
        """The next two values (as two next() calls, one call: navdata takes its noise in pairs)."""
        k = self._k
        if k + 2 > len(self._buf):
            return self.next(), self.next()
        self._k = k + 2
        return self._buf[k], self._buf[k + 1]


class DroneSensors:
    """Attitude, magnetometer yaw, ultrasonic altitude, optical flow and battery of one drone.

    - attitude: truth + N(0, attitude_std_rad) on pitch and roll;
    - yaw: truth + offset (uniform +-yaw_offset_max_rad, fixed per drone) + drift (random walk,
      yaw_drift_rw_rad_per_sqrt_s, advanced by the time between samples) + N(0, yaw_std_rad), wrapped;
    - altitude: truth z + N(0, altitude_std_m) (+ the sonar's error, when given), never below 0;
    - optical flow: horizontal velocity in the yaw-rotated body frame (forward, left) times a per-drone
      scale 1 + N(0, flow_scale_std), + N(0, flow_std_mps) per axis;
    - battery: the World's truth, no noise.
    """

    def __init__(self, noise: SensorNoise, seed: np.random.SeedSequence):
        constants, attitude, yaw, altitude, flow = (np.random.default_rng(s) for s in seed.spawn(5))
        self.noise = noise
        # the noise levels as plain floats (read at 30 Hz per drone)
        self._attitude_std = float(noise.attitude_std_rad)
        self._yaw_std = float(noise.yaw_std_rad)
        self._yaw_rw = float(noise.yaw_drift_rw_rad_per_sqrt_s)
        self._altitude_std = float(noise.altitude_std_m)
        self._flow_std = float(noise.flow_std_mps)
        self.yaw_offset_rad = float(
            constants.uniform(-noise.yaw_offset_max_rad, noise.yaw_offset_max_rad)
        )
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
        altitude_error_m: float = 0.0,
    ) -> Navdata:
        """One navdata sample; ``altitude_error_m`` is the altimeter's error beyond its white
        noise (sim/sonar.py; 0 without one)."""
        _, _, z, yaw, pitch, roll = pose
        last_s = self._last_s
        if last_s is not None and now_s > last_s:
            self.yaw_drift_rad += self._yaw_rw * math.sqrt(now_s - last_s) * self._yaw.next()
        self._last_s = now_s
        vx, vy = velocity_world[0], velocity_world[1]
        forward, left = world_to_body_xy(vx, vy, yaw)
        roll_noise, pitch_noise = self._attitude.pair()
        flow_x_noise, flow_y_noise = self._flow.pair()
        attitude_std, flow_std, flow_scale = self._attitude_std, self._flow_std, self.flow_scale
        return Navdata(
            now_s,
            mode,
            roll + attitude_std * roll_noise,
            pitch + attitude_std * pitch_noise,
            wrap_angle(
                yaw + self.yaw_offset_rad + self.yaw_drift_rad + self._yaw_std * self._yaw.next()
            ),
            max(0.0, z + altitude_error_m + self._altitude_std * self._altitude.next()),
            forward * flow_scale + flow_std * flow_x_noise,
            left * flow_scale + flow_std * flow_y_noise,
            battery_pct,
        )
