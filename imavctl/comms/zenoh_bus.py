"""Pose sharing between processes over Zenoh, plus the session and key helpers every process uses.

Keys: ``imav/<swarm>/<drone id>/<leaf>`` (leaf: pose, navdata, camera, cmd, mode, status,
operator, summary), ``imav/<swarm>/all/operator`` for everyone, and ``imav/<swarm>/world/<leaf>``
(clock, control, report) for the world process. Payloads are ``imavctl.comms.codec`` bytes.

Sessions are Zenoh peers (no broker, as the original's ROS LAN): multicast scouting off, explicit
endpoints (loopback unless the user says otherwise), gossip on so peers that connected to the
same process find each other, and a short lease so a dead peer's links close within seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import re
import socket
import threading
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from imavctl.comms import codec
from imavctl.errors import MessageError, UsageError
from imavctl.geometry import wrap_angle
from imavctl.messages import PoseShare

log = logging.getLogger("imavctl.comms")

DEFAULT_PORT = 7447
DEFAULT_LISTEN = f"tcp/127.0.0.1:{DEFAULT_PORT}"
LEASE_MS = 1000  # Zenoh default 10 s: too slow to notice a killed peer
KEEP_ALIVE = 4  # keep-alives per lease
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
_SWARM_RE = re.compile(r"^[A-Za-z0-9_\-]{1,32}$")
_ENDPOINT_RE = re.compile(r"^(tcp|udp|quic|tls|ws)/\S+:\d{1,5}$")


def check_swarm(swarm: str) -> str:
    if not _SWARM_RE.match(swarm):
        raise UsageError(
            f"swarm name {swarm!r} is not a valid name",
            hint="use 1-32 letters, digits, '_' or '-' (it becomes part of Zenoh keys)",
        )
    return swarm


def check_endpoint(endpoint: str) -> str:
    if not _ENDPOINT_RE.match(endpoint):
        raise UsageError(
            f"Zenoh endpoint {endpoint!r} is not of the form <proto>/<host>:<port>",
            hint="for example tcp/127.0.0.1:7447 or tcp/192.168.1.10:7447",
        )
    return endpoint


def key(swarm: str, drone: int | str, leaf: str) -> str:
    """``imav/<swarm>/<drone>/<leaf>``; drone is an id, ``*``, ``all`` or ``world``."""
    return f"imav/{swarm}/{drone}/{leaf}"


def drone_of_key(key_expr: str) -> int | None:
    parts = key_expr.split("/")
    if len(parts) == 4 and parts[2].isdigit():
        return int(parts[2])
    return None


def session_config(
    connect: Iterable[str] = (), listen: Iterable[str] = (DEFAULT_LISTEN,), lease_ms: int = LEASE_MS
) -> zenoh.Config:
    """A peer config: explicit endpoints, no multicast scouting, gossip on, short lease."""
    connect = [check_endpoint(e) for e in connect]
    listen = [check_endpoint(e) for e in listen]
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "true")
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("listen/endpoints", json.dumps(listen))
    # retry connecting quickly: agents may start before the world listens (default 1 s, then 4 s)
    config.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    config.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    config.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    return config


_LOG_READY = False


def _init_zenoh_log() -> None:
    """Zenoh's own (Rust) log: errors only unless RUST_LOG says otherwise; once per process."""
    global _LOG_READY
    if not _LOG_READY:
        _LOG_READY = True
        with contextlib.suppress(Exception):
            zenoh.init_log_from_env_or("error")


def open_session(
    connect: Iterable[str] = (), listen: Iterable[str] = (DEFAULT_LISTEN,), lease_ms: int = LEASE_MS
) -> zenoh.Session:
    """Open a Zenoh peer session; use it as a context manager (``with open_session(...) as s``)
    so it is always closed: an unclosed session keeps threads alive and the process hangs at exit."""
    config = session_config(connect, listen, lease_ms)
    _init_zenoh_log()
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise UsageError(
            f"cannot open a Zenoh session (listen {list(listen)}, connect {list(connect)}): {exc}",
            hint="is the port already in use? choose another with --port/--listen",
        ) from None


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port the OS had free a moment ago. Another process may bind it before the caller
    does: ``open_listening_session`` retries with a new port when that happens."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def open_listening_session(
    host: str = "127.0.0.1", connect: Iterable[str] = (), attempts: int = 20
) -> tuple[zenoh.Session, str]:
    """(session, endpoint): a Zenoh session listening on a port the OS picked. Zenoh cannot
    report the port it bound for ``:0``, so a free port is picked first; when it was taken in
    between, the bind fails and another port is tried (no bind/close/reuse race survives)."""
    error: UsageError | None = None
    for _ in range(attempts):
        endpoint = f"tcp/{host}:{free_port(host)}"
        try:
            return open_session(connect=connect, listen=[endpoint]), endpoint
        except UsageError as exc:
            error = exc
    assert error is not None
    raise error


