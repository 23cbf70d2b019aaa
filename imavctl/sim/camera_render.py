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
lines of our arenas; arbitrary wall layouts may mis-order.

A frame's geometry is computed for every item at once: the camera-frame vertices of all markers,
wall quads and pole silhouettes (one stacked matrix product each, the products the painter's loop
made one item at a time) and then, in compiled kernels, the near-plane clip and projection of
each polygon, each marker's warp window, and which items lie beyond a wall. Python then only
sorts what is in view and calls OpenCV to fill and warp it; a polygon wholly beyond one side of
the frame by more than its anti-aliased edges reach (``FILL_MARGIN_PX``) is not filled, a marker
seen from behind or whose window is empty is not warped. Every value OpenCV is given is the
one the item-by-item loop computed, in the same order of operations, so the frames are the same.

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

from imavctl.arena.model import Arena
from imavctl.extras import require
from imavctl.geometry import Array, pose_to_matrix
from imavctl.messages import Pose6
from imavctl.platform.camera import ARUCO_DICTIONARY, CameraModel, marker_corners_in_marker_frame
from imavctl.sim.camera_geometry import (
    FILL_MARGIN_PX,
    beyond_a_wall,
    marker_windows,
    pole_silhouettes,
    project_polygons,
)
from imavctl.sim.camera_noise import add_pixel_noise
from imavctl.sim.realism import RenderEffects

Image = NDArray[np.uint8]
SHADE_BACKGROUND = 185
SHADE_FLOOR = 75
SHADE_WALL = 150
SHADE_POLE = 110
TEXTURE_CELL_PX = 20
_FACING_SLACK = 1e-9  # m^2: the vectorised facing test defers closer calls to the exact one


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


def h264_encoder(width: int, height: int, fps: int, bitrate_kbps: float | None = None) -> Any:
    """An opened libx264 encoder of ``width`` x ``height`` yuv420p frames (PyAV): baseline
    profile, ultrafast, zero latency, constant frame rate, an IDR every ``fps`` frames. With
    ``bitrate_kbps`` it is single-threaded (deterministic) at that constant bitrate."""
    av = require("av", "real", "H.264 video")
    enc = av.CodecContext.create("libx264", "w")
    enc.width, enc.height = width, height
    enc.pix_fmt = "yuv420p"
    enc.time_base = Fraction(1, fps)
    enc.framerate = Fraction(fps, 1)
    enc.gop_size = fps
    options = {"preset": "ultrafast", "tune": "zerolatency", "profile": "baseline"}
    if bitrate_kbps is not None:
        enc.bit_rate = int(bitrate_kbps * 1000)
        enc.thread_count = 1
        kbps = str(int(bitrate_kbps))
        options["threads"] = "1"
        # constant bitrate with a one-frame buffer, as a live link streams it
        options["x264-params"] = (
            f"vbv-maxrate={kbps}:vbv-bufsize={max(1, int(bitrate_kbps / fps))}:nal-hrd=none"
        )
    enc.options = options
    enc.open()
    return enc


class H264Channel:
    """Grayscale frames through libx264 and back (PyAV): the compression artefacts of a video link.

    Deterministic: single-threaded encoder and decoder (``h264_encoder`` at ``bitrate_kbps``).
    The encoder is opened on the first frame (its size)."""

    def __init__(self, bitrate_kbps: float = 1000.0, fps: int = 30):
        self.bitrate_kbps = bitrate_kbps
        self.fps = fps
        self._encoder: Any = None
        self._decoder: Any = None
        self._pts = 0
        self._yuv: Image | None = None

    def transmit(self, image: Image) -> Image:
        """The decoded frame of ``image`` (the same size, uint8) after encoding it."""
        h, w = image.shape
        if self._encoder is None:
            self._av = require("av", "real", "the rendered camera's H.264 artefacts")
            self._encoder = h264_encoder(w + w % 2, h + h % 2, self.fps, self.bitrate_kbps)
            self._decoder = self._av.CodecContext.create("h264", "r")
            self._decoder.thread_count = 1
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


