"""The child processes of ``imavctl run``: started in their own sessions, ended by process group.

Each child (the bus, the world, an agent) leads its own process group, so the terminal's Ctrl-C
reaches only the launcher; its output goes to ``DIR/<name>.log`` and its credentials come in a
0600 file named by an environment variable, never on a command line. ``end_children``
terminates every group (a frozen child is continued so it sees the signal), waits, then kills
what is left. Used by ``runtime/processes.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from imavctl.comms.security import CREDENTIALS_ENV
from imavctl.errors import ImavError

TERMINATE_GRACE_S = 5.0


@dataclass
class Child:
    """One child process of the run (``drone_id`` None: the bus or the world)."""

    name: str
    drone_id: int | None
    process: subprocess.Popen
    log_path: Path | None

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def log_hint(self) -> str:
        """Where to look when it failed: the last lines of its log, or how to keep one."""
        if self.log_path is not None and self.log_path.exists():
            tail = self.log_path.read_text(errors="replace").strip().splitlines()[-3:]
            return f"see {self.log_path}: " + " | ".join(tail)
        return "run with --out DIR to keep the child processes' logs"


def spawn_child(
    name: str,
    drone_id: int | None,
    argv: list[str],
    log_dir: Path | None,
    credentials: Path,
) -> Child:
    """Start ``argv`` in a new session, output to ``log_dir/<name>.log`` (None: discarded),
    with ``credentials`` (a path to a 0600 file) in its environment."""
    log_path = None if log_dir is None else log_dir / f"{name}.log"
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    # a path to a 0600 file: the secret is never on a command line
    env[CREDENTIALS_ENV] = str(credentials)
    with contextlib.ExitStack() as stack:
        out: Any = subprocess.DEVNULL
        if log_path is not None:
            out = stack.enter_context(open(log_path, "wb"))  # the child keeps its own copy
        process = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
        )
    return Child(name, drone_id, process, log_path)


def wait_listening(
    bus: Child, ready_file: Path, listen_endpoint: str, timeout_s: float
) -> list[str]:
    """The locators the run's bus listens on, once it has written them to ``ready_file``.

    Raises ImavError (with the bus's log) if the bus exits first or ``timeout_s`` passes.
    """
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if ready_file.exists():
            try:
                locators = json.loads(ready_file.read_text(encoding="utf-8"))["locators"]
            except (ValueError, KeyError, OSError):
                locators = None  # being written
            if locators:
                return [str(x) for x in locators]
        if not bus.alive():
            with contextlib.suppress(subprocess.TimeoutExpired):
                bus.process.wait(timeout=1.0)
            raise ImavError(
                f"the run's bus could not listen on {listen_endpoint} "
                f"(exit code {bus.process.returncode}); neither the world nor an agent started",
                hint=bus.log_hint(),
            )
        time.sleep(0.05)
    raise ImavError(
        f"the run's bus did not start listening on {listen_endpoint}", hint=bus.log_hint()
    )


def endpoints(listen_endpoint: str, locators: list[str]) -> tuple[str, str]:
    """(where the run's own processes connect, where external agents connect) for a bus bound
    at ``listen_endpoint`` listening on ``locators``: loopback for local processes; for a bus
    bound to every interface, a routable locator for the others."""
    loopback = [x for x in locators if x.startswith("tcp/127.")]
    connect = loopback[0] if loopback else locators[0]
    host = listen_endpoint.split("/", 1)[1].rsplit(":", 1)[0]
    if host in ("0.0.0.0", "[::]"):
        routable = [x for x in locators if not x.startswith(("tcp/127.", "tcp/[::1]"))]
        return connect, routable[0] if routable else connect
    return connect, connect


def end_children(children: Sequence[Child]) -> None:
    """Terminate every child's process group, wait, then kill what is left."""
    for child in children:
        if child.alive():
            _signal_group(child.process, signal.SIGTERM)
            _signal_group(child.process, signal.SIGCONT)  # a frozen (SIGSTOP) child must see it
    end = time.monotonic() + TERMINATE_GRACE_S
    for child in children:
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.process.wait(timeout=max(0.05, end - time.monotonic()))
    for child in children:
        if child.alive():
            _signal_group(child.process, signal.SIGKILL)
            _signal_group(child.process, signal.SIGCONT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=2.0)
        else:
            _signal_group(child.process, signal.SIGKILL)  # stragglers of a dead leader


def _signal_group(process: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, sig)  # start_new_session: the child leads its own group
