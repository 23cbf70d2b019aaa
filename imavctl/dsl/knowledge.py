"""Knowledge-aware checks: replay a compiled mission with what each agent can know in flight.

An agent starts with the arena's a-priori map (known poles and their markers, known windows) and
learns the rest from its front camera: a window is open for its planner once a marker of each of
its edges has been seen, an unknown pole is an obstacle once one of its markers has been seen.
This pass flies every drone (one per pad) along the planned path (straight legs, as the summary)
with the yaw the mission's rules give (``looking at`` a point: the bearing to it from the current
position; ``facing``: that yaw; otherwise the previous yaw, from the pad's yaw at take-off) and
asks, every ``SAMPLE_STEP_M``, which markers the camera sees. Visibility is the simulator's own
model (imavctl/planning/visibility.py: field of view, range, facing angle, image size, occlusion
by walls and poles). The legs, the yaw rules and each leg's route on the known map are
imavctl/dsl/flight_path.py.

Findings (stable codes):

- E307: a leg crosses a wall through a window the drone cannot know when the leg starts (no
  marker of one of its edges seen so far): the planner has no way through and the drone hovers.
- E308 / W506: a leg flies towards an unmapped unknown pole (closer than its radius + the
  inflation radius + ``POLE_REGION_MARGIN_M``, ahead of the drone) with the direction of travel
  outside the camera's horizontal field of view; error when that blind distance exceeds
  ``BLIND_ERROR_M``, warning below.
- W507: a stretch of the path longer than ``drift_limit_m`` with no known or already-mapped marker
  in view: odometry alone (``ODOMETRY_DRIFT_FRACTION`` of the distance flown) may drift beyond the
  mission's horizontal tolerance before the next correction.
- W509 (arenas with more than one pad): a waypoint where drones wait or give way to each other
  with no known or already-mapped marker in view from any heading, neither at the waypoint nor
  on its approach one drone keep-out before it (where a drone waits while another is on it):
  a holding drone turns its camera to the markers (the agent's yaw commander), and where there
  is none it hovers on odometry alone for the whole wait.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from imavctl.arena.model import Arena, Wall, Window
from imavctl.cache import code_digest, key_of, read_pickle, write_pickle
from imavctl.dsl.ast import SrcSpan
from imavctl.dsl.checks import (
    fmt_xy,
    front_points,
    passable_windows,
    segment_crossing,
    window_centre,
)
from imavctl.dsl.diagnostics import Diagnostic
from imavctl.dsl.flight_path import KnownMapRouter, Leg, look_yaw, planned_legs
from imavctl.dsl.taskgraph import Span, TaskGraph
from imavctl.geometry import wrap_angle
from imavctl.planning.visibility import MarkerVisibility, best_view_yaw
from imavctl.platform.camera import CameraModel

SAMPLE_STEP_M = 0.2
"""Distance between two views along a leg (m): a marker stays in view over many such steps."""

BLIND_ERROR_M = 1.0
"""Blind distance towards an unmapped pole above which E308 is an error (m); W506 below."""

POLE_REGION_MARGIN_M = 1.0
"""An unknown pole's region: its radius + the inflation radius + this (m)."""

ODOMETRY_DRIFT_FRACTION = 0.05
"""Odometry drift as a fraction of the distance flown without a marker correction: optical-flow
speed with a per-drone scale error (the simulator draws 2 % std) and a drifting yaw; 5 % is about
2.5 standard deviations of the scale error alone."""


@dataclass
class _Drone:
    index: int
    pad: str
    yaw_rad: float
    seen: np.ndarray  # bool (n_markers,): known a priori or seen so far
    blind_stretch_m: float = 0.0
    stretch_span: Span | None = None
    stretch_start: tuple[float, float] | None = None


_Outcome = tuple[
    float,  # yaw at the end (rad)
    np.ndarray,  # markers seen at the end
    "tuple[Wall, Window] | None",  # E307: the wall crossed with no known window, and its window
    list[tuple[bool, float, float, float]],  # per sample: useful marker in view, step (m), x, y
    "tuple[float, str, float, float] | None",  # blind m, pole, travel and yaw (rad)
]


