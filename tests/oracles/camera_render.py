"""Oracle of the camera renderer: the painter's loop over every wall, pole and marker and the
per-pixel noise in numpy, as imavctl/sim/camera_render.py did it before its frustum test and its
compiled noise kernel (the production frames must be bitwise identical to these)."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from imavctl.arena.model import Pole
from imavctl.geometry import Array
from imavctl.sim.camera_geometry import NEAR_M
from imavctl.sim.camera_render import (
    SHADE_FLOOR,
    SHADE_POLE,
    SHADE_WALL,
    CameraRenderer,
    Image,
)


def _clip_near(points_cam: Array) -> Array:
    """Sutherland-Hodgman clip of a polygon (k, 3) against the plane z = NEAR_M."""
    out = []
    k = len(points_cam)
    for i in range(k):
        a, b = points_cam[i], points_cam[(i + 1) % k]
        a_in, b_in = a[2] >= NEAR_M, b[2] >= NEAR_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


class ReferenceRenderer(CameraRenderer):
    """The renderer as it was before the frustum test and the compiled noise (every item drawn,
    numpy's own normals): frames must equal it bit for bit. Its own are the frame: the painter's
    loop item by item and the noise; the set-up (textures, the scene's world geometry) and the
    post-processing (lens and motion blur, the exposure walk, H.264) are the production
    renderer's, which that change left as they were."""

    # --- drawing helpers --------------------------------------------------------------------
    def _fill(self, img: Image, pts_world: Array, shade: int) -> None:
        pc = _clip_near(self._to_cam(pts_world))
        if len(pc) < 3:
            return
        u = self.camera.fx * pc[:, 0] / pc[:, 2] + self.camera.cx
        v = self.camera.fy * pc[:, 1] / pc[:, 2] + self.camera.cy
        poly = np.clip(np.stack([u, v], axis=1), -1e5, 1e5)
        cv2.fillPoly(
            img, [np.round(poly * 16).astype(np.int32)], int(shade), lineType=cv2.LINE_AA, shift=4
        )

    def _draw_marker(self, img: Image, mid: int) -> None:
        corners, centre, normal = self._marker_world[mid]
        if float((self._p_wc - centre) @ normal) <= 0.0:
            return  # seen from behind
        pc = self._to_cam(corners)
        if np.any(pc[:, 2] < NEAR_M):
            return
        uv = np.stack(
            [
                self.camera.fx * pc[:, 0] / pc[:, 2] + self.camera.cx,
                self.camera.fy * pc[:, 1] / pc[:, 2] + self.camera.cy,
            ],
            axis=1,
        )
        h, w = img.shape
        x0, y0 = max(0, math.floor(uv[:, 0].min())), max(0, math.floor(uv[:, 1].min()))
        x1, y1 = (
            min(w, math.ceil(uv[:, 0].max()) + 1),
            min(h, math.ceil(uv[:, 1].max()) + 1),
        )
        if x1 <= x0 or y1 <= y0:
            return
        self._depths.append(float(pc[:, 2].mean()))
        dst = (uv - np.array([x0, y0])).astype(np.float32)
        H = cv2.getPerspectiveTransform(self._tex_corners, dst)
        roi = np.ascontiguousarray(img[y0:y1, x0:x1])
        cv2.warpPerspective(
            self._textures[mid],
            H,
            (x1 - x0, y1 - y0),
            dst=roi,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_TRANSPARENT,
        )
        img[y0:y1, x0:x1] = roi

    def _draw_pole(self, img: Image, pole: Pole) -> None:
        c = np.array(pole.center)
        d = c - self._p_wc[:2]
        dist = float(np.hypot(d[0], d[1]))
        if dist <= pole.radius_m:
            return
        u = d / dist
        perp = np.array([-u[1], u[0]])
        # Tangent points of the silhouette from the camera.
        s = pole.radius_m / dist
        along = -u * pole.radius_m * s
        side = perp * pole.radius_m * math.sqrt(max(0.0, 1.0 - s * s))
        a, b = c + along + side, c + along - side
        quad = np.array(
            [
                [a[0], a[1], 0.0],
                [b[0], b[1], 0.0],
                [b[0], b[1], pole.height_m],
                [a[0], a[1], pole.height_m],
            ]
        )
        self._fill(img, quad, SHADE_POLE)
        for mid in self._pole_markers[pole.name]:
            self._draw_marker(img, mid)

    def _walls_crossed(self, target_xy: Array) -> int:
        p = self._p_wc[:2]
        d = target_xy - p
        count = 0
        for wall in self.arena.walls:
            a = np.array(wall.start)
            e = np.array(wall.end) - a
            den = d[0] * (-e[1]) + e[0] * d[1]
            if abs(den) < 1e-12:
                continue
            r = a - p
            s = (r[0] * (-e[1]) + e[0] * r[1]) / den
            t = (d[0] * r[1] - d[1] * r[0]) / den
            if 0.0 < s < 1.0 and 0.0 <= t <= 1.0:
                count += 1
        return count

    @staticmethod
    def add_noise(img: Image, rng: np.random.Generator, sigma: float, gain: float) -> Image:
        # float32 normals, in place: the same N(0, pixel_noise) per pixel at half the cost of
        # float64 (this was half of a frame's render time); + 0.5 so that the truncation to
        # uint8 rounds (it used to floor: every noisy frame was 0.5 grey levels too dark)
        noisy = rng.standard_normal(size=img.shape, dtype=np.float32)
        noisy *= np.float32(sigma)
        if gain != 1.0:
            noisy += img.astype(np.float32) * np.float32(gain)
        else:
            noisy += img
        noisy += np.float32(0.5)
        np.clip(noisy, 0.0, 255.0, out=noisy)
        return noisy.astype(np.uint8)

    def _draw_scene(self, img: Image) -> None:
        """Floor, walls, poles and markers in the painter's order (module docstring)."""
        self._fill(img, self._floor, SHADE_FLOOR)
        # (group, distance, kind, payload); group 0 far side, 1 walls, 2 near side
        items: list[tuple[int, float, str, Any]] = []
        p = self._p_wc[:2]
        for wall, quads in zip(self.arena.walls, self._wall_quads):
            a, e = np.array(wall.start), np.array(wall.end) - np.array(wall.start)
            t = float(np.clip((p - a) @ e / (e @ e), 0.0, 1.0))
            items.append((1, float(np.linalg.norm(a + t * e - p)), "wall", quads))
        for pole in self.arena.poles:
            c = np.array(pole.center)
            group = 0 if self._walls_crossed(c) else 2
            items.append((group, float(np.linalg.norm(c - p)), "pole", pole))
        for mid in self._free_markers:
            centre = self._marker_world[mid][1]
            crossed = self._walls_crossed(centre[:2] + 0.02 * self._marker_world[mid][2][:2])
            items.append(
                (0 if crossed else 2, float(np.linalg.norm(centre[:2] - p)), "marker", mid)
            )
        items.sort(key=lambda it: (it[0], -it[1]))
        for _, _, kind, payload in items:
            if kind == "wall":
                for quad in payload:
                    self._fill(img, quad, SHADE_WALL)
            elif kind == "pole":
                self._draw_pole(img, payload)
            else:
                self._draw_marker(img, payload)
