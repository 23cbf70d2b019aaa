"""The planner's cost integrand by brute force (an oracle for tests, never production).

cost(segment) = integral of (1 + w * sum_obstacles U(d(s))) ds, U(d) = 1 / (1 + exp(k d)), d the
distance to an obstacle's inflated surface, here from the arena's own geometry
(:class:`ObstacleSet`) on a fine, uniform sampling with numpy's trapezoid rule.
"""

from __future__ import annotations

import numpy as np

from imavctl.arena.geometry import ObstacleSet


def inflated_distances(
    obstacles: ObstacleSet, points: np.ndarray, inflation_m: float
) -> np.ndarray:
    """(P, n_obstacles) distances of the points to every inflated surface (bounds included)."""
    return obstacles.distances(points) - inflation_m


def segment_cost(
    obstacles: ObstacleSet,
    a,
    b,
    inflation_m: float,
    weight: float,
    sharpness_per_m: float,
    samples: int = 4001,
) -> tuple[float, float]:
    """(cost, minimum clearance to an inflated surface) of the segment a -> b."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    pts = np.asarray(a, dtype=float) * (1.0 - t) + np.asarray(b, dtype=float) * t
    d = inflated_distances(obstacles, pts, inflation_m)
    u = (1.0 / (1.0 + np.exp(np.minimum(sharpness_per_m * d, 700.0)))).sum(axis=1)
    length = float(np.hypot(*(np.asarray(b, dtype=float) - np.asarray(a, dtype=float))))
    integrand = 1.0 + weight * u
    cost = length * float(np.trapezoid(integrand, dx=1.0 / (samples - 1)))
    return cost, float(d.min())