def _pole_ahead(
    unmapped: list[tuple[str, float, float, float]], x: float, y: float, travel: float
) -> str:
    """The first unmapped pole whose region holds (x, y) and which lies ahead along ``travel``."""
    ux, uy = math.cos(travel), math.sin(travel)
    for name, px, py, region_m in unmapped:
        dx, dy = px - x, py - y
        if dx * dx + dy * dy < region_m * region_m and dx * ux + dy * uy > 0.0:
            return name
    return ""


def _deg(a_rad: float) -> str:
    d = round(math.degrees(wrap_angle(a_rad)))
    return str(180 if d == -180 else d)


class KnowledgeReplay:
    """Replays a mission's planned path per drone with the simulator's visibility model."""

    def __init__(self, graph: TaskGraph, arena: Arena, file: str = ""):
        self.graph = graph
        self.arena = arena
        self.file = file
        self.camera = CameraModel()
        self.vis = MarkerVisibility(arena, self.camera)
        self.index_of = {m.id: k for k, m in enumerate(arena.markers)}
        self.known = np.array([m.known for m in arena.markers], dtype=bool)
        self.half_fov_rad = math.radians(self.camera.hfov_deg) / 2.0
        tol = graph.settings.tolerance
        self.drift_limit_m = min(tol.x_m, tol.y_m) / ODOMETRY_DRIFT_FRACTION
        inflation = arena.drone.inflation_radius_m
        self.unknown_poles = [
            (p, p.radius_m + inflation + POLE_REGION_MARGIN_M, self._ids(p.marker_ids))
            for p in arena.poles
            if not p.known
        ]
        self.passable = [
            (wall, w, self._ids(w.left_marker_ids), self._ids(w.right_marker_ids))
            for wall, w in passable_windows(arena)
        ]
        self.router = KnownMapRouter(arena, frozenset(p.name for p, _, _ in self.unknown_poles))
        self._outcomes: dict[tuple, _Outcome] = {}
        self.diagnostics: list[Diagnostic] = []
        self._keys: set[tuple[str, int, int]] = set()
        self.keepout_m = self.router.planner.keepout_m(inflation, arena.drone.neighbour_radius_m)
        self._wait_checked: set[tuple] = set()

    def _ids(self, ids: list[int]) -> list[int]:
        return [self.index_of[i] for i in ids if i in self.index_of]

    def _report(self, code: str, message: str, span: Span | None, hint: str) -> None:
        key = (code, span.line if span else 0, span.col if span else 0)
        if key in self._keys:
            return
        self._keys.add(key)
        where = SrcSpan(span.line, span.col, span.end_line, span.end_col) if span else None
        self.diagnostics.append(Diagnostic(code, message, where, hint, self.file))

    def _view(self, x: float, y: float, z: float, yaw: float) -> np.ndarray:
        mask, _, _, _ = self.vis.visible((x, y, z, yaw, 0.0, 0.0))
        return mask

    def _window_known(self, left: list[int], right: list[int], seen: np.ndarray) -> bool:
        return bool(seen[left].any() and seen[right].any()) if left and right else False

    # --- the replay --------------------------------------------------------------------------
    def run(self) -> list[Diagnostic]:
        """Every finding of the module docstring, in the order found (deduplicated per line)."""
        n_pads = len(self.arena.pads)
        drones = [
            _Drone(
                i,
                self.arena.pads[i].name,
                math.radians(self.arena.pads[i].yaw_deg),
                self.known.copy(),
            )
            for i in range(n_pads)
        ]
        paths = [planned_legs(self.graph, self.arena, i) for i in range(n_pads)]
        active = list(range(n_pads))
        n_legs = len(paths[0]) if paths else 0
        for k in range(n_legs):
            lead = drones[active[0]] if active else None
            for i in list(active):
                d = drones[i]
                leg = paths[i][k]
                # A drone on the lead drone's path that knows at least as much finds nothing new.
                if (
                    lead is not None
                    and d is not lead
                    and leg.start == paths[lead.index][k].start
                    and abs(wrap_angle(d.yaw_rad - lead.yaw_rad)) < 1e-9
                    and bool(np.all(d.seen >= lead.seen))
                    and d.blind_stretch_m <= lead.blind_stretch_m
                ):
                    active.remove(i)
                    continue
                self._fly(d, leg)
        for i in active:
            self._close_stretch(drones[i])
        return self.diagnostics

    def _route(self, leg: Leg, seen: np.ndarray) -> list[tuple[float, float]]:
        """The leg as the drone's planner would fly it with the markers ``seen``."""
        mapped = frozenset(
            pole.name for pole, _, ids in self.unknown_poles if ids and seen[ids].any()
        )
        opened = frozenset(
            w.name
            for _, w, left, right in self.passable
            if w.known or self._window_known(left, right, seen)
        )
        return self.router.route(leg, mapped, opened)

    def _fly(self, d: _Drone, leg: Leg) -> None:
        """Fly one leg: its findings, the drone's yaw, what it has seen and its stretch without a
        useful marker. A leg flown again from the same state (laps) reuses its outcome."""
        key = (
            leg.start,
            leg.end,
            leg.look.kind,
            leg.look.point,
            leg.look.yaw_deg,
            round(d.yaw_rad, 9),
            d.seen.tobytes(),
        )
        outcome = self._outcomes.get(key)
        if outcome is None:
            outcome = self._simulate(leg, d.yaw_rad, d.seen)
            self._outcomes[key] = outcome
        yaw_out, seen_out, window, samples, blind = outcome
        if window is not None:
            self._report_window(d, leg, *window)
        for useful, step, x, y in samples:
            if useful:
                self._close_stretch(d)
            else:
                if d.stretch_span is None:
                    d.stretch_span, d.stretch_start = leg.span, (x, y)
                d.blind_stretch_m += step
        if blind is not None:
            self._report_blind(d, leg, *blind)
        d.yaw_rad = yaw_out
        d.seen = seen_out.copy()
        if leg.what == "goto" and len(self.arena.pads) > 1:
            self._check_wait(d, leg)

    def _check_wait(self, d: _Drone, leg: Leg) -> None:
        """W509: from neither the leg's end nor the point one keep-out before it on the leg is
        a known or mapped marker in view at any heading (where drones wait for the waypoint)."""
        (x0, y0, _), (x1, y1, z) = leg.start, leg.end
        length = math.hypot(x1 - x0, y1 - y0)
        if length < 1e-6:
            return  # a climb over the drone's own place: no one waits for it
        f = max(0.0, 1.0 - self.keepout_m / length)
        points = [(x1, y1), (x0 + f * (x1 - x0), y0 + f * (y1 - y0))]
        key = (round(x1, 2), round(y1, 2), round(z, 2), d.seen.tobytes())
        if key in self._wait_checked:
            return
        self._wait_checked.add(key)
        if any(best_view_yaw(self.vis, x, y, z, d.seen, d.yaw_rad)[1] for x, y in points):
            return
        self._report(
            "W509",
            f"drone {d.index + 1} (pad {d.pad}): waiting or giving way at {fmt_xy((x1, y1))} "
            f"(another drone on it) or {self.keepout_m:.1f} m before it, no known or mapped "
            "marker is in view from any heading: a drone holding there hovers on odometry alone "
            "and drifts for the whole wait",
            leg.span,
            "add markers in view of this waypoint to the arena, or move the waypoint where a "
            "known marker is in view",
        )

    def _simulate(self, leg: Leg, yaw: float, seen_in: np.ndarray) -> _Outcome:
        """What flying ``leg`` from yaw ``yaw`` (rad) with markers ``seen_in`` gives (pure)."""
        seen = seen_in.copy()
        z0, z1 = leg.start[2], leg.end[2]
        # The planner plans the leg at its start, with the new yaw's first view.
        yaw = look_yaw(leg.look, leg.start[0], leg.start[1], yaw)
        first = self._view(leg.start[0], leg.start[1], z0, yaw)
        knows = seen | first
        horizontal_leg = math.hypot(leg.end[0] - leg.start[0], leg.end[1] - leg.start[1]) > 1e-6
        window = self._window_problem(leg, knows) if horizontal_leg else None
        route = self._route(leg, knows) if horizontal_leg else [leg.start[:2], leg.end[:2]]
        seen |= first
        unmapped = self._unmapped(seen)
        total_xy = sum(math.dist(a, b) for a, b in itertools.pairwise(route))
        samples: list[tuple[bool, float, float, float]] = []
        blind_m = 0.0
        blind_pole = ""
        travel_blind = 0.0
        done_xy = 0.0
        for (xa, ya), (xb, yb) in itertools.pairwise(route):
            seg_xy = math.hypot(xb - xa, yb - ya)
            dz = (z1 - z0) * (seg_xy / total_xy if total_xy > 1e-9 else 1.0)
            length = math.hypot(seg_xy, dz)
            n = max(1, math.ceil(length / SAMPLE_STEP_M))
            step = length / n
            travel = math.atan2(yb - ya, xb - xa) if seg_xy > 1e-6 else None
            for i in range(1, n + 1):
                f = i / n
                x, y = xa + f * (xb - xa), ya + f * (yb - ya)
                frac = (done_xy + f * seg_xy) / total_xy if total_xy > 1e-9 else f
                z = z0 + frac * (z1 - z0)
                yaw = look_yaw(leg.look, x, y, yaw)
                mask = self._view(x, y, z, yaw)
                samples.append((bool((mask & seen).any()), step, x, y))  # known or mapped before
                if (
                    unmapped
                    and travel is not None
                    and abs(wrap_angle(travel - yaw)) > self.half_fov_rad
                ):
                    pole = _pole_ahead(unmapped, x, y, travel)
                    if pole:
                        blind_m += step * seg_xy / length
                        if not blind_pole:
                            blind_pole, travel_blind = pole, travel
                if (mask & ~seen).any():
                    seen |= mask
                    unmapped = self._unmapped(seen)
            done_xy += seg_xy
        blind = (blind_m, blind_pole, travel_blind, yaw) if blind_m > 0.0 else None
        return yaw, seen, window, samples, blind

    def _unmapped(self, seen: np.ndarray) -> list[tuple[str, float, float, float]]:
        """The unknown poles none of whose markers is in ``seen``: (name, x, y, region radius)."""
        return [
            (pole.name, pole.center[0], pole.center[1], region_m)
            for pole, region_m, ids in self.unknown_poles
            if not (ids and seen[ids].any())
        ]

    def _close_stretch(self, d: _Drone) -> None:
        if d.blind_stretch_m > self.drift_limit_m and d.stretch_start is not None:
            tol = self.graph.settings.tolerance
            drift = ODOMETRY_DRIFT_FRACTION * d.blind_stretch_m
            self._report(
                "W507",
                f"drone {d.index + 1} (pad {d.pad}) flies {d.blind_stretch_m:.1f} m from "
                f"{fmt_xy(d.stretch_start)} with no known or mapped marker in view: odometry may "
                f"drift {drift:.2f} m ({ODOMETRY_DRIFT_FRACTION:.0%} of the distance), more than the "
                f"{min(tol.x_m, tol.y_m):g} m tolerance",
                d.stretch_span,
                "look at a known pole (`looking at P1`) or a mapped marker along the way, or add a "
                "waypoint from which one is in view",
            )
        d.blind_stretch_m = 0.0
        d.stretch_span = None
        d.stretch_start = None

    def _window_problem(self, leg: Leg, seen: np.ndarray) -> tuple[Wall, Window] | None:
        """A wall the leg crosses with no passable window of it known, and the window to name
        (the one nearest the crossing): the planner routes through any open window of the wall,
        not only the one on the straight line."""
        p, q = (leg.start[0], leg.start[1]), (leg.end[0], leg.end[1])
        for wall in self.arena.walls:
            along = segment_crossing(p, q, wall)
            if along is None:
                continue
            passable = [entry for entry in self.passable if entry[0] is wall]
            if not passable or any(
                w.known or self._window_known(left, right, seen) for _, w, left, right in passable
            ):
                continue
            window = min(passable, key=lambda e: abs((e[1].from_m + e[1].to_m) / 2 - along))[1]
            return wall, window
        return None

    def _report_window(self, d: _Drone, leg: Leg, wall: Wall, window: Window) -> None:
        ids = window.left_marker_ids + window.right_marker_ids
        self._report(
            "E307",
            f"this {leg.what} crosses {wall.name}, but drone {d.index + 1} (pad {d.pad}) knows "
            f"no window of it yet: the edge markers of {window.name} "
            f"({', '.join(map(str, ids))}) were never in view along the path so far, so its "
            "planner has no way through the wall",
            leg.span,
            self._window_hint(wall, window, (leg.start[0], leg.start[1]), leg.start[2]),
        )

    def _window_hint(
        self, wall: Wall, window: Window, side_of: tuple[float, float], z: float
    ) -> str:
        """A free point in front of the window from which both edges' markers are in view."""
        generic = f"add a waypoint in front of {window.name} facing it"
        cx, cy = window_centre((wall, window))
        left = self._ids(window.left_marker_ids)
        right = self._ids(window.right_marker_ids)
        z_view = max(z, self.graph.settings.altitude_m)
        for point in front_points(self.arena, (wall, window), side_of, (3.0, 2.5, 3.5, 2.0, 4.0)):
            yaw = math.atan2(cy - point[1], cx - point[0])
            if self._window_known(left, right, self._view(point[0], point[1], z_view, yaw)):
                return (
                    f"{generic}: `goto {fmt_xy(point)} facing {_deg(yaw)} deg` before this line "
                    "(from there the camera sees the markers of both its edges)"
                )
        return generic

    def _report_blind(
        self, d: _Drone, leg: Leg, blind_m: float, pole: str, travel: float, yaw: float
    ) -> None:
        error = blind_m > BLIND_ERROR_M
        if leg.what == "land":
            fix = f"add `facing {_deg(travel)} deg` to the land line (its direction of travel)"
        else:
            fix = (
                f"fly it facing its direction of travel (`facing {_deg(travel)} deg`) or add a "
                f"waypoint from which {pole}'s markers are in view"
            )
        self._report(
            "E308" if error else "W506",
            f"drone {d.index + 1} (pad {d.pad}) flies this {leg.what} {blind_m:.1f} m towards "
            f"unknown pole {pole} with the camera facing away from the direction of travel (yaw "
            f"{_deg(yaw)} deg, travel {_deg(travel)} deg): {pole} is not mapped, so the "
            "planner cannot avoid it",
            leg.span,
            fix,
        )


def knowledge_diagnostics(graph: TaskGraph, arena: Arena, file: str = "") -> list[Diagnostic]:
    """E307, E308/W506 and W507 of a compiled mission (see the module docstring).

    The findings are kept on disk (:mod:`imavctl.cache`, kind ``knowledge``), keyed by the
    compiled mission, the arena and imavctl's source: the replay runs once per mission version."""
    if not arena.pads:
        return []
    key = key_of(
        ["knowledge-1", graph.model_dump_json(), arena.model_dump_json(), file, code_digest()]
    )
    stored = read_pickle("knowledge", key)
    if isinstance(stored, list) and all(isinstance(d, Diagnostic) for d in stored):
        return stored
    found = KnowledgeReplay(graph, arena, file).run()  # no entry, or a damaged one
    write_pickle("knowledge", key, found)
    return found
