"""Where a forced landing (operator land, land-all, Ctrl-C, battery) may set a drone down.

Landing in place is what the original did, and a drone inside a window's opening then comes
down on the wall below it. A place is safe when the drone's inflated footprint is clear of every
wall piece with the windows *closed* (the wall under and over an opening is still there), of
the poles it knows (a-priori and mapped), of the arena bounds, and of the other drones'
keep-out. If the drone is not over a safe place, the nearest safe point that a straight line from
the drone reaches without crossing a wall is the target: the scheduler flies there on the
planner's path, then lands. An emergency stop is not a landing and never goes through this
(motors off, at once).

The safe points are the planner's roadmap nodes (free space on the known map). A plain ``land``
diverted to one first turns to face it, flies there facing it, so that the camera maps an unknown
pole on the way, and chooses again if a pole mapped meanwhile leaves the spot short of the
landing footprint (``still_clear``; the mission scheduler). Found in
``examples/broken/short_blind_leg.imav`` with 3 drones, seed 2: drone 3's landing place was
taken, and the nearest roadmap node was 0.16 m from the centre of unknown pole C8, which its
camera, looking back at P2, never saw; it flew there backwards and landed on it. (Preferring the
drone's own track, ground it knows is free, was tried: on ``examples/short.imav`` with 3 drones,
seed 3, it set drone 2 down on the laps circuit the others were still flying, and drone 3, going
round it, touched an obstacle.)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from imavctl.arena.geometry import ObstacleSet, obstacles_from_arena
from imavctl.arena.model import Arena
from imavctl.messages import Obstacles
from imavctl.planning.roadmap import always_solid

XY = tuple[float, float]

CANDIDATES_CHECKED = 40  # nearest candidates tried for a straight, wall-free approach


class SafeLanding:
    """Safe landing points for one drone.

    Parameters
    ----------
    arena : the arena (walls, windows, known poles, bounds).
    nodes_xy : (N, 2) candidate points in m, the planner's roadmap nodes.
    footprint_m : clearance (m) a landed drone needs from any obstacle (the planner's inflation).
    keepout_m : distance (m) to keep from another drone's last known position.
    approach_tolerance_m : how far (m) from the target the drone may be when it starts to land
        (the mission's position tolerance): targets are that much further from obstacles.
    obstacles : returns the agent's current obstacle view (mapped poles), or None.
    """

    def __init__(
        self,
        arena: Arena,
        nodes_xy: np.ndarray,
        footprint_m: float,
        keepout_m: float,
        approach_tolerance_m: float,
        obstacles: Callable[[], Obstacles | None] | None = None,
        min_altitude_m: float = 0.5,
    ):
        self.footprint_m = footprint_m
        self.keepout_m = keepout_m
        self.approach_tolerance_m = approach_tolerance_m
        self.min_altitude_m = min_altitude_m  # the approach flies at least this high (m)
        self._obstacles = obstacles
        self._ground = obstacles_from_arena(
            arena, include_unknown_poles=False, open_windows=set(), include_bounds=True
        )
        self._walls = always_solid(arena, include_bounds=True)
        self._nodes = np.asarray(nodes_xy, dtype=float).reshape(-1, 2)
        self._node_clearance = self._ground.clearance(self._nodes) if len(self._nodes) else None

    def _mapped(self) -> ObstacleSet | None:
        view = self._obstacles() if self._obstacles is not None else None
        if view is None or not view.poles:
            return None
        circles = np.array([(p.center_xy[0], p.center_xy[1], p.radius_m) for p in view.poles])
        return ObstacleSet(tuple(p.name for p in view.poles), circles)

    def clearance_m(self, points: np.ndarray) -> np.ndarray:
        """(K,) signed clearance (m) of each point to anything a landing drone could hit."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        clear = self._ground.clearance(pts)
        mapped = self._mapped()
        if mapped is not None:
            clear = np.minimum(clear, mapped.clearance(pts))
        return clear

    def is_safe(self, xy: XY, others: Sequence[XY] = ()) -> bool:
        """True if the drone can be set down right at ``xy`` (m)."""
        return bool(self.clearance_m(np.array([xy]))[0] >= self.footprint_m) and all(
            math.hypot(xy[0] - o[0], xy[1] - o[1]) >= self.keepout_m for o in others
        )

    def spot_for(self, xy: XY, others: Sequence[XY] = ()) -> XY | None:
        """None when landing at ``xy`` is safe; else the nearest safe point to go to first: of
        the ``CANDIDATES_CHECKED`` nearest, the first a straight line from ``xy`` reaches without
        crossing a wall, else the nearest (None too if there is none at all: landing in place is
        then all that is left)."""
        if self.is_safe(xy, others) or self._node_clearance is None:
            return None
        nodes = self._nodes
        index = np.flatnonzero(self._candidates(others))
        if not len(index):
            return None
        d = np.hypot(nodes[index, 0] - xy[0], nodes[index, 1] - xy[1])
        for k in index[np.argsort(d)][:CANDIDATES_CHECKED]:
            spot = (float(nodes[k, 0]), float(nodes[k, 1]))
            if self._walls.segment_clearance(xy, spot)[0] > 0.0:
                return spot
        k = index[np.argmin(d)]
        return (float(nodes[k, 0]), float(nodes[k, 1]))

    def _candidates(self, others: Sequence[XY]) -> np.ndarray:
        """(N,) bool: the roadmap nodes clear of what the drone knows and of the others."""
        need_m = self.footprint_m + self.approach_tolerance_m
        assert self._node_clearance is not None
        ok = self._node_clearance >= need_m
        mapped = self._mapped()
        if mapped is not None:
            ok &= mapped.clearance(self._nodes) >= need_m
        margin = self.keepout_m + self.approach_tolerance_m
        for other in others:
            ok &= np.hypot(self._nodes[:, 0] - other[0], self._nodes[:, 1] - other[1]) >= margin
        return ok

    def still_clear(self, spot: XY) -> bool:
        """True while ``spot`` (m) keeps the landing footprint from the poles mapped so far (a
        pole mapped on the way there can make a chosen spot no place to land)."""
        mapped = self._mapped()
        return mapped is None or bool(mapped.clearance(np.array([spot]))[0] >= self.footprint_m)
