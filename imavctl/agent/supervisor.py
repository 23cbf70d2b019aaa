"""Supervisor ("brain"): mode sequences, pose sharing, the neighbour table, battery and link.

Turns the scheduler's high-level requests (take_off, hover, move, land, sleep) into drone mode
commands and controller start/stop, as the original's brain [ref §4.10] did, and shares the
drone's pose. It also keeps the table of the other agents (online, offline, kept as obstacles
while they may be airborne): its base class ``NeighbourTable``, agent/neighbours.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from types import SimpleNamespace

from pydantic import Field

from imavctl.agent.neighbours import NeighbourTable
from imavctl.config import FiniteFloat, StrictModel
from imavctl.messages import FlightMode, ModeCommand, PoseShare, fast_frozen_init
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE, LinkLossFailsafe


class SupervisorState(str, Enum):
    LANDED = "landed"
    TAKE_OFF_SEQUENCE = "take_off_sequence"
    ON_BOARD_HOVERING = "on_board_hovering"
    OFF_BOARD_CONTROL = "off_board_control"
    LAND_SEQUENCE = "land_sequence"
    LINK_LOST_HOVERING = "link_lost_hovering"
    RELOCALIZING = "relocalizing"  # the pose is not trusted: the drone's own hover until it is
    EMERGENCY = "emergency"


class BatteryState(str, Enum):
    OK = "ok"
    LOW = "low"  # finish the current task, then land
    CRITICAL = "critical"  # land now


# The members as plain attributes: reading ``SupervisorState.X`` goes through the enum class's
# attribute machinery (~70 ns, a dozen reads a step at 20 Hz per agent); these are the same objects.
_S = SimpleNamespace(**SupervisorState.__members__)
_F = SimpleNamespace(**FlightMode.__members__)
_B = SimpleNamespace(**BatteryState.__members__)
MOVE_GRACE_S = 1.0  # hovering this long under control: the drone is in its own hover (not a
# navdata behind our MOVE, nor an AR Drone's watchdog hover that the next command ends)


class SupervisorConfig(StrictModel):
    neighbour_timeout_s: FiniteFloat = Field(default=5.0, gt=0, description="paper Sec. 3.3.5: 5 s")
    offline_grace_s: FiniteFloat = Field(
        default=10.0,
        ge=0,
        description="last pose kept as an obstacle this long after going offline, at least "
        "until the failsafe has landed the drone",
    )
    failsafe: LinkLossFailsafe | None = Field(
        default=LINK_LOSS_FAILSAFE,
        description="what a drone does without its ground station; None: not known to land it "
        "(a link lost for good then never ends its flight: it stays an obstacle)",
    )
    failsafe_margin_s: FiniteFloat = Field(
        default=1.0, ge=0, description="on top of the failsafe: landing detection, latency"
    )
    battery_low_pct: FiniteFloat = Field(
        default=25.0, ge=0, le=100, description="original threshold 25 %"
    )
    battery_critical_pct: FiniteFloat = Field(default=10.0, ge=0, le=100)
    relocalize_timeout_s: FiniteFloat = Field(
        default=20.0,
        gt=0,
        description="hovering this long without a trusted pose again, the drone lands in place",
    )


@fast_frozen_init
@dataclass(frozen=True, slots=True)
class SupervisorOutput:
    mode_commands: tuple[ModeCommand, ...]
    controller_active: bool
    start_controller: bool  # controller must hold the current pose from now on
    request_done: bool  # the scheduler's last request has been carried out
    battery: BatteryState
    events: tuple[str, ...] = ()


class Supervisor(NeighbourTable):
    """The agent's supervisor (paper Sec. 3.3.5; the original's "brain", [ref §4.10]).

    It turns the scheduler's requests (take off, move, hover, land, sleep) into the drone's
    mode commands, starts and stops the controller, follows what the drone does on its own
    (lands, emergency), hovers while the link is lost, tracks the battery, and keeps the other
    agents' shared poses (online, offline, kept as obstacles while they may be airborne).

    Parameters
    ----------
    drone_id : int
        This agent's drone id (its own shared poses are ignored when received).
    config : SupervisorConfig, optional
        Neighbour timeout and grace (s), failsafe model, battery thresholds (%).

    Attributes
    ----------
    state : SupervisorState
        The current state of the mode sequence.
    battery : BatteryState
        OK, LOW (finish the task, then land) or CRITICAL (land now).
    in_system : bool
        True from take-off until landed: what the shared pose says.
    offline_detections : list of OfflineDetection
        Each neighbour that went silent: when it was last heard and when it was marked offline.
    """

    def __init__(self, drone_id: int, config: SupervisorConfig | None = None):
        self.config: SupervisorConfig
        super().__init__(drone_id, config or SupervisorConfig())
        self.state = SupervisorState.LANDED
        self._seq = 0
        self._pending_request: str | None = None
        self._request_done = True
        self.battery = BatteryState.OK
        self.in_system = False
        self._relocalizing_since_s: float | None = None
        self._off_board_since_s: float | None = None  # in OFF_BOARD_CONTROL since (s)
        self._hovering_since_s: float | None = None  # under control, the drone hovers since (s)
        # why the flight ended before the mission did (the drone landed on its own, its link was
        # lost for good, no trusted pose): no later request counts; None while it has not
        self.grounded: str | None = None
        self.link_losses: list[list[float | None]] = []  # [lost at s, recovered at s or None]
        self._altitude_m = 0.0  # of the latest shared pose (the failsafe's descent)
        self._resume_state = SupervisorState.OFF_BOARD_CONTROL
        # The outputs of the steps that command nothing (most of them), one per distinct value.
        self._quiet_outputs: dict[tuple, SupervisorOutput] = {}

    # ---- pose sharing -------------------------------------------------------------------
    def pose_message(
        self,
        now_s: float,
        pose: tuple[float, ...],
        waiting_for_xy: tuple[float, float] | None = None,
        uncertainty_m: float = 0.0,
        heading_for_xy: tuple[float, float] | None = None,
    ) -> PoseShare:
        """The shared pose; ``waiting_for_xy``: the goal (m) the planner waits for, if it waits;
        ``uncertainty_m``: how far (m) the pose may be off while it is not trusted (0 when it is);
        ``heading_for_xy``: the goal (m) it flies to when not waiting (none: its own x, y)."""
        self._seq += 1
        self._altitude_m = float(pose[2])
        waiting = waiting_for_xy is not None and all(map(math.isfinite, waiting_for_xy))
        if waiting and waiting_for_xy is not None:
            goal_x, goal_y = waiting_for_xy
        elif heading_for_xy is not None and all(map(math.isfinite, heading_for_xy)):
            goal_x, goal_y = heading_for_xy
        else:
            goal_x, goal_y = pose[0], pose[1]
        return PoseShare(
            drone_id=self.drone_id,
            stamp_s=now_s,
            seq=self._seq,
            x=float(pose[0]),
            y=float(pose[1]),
            z=float(pose[2]),
            yaw_rad=float(pose[3]),
            in_system=self.in_system,
            waiting=waiting,
            goal_x=float(goal_x),
            goal_y=float(goal_y),
            uncertainty_m=float(uncertainty_m),
        )

    # ---- mode sequences -----------------------------------------------------------------
    def request(self, request: str | None) -> None:
        """A new high-level request from the scheduler (or the operator)."""
        if self.grounded is not None:
            return
        if request is not None and request != self._pending_request:
            self._pending_request = request
            self._request_done = False

    def step(
        self,
        now_s: float,
        flight_mode: FlightMode | None,
        link_ok: bool,
        battery_pct: float | None,
        pose_trusted: bool = True,
    ) -> SupervisorOutput:
        """One supervisor step.

        Parameters
        ----------
        now_s : float
            Agent time in s.
        flight_mode : FlightMode or None
            The drone's own mode from its latest navdata (None before any).
        link_ok : bool
            False while the link to the drone is lost.
        battery_pct : float or None
            Battery charge in % (None when unknown).
        pose_trusted : bool, optional
            False while the agent's own pose estimate must not be flown on (after a gap in its
            steps, until it is re-localized): the controller stops and the drone hovers on its
            own (RELOCALIZING) until it is True again, or lands in place after
            ``relocalize_timeout_s``. The mission's clock stops meanwhile (the agent's part).

        Returns
        -------
        SupervisorOutput
            The mode commands to send now, whether the controller runs (and must start holding
            the current pose), whether the scheduler's last request is done, the battery state,
            and event lines for the log.
        """
        commands: list[ModeCommand] = []
        events: list[str] = []
        start_controller = False
        self._update_battery(battery_pct, events, now_s)
        request = self._pending_request
        state = self.state
        S, F = _S, _F
        if link_ok and self.link_losses and self.link_losses[-1][1] is None:
            self.link_losses[-1][1] = now_s
        if state != S.OFF_BOARD_CONTROL or flight_mode != F.HOVERING:
            self._hovering_since_s = None
        elif self._hovering_since_s is None:
            self._hovering_since_s = now_s

        if flight_mode == F.EMERGENCY and state != S.EMERGENCY:
            self.state = S.EMERGENCY
            self.in_system = False
            events.append(f"{now_s:.1f}s drone reports emergency")
        elif state == S.EMERGENCY:
            pass
        elif (
            flight_mode == F.LANDED
            and state
            in (S.OFF_BOARD_CONTROL, S.ON_BOARD_HOVERING, S.LINK_LOST_HOVERING, S.RELOCALIZING)
            and self.in_system
        ):
            # the drone landed on its own (empty battery, its own watchdog): follow it
            self.state = S.LANDED
            self.in_system = False
            self.grounded = f"the drone landed on its own at {now_s:.1f} s"
            if state == S.LINK_LOST_HOVERING:
                self.grounded += " (its link-loss failsafe)"
            events.append(f"{now_s:.1f}s {self.grounded.removeprefix('the drone ')}")
        elif not link_ok and state in (S.OFF_BOARD_CONTROL, S.ON_BOARD_HOVERING, S.RELOCALIZING):
            if state != S.RELOCALIZING:
                self._resume_state = state
            self.state = S.LINK_LOST_HOVERING
            self.link_losses.append([now_s, None])
            commands.append(ModeCommand.HOVER)
            events.append(f"{now_s:.1f}s link to the drone lost: hovering")
        elif state == S.LINK_LOST_HOVERING:
            lost_s = self.link_losses[-1][0] if self.link_losses else now_s
            assert lost_s is not None
            failsafe = self.config.failsafe
            on_ground_s = (
                math.inf
                if failsafe is None
                else failsafe.on_ground_after_s(self._altitude_m) + self.config.failsafe_margin_s
            )
            if not link_ok and now_s - lost_s >= on_ground_s:
                # never heard again: by now the drone's own failsafe has landed it (hover, land,
                # descend); the others may stop avoiding it, its spot stays taken
                self.state = S.LANDED
                self.in_system = False
                self.grounded = (
                    f"link lost at {lost_s:.1f} s and not back: the drone's own failsafe has "
                    f"landed it ({on_ground_s:.0f} s later, assumed: no navdata since)"
                )
                events.append(f"{now_s:.1f}s {self.grounded}")
            elif link_ok and not pose_trusted:
                self._relocalize(now_s, events)
            elif link_ok:
                self.state = S.OFF_BOARD_CONTROL
                commands.append(ModeCommand.MOVE)
                start_controller = True
                events.append(f"{now_s:.1f}s link recovered: resuming at the current pose")
        elif not pose_trusted and state in (S.OFF_BOARD_CONTROL, S.ON_BOARD_HOVERING):
            self._resume_state = state
            if state == S.OFF_BOARD_CONTROL:
                commands.append(ModeCommand.HOVER)
            self._relocalize(now_s, events)
        elif state == S.RELOCALIZING:
            since = self._relocalizing_since_s
            if (request == "land" and not self._request_done) or (
                not pose_trusted
                and since is not None
                and now_s - since >= self.config.relocalize_timeout_s
            ):
                # no pose to fly to a landing spot on: the drone's own landing, where it hovers
                self.state = S.LAND_SEQUENCE
                self._pending_request, self._request_done = "land", False
                commands.append(ModeCommand.LAND)
                hovered_s = now_s - (since if since is not None else now_s)
                if request == "land":
                    events.append(f"{now_s:.1f}s landing in place: no trusted pose to move on")
                else:
                    self.grounded = (
                        f"landed in place at {now_s:.1f} s: not re-localized after "
                        f"{hovered_s:.1f} s of hovering without a trusted pose"
                    )
                    events.append(f"{now_s:.1f}s re-localization timed out: {self.grounded}")
            elif pose_trusted:
                self._relocalizing_since_s = None
                if self._resume_state == S.OFF_BOARD_CONTROL:
                    self.state = S.OFF_BOARD_CONTROL
                    commands.append(ModeCommand.MOVE)
                    start_controller = True
                else:
                    self.state = S.ON_BOARD_HOVERING
                events.append(f"{now_s:.1f}s pose trusted again: resuming at the current pose")
        elif (
            self._hovering_since_s is not None
            and now_s - self._hovering_since_s > MOVE_GRACE_S
            and self._off_board_since_s is not None
            and now_s - self._off_board_since_s > MOVE_GRACE_S
        ):
            # the drone stays in its own hover (its command watchdog, a world that hovered it):
            # our commands do nothing until it is told to move again (a watchdog hover of a few
            # navdata, that the next command ends, is not this)
            commands.append(ModeCommand.MOVE)
            start_controller = True
            self._off_board_since_s = self._hovering_since_s = now_s
            events.append(f"{now_s:.1f}s the drone hovers on its own: moving again from here")
        elif request == "land" and not self._request_done:
            if state in (S.OFF_BOARD_CONTROL, S.ON_BOARD_HOVERING, S.TAKE_OFF_SEQUENCE):
                self.state = S.LAND_SEQUENCE
                commands.append(ModeCommand.LAND)
            elif state == S.LAND_SEQUENCE:
                if flight_mode == F.LANDED:
                    self.state = S.LANDED
                    self.in_system = False
                    self._request_done = True
                elif flight_mode != F.LANDING:
                    commands.append(ModeCommand.LAND)
            elif state == S.LANDED:
                self._request_done = True
        elif request == "take_off" and not self._request_done:
            if state == S.LANDED:
                self.state = S.TAKE_OFF_SEQUENCE
                self.in_system = True
                commands.append(ModeCommand.TAKE_OFF)
            elif state == S.TAKE_OFF_SEQUENCE:
                if flight_mode == F.HOVERING:
                    self.state = S.ON_BOARD_HOVERING
                    self._request_done = True
                elif flight_mode == F.LANDED:
                    commands.append(ModeCommand.TAKE_OFF)
            else:
                self._request_done = True
        elif request == "move" and not self._request_done:
            if state == S.ON_BOARD_HOVERING:
                self.state = S.OFF_BOARD_CONTROL
                commands.append(ModeCommand.MOVE)
                start_controller = True
                self._request_done = True
            elif state == S.OFF_BOARD_CONTROL:
                self._request_done = True
        elif request == "hover" and not self._request_done:
            if state == S.OFF_BOARD_CONTROL:
                self.state = S.ON_BOARD_HOVERING
                commands.append(ModeCommand.HOVER)
            elif state != S.ON_BOARD_HOVERING or flight_mode == F.HOVERING:
                self._request_done = True
        elif request == "sleep" and not self._request_done:
            self._request_done = True

        controller_active = self.state == S.OFF_BOARD_CONTROL
        if not controller_active:
            self._off_board_since_s = None
        elif self._off_board_since_s is None or start_controller:
            self._off_board_since_s = now_s
        if not commands and not events and not start_controller:
            key = (controller_active, self._request_done, self.battery)
            out = self._quiet_outputs.get(key)
            if out is None:
                out = self._quiet_outputs[key] = SupervisorOutput(
                    (), controller_active, False, self._request_done, self.battery, ()
                )
            return out
        return SupervisorOutput(
            mode_commands=tuple(commands),
            controller_active=controller_active,
            start_controller=start_controller,
            request_done=self._request_done,
            battery=self.battery,
            events=tuple(events),
        )

    def _relocalize(self, now_s: float, events: list[str]) -> None:
        self.state = SupervisorState.RELOCALIZING
        if self._relocalizing_since_s is None:
            self._relocalizing_since_s = now_s
        events.append(f"{now_s:.1f}s pose not trusted: hovering until re-localized")

    def emergency(self) -> ModeCommand:
        self.state = SupervisorState.EMERGENCY
        self.in_system = False
        return ModeCommand.EMERGENCY

    def _update_battery(self, battery_pct: float | None, events: list[str], now_s: float) -> None:
        if battery_pct is None:
            return
        B = _B
        new = B.OK
        if battery_pct <= self.config.battery_critical_pct:
            new = B.CRITICAL
        elif battery_pct <= self.config.battery_low_pct:
            new = B.LOW
        if new != self.battery and (new == B.CRITICAL or self.battery == B.OK):
            events.append(f"{now_s:.1f}s battery {new.value} ({battery_pct:.0f} %)")
            self.battery = new
