"""The World: ground truth of every drone, stepped together, and their sensors.

Deterministic given the seed: ``SeedSequence(seed).spawn(n_drones)`` gives drone i its own
sequence (the same for any fleet size), split again into dynamics (hover drift) and sensors.
Drones start LANDED on ``arena.pads[i]`` with the pad's yaw. The World does not handle walls:
the runtime measures collisions from ``truth_array()``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.model import Arena
from imavctl.messages import DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.sim.config import SimConfig
from imavctl.sim.dynamics import VX, VY, VZ, YAW_RATE, FleetDynamics
from imavctl.sim.sensors import DroneSensors


class World:
    """The ground truth of every drone, their physics and their navdata sensors.

    ``step(dt_s)`` advances time (``time_s``, s) by one physics tick for all drones at once.

    Parameters
    ----------
    arena : Arena
        Where the drones fly; drone i starts LANDED on ``arena.pad_for(i)`` with the pad's yaw.
    n_drones : int
        How many drones (>= 1).
    seed : int
        Seed of every random draw (hover drift, sensor noise), drone by drone: drone i's draws
        do not depend on how many drones fly.
    config : SimConfig, optional
        Vehicle model, driver limits, sensor noise and rates; None: the AR Drone 2.0 defaults.
    """

    def __init__(self, arena: Arena, n_drones: int, seed: int, config: SimConfig | None = None):
        if n_drones < 1:
            raise ValueError("n_drones must be >= 1")
        self.config = config or SimConfig()
        self.arena = arena
        self.n_drones = n_drones
        self.seed = seed
        pads = [arena.pad_for(i) for i in range(n_drones)]
        drone_seeds = np.random.SeedSequence(seed).spawn(n_drones)
        dyn_rngs = []
        self._sensors: list[DroneSensors] = []
        for ss in drone_seeds:
            dyn_ss, sensor_ss = ss.spawn(2)
            dyn_rngs.append(np.random.default_rng(dyn_ss))
            self._sensors.append(DroneSensors(self.config.noise, sensor_ss))
        self.dynamics = FleetDynamics(
            self.config, [(p.x, p.y, math.radians(p.yaw_deg)) for p in pads], dyn_rngs
        )
        self.time_s = 0.0
        self._ticks = 0
        view = self.dynamics.state[:, :6]
        view.flags.writeable = False
        self._pose_view = view

    # ------------------------------------------------------------------ time
    def step(self, dt_s: float | None = None, ticks: int = 1) -> None:
        """Advance all physics by ``ticks`` ticks of dt_s (default: one tick of 1/physics_hz).

        Several ticks in one call are the same as that many calls (the clock too is advanced tick
        by tick, so its rounding does not depend on the batching).
        """
        dt = self.config.physics_dt_s if dt_s is None else dt_s
        self.dynamics.step(dt, ticks)
        self._ticks += ticks
        t = self.time_s
        for _ in range(ticks):
            t += dt
        self.time_s = t

    # ------------------------------------------------------------------ inputs
    def command(self, i: int, command: DroneCommand) -> None:
        self.dynamics.set_command(i, command)

    def mode(self, i: int, command: ModeCommand) -> FlightMode:
        return self.dynamics.apply_mode(i, command)

    def set_battery_drain_factor(self, i: int, factor: float) -> None:
        """Fault hook: drain drone i's battery ``factor`` times faster (0 = never drains)."""
        self.dynamics.set_drain_factor(i, factor)

    # ------------------------------------------------------------------ truth
    def truth_pose(self, i: int) -> tuple[float, float, float, float, float, float]:
        return tuple(self.dynamics.state[i, :6].tolist())

    def truth_velocity(self, i: int) -> tuple[float, float, float]:
        s = self.dynamics.state[i]
        return (float(s[VX]), float(s[VY]), float(s[VZ]))

    def truth_yaw_rate(self, i: int) -> float:
        return float(self.dynamics.state[i, YAW_RATE])

    def truth_array(self) -> NDArray[np.float64]:
        """Read-only (N, 6) view of all poses [x, y, z, yaw, pitch, roll]; it updates in place."""
        return self._pose_view

    def pad_pose(self, i: int) -> tuple[float, float, float, float, float, float]:
        """Drone i's take-off pad as a Pose6 (z 0, level): what PoseEstimator.start expects."""
        pad = self.arena.pad_for(i)
        return (pad.x, pad.y, 0.0, math.radians(pad.yaw_deg), 0.0, 0.0)

    def flight_mode(self, i: int) -> FlightMode:
        return self.dynamics.modes[i]

    def battery_pct(self, i: int) -> float:
        return float(self.dynamics.battery_pct[i])

    def floor_contacts(self, i: int) -> int:
        """Times drone i hit the floor while FLYING/HOVERING (hard landings)."""
        return self.dynamics.floor_contacts[i]

    # ------------------------------------------------------------------ sensors
    def navdata(self, i: int, now_s: float) -> Navdata:
        """A fresh navdata sample of drone i from the current truth (stamped now_s)."""
        s = self.dynamics.state[i].tolist()
        return self._sensors[i].sample(
            now_s,
            self.dynamics.modes[i],
            s[:6],
            (s[VX], s[VY], s[VZ]),
            float(self.dynamics.battery_pct[i]),
        )

    def sensors(self, i: int) -> DroneSensors:
        """Drone i's sensor model (its drawn yaw offset and flow scale are useful in tests/metrics)."""
        return self._sensors[i]
