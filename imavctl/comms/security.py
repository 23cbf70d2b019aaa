"""Who may say what on the bus of one run: per-run credentials, Zenoh access control, replay checks.

Topology: the run's bus (``imavctl.comms.router``, a process that only routes) is the one Zenoh
**router** and the only process that listens; the world (identity ``world``), the launcher
(``operator``) and every agent (``agent<N>``) are Zenoh **clients** of it. Each client
authenticates with a per-run user name and password (Zenoh ``usrpwd``, a challenge-response: the
password itself never crosses the link); the router holds the only dictionary of passwords and
enforces the access-control lists built by :func:`access_control`, so a message an identity may
not send is dropped inside the router before any other process sees it:

- ``agent<N>`` publishes only ``<N>/{pose,status,summary,cmd,mode}`` and receives only every
  pose, the world clock, its own and everyone's operator keys and its own drone's
  navdata/camera/frame;
- ``operator`` publishes only ``*/operator`` and ``world/control`` and receives statuses,
  summaries, every drone's navdata (the live view shows each drone's own flight mode and
  altitude), the clock and the world's report;
- ``world`` publishes only navdata, camera, frames, the clock and the report, and receives
  commands, modes, poses, statuses and ``world/control``; nobody else may publish its keys.

Credentials reach a child process in a 0600 file named by ``IMAVCTL_BUS_CREDENTIALS`` (never on
a command line, never in a log or report). Receivers also check each stream's sequence numbers
(:class:`StreamGuard`): a replayed or out-of-order message is rejected and counted by reason.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import tempfile
import threading
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from imavctl.errors import UsageError

CREDENTIALS_ENV = "IMAVCTL_BUS_CREDENTIALS"
OPERATOR_USER = "operator"
WORLD_USER = "world"
BUS_USER = "bus"  # the router: the only holder of the password dictionary
AGENT_PUBLISHES = ("pose", "status", "summary", "cmd", "mode")
AGENT_RECEIVES_OWN = ("operator", "navdata", "camera", "frame")
_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


def agent_user(drone_id: int) -> str:
    return f"agent{drone_id}"


class BusCredentials(BaseModel):
    """One identity's credentials (the world's also names the password dictionary it checks)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    user: str
    password: str
    dictionary_file: str | None = None  # the router only: ``user:password`` lines, 0600

    def __repr__(self) -> str:  # never print a password, whatever prints this object
        return f"BusCredentials(user={self.user!r}, password=<hidden>)"

    __str__ = __repr__


def write_private(path: Path, text: str) -> None:
    """Create ``path`` readable by this user only (0600) before any byte is written."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode("utf-8"))
    finally:
        os.close(fd)


def write_credentials(path: Path, credentials: BusCredentials) -> Path:
    write_private(path, credentials.model_dump_json(exclude_none=True))
    return path


def load_credentials(path: str | Path) -> BusCredentials:
    """Read a credentials file; refuses one that other users can read."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot read the bus credentials file {path}: {exc.strerror}") from None
    if mode & 0o077:
        raise UsageError(
            f"bus credentials file {path} is readable by other users (mode {mode & 0o777:o})",
            hint=f"chmod 600 {path}",
        )
    try:
        return BusCredentials.model_validate(json.loads(text))
    except (ValueError, ValidationError) as exc:
        first = str(exc).splitlines()[0][:200]
        raise UsageError(f"bus credentials file {path} is not valid: {first}") from None


def credentials_from_env(explicit: str | Path | None = None) -> BusCredentials | None:
    """The credentials named by ``explicit`` or by ``$IMAVCTL_BUS_CREDENTIALS``; None if neither."""
    path = explicit if explicit is not None else os.environ.get(CREDENTIALS_ENV)
    return load_credentials(path) if path else None


class RunCredentials:
    """Fresh credentials for one run, in a private (0700) temporary directory.

    ``path(user)`` is the 0600 credentials file of that identity; ``close()`` deletes them."""

    def __init__(self, n_drones: int):
        self.dir = Path(tempfile.mkdtemp(prefix="imavctl-bus-"))
        users = [BUS_USER, WORLD_USER, OPERATOR_USER]
        users += [agent_user(i) for i in range(1, n_drones + 1)]
        self._passwords = {user: secrets.token_urlsafe(24) for user in users}
        self.dictionary = self.dir / "passwords"
        write_private(self.dictionary, "".join(f"{u}:{p}\n" for u, p in self._passwords.items()))
        for user, password in self._passwords.items():
            dictionary = str(self.dictionary) if user == BUS_USER else None
            write_credentials(
                self.path(user),
                BusCredentials(user=user, password=password, dictionary_file=dictionary),
            )

    def path(self, user: str) -> Path:
        return self.dir / f"{user}.json"

    def credentials(self, user: str) -> BusCredentials:
        return load_credentials(self.path(user))

    def export(self, user: str, directory: Path) -> Path:
        """A copy of ``user``'s file in ``directory`` (0600), for an agent on another machine."""
        directory.mkdir(parents=True, exist_ok=True)
        target = directory / f"{user}.credentials.json"
        return write_credentials(target, self.credentials(user))

    def close(self) -> None:
        for path in self.dir.glob("*"):
            path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.dir.rmdir()


