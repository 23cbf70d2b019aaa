"""The compiled geometry of a rendered frame (:mod:`imavctl.sim.camera_render`): every polygon
clipped to the near plane and projected into fillPoly's fixed point, each marker's warp window,
the poles' silhouettes and which items lie beyond a wall, for all items of a frame in one call
each (the item-by-item loop's arithmetic, in its order of operations: the frames stay the same)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from imavctl.geometry import Array
from imavctl.jit import njit, warmup

NEAR_M = 0.05
# A polygon wholly this far (px) beyond the frame's outermost pixel centres is not filled: its
# anti-aliased edges reach about a pixel past its outline (tests/test_camera_render_identity.py).
FILL_MARGIN_PX = 4.0
CLIP_PX = 1e5  # projected coordinates are clipped to +-this (fillPoly's fixed point)


@njit
def project_polygons(
    pc: Array, camera: Array, margin_px: float, out_px: NDArray[np.int32], counts: NDArray[np.int64]
) -> None:
    """Each polygon of ``pc`` (n, k, 3; camera frame, m) clipped to z >= NEAR_M
    (Sutherland-Hodgman), projected with ``camera`` [fx, fy, cx, cy, width, height] (px),
    clipped to +-CLIP_PX and put in fillPoly's 1/16 px fixed point: ``out_px[i, :counts[i]]``
    (n, 2k, 2). ``counts[i]`` is 0 when fewer than 3 vertices are left or all are more than
    ``margin_px`` beyond one side of the frame (nothing to fill)."""
    fx, fy, cx, cy, w, h = camera[0], camera[1], camera[2], camera[3], camera[4], camera[5]
    k = pc.shape[1]
    clipped = np.empty((2 * k, 3))
    for q in range(pc.shape[0]):
        m = 0
        for i in range(k):
            j = (i + 1) % k
            a_in, b_in = pc[q, i, 2] >= NEAR_M, pc[q, j, 2] >= NEAR_M
            if a_in:
                for c in range(3):
                    clipped[m, c] = pc[q, i, c]
                m += 1
            if a_in != b_in:
                t = (NEAR_M - pc[q, i, 2]) / (pc[q, j, 2] - pc[q, i, 2])
                for c in range(3):
                    clipped[m, c] = pc[q, i, c] + t * (pc[q, j, c] - pc[q, i, c])
                m += 1
        left = right = above = below = True
        for i in range(m):
            u = min(max(fx * clipped[i, 0] / clipped[i, 2] + cx, -CLIP_PX), CLIP_PX)
            v = min(max(fy * clipped[i, 1] / clipped[i, 2] + cy, -CLIP_PX), CLIP_PX)
            left = left and u < -margin_px
            right = right and u > w - 1.0 + margin_px
            above = above and v < -margin_px
            below = below and v > h - 1.0 + margin_px
            out_px[q, i, 0] = round(u * 16.0)  # half to even, as np.round
            out_px[q, i, 1] = round(v * 16.0)
        counts[q] = 0 if m < 3 or left or right or above or below else m


@njit
def marker_windows(
    pc: Array, camera: Array, boxes: NDArray[np.int64], dst: NDArray[np.float32]
) -> NDArray[np.bool_]:
    """Each marker of ``pc`` (n, 4, 3; its padded corners in the camera frame, m): whether it is
    warped (every corner at z >= NEAR_M and a non-empty window), its window ``boxes[i]`` = (x0,
    y0, x1, y1) in the frame (px, end exclusive) and its corners in the window ``dst[i]`` (4, 2;
    px, float32, the warp's target)."""
    fx, fy, cx, cy, w, h = camera[0], camera[1], camera[2], camera[3], camera[4], camera[5]
    n = pc.shape[0]
    drawn = np.zeros(n, dtype=np.bool_)
    uv = np.empty((4, 2))
    for q in range(n):
        u_min = v_min = math.inf
        u_max = v_max = -math.inf
        if (
            pc[q, 0, 2] < NEAR_M
            or pc[q, 1, 2] < NEAR_M
            or pc[q, 2, 2] < NEAR_M
            or pc[q, 3, 2] < NEAR_M
        ):
            continue
        for j in range(4):
            u = fx * pc[q, j, 0] / pc[q, j, 2] + cx
            v = fy * pc[q, j, 1] / pc[q, j, 2] + cy
            uv[j, 0], uv[j, 1] = u, v
            u_min, u_max = min(u_min, u), max(u_max, u)
            v_min, v_max = min(v_min, v), max(v_max, v)
        x0 = max(0, math.floor(u_min))
        y0 = max(0, math.floor(v_min))
        x1 = min(int(w), math.ceil(u_max) + 1)
        y1 = min(int(h), math.ceil(v_max) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        boxes[q, 0], boxes[q, 1], boxes[q, 2], boxes[q, 3] = x0, y0, x1, y1
        for j in range(4):
            dst[q, j, 0] = np.float32(uv[j, 0] - np.float64(x0))
            dst[q, j, 1] = np.float32(uv[j, 1] - np.float64(y0))
        drawn[q] = True
    return drawn


@njit
def pole_silhouettes(
    camera_xy: Array, centres: Array, radii: Array, heights: Array, quads: Array
) -> NDArray[np.bool_]:
    """Each pole's silhouette from ``camera_xy`` (m): the vertical quad ``quads[i]`` (4, 3)
    between the tangent points of its circle, False for a pole the camera is inside."""
    n = centres.shape[0]
    seen = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        d0, d1 = centres[k, 0] - camera_xy[0], centres[k, 1] - camera_xy[1]
        dist = math.hypot(d0, d1)
        r = radii[k]
        if dist <= r:
            continue
        u0, u1 = d0 / dist, d1 / dist
        s = r / dist
        along0, along1 = -u0 * r * s, -u1 * r * s
        half = math.sqrt(max(0.0, 1.0 - s * s))
        side0, side1 = -u1 * r * half, u0 * r * half
        a0, a1 = centres[k, 0] + along0 + side0, centres[k, 1] + along1 + side1
        b0, b1 = centres[k, 0] + along0 - side0, centres[k, 1] + along1 - side1
        quads[k, 0, 0], quads[k, 0, 1], quads[k, 0, 2] = a0, a1, 0.0
        quads[k, 1, 0], quads[k, 1, 1], quads[k, 1, 2] = b0, b1, 0.0
        quads[k, 2, 0], quads[k, 2, 1], quads[k, 2, 2] = b0, b1, heights[k]
        quads[k, 3, 0], quads[k, 3, 1], quads[k, 3, 2] = a0, a1, heights[k]
        seen[k] = True
    return seen


@njit
def beyond_a_wall(
    camera_xy: Array, targets: Array, starts: Array, spans: Array
) -> NDArray[np.bool_]:
    """For each target point (n, 2): does the segment from ``camera_xy`` cross a wall line
    (``starts[j]`` + [0, 1] ``spans[j]``, m) strictly inside the segment?"""
    n = targets.shape[0]
    beyond = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        d0, d1 = targets[i, 0] - camera_xy[0], targets[i, 1] - camera_xy[1]
        for j in range(starts.shape[0]):
            e0, e1 = spans[j, 0], spans[j, 1]
            den = d0 * (-e1) + e0 * d1
            if abs(den) < 1e-12:
                continue
            r0, r1 = starts[j, 0] - camera_xy[0], starts[j, 1] - camera_xy[1]
            s = (r0 * (-e1) + e0 * r1) / den
            t = (d0 * r1 - d1 * r0) / den
            if 0.0 < s < 1.0 and 0.0 <= t <= 1.0:
                beyond[i] = True
    return beyond


@warmup
def _warm_up_kernels() -> None:
    """Compile (or load) the frame geometry kernels."""
    camera = np.array([500.0, 500.0, 320.0, 180.0, 640.0, 360.0])
    pc = np.ones((1, 4, 3))
    project_polygons(
        pc, camera, FILL_MARGIN_PX, np.zeros((1, 8, 2), np.int32), np.zeros(1, np.int64)
    )
    marker_windows(pc, camera, np.zeros((1, 4), np.int64), np.zeros((1, 4, 2), np.float32))
    xy = np.zeros(2)
    pole_silhouettes(xy, np.ones((1, 2)), np.ones(1), np.ones(1), np.zeros((1, 4, 3)))
    beyond_a_wall(xy, np.ones((1, 2)), np.ones((1, 2)), np.ones((1, 2)))
