"""The front camera of a PX4 / ArduPilot drone: a camera on its companion computer, through OpenCV.

A MAVLink vehicle carries no camera link of its own: the companion computer (a Raspberry Pi, a
Jetson) that runs the agent reads a USB/CSI camera as a V4L2 device, or a stream (RTSP, a
GStreamer pipeline, TCP/UDP MPEG-TS) that another process or the emulator serves.
``CompanionCamera`` opens it with ``cv2.VideoCapture`` in a reader thread (reopening a source
that is not there yet or that broke) and keeps the latest frame as a grayscale ``CameraFrame``
stamped with the driver's clock when it was read. The frame size is the source's: the fleet
entry's calibration file (``imavctl calibrate``) must be for that size, and the detector refuses
frames of any other.

Sources (``parse_source``): ``"0"`` or ``0`` -> V4L2 device index 0; ``"/dev/video2"`` -> that
device; a string with ``!`` -> a GStreamer pipeline (OpenCV must be built with GStreamer);
anything else (``rtsp://``, ``tcp://``, ``udp://``, a file) -> FFmpeg.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from imavctl.messages import CameraFrame
from imavctl.platform.link import Latest

_REOPEN_S = 0.5
_JOIN_S = 3.0


def parse_source(source: str | int) -> tuple[str | int, int]:
    """(what cv2.VideoCapture opens, its backend) for a camera source (see the module doc)."""
    if isinstance(source, int):
        return source, cv2.CAP_V4L2
    text = source.strip()
    if text.isdigit():
        return int(text), cv2.CAP_V4L2
    if text.startswith("/dev/video"):
        return text, cv2.CAP_V4L2
    if "!" in text:
        return text, cv2.CAP_GSTREAMER
    return text, cv2.CAP_FFMPEG


class CompanionCamera:
    """Frames from a V4L2 device or a stream URL, read in a thread (see the module docstring).

    Parameters
    ----------
    source : str or int
        The camera (``parse_source``).
    clock : callable
        Time source of the frame stamps (s).
    reopen : bool
        Open the source again when it is not there or ends (a live stream); False: read it once
        (a file), then stop.
    """

    def __init__(
        self,
        source: str | int,
        clock: Callable[[], float] = time.monotonic,
        *,
        reopen: bool = True,
    ):
        self.source = source
        self.clock = clock
        self.reopen = reopen
        self.frames_read = 0
        self.decode_errors = 0
        """Reads that failed on an open source (a broken stream, an undecodable frame)."""
        self.opens = 0
        self.ended = threading.Event()
        """Set when a ``reopen=False`` source has been read to its end (or failed to open)."""
        self._stop = threading.Event()
        self._frame: Latest[CameraFrame] = Latest()
        self._capture: Any = None
        self._thread = threading.Thread(target=self._loop, name=f"camera-{source}", daemon=True)
        self._thread.start()

    def frame(self) -> CameraFrame | None:
        """The latest frame not yet returned, or None."""
        return self._frame.take()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(_JOIN_S)
        capture = self._capture
        if capture is not None:
            with contextlib.suppress(Exception):
                capture.release()

    def _loop(self) -> None:
        target, backend = parse_source(self.source)
        while not self._stop.is_set():
            capture = cv2.VideoCapture(target, backend)
            self._capture = capture
            if not capture.isOpened():
                capture.release()
                if not self.reopen:
                    break
                self._stop.wait(_REOPEN_S)
                continue
            self.opens += 1
            while not self._stop.is_set():
                ok, image = capture.read()
                if not ok or image is None:
                    if self.reopen:
                        self.decode_errors += 1
                    break
                if image.ndim == 3:
                    image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
                self._frame.put(CameraFrame(self.clock(), np.ascontiguousarray(image)))
                self.frames_read += 1
            capture.release()
            if not self.reopen:
                break
            self._stop.wait(_REOPEN_S)
        self.ended.set()
