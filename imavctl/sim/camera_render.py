"""Front-camera renderer: a 640x360 grayscale frame of the arena for the camera-in-the-loop mode.

Plain shading is enough for ArUco: a light background, a darker floor, walls as flat quads with
their window openings cut out (truth: every window is an opening), poles as flat vertical
rectangles between their silhouette lines, and every marker facing the camera warped into place
with cv2.warpPerspective (only its bounding box). The marker texture is
cv2.aruco.generateImageMarker with a one-cell white quiet zone; ``size_m`` is the black square.

Dictionary: imavctl.platform.camera.ARUCO_DICTIONARY, the one the detector decodes.

Occlusion order (painter's algorithm, far to near): items on the far side of a wall (the segment
camera -> item crosses a wall line) first, then the walls, then the near items; inside each group by
decreasing distance. A pole is drawn with its own markers. This is exact for the collinear wall
lines of our arenas; arbitrary wall layouts may mis-order. Before that, one vectorised frustum
test per frame drops every polygon and marker that certainly changes no pixel (wholly behind the
near plane, or wholly beyond one side of the frame by a margin wider than what the anti-aliased
edges reach, or a marker seen from behind): the rest are drawn as if nothing had been dropped, so
the frame is the same.

Frames are rendered undistorted (rectified): see imavctl.platform.camera. By default (the
``ideal`` camera) a horizontal motion blur of |yaw_rate| * exposure_s * fx pixels and Gaussian
pixel noise when an rng is given. ``RenderEffects`` switches on, each on its own, what real frames
have on top:

- ``lens_blur_sigma_px``: the optics' softness, a Gaussian blur;
- ``velocity_blur``: a linear motion blur along the image motion at the image centre over the
  exposure, from the camera's angular rates and its linear velocity (at the mean depth of the
  markers in view), replacing the yaw-only blur;
- ``exposure_changes``: the auto-exposure's brightness gain, a slow random walk in log space
  (Ornstein-Uhlenbeck, stationary std ``exposure_log_std``), clipped at 0 and 255;
- ``h264``: the frame goes through an H.264 encoder and decoder (PyAV, libx264 at the AR Drone's
  configured bitrate [ref §5.2], one IDR a second, single-threaded so it is deterministic), so
  blocking and ringing from the previous frames' references are in the detector's input.

The order is the camera's: motion blur (optics, during the exposure), exposure gain, sensor noise,
then the encoder. Stateful effects (the exposure walk, the encoder's reference frames) belong to
one stream: use one renderer per camera.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from imavctl.arena.model import Arena, Pole
from imavctl.extras import require
from imavctl.geometry import Array, pose_to_matrix
from imavctl.messages import Pose6
from imavctl.platform.camera import ARUCO_DICTIONARY, CameraModel, marker_corners_in_marker_frame
from imavctl.sim.camera_noise import add_pixel_noise
from imavctl.sim.realism import RenderEffects

NEAR_M = 0.05
Image = NDArray[np.uint8]
SHADE_BACKGROUND = 185
SHADE_FLOOR = 75
SHADE_WALL = 150
SHADE_POLE = 110
TEXTURE_CELL_PX = 20
# The frustum test's margins (px beyond the frame's outermost pixel centres): a filled polygon's
# anti-aliased edges reach about a pixel past its outline; a marker's warp box is empty once its
# corners are a pixel past the frame. Rounding in the test is far below both.
FILL_MARGIN_PX = 4.0
MARKER_MARGIN_PX = 1.5
_SLACK = 1e-9  # m (near plane) and m^2 (facing test): far above rounding, far below any detail


def linear_blur_kernel(du_px: float, dv_px: float) -> Array | None:
    """The normalised kernel of a straight motion blur of (du, dv) px, None under half a pixel.

    The segment is sampled symmetrically about the kernel's centre (8 samples a pixel) and each
    sample splatted bilinearly, so the kernel is centred exactly (no image shift) and sums to 1."""
    length = math.hypot(du_px, dv_px)
    if length < 0.5:
        return None
    half = math.ceil(max(abs(du_px), abs(dv_px)) / 2.0) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size))
    t = np.linspace(-0.5, 0.5, 2 * math.ceil(4.0 * length) + 1)
    x, y = half + t * du_px, half + t * dv_px
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, w in (
        (0, 0, (1 - fx) * (1 - fy)),
        (1, 0, fx * (1 - fy)),
        (0, 1, (1 - fx) * fy),
        (1, 1, fx * fy),
    ):
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return kernel / kernel.sum()


class H264Channel:
    """Grayscale frames through libx264 and back (PyAV): the compression artefacts of a video link.

    Deterministic: single-threaded encoder and decoder, constant frame rate, an IDR every
    ``fps`` frames. The encoder is opened on the first frame (its size)."""

    def __init__(self, bitrate_kbps: float = 1000.0, fps: int = 30):
        self.bitrate_kbps = bitrate_kbps
        self.fps = fps
        self._encoder: Any = None
        self._decoder: Any = None
        self._pts = 0
        self._yuv: Image | None = None

    def _open(self, width: int, height: int) -> None:
        av = require("av", "real", "the rendered camera's H.264 artefacts")

        enc = av.CodecContext.create("libx264", "w")
        enc.width, enc.height = width, height
        enc.pix_fmt = "yuv420p"
        enc.time_base = Fraction(1, self.fps)
        enc.framerate = Fraction(self.fps, 1)
        enc.gop_size = self.fps
        enc.bit_rate = int(self.bitrate_kbps * 1000)
        enc.thread_count = 1
        kbps = str(int(self.bitrate_kbps))
        enc.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "profile": "baseline",
            "threads": "1",
            # constant bitrate with a one-frame buffer, as a live link streams it
            "x264-params": f"vbv-maxrate={kbps}:vbv-bufsize={max(1, int(self.bitrate_kbps / self.fps))}:nal-hrd=none",
        }
        enc.open()
        dec = av.CodecContext.create("h264", "r")
        dec.thread_count = 1
        self._encoder, self._decoder, self._av = enc, dec, av

    def transmit(self, image: Image) -> Image:
        """The decoded frame of ``image`` (the same size, uint8) after encoding it."""
        h, w = image.shape
        if self._encoder is None:
            self._open(w + w % 2, h + h % 2)
        # yuv420p built directly (the luma plane, neutral chroma): no colour conversion
        he, we = h + h % 2, w + w % 2  # 4:2:0 needs even sizes: pad odd ones by a line
        if self._yuv is None or self._yuv.shape != (he * 3 // 2, we):
            self._yuv = np.full((he * 3 // 2, we), 128, dtype=np.uint8)
        self._yuv[:h, :w] = image
        frame = self._av.VideoFrame.from_ndarray(self._yuv, format="yuv420p")
        frame.pts = self._pts
        self._pts += 1
        decoded = None
        for packet in self._encoder.encode(frame):
            for out in self._decoder.decode(packet):
                decoded = out
        if decoded is None:  # zerolatency gives one packet per frame; be safe anyway
            return image
        return np.array(decoded.to_ndarray()[:h, :w], dtype=np.uint8)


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


class CameraRenderer:
    def __init__(
        self,
        arena: Arena,
        camera: CameraModel,
        dictionary: int = ARUCO_DICTIONARY,
        exposure_s: float = 0.01,
        pixel_noise: float = 2.0,
        effects: RenderEffects | None = None,
    ):
        self.arena = arena
        self.effects = effects or RenderEffects()
        self.lens_blur_sigma_px = self.effects.lens_blur_sigma_px
        self._gain_log = 0.0  # exposure walk state: log(gain), and the time of the last frame
        self._gain_time_s: float | None = None
        self._h264 = (
            H264Channel(self.effects.h264_bitrate_kbps, self.effects.h264_fps)
            if self.effects.h264
            else None
        )
        self._depths: list[float] = []
        self.camera = camera
        self.dictionary_id = dictionary
        self.dictionary = cv2.aruco.getPredefinedDictionary(dictionary)
        self.exposure_s = exposure_s
        self.pixel_noise = pixel_noise
        self._t_body_camera = camera.T_body_camera_matrix
        self._K = camera.K
        bits = self.dictionary.markerSize
        cells = bits + 2  # black border of one cell on each side
        self._textures: dict[int, Image] = {}
        self._marker_world: dict[
            int, tuple[Array, Array, Array]
        ] = {}  # padded corners, centre, normal
        for m in arena.markers:
            img = cv2.aruco.generateImageMarker(self.dictionary, m.id, cells * TEXTURE_CELL_PX)
            self._textures[m.id] = np.asarray(
                cv2.copyMakeBorder(
                    img,
                    TEXTURE_CELL_PX,
                    TEXTURE_CELL_PX,
                    TEXTURE_CELL_PX,
                    TEXTURE_CELL_PX,
                    cv2.BORDER_CONSTANT,
                    value=255,
                ),
                dtype=np.uint8,
            )
            padded = m.size_m * (cells + 2) / cells
            t = pose_to_matrix(np.array(m.pose))
            corners = (t[:3, :3] @ marker_corners_in_marker_frame(padded).T).T + t[:3, 3]
            # Lift 1 mm off the surface along the normal so it is drawn in front of its support.
            corners = corners + 0.001 * t[:3, 0]
            self._marker_world[m.id] = (corners, t[:3, 3].copy(), t[:3, 0].copy())
        tex_px = (cells + 2) * TEXTURE_CELL_PX
        self._tex_corners = np.array(
            [
                [-0.5, -0.5],
                [tex_px - 0.5, -0.5],
                [tex_px - 0.5, tex_px - 0.5],
                [-0.5, tex_px - 0.5],
            ],
            dtype=np.float32,
        )
        self._pole_markers = {
            p.name: [mid for mid in p.marker_ids if mid in self._marker_world] for p in arena.poles
        }
        on_pole = {mid for ids in self._pole_markers.values() for mid in ids}
        self._free_markers = [m.id for m in arena.markers if m.id not in on_pole]
        b = arena.bounds
        pad = 30.0
        self._floor = np.array(
            [
                [b.x_min - pad, b.y_min - pad, 0.0],
                [b.x_max + pad, b.y_min - pad, 0.0],
                [b.x_max + pad, b.y_max + pad, 0.0],
                [b.x_min - pad, b.y_max + pad, 0.0],
            ]
        )
        self._wall_quads = [self._quads_of(w) for w in arena.walls]
        # what the frustum test reads: every drawable's world vertices, one array per kind
        self._marker_slot = {mid: k for k, mid in enumerate(self._marker_world)}
        world = list(self._marker_world.values())
        self._marker_corners = np.array([c for c, _, _ in world]).reshape(-1, 4, 3)
        self._marker_centres = np.array([c for _, c, _ in world]).reshape(-1, 3)
        self._marker_normals = np.array([n for _, _, n in world]).reshape(-1, 3)
        quads = [self._floor, *(q for qs in self._wall_quads for q in qs)]
        self._quads = np.array(quads).reshape(-1, 4, 3)  # the floor, then every wall's quads
        self._wall_slots: list[list[int]] = []
        for qs in self._wall_quads:
            start = 1 + sum(len(s) for s in self._wall_slots)
            self._wall_slots.append(list(range(start, start + len(qs))))
        # a pole's silhouette quad lies in its bounding box
        self._pole_boxes = np.array(
            [
                [
                    [p.center[0] + sx * p.radius_m, p.center[1] + sy * p.radius_m, z]
                    for sx in (-1.0, 1.0)
                    for sy in (-1.0, 1.0)
                    for z in (0.0, p.height_m)
                ]
                for p in arena.poles
            ]
        ).reshape(-1, 8, 3)

    @staticmethod
    def _quads_of(wall) -> list[Array]:
        """Solid quads of a wall's centre plane: solid pieces full height, windows' sills and lintels."""
        quads = []

        def quad(a, b, z0, z1):
            pa, pb = wall.point_at(a), wall.point_at(b)
            quads.append(
                np.array(
                    [[pa[0], pa[1], z0], [pb[0], pb[1], z0], [pb[0], pb[1], z1], [pa[0], pa[1], z1]]
                )
            )

        for a, b in wall.solid_pieces():
            quad(a, b, 0.0, wall.height_m)
        for w in wall.windows:
            if w.bottom_m > 0.0:
                quad(w.from_m, w.to_m, 0.0, w.bottom_m)
            if w.top_m < wall.height_m:
                quad(w.from_m, w.to_m, w.top_m, wall.height_m)
        return quads

    # --- drawing helpers --------------------------------------------------------------------
    def _to_cam(self, pts: Array) -> Array:
        return (pts - self._p_wc) @ self._r_wc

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

    def _draw_pole(self, img: Image, pole: Pole, quad_in_view: bool, marker_ids: list[int]) -> None:
        """The pole's silhouette (if ``quad_in_view``) and then ``marker_ids``, its markers that
        may be in view; nothing when the camera is inside it."""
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
        if quad_in_view:
            self._fill(img, quad, SHADE_POLE)
        for mid in marker_ids:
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

    # --- public -----------------------------------------------------------------------------
    def render(
        self,
        drone_pose: Pose6,
        yaw_rate_radps: float = 0.0,
        rng: np.random.Generator | None = None,
        *,
        rates_radps: tuple[float, float, float] | None = None,
        velocity_mps: tuple[float, float, float] | None = None,
        time_s: float | None = None,
    ) -> np.ndarray:
        """The (height, width) uint8 frame seen from ``drone_pose`` (world, m and rad).

        Parameters
        ----------
        drone_pose : Pose6
            The drone's true pose [x, y, z (m), yaw, pitch, roll (rad)].
        yaw_rate_radps : float
            Yaw rate (rad/s): the horizontal blur of the default camera, and the body z rate of
            ``velocity_blur`` when ``rates_radps`` is not given.
        rng : numpy.random.Generator, optional
            Pixel noise and exposure walk draws; None renders a noise-free frame.
        rates_radps : (3,) floats, optional
            Body angular rates (FLU, rad/s) for ``velocity_blur``.
        velocity_mps : (3,) floats, optional
            The drone's world velocity (m/s) for ``velocity_blur``.
        time_s : float, optional
            The frame's time (s), for the exposure walk's step (else one frame at ``h264_fps``).
        """
        cam = self.camera
        fx = self.effects
        t_wc = pose_to_matrix(np.asarray(drone_pose, dtype=float)) @ self._t_body_camera
        self._r_wc, self._p_wc = t_wc[:3, :3], t_wc[:3, 3]
        self._depths = []
        img: Image = np.full((cam.height_px, cam.width_px), SHADE_BACKGROUND, dtype=np.uint8)
        self._draw_scene(img)
        if self.lens_blur_sigma_px > 0.0:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), self.lens_blur_sigma_px), dtype=np.uint8)
        if fx.velocity_blur:
            kernel = self._motion_kernel(drone_pose, yaw_rate_radps, rates_radps, velocity_mps)
            if kernel is not None:
                img = np.asarray(
                    cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REPLICATE), dtype=np.uint8
                )
        else:
            blur_px = abs(yaw_rate_radps) * self.exposure_s * cam.fx
            if blur_px >= 1.5:
                k = round(blur_px)
                img = np.asarray(cv2.blur(img, (k, 1)), dtype=np.uint8)
        gain = self._exposure_gain(rng, time_s) if fx.exposure_changes else 1.0
        if rng is not None and self.pixel_noise > 0.0:
            img = add_pixel_noise(img, rng, self.pixel_noise, gain)
        elif gain != 1.0:
            img = np.clip(img.astype(np.float32) * np.float32(gain) + 0.5, 0.0, 255.0).astype(
                np.uint8
            )
        if self._h264 is not None:
            img = self._h264.transmit(img)
        return img

    def _in_view(self, points_world: Array, margin_px: float, whole: bool) -> NDArray[np.bool_]:
        """For each polygon of ``points_world`` (n, k, 3): False when drawing it certainly changes
        no pixel, True otherwise. Out of view: every vertex beyond one side of the frame by more
        than ``margin_px`` (a plane through the camera: its clipped part is beyond it too), or
        every vertex behind the near plane (``whole``: any vertex, a marker's rule)."""
        pc = (points_world - self._p_wc) @ self._r_wc
        x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
        cam = self.camera
        behind = z < NEAR_M - _SLACK
        out = np.any(behind, axis=-1) if whole else np.all(behind, axis=-1)
        right = cam.width_px - 1 + margin_px - cam.cx
        bottom = cam.height_px - 1 + margin_px - cam.cy
        out |= np.all(cam.fx * x + (cam.cx + margin_px) * z < 0.0, axis=-1)
        out |= np.all(cam.fx * x - right * z > 0.0, axis=-1)
        out |= np.all(cam.fy * y + (cam.cy + margin_px) * z < 0.0, axis=-1)
        out |= np.all(cam.fy * y - bottom * z > 0.0, axis=-1)
        return ~out

    def _draw_scene(self, img: Image) -> None:
        """Floor, walls, poles and markers in the painter's order (module docstring), the ones
        the frustum test keeps."""
        quads_in = self._in_view(self._quads, FILL_MARGIN_PX, whole=False)
        poles_in = self._in_view(self._pole_boxes, FILL_MARGIN_PX, whole=False)
        markers_in = self._in_view(self._marker_corners, MARKER_MARGIN_PX, whole=True)
        facing = np.einsum("ij,ij->i", self._p_wc - self._marker_centres, self._marker_normals)
        markers_in &= facing > -_SLACK
        if quads_in[0]:
            self._fill(img, self._floor, SHADE_FLOOR)
        # (group, distance, kind, payload); group 0 far side, 1 walls, 2 near side
        items: list[tuple[int, float, str, Any]] = []
        p = self._p_wc[:2]
        for wall, quads, slots in zip(self.arena.walls, self._wall_quads, self._wall_slots):
            quads = [q for q, k in zip(quads, slots) if quads_in[k]]
            if not quads:
                continue
            a, e = np.array(wall.start), np.array(wall.end) - np.array(wall.start)
            t = float(np.clip((p - a) @ e / (e @ e), 0.0, 1.0))
            items.append((1, float(np.linalg.norm(a + t * e - p)), "wall", quads))
        for k, pole in enumerate(self.arena.poles):
            ids = [m for m in self._pole_markers[pole.name] if markers_in[self._marker_slot[m]]]
            if not poles_in[k] and not ids:
                continue
            c = np.array(pole.center)
            group = 0 if self._walls_crossed(c) else 2
            items.append((group, float(np.linalg.norm(c - p)), "pole", (pole, poles_in[k], ids)))
        for mid in self._free_markers:
            if not markers_in[self._marker_slot[mid]]:
                continue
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
                self._draw_pole(img, *payload)
            else:
                self._draw_marker(img, payload)

    def _motion_kernel(
        self,
        drone_pose: Pose6,
        yaw_rate_radps: float,
        rates_radps: tuple[float, float, float] | None,
        velocity_mps: tuple[float, float, float] | None,
    ) -> Array | None:
        """The blur kernel of the image motion at the image centre over the exposure.

        A static point at depth Z on the optical axis moves at (-v_x/Z - w_y, -v_y/Z + w_x)
        (normalised image units per second) for a camera moving at v and turning at w (both in
        the optical frame); Z is the mean depth of the markers drawn (3 m when none is)."""
        r_wb = pose_to_matrix(np.asarray(drone_pose, dtype=float))[:3, :3]
        w_body = np.array(rates_radps if rates_radps is not None else (0.0, 0.0, yaw_rate_radps))
        r_bc = self._t_body_camera[:3, :3]
        w_cam = r_bc.T @ w_body
        v_world = np.zeros(3) if velocity_mps is None else np.asarray(velocity_mps, dtype=float)
        # the camera sits ahead of the centre: its own velocity adds w x mount
        v_cam = self._r_wc.T @ (v_world + r_wb @ np.cross(w_body, self._t_body_camera[:3, 3]))
        depth_m = float(np.mean(self._depths)) if self._depths else 3.0
        du = self.camera.fx * (-v_cam[0] / depth_m - w_cam[1]) * self.exposure_s
        dv = self.camera.fy * (-v_cam[1] / depth_m + w_cam[0]) * self.exposure_s
        return linear_blur_kernel(du, dv)

    def _exposure_gain(self, rng: np.random.Generator | None, time_s: float | None) -> float:
        """The auto-exposure's gain of this frame: exp of an Ornstein-Uhlenbeck walk."""
        fx = self.effects
        if rng is None:
            return math.exp(self._gain_log)
        sigma = fx.exposure_log_std
        if self._gain_time_s is None:  # first frame: from the stationary distribution
            self._gain_log = sigma * float(rng.standard_normal())
        else:
            dt = 1.0 / fx.h264_fps if time_s is None else max(0.0, time_s - self._gain_time_s)
            decay = math.exp(-dt / fx.exposure_time_constant_s)
            step = sigma * math.sqrt(1.0 - decay * decay) * float(rng.standard_normal())
            self._gain_log = self._gain_log * decay + step
        previous = self._gain_time_s if self._gain_time_s is not None else 0.0
        self._gain_time_s = time_s if time_s is not None else previous + 1.0 / fx.h264_fps
        return math.exp(self._gain_log)