class RejectCounter:
    """Counts malformed messages and logs them without flooding (the first 5, then every 100th)."""

    def __init__(self, where: str):
        self.where = where
        self.count = 0
        self.last_error: str | None = None
        self._lock = threading.Lock()

    def reject(self, key_expr: str, error: MessageError | str) -> None:
        with self._lock:
            self.count += 1
            self.last_error = str(error)
            n = self.count
        if n <= 5 or n % 100 == 0:
            log.warning("%s: rejected message #%d on %s: %s", self.where, n, key_expr, error)


def subscribe_decoded(
    session: zenoh.Session,
    key_expr: str,
    expect: str | tuple[str, ...],
    handler: Callable[[str, Any], None],
    rejects: RejectCounter,
) -> Any:
    """Subscribe; decode each sample strictly, hand good ones to ``handler(key, message)``.

    Runs on a Zenoh thread: nothing raised here may escape (it would kill delivery)."""
    expected = (expect,) if isinstance(expect, str) else expect
    tags = {codec.message_types()[t] for t in expected}

    def callback(sample: zenoh.Sample) -> None:
        key_text = "?"
        try:
            key_text = str(sample.key_expr)
            message = codec.decode(sample.payload.to_bytes())
            if type(message) not in tags:
                raise MessageError(
                    f"expected a {'/'.join(expected)} message here, got {type(message).__name__}"
                )
            handler(key_text, message)
        except MessageError as err:
            rejects.reject(key_text, err)
        except Exception as exc:
            rejects.reject(key_text, f"handler failed: {type(exc).__name__}: {exc}")

    return session.declare_subscriber(key_expr, callback)


class ZenohBus:
    """The Bus of one agent over Zenoh: publishes its PoseShare, receives everyone else's.

    Delivery is whatever the network gives (no injected latency); ``receive`` drains a
    thread-safe inbox filled by the Zenoh callback thread. A pose whose key names another drone
    than its payload is rejected (a confused or spoofing sender)."""

    def __init__(self, session: zenoh.Session, swarm: str, drone_id: int, max_inbox: int = 2000):
        self.swarm = check_swarm(swarm)
        self.drone_id = drone_id
        self._inbox: deque[PoseShare] = deque(maxlen=max_inbox)
        self._lock = threading.Lock()
        self._rejects = RejectCounter(f"drone {drone_id} pose bus")
        self.received = 0
        self.published = 0
        self.unsendable = 0
        self._publisher = session.declare_publisher(key(swarm, drone_id, "pose"))
        self._subscriber = subscribe_decoded(
            session, key(swarm, "*", "pose"), "pose", self._on_pose, self._rejects
        )

    @property
    def rejected(self) -> int:
        return self._rejects.count

    @property
    def last_rejection(self) -> str | None:
        return self._rejects.last_error

    def _on_pose(self, key_expr: str, message: PoseShare) -> None:
        sender = drone_of_key(key_expr)
        if sender != message.drone_id:
            raise MessageError(
                f"pose from drone {message.drone_id} published on the key of drone {sender}"
            )
        if message.drone_id == self.drone_id:
            return
        with self._lock:
            self._inbox.append(message)
            self.received += 1

    def publish(self, message: PoseShare) -> None:
        """Send; an unencodable pose (NaN from a diverged estimate) is counted and not sent:
        the others then see this agent go silent, which is the truth about it."""
        if math.isfinite(message.yaw_rad) and abs(message.yaw_rad) > math.pi:
            message = dataclasses.replace(
                message, yaw_rad=wrap_angle(message.yaw_rad)
            )
        try:
            raw = codec.encode(message)
        except MessageError as err:
            self.unsendable += 1
            if self.unsendable <= 5:
                log.warning("drone %d: pose not sent: %s", self.drone_id, err)
            return
        self._publisher.put(raw)
        self.published += 1

    def receive(self, now_s: float) -> list[PoseShare]:
        with self._lock:
            out = list(self._inbox)
            self._inbox.clear()
        return out

    def close(self) -> None:
        for entity in (self._subscriber, self._publisher):
            with contextlib.suppress(Exception):
                entity.undeclare()
