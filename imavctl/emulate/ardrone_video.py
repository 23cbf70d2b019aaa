"""The emulated AR Drone's video: the rendered front camera, H.264-encoded, PaVE-framed, on TCP.

``PaveVideo`` renders the camera (``sim.camera_render``, 640 x 360) at ``fps``, encodes each frame
with ``H264Encoder`` (PyAV, libx264, baseline profile, ultrafast, zero latency, one IDR a second
and one at once for a new client) and sends it to every connected client as a PaVE frame
(platform/ardrone_pave.py), ``lag_s`` after it was captured. Used by ``emulate/ardrone.py``.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from fractions import Fraction
from typing import Any

import av
import numpy as np

from imavctl.arena.model import Arena
from imavctl.emulate.video_lag import DelayedFrames
from imavctl.messages import Pose6
from imavctl.platform.ardrone_pave import FrameType, PaveHeader, encode_pave
from imavctl.platform.camera import CameraModel
from imavctl.sim.camera_render import CameraRenderer


class PaveVideo:
    """The video server's state: its clients and the stream's rate and lag.

    Parameters
    ----------
    arena : Arena
        What the camera sees.
    fps : float
        Frames a second.
    lag_s : float
        How long (s) a frame leaves after its capture (the video's lag behind the navdata).
    clock : callable
        The emulator's clock (s).
    rng : numpy.random.Generator
        The renderer's noise.
    counters : Any
        The emulator's counters (``video_clients``, ``video_frames_sent`` are counted here).
    """

    def __init__(
        self,
        arena: Arena,
        fps: float,
        lag_s: float,
        clock: Callable[[], float],
        rng: np.random.Generator,
        counters: Any,
    ):
        self._arena = arena
        self.fps = fps
        self.lag_s = lag_s
        self.clock = clock
        self._rng = rng
        self.counters = counters
        self._clients: list[socket.socket] = []
        self._clients_lock = threading.Lock()
        self._new_client = False

    def close(self) -> None:
        """Close every client's connection."""
        for client in self._clients:
            client.close()

    def add_client(self, client: socket.socket) -> None:
        """A connected video client: frames go to it from the next key frame (sent at once)."""
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._clients_lock:
            self._clients.append(client)
            self._new_client = True
        self.counters.video_clients += 1

    def loop(
        self,
        stop: threading.Event,
        capture: Callable[[], tuple[Pose6, float] | None],
    ) -> None:
        """Render, encode and send frames at ``fps`` until ``stop``; ``capture()`` gives the
        camera's pose and yaw rate, or None while the link is down (nothing leaves then)."""
        renderer = CameraRenderer(self._arena, CameraModel())
        encoder = H264Encoder(self.fps)
        period_s = 1.0 / self.fps
        next_s = self.clock()
        frame_number = 0
        delayed: DelayedFrames[bytes] = DelayedFrames(self.lag_s)
        while not stop.is_set():
            with self._clients_lock:
                clients = bool(self._clients)
                if self._new_client:
                    encoder.force_idr = True  # a late client starts at once
                    self._new_client = False
            now = self.clock()
            for data in delayed.due(now):  # captured video_lag_s ago: it leaves now
                self._broadcast(data)
            if not clients:
                next_s = now
                delayed.clear()
                stop.wait(0.05)
                continue
            if now < next_s:
                stop.wait(min(next_s, delayed.next_due_s()) - now)
                continue
            next_s = max(next_s + period_s, now)
            captured = capture()
            if captured is None:
                delayed.clear()
                continue
            pose, yaw_rate = captured
            image = renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self._rng)
            for payload, keyframe in encoder.encode(image):
                frame_number += 1
                header = PaveHeader(
                    payload_size=len(payload),
                    encoded_width=image.shape[1],
                    encoded_height=image.shape[0],
                    display_width=image.shape[1],
                    display_height=image.shape[0],
                    frame_number=frame_number,
                    timestamp_ms=int(now * 1000.0) & 0xFFFFFFFF,
                    frame_type=FrameType.IDR if keyframe else FrameType.P,
                )
                delayed.push(now, encode_pave(header, payload))

    def _broadcast(self, data: bytes) -> None:
        with self._clients_lock:
            clients = list(self._clients)
        for client in clients:
            try:
                client.sendall(data)
            except OSError:
                with self._clients_lock:
                    self._clients.remove(client)
                client.close()
        self.counters.video_frames_sent += 1


class H264Encoder:
    """Grayscale frames to H.264 access units (Annex B, SPS/PPS in every IDR) with PyAV."""

    def __init__(self, fps: float):
        self.codec = av.CodecContext.create("libx264", "w")
        self.fps = max(1, round(fps))
        self.codec.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "profile": "baseline",
        }
        self.opened = False
        self.force_idr = True
        self.pts = 0

    def encode(self, gray: np.ndarray) -> list[tuple[bytes, bool]]:
        codec = self.codec
        if not self.opened:
            codec.width, codec.height = gray.shape[1], gray.shape[0]
            codec.pix_fmt = "yuv420p"
            codec.time_base = Fraction(1, self.fps)
            codec.framerate = Fraction(self.fps, 1)
            codec.gop_size = self.fps
            codec.open()
            self.opened = True
        frame = av.VideoFrame.from_ndarray(gray, format="gray").reformat(format="yuv420p")
        frame.pts = self.pts
        self.pts += 1
        if self.force_idr:
            frame.pict_type = av.video.frame.PictureType.I
            self.force_idr = False
        return [(bytes(p), bool(p.is_keyframe)) for p in codec.encode(frame)]