class CameraRenderer:
    add_noise = staticmethod(add_pixel_noise)  # the camera oracle draws the same noise in numpy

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
        # every item's world geometry as arrays, for the frame's stacked products and kernels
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
        poles = arena.poles
        self._pole_centres = np.array([p.center for p in poles], dtype=float).reshape(-1, 2)
        self._pole_radii = np.array([p.radius_m for p in poles], dtype=float)
        self._pole_heights = np.array([p.height_m for p in poles], dtype=float)
        walls = arena.walls
        self._wall_starts = np.array([w.start for w in walls], dtype=float).reshape(-1, 2)
        self._wall_spans = (
            np.array([w.end for w in walls], dtype=float).reshape(-1, 2) - self._wall_starts
        )
        # what decides a free marker's side of the walls: 2 cm in front of its centre
        self._free_targets = np.array(
            [
                self._marker_world[m][1][:2] + 0.02 * self._marker_world[m][2][:2]
                for m in self._free_markers
            ]
        ).reshape(-1, 2)
        self._camera_px = np.array(
            [camera.fx, camera.fy, camera.cx, camera.cy, camera.width_px, camera.height_px],
            dtype=float,
        )
        n_markers, n_poles = len(world), len(poles)
        self._boxes = np.zeros((n_markers, 4), dtype=np.int64)
        self._dst = np.zeros((n_markers, 4, 2), dtype=np.float32)
        self._pole_quads = np.zeros((n_poles, 4, 3))
        self._quad_px = np.zeros((len(self._quads), 8, 2), dtype=np.int32)
        self._quad_n = np.zeros(len(self._quads), dtype=np.int64)
        self._pole_px = np.zeros((n_poles, 8, 2), dtype=np.int32)
        self._pole_n = np.zeros(n_poles, dtype=np.int64)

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
    def _fill(self, img: Image, px: NDArray[np.int32], shade: int) -> None:
        cv2.fillPoly(img, [px], int(shade), lineType=cv2.LINE_AA, shift=4)

    def _warp_marker(self, img: Image, slot: int, mid: int, pc: Array) -> None:
        """Marker ``mid`` (its ``slot`` in the frame's arrays) warped into its window."""
        x0, y0, x1, y1 = (int(v) for v in self._boxes[slot])
        if self.effects.velocity_blur:  # the blur's depth: the drawn markers' mean depth
            self._depths.append(float(pc[slot, :, 2].mean()))
        H = cv2.getPerspectiveTransform(self._tex_corners, self._dst[slot])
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
            img = self.add_noise(img, rng, self.pixel_noise, gain)
        elif gain != 1.0:
            img = np.clip(img.astype(np.float32) * np.float32(gain) + 0.5, 0.0, 255.0).astype(
                np.uint8
            )
        if self._h264 is not None:
            img = self._h264.transmit(img)
        return img

    def _to_cam(self, points_world: Array) -> Array:
        """(..., k, 3) world points in the camera frame: one product per item, stacked."""
        return (points_world - self._p_wc) @ self._r_wc

    def _draw_scene(self, img: Image) -> None:
        """Floor, walls, poles and markers in the painter's order (module docstring)."""
        camera_xy = np.ascontiguousarray(self._p_wc[:2])  # the kernels' (and warm-up's) layout
        quads_pc = self._to_cam(self._quads)
        project_polygons(quads_pc, self._camera_px, FILL_MARGIN_PX, self._quad_px, self._quad_n)
        pole_seen = pole_silhouettes(
            camera_xy, self._pole_centres, self._pole_radii, self._pole_heights, self._pole_quads
        )
        poles_pc = self._to_cam(self._pole_quads)
        project_polygons(poles_pc, self._camera_px, FILL_MARGIN_PX, self._pole_px, self._pole_n)
        markers_pc = self._to_cam(self._marker_corners)
        drawn = marker_windows(markers_pc, self._camera_px, self._boxes, self._dst)
        facing = np.einsum("ij,ij->i", self._p_wc - self._marker_centres, self._marker_normals)
        for q in np.flatnonzero(drawn & (np.abs(facing) <= _FACING_SLACK)):  # the exact test
            centre, normal = self._marker_centres[q], self._marker_normals[q]
            facing[q] = float((self._p_wc - centre) @ normal)
        drawn &= facing > 0.0
        pole_beyond = beyond_a_wall(
            camera_xy, self._pole_centres, self._wall_starts, self._wall_spans
        )
        free_beyond = beyond_a_wall(
            camera_xy, self._free_targets, self._wall_starts, self._wall_spans
        )
        quad_n, pole_n = self._quad_n, self._pole_n
        if quad_n[0]:
            self._fill(img, self._quad_px[0, : quad_n[0]], SHADE_FLOOR)
        # (group, distance, kind, payload); group 0 far side, 1 walls, 2 near side
        items: list[tuple[int, float, str, Any]] = []
        p = camera_xy
        for wall, slots in zip(self.arena.walls, self._wall_slots):
            shown = [k for k in slots if quad_n[k]]
            if not shown:
                continue
            a, e = np.array(wall.start), np.array(wall.end) - np.array(wall.start)
            t = float(np.clip((p - a) @ e / (e @ e), 0.0, 1.0))
            items.append((1, float(np.linalg.norm(a + t * e - p)), "wall", shown))
        slot = self._marker_slot
        for k, pole in enumerate(self.arena.poles):
            if not pole_seen[k]:
                continue  # the camera is inside it
            ids = [m for m in self._pole_markers[pole.name] if drawn[slot[m]]]
            if not pole_n[k] and not ids:
                continue
            c = np.array(pole.center)
            group = 0 if pole_beyond[k] else 2
            items.append((group, float(np.linalg.norm(c - p)), "pole", (k, ids)))
        for k, mid in enumerate(self._free_markers):
            if not drawn[slot[mid]]:
                continue
            centre = self._marker_world[mid][1]
            group = 0 if free_beyond[k] else 2
            items.append((group, float(np.linalg.norm(centre[:2] - p)), "marker", mid))
        items.sort(key=lambda it: (it[0], -it[1]))
        for _, _, kind, payload in items:
            if kind == "wall":
                for k in payload:
                    self._fill(img, self._quad_px[k, : quad_n[k]], SHADE_WALL)
            elif kind == "pole":
                k, ids = payload
                if pole_n[k]:
                    self._fill(img, self._pole_px[k, : pole_n[k]], SHADE_POLE)
                for mid in ids:
                    self._warp_marker(img, slot[mid], mid, markers_pc)
            else:
                self._warp_marker(img, slot[payload], payload, markers_pc)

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
