"""A driver that outlives its agent lands the drone at once, instead of leaving it to the firmware.

A real driver keeps the link alive from threads of its own (the AR Drone's AT sender at 30 Hz,
the Tello's rc sender at 20 Hz): when the agent that feeds it stops (the ``silent`` fault, an
exception, a hung step), the driver goes on repeating the agent's last flight command, the link
looks healthy and the firmware's link-loss failsafe never starts. Even where it does start, the
AR Drone only hovers on its own velocity hold, which has no position to hold and drifts with the
air, and it is reported to keep hovering for minutes rather than land [ref §5.8]. So the process
that holds a live driver lands the drone itself once its agent has not stepped for
``AGENT_LOST_S`` while airborne. The driver knows no pose, so it lands where the drone is: the
shortest time in the air, and the least drift, it can give. Except where landing in place is
itself the collision (inside a window's opening, over a pole's inflation: the agent's last step
said so, ``landing_here_is_safe``): there the drone was following a planned path through, so
the driver lets it keep the last command ``UNSAFE_HOLD_S`` longer (as long as the firmware's
own link timeout would), then lands.

``AgentWatchdog`` is the rule on a given clock (``sim`` applies it on the virtual clock);
``DriverGuard`` runs it on a thread beside the agent's loop in ``run``, where a hung step keeps
the loop from noticing anything itself. A process that was stopped as a whole (SIGSTOP, a
suspended laptop) stopped its driver too: the guard sees its own gap, does not count it against
the agent, and the firmware's failsafe was all the drone had meanwhile (the ``freeze`` fault).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from imavctl.messages import ModeCommand
from imavctl.platform.driver import AGENT_LOST_S, UNSAFE_HOLD_S

__all__ = ["AGENT_LOST_S", "UNSAFE_HOLD_S", "AgentWatchdog", "DriverGuard", "landing_here_is_safe"]

log = logging.getLogger("imavctl.agent")

STEP_HUNG_S = 3.0
"""A step still running after this long (s) is taken for hung. Longer than ``AGENT_LOST_S``: a
planning step can take a while on a loaded machine, and landing a healthy drone is a failure too."""
GUARD_POLL_S = 0.05
"""How often the guard thread looks (s)."""


class AgentWatchdog:
    """When a drone's agent is lost: no step for ``lost_after_s`` (or one running for
    ``hung_after_s``) while its last step saw the drone airborne. Times are any one clock (s).

    Parameters
    ----------
    lost_after_s : float
        No step started for this long (s): the agent is lost.
    hung_after_s : float
        A step running this long (s): the agent is lost.
    """

    def __init__(self, lost_after_s: float = AGENT_LOST_S, hung_after_s: float = STEP_HUNG_S):
        self.lost_after_s = lost_after_s
        self.hung_after_s = hung_after_s
        self._lock = threading.Lock()
        self._last_s: float | None = None  # the last step's start (None: never stepped)
        self._in_step = False
        self._airborne = False
        self._land_ok = True
        self.fired_s: float | None = None  # when it found the agent lost (once)

    def step_started(self, now_s: float) -> None:
        with self._lock:
            self._last_s = now_s
            self._in_step = True

    def step_ended(self, now_s: float, airborne: bool, land_ok: bool = True) -> None:
        """The agent finished a step at ``now_s``; ``airborne``: its drone is in the air;
        ``land_ok``: landing where it is would touch nothing (``landing_here_is_safe``)."""
        with self._lock:
            self._last_s = now_s
            self._in_step = False
            self._airborne = airborne
            self._land_ok = land_ok

    def pause(self) -> None:
        """Watch nothing until the next step starts (an injected freeze: the whole process,
        driver included, stands still, so the firmware's failsafe is what acts)."""
        with self._lock:
            self._last_s = None

    def excuse(self, now_s: float) -> None:
        """The watcher itself was not running until ``now_s`` (the whole process was stopped):
        the agent's silence meanwhile is not the agent's fault."""
        with self._lock:
            if self._last_s is not None:
                self._last_s = max(self._last_s, now_s)

    def lost(self, now_s: float) -> bool:
        """True once (the first call that finds the agent lost at ``now_s``), else False."""
        with self._lock:
            if self.fired_s is not None or self._last_s is None or not self._airborne:
                return False
            limit_s = self.lost_after_s + (0.0 if self._land_ok else UNSAFE_HOLD_S)
            if self._in_step:
                limit_s = max(limit_s, self.hung_after_s)
            if now_s - self._last_s < limit_s:
                return False
            self.fired_s = now_s
            return True


def landing_here_is_safe(agent) -> bool:
    """True if the agent's drone, set down where its estimate puts it, would touch nothing (the
    forced-landing rule of ``imavctl.agent.safe_landing``: windows closed, known poles); True
    when the agent has no such rule."""
    safe = getattr(getattr(agent, "scheduler", None), "safe_landing", None)
    if safe is None:
        return True
    x, y = agent.pose()[:2]
    return bool(safe.is_safe((float(x), float(y))))


class DriverGuard:
    """``AgentWatchdog`` on a daemon thread: lands the drone through ``driver.send_mode`` when
    the agent is lost (``imavctl run``, real and simulated drones alike).

    Parameters
    ----------
    driver : object
        Has ``send_mode(ModeCommand)``, callable from another thread.
    drone_id : int
        For the log.
    clock : callable
        Monotonic time (s).
    """

    def __init__(
        self,
        driver,
        drone_id: int,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.driver = driver
        self.drone_id = drone_id
        self.watchdog = AgentWatchdog()  # the rule, with its default figures
        self.clock = clock
        self.landed_lost_agent = threading.Event()  # set once the guard has sent its land
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"agent-guard-{drone_id}", daemon=True
        )

    def start(self) -> DriverGuard:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(2.0)

    def _run(self) -> None:
        last = self.clock()
        while not self._stop.wait(GUARD_POLL_S):
            now = self.clock()
            if now - last > self.watchdog.lost_after_s / 2:
                self.watchdog.excuse(now)  # this thread did not run either: a stopped process
            last = now
            if self.watchdog.lost(now):
                log.warning(
                    "drone %d: its agent has not stepped for %.1f s: the driver lands it",
                    self.drone_id,
                    self.watchdog.lost_after_s,
                )
                try:
                    self.driver.send_mode(ModeCommand.LAND)
                finally:
                    self.landed_lost_agent.set()
