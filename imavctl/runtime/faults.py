"""Fault injection for lockstep runs: ``--fault SPEC`` (repeatable).

Syntax (drones are 1-based; times in simulated seconds):
  silent:D@T        agent D stops at T (its process and driver live on): no more pose messages
                    or commands; its last command holds until the driver finds the agent lost
                    (``AGENT_LOST_S``, runtime/agent_watchdog.py) and lands the drone where it
                    is; others must detect it offline and avoid it until it is down
  loss:P            every pose message is lost with probability P (0..1)
  loss:P@D          only messages sent by drone D
  latency:S         pose messages arrive S seconds late; latency:S~J adds |N(0, J)| jitter
  blind:D@T0-T1     drone D sees no marker from T0 to T1
  battery:DxF       drone D's battery drains F times faster
  link:D@T0-T1      the link between agent D and its drone is lost from T0 to T1
  freeze:D@T0-T1    agent D's whole process does not run from T0 to T1 (a stopped process, a
                    suspended laptop; its driver stands still too): silent meanwhile, its drone
                    under the platform's link-loss failsafe (platform/ardrone.py: the last
                    command holds for the link timeout, then it hovers, and lands
                    ``SILENT_LAND_AFTER_S`` later); then it runs again and must notice the gap
"""

from __future__ import annotations

import heapq
import math
import re
import time
from dataclasses import dataclass

from imavctl.errors import UsageError
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE

# the platform's link-loss failsafe (a frozen agent's drone; the agents derive from it how long
# a silent neighbour may fly)
SILENT_LAND_AFTER_S = LINK_LOSS_FAILSAFE.land_after_s


@dataclass(frozen=True)
class Fault:
    kind: str
    spec: str
    drone: int | None = None
    t0_s: float = 0.0
    t1_s: float = math.inf
    value: float = 0.0
    jitter_s: float = 0.0


_NUM = r"(\d+(?:\.\d+)?)"
_PATTERNS = {
    "silent": re.compile(rf"^silent:(\d+)@{_NUM}$"),
    "loss": re.compile(rf"^loss:{_NUM}(?:@(\d+))?$"),
    "latency": re.compile(rf"^latency:{_NUM}(?:~{_NUM})?$"),
    "blind": re.compile(rf"^blind:(\d+)@{_NUM}-{_NUM}$"),
    "battery": re.compile(rf"^battery:(\d+)x{_NUM}$"),
    "link": re.compile(rf"^link:(\d+)@{_NUM}-{_NUM}$"),
    "freeze": re.compile(rf"^freeze:(\d+)@{_NUM}-{_NUM}$"),
}
_EXAMPLES = (
    "silent:2@60, loss:0.3, loss:0.3@2, latency:0.2~0.05, blind:1@30-60, battery:2x3, link:1@40-45, "
    "freeze:2@40-55"
)


def parse_fault(spec: str, n_drones: int) -> Fault:
    text = spec.strip().lower()
    kind = text.split(":", 1)[0]
    pattern = _PATTERNS.get(kind)
    if pattern is None:
        raise UsageError(
            f"--fault {spec!r}: unknown fault kind {kind!r}",
            hint=f"kinds: {', '.join(_PATTERNS)}; e.g. {_EXAMPLES}",
        )
    match = pattern.match(text)
    if match is None:
        raise UsageError(
            f"--fault {spec!r}: malformed {kind} fault",
            hint=f"see `imavctl sim --help`; e.g. {_EXAMPLES}",
        )
    g = match.groups()
    if kind == "silent":
        fault = Fault(kind, spec, drone=int(g[0]), t0_s=float(g[1]))
    elif kind == "loss":
        fault = Fault(kind, spec, drone=int(g[1]) if g[1] else None, value=float(g[0]))
        if not 0.0 <= fault.value <= 1.0:
            raise UsageError(f"--fault {spec!r}: loss must be a probability in 0..1")
    elif kind == "latency":
        fault = Fault(kind, spec, value=float(g[0]), jitter_s=float(g[1]) if g[1] else 0.0)
    elif kind == "battery":
        fault = Fault(kind, spec, drone=int(g[0]), value=float(g[1]))
        if fault.value <= 0:
            raise UsageError(f"--fault {spec!r}: the drain factor must be > 0")
    else:
        fault = Fault(kind, spec, drone=int(g[0]), t0_s=float(g[1]), t1_s=float(g[2]))
        if fault.t1_s <= fault.t0_s:
            raise UsageError(f"--fault {spec!r}: the interval must end after it starts")
    if fault.drone is not None and not 1 <= fault.drone <= n_drones:
        raise UsageError(
            f"--fault {spec!r}: drone {fault.drone} does not exist (drones 1..{n_drones})"
        )
    return fault


