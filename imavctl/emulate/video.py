"""The emulators' video: rendered frames H.264-encoded and held for the platform's lag.

A real drone's frame reaches the ground station later than the navdata sent at the moment it
was captured (the platform's ``PlatformInfo.video_lag_s``, [ref §8.5]); the agent compensates
for that lag, so an emulator whose frames arrived at once would test the compensation against
a lag that is not there. ``stream_video`` is the loop every emulator's video thread runs:
capture at a fixed rate, encode (``H264Encoder``), hold ``lag_s``, send (each platform frames
and sends in its own way: PaVE on TCP, raw H.264 in datagrams).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import av
import numpy as np
from numpy.typing import NDArray

from imavctl.sim.camera_render import h264_encoder

T = TypeVar("T")


class DelayedFrames(Generic[T]):
    """A FIFO of items (encoded frames, with where they go) each due ``lag_s`` (s) after it was
    pushed; one thread's (the emulator's video loop)."""

    def __init__(self, lag_s: float):
        if not lag_s >= 0.0:
            raise ValueError("lag_s must be >= 0")
        self.lag_s = lag_s
        self._queue: deque[tuple[float, T]] = deque()

    def push(self, now_s: float, item: T) -> None:
        self._queue.append((now_s + self.lag_s, item))

    def due(self, now_s: float) -> list[T]:
        """The items due at ``now_s`` (s), oldest first, taken out of the queue."""
        out = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(self._queue.popleft()[1])
        return out

    def next_due_s(self) -> float:
        """When the oldest item is due (s; inf when none is held)."""
        return self._queue[0][0] if self._queue else math.inf

    def clear(self) -> None:
        """Drop what is held (the link went down, the stream stopped)."""
        self._queue.clear()


class H264Encoder:
    """Grayscale frames to H.264 access units (Annex B, SPS/PPS in every IDR) with PyAV
    (``h264_encoder``: one IDR a second), opened on the first frame (its size)."""

    def __init__(self, fps: float):
        self.codec: Any = None
        self.fps = max(1, round(fps))
        self.force_idr = True
        """The next frame is an IDR frame (a new client, a stream that starts again)."""
        self.pts = 0

    def encode(self, gray: np.ndarray) -> list[tuple[bytes, bool]]:
        """The access units (and whether each is a key frame) of one more frame."""
        if self.codec is None:
            self.codec = h264_encoder(gray.shape[1], gray.shape[0], self.fps)
        frame = av.VideoFrame.from_ndarray(gray, format="gray").reformat(format="yuv420p")
        frame.pts = self.pts
        self.pts += 1
        if self.force_idr:
            frame.pict_type = av.video.frame.PictureType.I
            self.force_idr = False
        return [(bytes(p), bool(p.is_keyframe)) for p in self.codec.encode(frame)]


def stream_video(
    stop: threading.Event,
    encoder: H264Encoder,
    lag_s: float,
    clock: Callable[[], float],
    capture: Callable[[], tuple[NDArray[np.uint8], T] | None],
    send: Callable[[bytes, bool, float, T], None],
) -> None:
    """Capture, encode and send frames at ``encoder.fps`` until ``stop`` is set.

    Parameters
    ----------
    stop : threading.Event
        Set when the emulator shuts down.
    encoder : H264Encoder
        The stream's encoder (its owner may ask it for an IDR frame).
    lag_s : float
        How long (s) each frame is held after its capture (the video's lag behind the navdata).
    clock : callable
        The emulator's clock (s).
    capture : callable
        The rendered image now and where it goes, or None (the link is down, nobody watches):
        then what is held is dropped and the stream starts again at an IDR frame.
    send : callable
        ``send(payload, keyframe, captured_s, where)``: one encoded frame, ``lag_s`` after its
        capture at ``captured_s`` (s).
    """
    period_s = 1.0 / encoder.fps
    next_s = clock()
    delayed: DelayedFrames[tuple[bytes, bool, float, T]] = DelayedFrames(lag_s)
    while not stop.wait(max(0.0, min(next_s, delayed.next_due_s()) - clock())):
        now = clock()
        for item in delayed.due(now):  # captured lag_s ago: it leaves now
            send(*item)
        if now < next_s:
            continue
        next_s = max(next_s + period_s, now)
        captured = capture()
        if captured is None:
            delayed.clear()
            encoder.force_idr = True
            continue
        image, where = captured
        for payload, keyframe in encoder.encode(image):
            delayed.push(now, (payload, keyframe, now, where))
