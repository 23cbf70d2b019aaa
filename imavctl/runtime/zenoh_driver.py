"""The agent-side Driver of ``imavctl run``: the drone lives in another process (the World).

Navdata arrives on ``imav/<swarm>/<id>/navdata``, camera frames on ``/frame`` (world
``--camera render``: binary JPEG frames, as a real drone's video), both decoded strictly (malformed
ones are counted and dropped); commands go out on ``/cmd`` and ``/mode``. The link is lost when no
navdata arrived for ``LINK_TIMEOUT_S`` of wall time (the original's 2.0 s WiFi timeout). A real
drone's bridge would publish the same keys.

Marker detections made at the drone (world ``--camera geometric``: the simulator's sensor) arrive on
``/camera``; ``ZenohDriver.detections`` is the ObservationSource that hands them to the agent, and
while none arrive its ``fallback`` (the agent's detector over the frames), so an agent works with
either camera mode without being told which.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from typing import Any

from imavctl.comms import codec
from imavctl.comms.zenoh_bus import RejectCounter, check_swarm, key, subscribe_decoded
from imavctl.errors import MessageError
from imavctl.messages import CameraFrame, DroneCommand, MarkerObservations, ModeCommand, Navdata
from imavctl.platform.driver import ControlLevel, ObservationSource
from imavctl.platform.link import Latest

LINK_TIMEOUT_S = 2.0  # the original's WiFi timeout, SWARM_AGENT_WIFI_TIMEOUT_THRESHOLD [ref §4.10]


class RemoteDetections:
    """ObservationSource: the newest detections received from the drone since the last call, or
    while none arrive, ``fallback``'s observations (None: no fallback)."""

    def __init__(self, fallback: ObservationSource | None = None):
        self.fallback = fallback
        self._lock = threading.Lock()
        self._latest: MarkerObservations | None = None

    def put(self, observations: MarkerObservations) -> None:
        """A detection message arrived (Zenoh thread)."""
        with self._lock:
            self._latest = observations

    def observe(self, now_s: float) -> MarkerObservations | None:
        with self._lock:
            latest, self._latest = self._latest, None
        if latest is not None or self.fallback is None:
            return latest
        return self.fallback.observe(now_s)


class ZenohDriver:
    """The Driver of drone ``drone_id`` of swarm ``swarm`` over a Zenoh ``session``."""

    platform = "zenoh"
    control_level = ControlLevel.ATTITUDE

    def __init__(self, session: Any, swarm: str, drone_id: int):
        import zenoh

        self.swarm = check_swarm(swarm)
        self.drone_id = drone_id
        self._lock = threading.Lock()
        self._navdata: Latest[Navdata] = Latest()
        self._navdata_mono: float | None = None
        self._frame: Latest[CameraFrame] = Latest()
        self.detections = RemoteDetections()
        self.rejects = RejectCounter(f"drone {drone_id} driver")
        self.navdata_received = 0
        self.invalid_commands = 0
        self._cmd_pub = session.declare_publisher(key(swarm, drone_id, "cmd"))
        # mode changes must not be dropped under congestion: block instead
        self._mode_pub = session.declare_publisher(
            key(swarm, drone_id, "mode"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._subs = [
            subscribe_decoded(
                session, key(swarm, drone_id, "navdata"), "navdata", self._on_navdata, self.rejects
            ),
            subscribe_decoded(
                session, key(swarm, drone_id, "camera"), "camera", self._on_camera, self.rejects
            ),
            session.declare_subscriber(key(swarm, drone_id, "frame"), self._on_frame),
        ]

    def _on_navdata(self, _key: str, message: Navdata) -> None:
        self._navdata.put(message)
        with self._lock:
            self._navdata_mono = time.monotonic()
            self.navdata_received += 1

    def _on_camera(self, _key: str, message: MarkerObservations) -> None:
        self.detections.put(message)

    def _on_frame(self, sample: Any) -> None:
        """A binary camera frame (Zenoh thread: nothing may escape)."""
        key_text = "?"
        try:
            key_text = str(sample.key_expr)
            time_s, image = codec.decode_frame(sample.payload.to_bytes())
            self._frame.put(CameraFrame(time_s, image))
        except MessageError as err:
            self.rejects.reject(key_text, err)
        except Exception as exc:
            self.rejects.reject(key_text, f"frame handler failed: {type(exc).__name__}: {exc}")

    # ---- Driver --------------------------------------------------------------------------
    def navdata(self) -> Navdata | None:
        return self._navdata.take()

    def send_command(self, command: DroneCommand) -> None:
        """Clamped to [-1, 1]; a non-finite component (a controller bug) is sent as 0 and counted."""
        values = []
        for value in (
            command.pitch_cmd,
            command.roll_cmd,
            command.yaw_rate_cmd,
            command.climb_rate_cmd,
        ):
            if not math.isfinite(value):
                self.invalid_commands += 1
                value = 0.0
            values.append(min(1.0, max(-1.0, float(value))))
        self._cmd_pub.put(codec.encode(DroneCommand(*values)))

    def send_mode(self, command: ModeCommand) -> None:
        self._mode_pub.put(codec.encode(ModeCommand(command)))

    def link_ok(self) -> bool:
        with self._lock:
            heard = self._navdata_mono
        return heard is not None and time.monotonic() - heard <= LINK_TIMEOUT_S

    def frame(self) -> CameraFrame | None:
        """The newest frame since the last call (each returned once)."""
        return self._frame.take()

    def close(self) -> None:
        for entity in [*self._subs, self._cmd_pub, self._mode_pub]:
            with contextlib.suppress(Exception):
                entity.undeclare()
