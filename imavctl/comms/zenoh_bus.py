"""Pose sharing between processes over Zenoh, plus the session and key helpers every process uses.

Keys: ``imav/<swarm>/<drone id>/<leaf>`` (leaf: pose, navdata, camera, cmd, mode, status,
operator, summary), ``imav/<swarm>/all/operator`` for everyone, and ``imav/<swarm>/world/<leaf>``
(clock, control, report) for the world process. Payloads are ``imavctl.comms.codec`` bytes.

A run's sessions (``open_router``/``open_client``): the run's bus (``imavctl.comms.router``) is
the one Zenoh router and the only listener, with per-run authentication and access control
(``imavctl.comms.security``); the world, the launcher and the agents are its clients. ``open_session`` (a peer, no authentication) is
kept for tests and benchmarks on loopback. Multicast scouting is always off, endpoints explicit,
the lease short so a dead process's links close within seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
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
from imavctl.comms.security import (
    REASONS,
    BusCredentials,
    StreamGuard,
    access_control,
    require_auth_beyond_loopback,
)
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
    connect: Iterable[str] = (),
    listen: Iterable[str] = (DEFAULT_LISTEN,),
    mode: str = "peer",
    gossip: bool = True,
) -> zenoh.Config:
    """A peer config (by default): explicit endpoints, no multicast scouting, gossip on, short
    lease."""
    connect = [check_endpoint(e) for e in connect]
    listen = [check_endpoint(e) for e in listen]
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", json.dumps(gossip))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("listen/endpoints", json.dumps(listen))
    # retry connecting quickly: agents may start before the world listens (default 1 s, then 4 s)
    config.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    config.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    config.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    return config


def _secure_config(
    mode: str,
    connect: Iterable[str],
    listen: Iterable[str],
    credentials: BusCredentials,
    acl: dict | None = None,
) -> zenoh.Config:
    config = session_config(connect, listen, mode, gossip=False)
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(credentials.user))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(credentials.password))
    if credentials.dictionary_file is not None:
        config.insert_json5(
            "transport/auth/usrpwd/dictionary_file", json.dumps(credentials.dictionary_file)
        )
    if acl is not None:
        config.insert_json5("access_control", json.dumps(acl))
        config.insert_json5("adminspace/enabled", "true")  # to read back the bound port
    return config


@functools.cache
def _init_zenoh_log() -> None:
    """Zenoh's own (Rust) log: errors only unless RUST_LOG says otherwise; once per process."""
    with contextlib.suppress(Exception):
        zenoh.init_log_from_env_or("error")


def _open(config: zenoh.Config, error: str, hint: str) -> zenoh.Session:
    """``zenoh.open(config)``; a Zenoh error becomes a UsageError: ``error``, Zenoh's reason
    (without its source location) and ``hint``."""
    _init_zenoh_log()
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise UsageError(f"{error}: {exc}".split(" at /")[0], hint=hint) from None


def open_router(
    listen: Iterable[str], credentials: BusCredentials, swarm: str, n_drones: int
) -> zenoh.Session:
    """The bus's session: the run's only listener, authenticating and authorising every client."""
    listen = list(listen)
    require_auth_beyond_loopback(listen, credentials)
    if credentials.dictionary_file is None:
        raise UsageError("the world's bus credentials name no password dictionary_file")
    acl = access_control(check_swarm(swarm), n_drones)
    return _open(
        _secure_config("router", [], listen, credentials, acl),
        f"cannot listen on {', '.join(listen)}",
        "is the port already in use (by another run)? choose another with --listen, "
        "or leave --listen out for a free loopback port",
    )


def open_client(connect: Iterable[str], credentials: BusCredentials) -> zenoh.Session:
    """A launcher's or agent's session: a client of the world's router, authenticated."""
    connect = list(connect)
    return _open(
        _secure_config("client", connect, [], credentials),
        f"cannot connect to the world at {', '.join(connect)} as {credentials.user!r}",
        "is the world running there, and are these this run's credentials?",
    )


def listening_locators(session: zenoh.Session, timeout_s: float = 5.0) -> list[str]:
    """The endpoints a router session actually listens on (port 0 resolved), from its admin space."""
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/router", timeout=timeout_s):
        ok = getattr(reply, "ok", None)
        if ok is not None:
            return [str(x) for x in json.loads(ok.payload.to_string()).get("locators", [])]
    return []


def open_session(
    connect: Iterable[str] = (), listen: Iterable[str] = (DEFAULT_LISTEN,)
) -> zenoh.Session:
    """Open a Zenoh peer session; use it as a context manager (``with open_session(...) as s``)
    so it is always closed: an unclosed session keeps threads alive and the process hangs at exit."""
    require_auth_beyond_loopback(list(listen), None)
    return _open(
        session_config(connect, listen),
        f"cannot open a Zenoh session (listen {list(listen)}, connect {list(connect)})",
        "is the port already in use? choose another with --listen",
    )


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


