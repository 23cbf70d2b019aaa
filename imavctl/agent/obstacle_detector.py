"""Obstacle detector: poles and wall pieces for the planner from the localizer's landmarks (paper
Sec. 3.3.4, reference Sec. 2.3).

- Known poles come from the arena (a priori).
- An unknown pole appears once one of its markers (arena ``Pole.marker_ids``) is mapped. Each
  mapped marker gives a centre estimate: marker position + r along its inward normal (marker yaw
  + 180 deg); the pole centre is the mean of those estimates, with the pole's configured radius.
- A window opens when at least one marker of each edge (``Window.left_marker_ids`` on the from_m
  edge, ``right_marker_ids`` on the to_m edge) is mapped. Edge positions along the wall:
  from = mean(along(left markers)) + offset, to = mean(along(right markers)) - offset, with
  offset = 0.15 m (the original's aruco_width: marker centre to window edge). The same sign is used
  however many markers of a pair are seen (the original flipped it in two cases, ref 2.3). Known
  windows are open from the start at their arena extent. Once open, a window stays open; its
  extent follows the latest landmark estimates.
- Wall pieces: the solid parts of each wall (walls without windows, i.e. nets, are always solid).
- Published geometry has hysteresis: a mapped pole centre or window edge is republished only when
  its estimate moved by more than ``republish_tolerance_m`` (5 cm: below the map's accuracy and
  the planner's safety margin). Every republished change makes the planner re-cost its roadmap;
  without this it did so at the localization rate, for millimetre refinements.
"""

from __future__ import annotations

import math

from imavctl.agent.messages import Landmark, Obstacles, PoleObstacle, WallPiece
from imavctl.arena.model import Arena

WINDOW_EDGE_OFFSET_M = 0.15  # ref 2.1: aruco_width, window marker centre to the window edge
REPUBLISH_TOLERANCE_M = 0.05


def pole_centre_from_marker(pose: tuple[float, ...], radius_m: float) -> tuple[float, float]:
    """Marker position + r behind it on its inward normal (yaw + 180 deg)."""
    yaw = pose[3]
    return (pose[0] - radius_m * math.cos(yaw), pose[1] - radius_m * math.sin(yaw))


class ObstacleDetector:
    """Stateful only in which windows have been opened (see module docstring)."""

    def __init__(self, arena: Arena, edge_offset_m: float = WINDOW_EDGE_OFFSET_M,
                 republish_tolerance_m: float = REPUBLISH_TOLERANCE_M):
        self.arena = arena
        self.edge_offset_m = edge_offset_m
        self.republish_tolerance_m = republish_tolerance_m
        self._published_centres: dict[str, tuple[float, float]] = {}
        # window name -> (from_m, to_m) along its wall, for open windows.
        self.open_windows: dict[str, tuple[float, float]] = {
            w.name: (w.from_m, w.to_m) for _, w in arena.windows if w.known
        }
        self._known_windows = {w.name for _, w in arena.windows if w.known}

    def _along(self, wall, pose) -> float:
        ux, uy = wall.direction
        return (pose[0] - wall.start[0]) * ux + (pose[1] - wall.start[1]) * uy

    def step(self, now_s: float, landmarks: tuple[Landmark, ...]) -> Obstacles:
        by_id = {lm.marker_id: lm for lm in landmarks}
        poles = []
        for pole in self.arena.poles:
            if pole.known:
                poles.append(PoleObstacle(pole.name, (pole.center[0], pole.center[1]), pole.radius_m, True, 0))
                continue
            centres = [pole_centre_from_marker(by_id[m].pose, pole.radius_m) for m in pole.marker_ids if m in by_id]
            if centres:
                cx = sum(c[0] for c in centres) / len(centres)
                cy = sum(c[1] for c in centres) / len(centres)
                centre = self._hysteresis(pole.name, (cx, cy))
                poles.append(PoleObstacle(pole.name, centre, pole.radius_m, False, len(centres)))
        walls = []
        for wall in self.arena.walls:
            openings = []
            for window in wall.windows:
                if window.name not in self._known_windows:
                    left = [self._along(wall, by_id[m].pose) for m in window.left_marker_ids if m in by_id]
                    right = [self._along(wall, by_id[m].pose) for m in window.right_marker_ids if m in by_id]
                    if left and right:
                        start = sum(left) / len(left) + self.edge_offset_m
                        stop = sum(right) / len(right) - self.edge_offset_m
                        previous = self.open_windows.get(window.name)
                        moved = previous is None or max(abs(start - previous[0]), abs(stop - previous[1])) > self.republish_tolerance_m
                        if stop > start and moved:
                            self.open_windows[window.name] = (start, stop)
                if window.name in self.open_windows:
                    openings.append(self.open_windows[window.name])
            walls.extend(_solid_pieces(wall, openings))
        return Obstacles(time_s=now_s, poles=tuple(poles), walls=tuple(walls))


    def _hysteresis(self, name: str, centre: tuple[float, float]) -> tuple[float, float]:
        published = self._published_centres.get(name)
        if published is None or math.dist(published, centre) > self.republish_tolerance_m:
            self._published_centres[name] = centre
            return centre
        return published


def _solid_pieces(wall, openings: list[tuple[float, float]]) -> list[WallPiece]:
    length = wall.length_m
    pieces, cursor = [], 0.0
    for start, stop in sorted(openings):
        start, stop = max(0.0, start), min(length, stop)
        if start > cursor:
            pieces.append((cursor, start))
        cursor = max(cursor, stop)
    if cursor < length:
        pieces.append((cursor, length))
    out = []
    for a, b in pieces:
        name = wall.name if len(pieces) == 1 and not openings else f"{wall.name}[{a:.2f}-{b:.2f}]"
        out.append(WallPiece(name, wall.point_at(a), wall.point_at(b), wall.thickness_m))
    return out