# ---- `imavctl run`: which process carries out which fault ------------------------------------
WORLD_FAULTS = ("blind", "battery", "link")  # the simulated drones (world process)
AGENT_FAULTS = ("silent", "loss", "latency", "freeze")  # the agents' side of the network


def parse_faults(specs: list[str], n_drones: int) -> list[Fault]:
    return [parse_fault(spec, n_drones) for spec in specs]


class FaultyPublisher:
    """Pose messages of one agent through injected loss and latency (``imavctl run``).

    In ``sim`` the in-process network applies them at the receivers; over Zenoh they are applied
    where this agent sends: a message is dropped with probability ``loss`` or held for
    ``latency_s + |N(0, jitter_s)|`` of wall time. Seeded: the same seed drops the same messages.
    """

    def __init__(self, bus, loss: float, latency_s: float, jitter_s: float, rng, clock=None):
        self.bus = bus
        self.loss = loss
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.rng = rng
        self.clock = clock or time.monotonic
        self.dropped = 0
        self._held: list[tuple[float, int, object]] = []  # (due_mono, order, message) heap
        self._order = 0

    def publish(self, message) -> None:
        if self.loss > 0.0 and self.rng.random() < self.loss:
            self.dropped += 1
            return
        delay = self.latency_s + (
            abs(self.rng.normal(0.0, self.jitter_s)) if self.jitter_s > 0 else 0.0
        )
        if delay <= 0.0:
            self.bus.publish(message)
            return
        self._order += 1
        heapq.heappush(self._held, (self.clock() + delay, self._order, message))
        self.flush()

    def flush(self) -> None:
        """Send every held message whose time has come (called from the agent's loop)."""
        now = self.clock()
        while self._held and self._held[0][0] <= now:
            self.bus.publish(heapq.heappop(self._held)[2])

    def __getattr__(self, name: str):
        return getattr(self.bus, name)  # receive, received, published... of the real bus


def agent_link_quality(faults: list[Fault], drone_id: int | None) -> tuple[float, float, float]:
    """(loss, latency_s, jitter_s) of the pose messages drone ``drone_id`` sends (None: any drone
    without a loss of its own), in ``sim``'s network and ``run``'s agents alike: a per-sender loss
    overrides the global one; latency applies to every sender."""
    loss, latency_s, jitter_s = 0.0, 0.0, 0.0
    for fault in faults:
        if fault.kind == "loss" and fault.drone is None:
            loss = fault.value
        elif fault.kind == "latency":
            latency_s, jitter_s = fault.value, fault.jitter_s
    for fault in faults:
        if fault.kind == "loss" and fault.drone == drone_id:
            loss = fault.value
    return loss, latency_s, jitter_s


def silent_from_s(faults: list[Fault], drone_id: int) -> float | None:
    times = [f.t0_s for f in faults if f.kind == "silent" and f.drone == drone_id]
    return min(times) if times else None


def freeze_windows(faults: list[Fault], drone_id: int) -> list[tuple[float, float]]:
    """(start s, end s) of each freeze of agent ``drone_id``, in time order."""
    return sorted((f.t0_s, f.t1_s) for f in faults if f.kind == "freeze" and f.drone == drone_id)


# ---- `imavctl emulate`: a pulled link ---------------------------------------------------------
class EmulatorLinkPulls:
    """``imavctl emulate --fault link:D@T0-T1``: drone D's link pulled (no navdata or video out,
    commands dropped unread: the emulator's ``set_link``) from T0 to T1 seconds after its
    take-off. The emulator has no mission clock; its own take-off is the one moment it knows.

    Parameters
    ----------
    faults : list of Fault
        ``link`` faults (drone numbers are fleet ids).
    emulators : dict of int to emulator
        Fleet id -> emulator (``flight_mode``, ``set_link(bool)``).
    """

    def __init__(self, faults: list[Fault], emulators: dict):
        self.faults = [f for f in faults if f.kind == "link"]
        self.emulators = emulators
        self.took_off_s: dict[int, float] = {}
        self.pulled: dict[int, bool] = {}
        self.log: list[str] = []

    def poll(self, now_s: float) -> None:
        """Apply the faults at ``now_s`` (any monotonic clock, s)."""
        from imavctl.messages import AIRBORNE_MODES

        for fault in self.faults:
            drone = int(fault.drone or 0)
            emulator = self.emulators[drone]
            if drone not in self.took_off_s:
                if emulator.flight_mode not in AIRBORNE_MODES:
                    continue
                self.took_off_s[drone] = now_s
            since_s = now_s - self.took_off_s[drone]
            pull = fault.t0_s <= since_s < fault.t1_s
            if pull != self.pulled.get(drone, False):
                self.pulled[drone] = pull
                emulator.set_link(not pull)
                self.log.append(
                    f"drone {drone}: link {'pulled' if pull else 'restored'} {since_s:.1f} s "
                    "after its take-off"
                )