class RejectedMessage(MessageError):
    """A well-formed message refused for a reason (``security.REASONS``): replay, stale, ..."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason if reason in REASONS else "malformed"


class RejectCounter:
    """Counts rejected messages by reason and logs them without flooding (the first 5, then every
    100th)."""

    def __init__(self, where: str):
        self.where = where
        self.count = 0
        self.by_reason: dict[str, int] = {}
        self.last_error: str | None = None
        self._lock = threading.Lock()

    def reject(self, key_expr: str, error: MessageError | str) -> None:
        reason = error.reason if isinstance(error, RejectedMessage) else "malformed"
        with self._lock:
            self.count += 1
            self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
            self.last_error = str(error)
            n = self.count
        if n <= 5 or n % 100 == 0:
            log.warning(
                "%s: rejected message #%d on %s (%s): %s", self.where, n, key_expr, reason, error
            )

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self.by_reason)


def merge_counts(*counts: dict[str, int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for reason, n in c.items():
            out[reason] = out.get(reason, 0) + n
    return out


def subscribe_decoded(
    session: zenoh.Session,
    key_expr: str,
    expect: str | tuple[str, ...],
    handler: Callable[[str, Any], None],
    rejects: RejectCounter,
) -> Any:
    """Subscribe; decode each sample strictly, hand good ones to ``handler(key, message)``.

    Messages carrying a sequence number must carry a larger one than the last accepted on their
    key (a StreamGuard per subscriber): replays and out-of-order ones are counted.
    Runs on a Zenoh thread: nothing raised here may escape (it would kill delivery)."""
    expected = (expect,) if isinstance(expect, str) else expect
    tags = {codec.message_types()[t] for t in expected}
    guard = StreamGuard()

    def callback(sample: zenoh.Sample) -> None:
        key_text = "?"
        try:
            key_text = str(sample.key_expr)
            message, seq = codec.decode_seq(sample.payload.to_bytes())
            if type(message) not in tags:
                raise MessageError(
                    f"expected a {'/'.join(expected)} message here, got {type(message).__name__}"
                )
            reason = guard.check(key_text, seq)
            if reason is not None:
                raise RejectedMessage(reason, f"{reason.replace('_', ' ')} message (seq {seq})")
            handler(key_text, message)
        except MessageError as err:
            rejects.reject(key_text, err)
        except Exception as exc:
            rejects.reject(key_text, f"handler failed: {type(exc).__name__}: {exc}")

    return session.declare_subscriber(key_expr, callback)


STALE_POSE_S = 5.0  # older than a neighbour timeout: the receiver would drop it anyway
FUTURE_POSE_S = 1.0  # clocks follow one world clock; more than this ahead is not a real pose


class ZenohBus:
    """The Bus of one agent over Zenoh: publishes its PoseShare, receives everyone else's.

    Delivery is whatever the network gives (no injected latency); ``receive`` drains a
    thread-safe inbox filled by the Zenoh callback thread. Rejected and counted by reason: a
    pose whose key names another drone than its payload (``wrong_key``), a drone outside the
    swarm (``unknown_drone``, once ``swarm_size`` knows the size), a sequence number not above
    the sender's last (``replay``/``out_of_order``), a stamp older than ``STALE_POSE_S`` or more
    than ``FUTURE_POSE_S`` ahead of ``now_s()`` (``stale``/``future``)."""

    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        drone_id: int,
        max_inbox: int = 2000,
        now_s: Callable[[], float | None] | None = None,
        swarm_size: Callable[[], int] | None = None,
    ):
        self.swarm = check_swarm(swarm)
        self.drone_id = drone_id
        self._inbox: deque[PoseShare] = deque(maxlen=max_inbox)
        self._lock = threading.Lock()
        self.rejects = RejectCounter(f"drone {drone_id} pose bus")
        self._now_s = now_s
        self._swarm_size = swarm_size
        self._last_seq: dict[int, int] = {}
        self.received = 0
        self.published = 0
        self.unsendable = 0
        self._publisher = session.declare_publisher(key(swarm, drone_id, "pose"))
        self._subscriber = subscribe_decoded(
            session, key(swarm, "*", "pose"), "pose", self._on_pose, self.rejects
        )

    @property
    def rejected(self) -> int:
        return self.rejects.count

    @property
    def last_rejection(self) -> str | None:
        return self.rejects.last_error

    def _on_pose(self, key_expr: str, message: PoseShare) -> None:
        sender = drone_of_key(key_expr)
        if sender != message.drone_id:
            raise RejectedMessage(
                "wrong_key",
                f"pose from drone {message.drone_id} published on the key of drone {sender}",
            )
        if message.drone_id == self.drone_id:
            return
        n = self._swarm_size() if self._swarm_size is not None else 0
        if n > 0 and not 1 <= message.drone_id <= n:
            raise RejectedMessage(
                "unknown_drone", f"pose of drone {message.drone_id}, the swarm has 1..{n}"
            )
        now = self._now_s() if self._now_s is not None else None
        if now is not None and not now - STALE_POSE_S <= message.stamp_s <= now + FUTURE_POSE_S:
            raise RejectedMessage(
                "stale" if message.stamp_s < now else "future",
                f"pose of drone {message.drone_id} stamped {message.stamp_s:.2f} s at {now:.2f} s",
            )
        with self._lock:
            last = self._last_seq.get(message.drone_id)
            if last is not None and message.seq <= last:
                reason = "replay" if message.seq == last else "out_of_order"
            else:
                reason = ""
                self._last_seq[message.drone_id] = message.seq
                self._inbox.append(message)
                self.received += 1
        if reason:
            raise RejectedMessage(
                reason, f"pose of drone {message.drone_id} with seq {message.seq}"
            )

    def publish(self, message: PoseShare) -> None:
        """Send; an unencodable pose (NaN from a diverged estimate) is counted and not sent:
        the others then see this agent go silent, which is the truth about it."""
        if math.isfinite(message.yaw_rad) and abs(message.yaw_rad) > math.pi:
            message = dataclasses.replace(message, yaw_rad=wrap_angle(message.yaw_rad))
        try:
            raw = codec.encode_seq(message)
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
