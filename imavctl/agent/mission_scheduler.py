"""Mission scheduler: runs the compiled TaskGraph task by task (paper Sec. 3.3.6; [ref §4.1]).

Each cycle it tells the supervisor what to do at a high level (take_off | hover | move | land |
sleep; the supervisor performs the drone's mode sequence) and publishes the current goal for the
planner and the yaw commander. Completion rules [ref §4.1]:
- goto: |dx|, |dy|, |dz| each <= the mission tolerance and |yaw - yaw reference| <= the yaw tolerance
  (checked from the task's second cycle on, so the yaw reference is the one computed for this goal);
- take_off: the drone reports HOVERING; land: LANDED; hover and sleep: after their duration;
- laps: the body repeats until the budget is spent, then the lap in progress is finished.

A landing on a spot (``land in landing zone``, a plain ``land`` diverted to a safe point, a
forced landing sent to one) is ours beyond the original's "fly there, hover, land": over the
spot (the goto rule above) the drone descends under the position controller to
``LANDING_FLARE_M`` and holds there until it is within ``LANDING_RADIUS_M`` of the spot; only
then come the drone's own hover (``after hover``) and landing. The drone's own hover holds a
speed, not a place: in the real profile's drafts it kept 0.1-0.2 m/s, and a hover and landing
from the cruise altitude (3.5 s), begun at the goto tolerance (0.4 m per axis) while still
moving at 0.2-0.3 m/s, set drones down 0.4-1.1 m from their spots; the zone's spots are 1.66 m
apart, and two neighbours landed 0.50 m apart, hulls touching (the IMAV mission with 6 drones,
seed 1, and 7 drones, seed 3). From the flare the own part lasts 1.3 s.
Timers and the laps budget count only non-suspended time. Time is passed in; no clock is read.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from imavctl.dsl.taskgraph import (
    GotoTask,
    HoverTask,
    LandTask,
    LapsTask,
    SleepTask,
    TakeOffTask,
    TaskGraph,
)
from imavctl.geometry import angle_diff
from imavctl.messages import FlightMode, MissionGoal, Pose6

if TYPE_CHECKING:
    from imavctl.agent.safe_landing import SafeLanding

# A landing spot counts as taken when another drone is within this horizontal distance of it.
SPOT_OCCUPIED_RADIUS_M = 1.0
# Landing on a spot (see the module docstring): the height (m) of the controlled descent over it,
LANDING_FLARE_M = 0.4
# ... the horizontal distance (m) to the spot, and to the flare height, to reach there,
LANDING_RADIUS_M = 0.15
# ... and after this long (s) there without it, the mission's tolerance will do.
LANDING_FLARE_TIMEOUT_S = 10.0

NeighboursXY = Sequence[tuple[float, float]]


@dataclass(frozen=True, slots=True)
class SchedulerOutput:
    """What the scheduler wants now. ``request`` None: nothing to ask (finished or suspended)."""

    request: str | None  # 'take_off' | 'hover' | 'move' | 'land' | 'sleep' | None
    goal: MissionGoal | None
    task_id: int  # innermost task (a laps body goto inside laps); -1 for a forced landing
    task_kind: str
    task_label: str
    lap_index: int  # laps completed in the current laps task (0 outside laps)
    laps_remaining_s: float  # budget left in the current laps task (0 outside laps)
    finished: bool
    events: tuple[str, ...] = ()
    task_index: int = 0  # index of the top-level task in graph.tasks
    suspended: bool = False
    aborted: bool = False  # finished by abort_to_land / land_after_current_task
    land_spot_xy: tuple[float, float] | None = None


def choose_landing_spot(
    spots: Sequence[tuple[float, float]],
    pose_xy: tuple[float, float],
    neighbours_xy: NeighboursXY,
    radius_m: float = SPOT_OCCUPIED_RADIUS_M,
) -> tuple[float, float] | None:
    """Nearest spot with no other drone within ``radius_m``; if all are taken, the nearest spot
    (our decision: landing somewhere beats hovering until the battery dies)."""
    if not spots:
        return None
    free = [s for s in spots if _clear_of(s, neighbours_xy, radius_m)]
    best = min(free or spots, key=lambda s: math.hypot(s[0] - pose_xy[0], s[1] - pose_xy[1]))
    return (float(best[0]), float(best[1]))


def _clear_of(
    spot: tuple[float, float], neighbours_xy: NeighboursXY, radius_m: float = SPOT_OCCUPIED_RADIUS_M
) -> bool:
    """No other drone within ``radius_m`` (m) of ``spot``."""
    return all(math.hypot(spot[0] - n[0], spot[1] - n[1]) > radius_m for n in neighbours_xy)


class MissionScheduler:
    """Executes a TaskGraph; ``step`` at ~10 Hz returns a SchedulerOutput."""

    def __init__(self, graph: TaskGraph, safe_landing: SafeLanding | None = None):
        """``safe_landing``: where a forced landing (operator, battery) may set the drone down;
        without it, forced landings land in place."""
        self.graph = graph
        self.safe_landing = safe_landing
        self._tol = graph.settings.tolerance
        self._index = 0  # top-level task
        self._body = 0  # laps body element
        self._laps_done = 0
        self._laps_start_active_s = 0.0
        self._finished = False
        self._aborted = False
        self._forced: str | None = None  # label of a forced landing in progress
        self._forced_task: LandTask | None = None  # its spot, chosen at its first cycle
        self._land_after = False
        self._suspended = False
        self._last_now_s: float | None = None
        self._active_s = 0.0  # non-suspended time since the first step
        self._pending_events: list[str] = []
        self._last_mode = FlightMode.LANDED
        self._new_task()

    # ---- supervisor hooks --------------------------------------------------------------------
    def suspend(self, now_s: float) -> None:
        """Stop the clock and the requests (battery low / link loss handled by the supervisor)."""
        self._advance(now_s)
        if not self._suspended:
            self._suspended = True
            self._pending_events.append(f"mission suspended at {now_s:.1f} s")

    def resume(self, now_s: float) -> None:
        self._advance(now_s)
        if self._suspended:
            self._suspended = False
            self._pending_events.append(f"mission resumed at {now_s:.1f} s")

    def abort_to_land(self) -> None:
        """Battery critical / operator: land now, where the drone is if that is a safe place to
        set it down, else first at the nearest safe point (``safe_landing``), on a planned path."""
        if self._finished or self._forced == "abort: land now":
            return
        self._forced = "abort: land now"
        self._forced_task = None  # chosen anew from where the drone is now
        self._aborted = True
        self._new_task()

    def land_after_current_task(self) -> None:
        """Battery low: finish the task in progress (a laps body goto counts as the task), then land."""
        if not self._finished and self._forced is None:
            self._land_after = True

    # ---- internals -----------------------------------------------------------------------------
    def _advance(self, now_s: float) -> float:
        dt = 0.0
        if self._last_now_s is not None and not self._suspended:
            dt = max(0.0, now_s - self._last_now_s)
            self._active_s += dt
        self._last_now_s = now_s
        return dt

    def _new_task(self) -> None:
        self._task_start_active_s = self._active_s
        self._task_steps = 0
        self._hover_s = 0.0
        self._land_phase = "approach"  # then "flare", "hover" (after hover T), "land"
        self._flare_start_s = 0.0  # active time (s) the flare began
        self._spot: tuple[float, float] | None = None
        self._spot_altitude_m: float | None = None  # a plain land's approach altitude (m)
        self._spot_yaw_rad: float | None = None  # ... and its heading there (rad)
        self._turn_at: tuple[float, float] | None = None  # where it turns to that heading (m)
        self._anchor_xy: tuple[float, float] | None = None

    def _current(self):
        """The innermost task being executed (a forced landing is a synthetic LandTask)."""
        if self._forced is not None:
            return self._forced_task or LandTask(id=-1, label=self._forced)
        task = self.graph.tasks[self._index]
        if isinstance(task, LapsTask):
            return task.body[self._body]
        return task

    def _goal(self, task, pose: Pose6, neighbours_xy: NeighboursXY) -> MissionGoal:
        if isinstance(task, GotoTask):
            point, yaw = _look(task.look_at)
            target = (float(task.target[0]), float(task.target[1]), float(task.target[2]))
            if task.keep_xy:
                # `climb to 1.5 m`: this drone's own x, y at the task start, not the pad the
                # compiler used for its checks (every drone has its own pad)
                if self._anchor_xy is None:
                    self._anchor_xy = (float(pose[0]), float(pose[1]))
                target = (self._anchor_xy[0], self._anchor_xy[1], target[2])
            return MissionGoal(task.id, "goto", target, look_at_point=point, look_at_yaw_rad=yaw)
        if isinstance(task, LandTask):
            point, yaw = _look(task.look_at)
            if self._spot_yaw_rad is not None:  # diverted (never in a zone): facing the way it came
                point, yaw = None, self._spot_yaw_rad
            if task.in_zone and task.spots and self._land_phase == "approach":
                spot = self._zone_spot(task.spots, pose, neighbours_xy)
                if spot != self._spot and self._spot is not None:
                    self._pending_events.append(f"landing spot {self._spot} taken: going to {spot}")
                self._spot = spot
                altitude = (
                    task.altitude_m
                    if task.altitude_m is not None
                    else self.graph.settings.altitude_m
                )
                return MissionGoal(
                    task.id,
                    "land",
                    (spot[0], spot[1], altitude),
                    look_at_point=point,
                    look_at_yaw_rad=yaw,
                )
            if self._land_phase == "flare" and self._spot is not None:
                flare = (self._spot[0], self._spot[1], LANDING_FLARE_M)
                return MissionGoal(task.id, "land", flare, look_at_point=point, look_at_yaw_rad=yaw)
            if self._land_phase == "approach" and (
                self._spot is None
                or (self.safe_landing is not None and not self.safe_landing.still_clear(self._spot))
            ):
                self._spot = self._plain_land_spot(task, pose, neighbours_xy, self._spot)
            if self._land_phase == "approach" and self._spot is not None:
                if self._spot_altitude_m is None:
                    self._spot_altitude_m = max(float(pose[2]), self._min_altitude_m())
                toward = self._spot
                if self._turn_at is not None:  # turn to face the way first, where it chose
                    if self._facing(float(pose[3]), self._spot_yaw_rad or 0.0):
                        self._turn_at = None
                    else:
                        toward = self._turn_at
                return MissionGoal(
                    task.id,
                    "land",
                    (toward[0], toward[1], self._spot_altitude_m),
                    look_at_yaw_rad=self._spot_yaw_rad,  # facing its way (see _plain_land_spot)
                )
            return MissionGoal(task.id, "land", None, look_at_point=point, look_at_yaw_rad=yaw)
        return MissionGoal(task.id, task.kind, None)

    def _min_altitude_m(self) -> float:
        return self.safe_landing.min_altitude_m if self.safe_landing is not None else 0.0

    def _zone_spot(
        self, spots: Sequence[tuple[float, float]], pose: Pose6, neighbours_xy: NeighboursXY
    ) -> tuple[float, float]:
        """The free zone spot nearest the drone; when every spot is taken, the safe point nearest
        the nearest spot (clear of the other drones' keep-out), never a taken spot if there is
        any other place to land."""
        xy = (float(pose[0]), float(pose[1]))
        spot = choose_landing_spot(spots, xy, neighbours_xy)
        assert spot is not None  # spots is not empty
        if self.safe_landing is not None and not _clear_of(spot, neighbours_xy):
            if self._spot is not None and self._spot not in spots:
                return self._spot  # the overflow spot chosen before: keep it
            return self.safe_landing.spot_for(spot, neighbours_xy) or spot
        return spot

    def _plain_land_spot(
        self,
        task: LandTask,
        pose: Pose6,
        neighbours_xy: NeighboursXY,
        unsafe: tuple[float, float] | None = None,
    ) -> tuple[float, float] | None:
        """A plain ``land`` lands where the drone is when that is a safe place clear of every
        other drone's keep-out (landed ones included); else first at the nearest such point
        (chosen at the task's first cycle from the shared poses, and again when a pole mapped on
        the way leaves the spot chosen, ``unsafe``, no place to land). The drone flies there
        facing the spot as seen from where it chose it (``_spot_yaw_rad``), turned to it before
        it leaves (``_turn_at``): off the mission's path, its camera watches the way for unknown
        poles."""
        if (
            self.safe_landing is None
            or task.id < 0
            or (self._task_steps > 1 and unsafe is None)
            or self._last_mode not in (FlightMode.FLYING, FlightMode.HOVERING)
        ):
            return None
        xy = (float(pose[0]), float(pose[1]))
        spot = self.safe_landing.spot_for(xy, neighbours_xy)
        if spot is not None:
            self._spot_yaw_rad = math.atan2(spot[1] - xy[1], spot[0] - xy[0])
            self._turn_at = xy
            reason = (
                "is taken or unsafe"
                if unsafe is None
                else f"and ({unsafe[0]:.2f}, {unsafe[1]:.2f}) are taken or unsafe"
            )
            self._pending_events.append(
                f"land: ({xy[0]:.2f}, {xy[1]:.2f}) {reason}, landing at ({spot[0]:.2f}, {spot[1]:.2f})"
            )
        return spot

    def _at(
        self, pose: Pose6, target: tuple[float, float, float], yaw_ref_rad: float | None
    ) -> bool:
        tol = self._tol
        if (
            abs(pose[0] - target[0]) > tol.x_m
            or abs(pose[1] - target[1]) > tol.y_m
            or abs(pose[2] - target[2]) > tol.z_m
        ):
            return False
        return self._facing(pose[3], yaw_ref_rad)

    def _facing(self, yaw_rad: float, yaw_ref_rad: float | None) -> bool:
        """Within the mission's yaw tolerance of ``yaw_ref_rad`` (None: any yaw will do)."""
        return yaw_ref_rad is None or (
            abs(angle_diff(yaw_rad, yaw_ref_rad)) <= math.radians(self._tol.yaw_deg)
        )

    def _settled_over(
        self, pose: Pose6, flare: tuple[float, float, float], yaw_ref_rad: float | None
    ) -> bool:
        """The flare is done: within ``LANDING_RADIUS_M`` of the spot and of the flare height
        (or, ``LANDING_FLARE_TIMEOUT_S`` into the flare, within the mission's tolerance), the
        yaw within its tolerance."""
        if self._active_s - self._flare_start_s >= LANDING_FLARE_TIMEOUT_S - 1e-9:
            return self._at(pose, flare, yaw_ref_rad)
        if (
            math.hypot(pose[0] - flare[0], pose[1] - flare[1]) > LANDING_RADIUS_M
            or abs(pose[2] - flare[2]) > LANDING_RADIUS_M
        ):
            return False
        return self._facing(pose[3], yaw_ref_rad)

    def _own_hover_s(self, mode: FlightMode, dt_active: float, started: bool) -> float:
        """Time of the drone's own hover so far: it runs once the drone has stopped flying under
        control (``started``: the hover was requested on an earlier cycle)."""
        if started and mode not in (FlightMode.FLYING, FlightMode.TAKING_OFF, FlightMode.LANDING):
            self._hover_s += dt_active
        return self._hover_s

    def _request_and_done(
        self,
        task,
        pose: Pose6,
        mode: FlightMode,
        yaw_ref_rad: float | None,
        goal: MissionGoal,
        dt_active: float,
    ) -> tuple[str, bool]:
        elapsed = self._active_s - self._task_start_active_s
        if isinstance(task, TakeOffTask):
            airborne_at_start = self._task_steps == 1 and mode == FlightMode.FLYING
            return "take_off", mode == FlightMode.HOVERING or airborne_at_start
        if isinstance(task, GotoTask):
            point = goal.point
            return "move", self._task_steps > 1 and point is not None and self._at(
                pose, point, yaw_ref_rad
            )
        if isinstance(task, HoverTask):
            return "hover", self._own_hover_s(
                mode, dt_active, self._task_steps > 1
            ) >= task.duration_s - 1e-9
        if isinstance(task, SleepTask):
            return "sleep", elapsed >= task.duration_s - 1e-9
        if isinstance(task, LandTask):
            hover_first = task.hover_before_s > 0.0
            if goal.point is not None and self._land_phase == "approach":  # to the spot
                if self._turn_at is not None:
                    return "move", False  # still turning to face the way to a diverted spot
                if self._task_steps > 1 and self._at(pose, goal.point, yaw_ref_rad):
                    self._land_phase, self._flare_start_s = "flare", self._active_s
                    self._pending_events.append(
                        f"over landing spot {self._spot}: down to {LANDING_FLARE_M:g} m"
                    )
                return "move", False
            if goal.point is not None:  # the flare over the spot
                if not self._settled_over(pose, goal.point, yaw_ref_rad):
                    return "move", False
                self._land_phase = "hover" if hover_first else "land"
                self._pending_events.append(
                    f"at {LANDING_FLARE_M:g} m over landing spot {self._spot}: "
                    f"{'hovering' if hover_first else 'landing'}"
                )
                return ("hover", False) if hover_first else ("land", mode == FlightMode.LANDED)
            if hover_first and self._land_phase != "land":
                # `after hover T`: the drone's own hover first, timed like a hover task
                hovered_s = self._own_hover_s(mode, dt_active, self._land_phase == "hover")
                self._land_phase = "hover"
                if hovered_s < task.hover_before_s - 1e-9:
                    return "hover", False
                self._land_phase = "land"
                self._pending_events.append(f"hovered {task.hover_before_s:g} s: landing")
            return "land", mode == FlightMode.LANDED
        raise AssertionError(f"unknown task {task!r}")

    def _complete(self, now_s: float, task) -> None:
        """Move the cursor past the finished innermost task."""
        if self._forced is not None:
            self._pending_events.append(f"{self._forced} done at {now_s:.1f} s")
            self._finished = True
            self._pending_events.append(f"mission ended by a forced landing at {now_s:.1f} s")
            return
        self._pending_events.append(f"task {task.id} {task.kind} done at {now_s:.1f} s")
        if self._land_after:
            self._land_after = False
            self._forced = "battery low: land"
            self._aborted = True
            self._new_task()
            return
        top = self.graph.tasks[self._index]
        if isinstance(top, LapsTask):
            if self._body + 1 < len(top.body):
                self._body += 1
                self._new_task()
                return
            self._laps_done += 1
            spent = self._active_s - self._laps_start_active_s
            self._pending_events.append(
                f"lap {self._laps_done} done at {now_s:.1f} s ({spent:.1f} of {top.budget_s:.0f} s)"
            )
            if spent < top.budget_s:
                self._body = 0
                self._new_task()
                return
        self._next_top(now_s)

    def _next_top(self, now_s: float) -> None:
        self._index += 1
        self._body = 0
        self._laps_done = 0
        self._laps_start_active_s = self._active_s
        self._new_task()
        if self._index >= len(self.graph.tasks):
            self._finished = True
            self._pending_events.append(f"mission completed at {now_s:.1f} s")

    # ---- the cycle ----------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        pose: Pose6,
        flight_mode: FlightMode,
        yaw_ref_rad: float | None,
        free_spot: NeighboursXY | Callable[[], NeighboursXY] | None = None,
    ) -> SchedulerOutput:
        """``free_spot``: the other drones' (x, y) (or a callable returning them), for land-in-zone."""
        dt_active = self._advance(now_s)
        self._last_mode = flight_mode
        neighbours = list(free_spot() if callable(free_spot) else (free_spot or ()))
        request: str | None = None
        goal: MissionGoal | None = None
        if self._forced is not None and self._forced_task is None and not self._finished:
            self._forced_task = self._forced_landing(pose, flight_mode, neighbours)
        if not self._finished and not self._suspended:
            task = self._current()
            self._task_steps += 1
            goal = self._goal(task, pose, neighbours)
            request, done = self._request_and_done(
                task, pose, flight_mode, yaw_ref_rad, goal, dt_active
            )
            if done:
                self._complete(now_s, task)
                if not self._finished:
                    task = self._current()
                    self._task_steps += 1
                    goal = self._goal(task, pose, neighbours)
                    request, _ = self._request_and_done(
                        task, pose, flight_mode, yaw_ref_rad, goal, 0.0
                    )
                else:
                    request, goal = None, None
        elif self._suspended and not self._finished:
            goal = self._goal(self._current(), pose, neighbours)
        return self._output(request, goal)

    def _forced_landing(
        self, pose: Pose6, flight_mode: FlightMode, neighbours: NeighboursXY
    ) -> LandTask:
        """The forced landing as a task: in place, or via the nearest safe point (a one-spot
        land-in-zone at the current altitude, so the planner flies there around everything)."""
        assert self._forced is not None
        in_place = LandTask(id=-1, label=self._forced)
        if self.safe_landing is None or flight_mode not in (FlightMode.FLYING, FlightMode.HOVERING):
            return in_place  # on the ground, taking off (over its pad) or already landing
        spot = self.safe_landing.spot_for((float(pose[0]), float(pose[1])), neighbours)
        if spot is None:
            return in_place
        self._pending_events.append(
            f"{self._forced}: ({pose[0]:.2f}, {pose[1]:.2f}) is no place to land, "
            f"going to ({spot[0]:.2f}, {spot[1]:.2f}) first"
        )
        return LandTask(
            id=-1,
            label=self._forced,
            in_zone=True,
            spots=[spot],
            altitude_m=max(float(pose[2]), self.safe_landing.min_altitude_m),
        )

    def _output(self, request: str | None, goal: MissionGoal | None) -> SchedulerOutput:
        events = tuple(self._pending_events)
        self._pending_events.clear()
        index = min(self._index, len(self.graph.tasks) - 1)
        top = self.graph.tasks[index]
        lap_index, remaining = 0, 0.0
        if isinstance(top, LapsTask) and not self._finished and self._forced is None:
            lap_index = self._laps_done
            remaining = max(0.0, top.budget_s - (self._active_s - self._laps_start_active_s))
        if self._finished:
            task_id, kind, label = -1, "done", "finished"
        else:
            task = self._current()
            task_id, kind = task.id, task.kind
            label = task.label or (top.label if isinstance(top, LapsTask) else "") or kind
        return SchedulerOutput(
            request=request,
            goal=goal,
            task_id=task_id,
            task_kind=kind,
            task_label=label,
            lap_index=lap_index,
            laps_remaining_s=remaining,
            finished=self._finished,
            events=events,
            task_index=index,
            suspended=self._suspended,
            aborted=self._aborted,
            land_spot_xy=self._spot,
        )


def _look(look) -> tuple[tuple[float, float] | None, float | None]:
    """(look-at point, fixed yaw in rad) of a task's LookAt; both None means keep the yaw."""
    point = tuple(look.point) if look.kind == "point" and look.point is not None else None
    yaw = (
        math.radians(look.yaw_deg)
        if look.kind == "direction" and look.yaw_deg is not None
        else None
    )
    return point, yaw
