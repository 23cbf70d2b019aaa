"""The bus of one run (started by ``imavctl run``): a Zenoh router with authentication and ACL.

A process of its own that does nothing but route, so no Python callback of a busy process
(the world's physics loop holds the GIL) ever stalls delivery between the others. It holds the
run's password dictionary and the access-control list (``imavctl.comms.security``); it writes
the endpoints it listens on (port 0 resolved) to ``--ready-file`` and exits on SIGTERM/SIGINT
or when the launcher (``--parent-pid``) is gone.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
from pathlib import Path

from imavctl.comms.security import credentials_from_env, write_private
from imavctl.comms.zenoh_bus import listening_locators, open_router
from imavctl.errors import UsageError, exit_code_of


def serve(args: argparse.Namespace) -> int:
    credentials = credentials_from_env()
    if credentials is None:
        raise UsageError("the bus router needs the run's credentials (IMAVCTL_BUS_CREDENTIALS)")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with open_router(args.listen, credentials, args.swarm, args.drones) as session:
        write_private(Path(args.ready_file), json.dumps({"locators": listening_locators(session)}))
        while not stop.wait(0.2):
            if args.parent_pid is not None and os.getppid() != args.parent_pid:
                break
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m imavctl.comms.router", description="The bus of `imavctl run`."
    )
    parser.add_argument("--listen", action="append", required=True)
    parser.add_argument("--swarm", required=True)
    parser.add_argument("--drones", type=int, required=True)
    parser.add_argument("--ready-file", required=True)
    parser.add_argument("--parent-pid", type=int, default=None)
    args = parser.parse_args(argv)
    return exit_code_of(lambda: serve(args))


if __name__ == "__main__":
    raise SystemExit(main())
