"""The World: ground truth of every drone, stepped together, and their sensors.

Deterministic given the seed: ``SeedSequence(seed).spawn(n_drones)`` gives drone i its own
sequence (the same for any fleet size), split again into dynamics (hover drift) and sensors.
Drones start LANDED on ``arena.pads[i]`` with the pad's yaw. The World does not handle walls:
the runtime measures collisions from ``truth_array()``.

A ``RealismProfile`` (sim/realism.py; None: ``ideal``, the World as it was before it) adds the
air and the battery model to the dynamics, and the means of the delays: commands and mode
commands given with ``delay_s`` act that long later (``DelayLine``, applied at the exact tick),
and ``navdata(i, now_s, delay_s)`` / ``past_pose(i, delay_s)`` read the truth of that long ago
from a ring buffer of past ticks. The drivers (sim/driver.py, sim/camera.py) pass the delays.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.model import Arena
from imavctl.messages import DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.platform.ardrone import N_STATE, VX, VY, VZ, YAW_RATE
from imavctl.sim.config import SimConfig
from imavctl.sim.delays import DelayLine
from imavctl.sim.dynamics import FleetDynamics
from imavctl.sim.realism import RealismProfile, ideal_profile
from imavctl.sim.sensors import DroneSensors
from imavctl.sim.sonar import Sonar

_AIR_SEED_KEY = 0xA1E  # the air's stream: SeedSequence([seed, key]), the same for any fleet size
_AIRBORNE_M = 0.2  # a neighbour higher than this pings (a landed drone's motors are off)
_SONAR_SEED_KEY = 0x50A  # the altimeters' floor and crosstalk, the same way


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
    realism : RealismProfile, optional
        The real-flight effects (air, battery; the delays' buffers); None: ``ideal`` (none).
    """

    def __init__(
        self,
        arena: Arena,
        n_drones: int,
        seed: int,
        config: SimConfig | None = None,
        realism: RealismProfile | None = None,
    ):
        if n_drones < 1:
            raise ValueError("n_drones must be >= 1")
        self.config = config or SimConfig()
        self.realism = realism or ideal_profile()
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
        sonar = self.realism.sonar
        self._sonar = (
            Sonar(sonar, np.random.SeedSequence([seed, _SONAR_SEED_KEY]), n_drones)
            if sonar.enabled
            else None
        )
        longest_s = max(self.realism.delay_s("navdata"), self.realism.delay_s("video"))
        self.dynamics = FleetDynamics(
            self.config,
            [(p.x, p.y, math.radians(p.yaw_deg)) for p in pads],
            dyn_rngs,
            realism=self.realism,
            air_seed=np.random.SeedSequence([seed, _AIR_SEED_KEY]),
            drone_radius_m=arena.drone.radius_m,
            history_ticks=self.ticks_for(longest_s) + 2,
        )
        self.time_s = 0.0
        # commands on their way to the drones (capacity: a few per tick over the longest delay)
        uplink_ticks = self.ticks_for(self.realism.delay_s("command"))
        self._uplink: DelayLine[tuple[int, DroneCommand | ModeCommand]] = DelayLine(
            4 * n_drones * (uplink_ticks + 2)
        )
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
        uplink = self._uplink
        while ticks > 0:
            k = ticks
            if uplink:  # stop at the tick where the next command arrives
                k = min(k, _ticks_until(self.time_s, dt, uplink.next_due_s(), ticks))
            self.dynamics.step(dt, k)
            t = self.time_s
            for _ in range(k):
                t += dt
            self.time_s = t
            ticks -= k
            if uplink:
                self._deliver(uplink)

    def _deliver(self, uplink: DelayLine) -> None:
        """Apply the commands whose delay has passed, in the order they were sent."""
        for i, item in uplink.pop_due(self.time_s):
            if isinstance(item, DroneCommand):
                self.dynamics.set_command(i, item)
            else:
                self.dynamics.apply_mode(i, item)

    def ticks_for(self, delay_s: float) -> int:
        """A delay (s) in physics ticks (rounded to the nearest tick)."""
        return max(0, round(delay_s / self.config.physics_dt_s))

    # ------------------------------------------------------------------ inputs
    def command(self, i: int, command: DroneCommand, delay_s: float = 0.0) -> None:
        """Drone i's attitude command, acting ``delay_s`` (s) from now (at the first tick whose
        start is at least that late; 0: now). Non-finite values raise ValueError at once."""
        if delay_s <= 0.0:
            self.dynamics.set_command(i, command)
            return
        self.dynamics.check_command(i, command)
        self._uplink.push(self.time_s + delay_s, (i, command))

    def mode(self, i: int, command: ModeCommand, delay_s: float = 0.0) -> FlightMode:
        """A mode command to drone i (after ``delay_s`` s, as ``command``); returns the mode it
        leads to, or the current mode while it is on its way."""
        if delay_s <= 0.0:
            return self.dynamics.apply_mode(i, command)
        self._uplink.push(self.time_s + delay_s, (i, command))
        return self.dynamics.modes[i]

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

    def flight_mode(self, i: int) -> FlightMode:
        return self.dynamics.modes[i]

    def battery_pct(self, i: int) -> float:
        return float(self.dynamics.battery_pct[i])

    def floor_contacts(self, i: int) -> int:
        """Times drone i hit the floor while FLYING/HOVERING (hard landings)."""
        return self.dynamics.floor_contacts[i]

    def past_pose(self, i: int, delay_s: float) -> tuple[float, float, float, float, float, float]:
        """Drone i's true pose ``delay_s`` (s) ago (rounded to a tick; 0: now; before the
        start: the start)."""
        if delay_s <= 0.0:
            return self.truth_pose(i)
        return tuple(self.dynamics.past_row(i, self.ticks_for(delay_s))[:6].tolist())

    def past_velocity(self, i: int, delay_s: float) -> tuple[float, float, float]:
        """Drone i's true world-frame velocity ``delay_s`` (s) ago (m/s)."""
        if delay_s <= 0.0:
            return self.truth_velocity(i)
        row = self.dynamics.past_row(i, self.ticks_for(delay_s))
        return (float(row[VX]), float(row[VY]), float(row[VZ]))

    def past_yaw_rate(self, i: int, delay_s: float) -> float:
        """Drone i's true yaw rate ``delay_s`` (s) ago (rad/s)."""
        if delay_s <= 0.0:
            return self.truth_yaw_rate(i)
        return float(self.dynamics.past_row(i, self.ticks_for(delay_s))[YAW_RATE])

    def past_array(self, delay_s: float) -> NDArray[np.float64]:
        """All poses ``delay_s`` (s) ago, (N, 6) (a copy; the live view when 0)."""
        if delay_s <= 0.0:
            return self._pose_view
        k = self.ticks_for(delay_s)
        return np.array([self.dynamics.past_row(i, k)[:6] for i in range(self.n_drones)])

    # ------------------------------------------------------------------ sensors
    def navdata(self, i: int, now_s: float, delay_s: float = 0.0) -> Navdata:
        """A navdata sample of drone i stamped ``now_s`` (its arrival): from the current truth,
        or with ``delay_s`` > 0 from the truth (mode and charge too) of that long ago."""
        if delay_s <= 0.0:
            s = self.dynamics.state[i].tolist()
            mode = self.dynamics.modes[i]
            battery = float(self.dynamics.battery_pct[i])
        else:
            row = self.dynamics.past_row(i, self.ticks_for(delay_s)).tolist()
            s = row[:N_STATE]
            mode = self.dynamics.mode_of_code(row[N_STATE])
            battery = row[N_STATE + 1]
        if self._sonar is None:
            return self._sensors[i].sample(now_s, mode, s[:6], (s[VX], s[VY], s[VZ]), battery)
        # the neighbours' pings: their positions now (a navdata delay earlier changes nothing
        # a crosstalk probability can tell)
        state = self.dynamics.state
        others = [
            (state[j, 0], state[j, 1], state[j, 2])
            for j in range(self.n_drones)
            if j != i and state[j, 2] > _AIRBORNE_M
        ]
        error = self._sonar.error_m(i, now_s, (s[0], s[1], s[2]), others)
        return self._sensors[i].sample(
            now_s, mode, s[:6], (s[VX], s[VY], s[VZ]), battery, altitude_error_m=error
        )


def _ticks_until(now_s: float, dt_s: float, due_s: float, limit: int) -> int:
    """Ticks from now until (and including) the first one that ends at or after ``due_s`` (the
    clock advanced as World.step does; at least 1, at most ``limit``)."""
    t = now_s
    for k in range(1, limit):
        t += dt_s
        if t + 1e-9 >= due_s:
            return k
    return limit
