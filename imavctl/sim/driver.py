"""SimDriver: the Driver protocol on top of the simulated World (time read from world.time_s).

Navdata is sampled when due (every 1/navdata_hz of world time, phase kept so the long-run rate
is exact). A link fault (``set_link(False)``) stops navdata and drops commands; like the AR Drone's
firmware watchdog, a FLYING drone that loses its link falls back to its own hover.
"""

from __future__ import annotations

from imavctl.messages import DroneCommand, FlightMode, ModeCommand, Navdata
from imavctl.sim.world import World


class SimDriver:
    """Driver for drone ``drone_index`` of ``world``."""

    def __init__(self, world: World, drone_index: int, navdata_hz: float = 30.0):
        if not navdata_hz > 0.0:
            raise ValueError("navdata_hz must be > 0")
        if not 0 <= drone_index < world.n_drones:
            raise ValueError(f"drone_index {drone_index} out of range (world has {world.n_drones})")
        self.world = world
        self.drone_index = drone_index
        self.period_s = 1.0 / navdata_hz
        self._next_due_s = world.time_s
        self._link = True
        self.commands_dropped = 0
        self.last_command = DroneCommand()

    def navdata(self) -> Navdata | None:
        if not self._link:
            return None
        now = self.world.time_s
        if now + 1e-9 < self._next_due_s:
            return None
        self._next_due_s += self.period_s
        if self._next_due_s <= now:  # fell behind by more than a period: resynchronise
            self._next_due_s = now + self.period_s
        return self.world.navdata(self.drone_index, now)

    def send_command(self, command: DroneCommand) -> None:
        if not self._link:
            self.commands_dropped += 1
            return
        self.last_command = command
        self.world.command(self.drone_index, command)

    def send_mode(self, command: ModeCommand) -> None:
        if not self._link:
            self.commands_dropped += 1
            return
        self.world.mode(self.drone_index, command)

    def link_ok(self) -> bool:
        return self._link

    def set_link(self, ok: bool) -> None:
        """Fault hook: lose (False) or restore (True) the link."""
        if self._link and not ok and self.world.flight_mode(self.drone_index) is FlightMode.FLYING:
            self.world.mode(self.drone_index, ModeCommand.HOVER)
        if ok and not self._link:
            self._next_due_s = self.world.time_s
        self._link = ok