def is_loopback(endpoint: str) -> bool:
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0]
    return host in _LOOPBACK_HOSTS or host.startswith("127.")


def require_auth_beyond_loopback(endpoints: list[str], credentials: BusCredentials | None) -> None:
    """Listening on a routable address without authentication would hand the swarm to the LAN."""
    open_ = [e for e in endpoints if not is_loopback(e)]
    if open_ and (credentials is None or credentials.dictionary_file is None):
        raise UsageError(
            f"refusing to listen on {open_[0]} without bus authentication",
            hint="`imavctl run` creates per-run credentials itself; a world started by hand needs "
            f"${CREDENTIALS_ENV} naming a credentials file with a dictionary_file",
        )


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": keys,
    }


def access_control(swarm: str, n_drones: int) -> dict[str, Any]:
    """The router's ``access_control`` config: deny by default, then one policy per identity."""
    s = f"imav/{swarm}"
    operator_receives = [f"{s}/*/{x}" for x in ("status", "summary", "navdata")]
    operator_receives += [f"{s}/world/clock", f"{s}/world/report"]
    world_receives = [f"{s}/*/{x}" for x in ("cmd", "mode", "pose", "status")]
    world_receives.append(f"{s}/world/control")
    world_publishes = [f"{s}/*/{x}" for x in ("navdata", "camera", "frame")]
    world_publishes += [f"{s}/world/clock", f"{s}/world/report"]
    # identity -> (its user name, the keys it publishes, the keys it subscribes to and receives)
    identities = {
        "operator": (OPERATOR_USER, [f"{s}/*/operator", f"{s}/world/control"], operator_receives),
        "world": (WORLD_USER, world_publishes, world_receives),
    }
    for i in range(1, n_drones + 1):
        receives = [f"{s}/*/pose", f"{s}/world/clock", f"{s}/all/operator"]
        receives += [f"{s}/{i}/{leaf}" for leaf in AGENT_RECEIVES_OWN]
        publishes = [f"{s}/{i}/{x}" for x in AGENT_PUBLISHES]
        identities[f"agent{i}"] = (agent_user(i), publishes, receives)
    # knowing that someone subscribes somewhere is not a secret (clients need it to publish)
    rules = [_rule("see-subscribers", "egress", ["declare_subscriber"], [f"{s}/**"])]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name, (user, publishes, receives) in identities.items():
        rules += [
            _rule(f"{name}-publishes", "ingress", ["put"], publishes),
            _rule(f"{name}-subscribes", "ingress", ["declare_subscriber"], receives),
            _rule(f"{name}-receives", "egress", ["put"], receives),
        ]
        subjects.append({"id": name, "usernames": [user]})
        own_rules = [f"{name}-{r}" for r in ("publishes", "subscribes", "receives")]
        policies.append({"id": name, "subjects": [name], "rules": ["see-subscribers", *own_rules]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# ----------------------------------------------------------------------- replay / order checks

REASONS = (
    "malformed",
    "replay",
    "out_of_order",
    "stale",
    "future",
    "clock_jump",
    "unknown_drone",
    "wrong_key",
)


class StreamGuard:
    """Per key: a message's sequence number must be larger than the last accepted one.

    Zenoh's reliable links deliver each publisher's messages once and in order, so an equal
    number is a replay and a smaller one is out of order (or a second, forged, publisher)."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self._lock = threading.Lock()

    def check(self, key_expr: str, seq: int | None) -> str | None:
        """None if accepted (and remembered), else the reason of the rejection."""
        with self._lock:
            last = self._last.get(key_expr)
            if seq is None:  # a sequenced stream never drops its numbers: a stripped copy
                return None if last is None else "replay"
            if last is not None and seq <= last:
                return "replay" if seq == last else "out_of_order"
            self._last[key_expr] = seq
        return None
