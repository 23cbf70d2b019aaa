"""The emulated AR Drone's video: the rendered front camera, H.264-encoded, PaVE-framed, on TCP.

``PaveVideo`` renders the camera (``sim.camera_render``, 640 x 360) at ``fps``, encodes each frame
(``emulate.video.H264Encoder``: one IDR a second and one at once for a new client) and sends it
to every connected client as a PaVE frame (platform/ardrone_pave.py), ``lag_s`` after it was
captured. Used by ``emulate/ardrone.py``.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from imavctl.arena.model import Arena
from imavctl.emulate.video import H264Encoder, stream_video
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
    rng : numpy.random.Generator
        The renderer's noise.
    """

    def __init__(
        self,
        arena: Arena,
        fps: float,
        lag_s: float,
        rng: np.random.Generator,
    ):
        self._arena = arena
        self.fps = fps
        self.lag_s = lag_s
        self._rng = rng
        self._clients: list[socket.socket] = []
        self._clients_lock = threading.Lock()
        self._new_client = False
        self._camera = CameraModel()
        self._frame_number = 0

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

    def loop(
        self,
        stop: threading.Event,
        capture: Callable[[], tuple[Pose6, float] | None],
    ) -> None:
        """Render, encode and send frames at ``fps`` until ``stop``; ``capture()`` gives the
        camera's pose and yaw rate, or None while the link is down (nothing leaves then)."""
        renderer = CameraRenderer(self._arena, self._camera)
        encoder = H264Encoder(self.fps)

        def image() -> tuple[NDArray[np.uint8], None] | None:
            with self._clients_lock:
                clients = bool(self._clients)
                if self._new_client:
                    encoder.force_idr = True  # a late client starts at once
                    self._new_client = False
            captured = capture() if clients else None
            if captured is None:
                return None
            pose, yaw_rate = captured
            return renderer.render(pose, yaw_rate_radps=yaw_rate, rng=self._rng), None

        stream_video(stop, encoder, self.lag_s, time.monotonic, image, self._broadcast)

    def _broadcast(self, payload: bytes, keyframe: bool, captured_s: float, _where: None) -> None:
        self._frame_number += 1
        width, height = self._camera.width_px, self._camera.height_px
        header = PaveHeader(
            payload_size=len(payload),
            encoded_width=width,
            encoded_height=height,
            display_width=width,
            display_height=height,
            frame_number=self._frame_number,
            timestamp_ms=int(captured_s * 1000.0) & 0xFFFFFFFF,
            frame_type=FrameType.IDR if keyframe else FrameType.P,
        )
        data = encode_pave(header, payload)
        with self._clients_lock:
            clients = list(self._clients)
        for client in clients:
            try:
                client.sendall(data)
            except OSError:
                with self._clients_lock:
                    self._clients.remove(client)
                client.close()
