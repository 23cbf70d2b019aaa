"""Obstacle detector: poles and wall pieces for the planner from the localizer's landmarks (paper
Sec. 3.3.4, [ref §4.6]).

- Known poles come from the arena (a priori).
- An unknown pole appears once one of its markers (arena ``Pole.marker_ids``) is mapped. Each
  mapped marker gives a centre estimate: marker position + r along its inward normal (marker yaw
  + 180 deg); the pole centre is the mean of those estimates, with the pole's configured radius.
- A window opens when at least one marker of each edge (``Window.left_marker_ids`` on the from_m
  edge, ``right_marker_ids`` on the to_m edge) is mapped. Edge positions along the wall:
  from = mean(along(left markers)) + offset, to = mean(along(right markers)) - offset, with
  offset = 0.15 m (the original's aruco_width: marker centre to window edge). The same sign is used
  however many markers of a pair are seen (the original flipped it in two cases, [ref §4.6]). Known
  windows are open from the start at their arena extent. Once open, a window stays open; its
  extent follows the latest landmark estimates.
- Wall pieces: the solid parts of each wall (walls without windows, i.e. nets, are always solid).
- Published geometry has hysteresis: a mapped pole centre or window edge is republished only when
  its estimate moved by more than ``REPUBLISH_TOLERANCE_M`` (5 cm: below the map's accuracy and
  the planner's safety margin). Every republished change makes the planner re-cost its roadmap;
  without this it did so at the localization rate, for millimetre refinements.
"""

from __future__ import annotations

import math

from imavctl.arena.model import Arena
from imavctl.messages import Landmark, Obstacles, PoleObstacle, WallPiece

WINDOW_EDGE_OFFSET_M = 0.15  # aruco_width, window marker centre to the window edge [ref §3.6]
REPUBLISH_TOLERANCE_M = 0.05


class ObstacleDetector:
    """Stateful in which windows have been opened and what was published (see module docstring).

    It runs at the localization rate (30 Hz) but its output changes rarely (hysteresis): the
    poles and walls tuples are rebuilt only when a published value changed, and otherwise the
    same tuple objects are returned again (a consumer may compare them by identity).
    """

    def __init__(self, arena: Arena):
        self.arena = arena
        self._published_centres: dict[str, tuple[float, float]] = {}
        # window name -> (from_m, to_m) along its wall, for open windows.
        self.open_windows: dict[str, tuple[float, float]] = {
            w.name: (w.from_m, w.to_m) for _, w in arena.windows if w.known
        }
        self._known_windows = {w.name for _, w in arena.windows if w.known}
        # Per pole in arena order: the fixed obstacle of a known pole, or None (mapped at run time).
        self._pole_plan = [
            (
                pole,
                PoleObstacle(pole.name, (pole.center[0], pole.center[1]), pole.radius_m, True, 0)
                if pole.known
                else None,
            )
            for pole in arena.poles
        ]
        self._unknown_poles = [
            (p.name, p.radius_m, tuple(p.marker_ids)) for p in arena.poles if not p.known
        ]
        # Per unknown window: name, its wall's start and direction, (left, right) edge marker ids.
        self._unknown_windows = [
            (
                window.name,
                wall.start,
                wall.direction,
                (tuple(window.left_marker_ids), tuple(window.right_marker_ids)),
            )
            for wall in arena.walls
            for window in wall.windows
            if window.name not in self._known_windows
        ]
        # The markers whose estimates matter: those of unknown poles and unknown windows.
        self._marker_ids = frozenset(
            [m for pole in arena.poles if not pole.known for m in pole.marker_ids]
            + [m for *_, edges in self._unknown_windows for ids in edges for m in ids]
        )
        self._poles_key: tuple | None = None
        self._poles: tuple[PoleObstacle, ...] = ()
        self._walls_key: bool | None = None  # None until the walls are first built
        self._walls: tuple[WallPiece, ...] = ()
        self._landmarks: tuple[Landmark, ...] | None = None  # those of the last step

    def step(self, now_s: float, landmarks: tuple[Landmark, ...]) -> Obstacles:
        """Obstacles for the planner from the localizer's current landmarks.

        Parameters
        ----------
        now_s : float
            Agent time in s, stamped on the output.
        landmarks : tuple of Landmark
            Every landmark the localizer holds (known and mapped), poses in the world frame (m,
            rad). Markers that belong to no unknown pole or window are ignored.

        Returns
        -------
        Obstacles
            Known and mapped poles (centre in m, radius in m) and the solid wall pieces given the
            windows opened so far. Unchanged geometry is returned as the same tuple objects.
        """
        if landmarks is self._landmarks:  # the localizer's unchanged map: nothing can move
            return Obstacles(now_s, self._poles, self._walls)
        self._landmarks = landmarks
        relevant = self._marker_ids
        by_id = {lm.marker_id: lm.pose for lm in landmarks if lm.marker_id in relevant}
        estimates: list[tuple[tuple[float, float], int] | None] = []
        for name, r, marker_ids in self._unknown_poles:
            # mean of the markers' centre estimates (r behind each marker on its inward normal),
            # in plain floats
            sx = sy = 0.0
            count = 0
            for m in marker_ids:
                pose = by_id.get(m)
                if pose is not None:
                    yaw = pose[3]
                    sx += pose[0] - r * math.cos(yaw)
                    sy += pose[1] - r * math.sin(yaw)
                    count += 1
            estimates.append(
                (self._hysteresis(name, (sx / count, sy / count)), count) if count else None
            )
        key = tuple(estimates)
        if key != self._poles_key:
            self._poles_key = key
            self._poles = tuple(self._pole_obstacles(key))

        tolerance = REPUBLISH_TOLERANCE_M
        opened = self._walls_key is None
        for name, (x0, y0), (ux, uy), edges in self._unknown_windows:
            # mean position along the wall of each edge's mapped markers, in plain floats
            means = []
            for marker_ids in edges:
                total, count = 0.0, 0
                for m in marker_ids:
                    pose = by_id.get(m)
                    if pose is not None:
                        total += (pose[0] - x0) * ux + (pose[1] - y0) * uy
                        count += 1
                if not count:
                    break
                means.append(total / count)
            else:
                start = means[0] + WINDOW_EDGE_OFFSET_M
                stop = means[1] - WINDOW_EDGE_OFFSET_M
                previous = self.open_windows.get(name)
                moved = (
                    previous is None
                    or max(abs(start - previous[0]), abs(stop - previous[1])) > tolerance
                )
                if stop > start and moved:
                    self.open_windows[name] = (start, stop)
                    opened = True
        if opened:
            self._walls_key = True
            walls = []
            for wall in self.arena.walls:
                openings = [
                    self.open_windows[w.name] for w in wall.windows if w.name in self.open_windows
                ]
                walls.extend(_solid_pieces(wall, openings))
            self._walls = tuple(walls)
        return Obstacles(now_s, self._poles, self._walls)

    def _pole_obstacles(self, key: tuple):
        """The published poles in arena order from the mapped poles' (centre, markers used) key."""
        mapped = iter(key)
        for pole, fixed in self._pole_plan:
            if fixed is not None:
                yield fixed
                continue
            entry = next(mapped)
            if entry is not None:
                yield PoleObstacle(pole.name, entry[0], pole.radius_m, False, entry[1])

    def _hysteresis(self, name: str, centre: tuple[float, float]) -> tuple[float, float]:
        published = self._published_centres.get(name)
        if published is None or math.dist(published, centre) > REPUBLISH_TOLERANCE_M:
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
