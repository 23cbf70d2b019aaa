"""The World's process in ``imavctl run``: ``python -m imavctl.runtime.world_process``.

It serves the simulated world (``WorldServer``, runtime/world_server.py) on the wall clock until
the launcher says ``stop`` (or SIGTERM/SIGINT, or the launcher dies; then it writes the run's
report.json itself from the ground truth). The process plumbing here (command line, the bus
session and run log, signals, logging and exit code) is shared with the fleet server
(runtime/fleet_server.py), which stands in the World's place for real drones.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from imavctl.comms.security import credentials_from_env
from imavctl.comms.zenoh_bus import open_client, open_session
from imavctl.errors import exit_code_of
from imavctl.runtime.faults import parse_faults
from imavctl.runtime.world_server import BusServer, WorldServer

log = logging.getLogger("imavctl.world")


def stop_on_signals() -> threading.Event:
    """An event that SIGTERM and SIGINT set (a World process stops on either)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


@contextlib.contextmanager
def server_session(
    args: argparse.Namespace, arena: Any, meta: dict[str, Any], listen: list[str]
) -> Iterator[tuple[Any, Any]]:
    """The bus session and the run log (``--record``; live with ``--foxglove``) of a World
    process, as (session, recorder or None); the log is closed before the session."""
    recorder = live = None
    if args.record:
        from imavctl.record.live import open_live_sink
        from imavctl.record.recorder import RunRecorder

        live = open_live_sink(args.foxglove, args.foxglove_ready)  # run --foxglove: run.mcap live
        text = Path(args.mission).read_text(encoding="utf-8", errors="replace")
        sinks = (live,) if live is not None else ()
        recorder = RunRecorder(args.record, arena, text, meta, sinks=sinks)
    credentials = credentials_from_env()
    if credentials is not None:  # started by `imavctl run`: a client of the run's bus
        opened = open_client(args.connect, credentials)
    else:  # by hand, for tests: an unauthenticated peer, loopback only
        opened = open_session(connect=args.connect, listen=listen)
    with opened as session:
        try:
            yield session, recorder
        finally:
            if recorder is not None:
                recorder.close()
            if live is not None:
                live.close()


def serve_until_stopped(server: BusServer, args: argparse.Namespace, stop: threading.Event) -> bool:
    """Poll ``server`` until ``stop`` is set, the launcher says ``stop`` or is gone
    (``--parent-pid``); then tell the agents and report, and close it. True: the launcher was gone."""
    launcher_gone = False
    try:
        while not stop.is_set() and not server.stopping:
            if args.parent_pid is not None and os.getppid() != args.parent_pid:
                log.warning("launcher is gone: stopping")
                launcher_gone = True
                break
            time.sleep(min(max(server.poll(time.monotonic()), 0.0005), 0.02))
        server.stopping = True
        server.drain()
        for _ in range(3):  # tell the agents, then report (repeated: no acks)
            server.publish_clock()
            server.publish_report()
            time.sleep(0.1)
    finally:
        server.close()
    return launcher_gone


def serve(args: argparse.Namespace) -> int:
    """Run the world until ``stop`` (or SIGTERM/SIGINT, or the launcher dies)."""
    from imavctl.dsl.compiler import load_mission
    from imavctl.jit import warm_up

    graph, arena = load_mission(Path(args.mission), Path(args.arena) if args.arena else None)
    stop = stop_on_signals()
    # load every kernel before the first clock goes out (that clock tells the launcher the world
    # is ready): a kernel loaded or compiled inside the first physics step would stall the world
    warm_up()
    meta = {"seed": args.seed, "drones": args.drones, "mission": graph.mission, "runtime": "run"}
    with server_session(args, arena, meta, args.listen) as (session, recorder):
        server = WorldServer(
            session,
            args.swarm,
            arena,
            args.drones,
            args.seed,
            recorder,
            camera_mode=args.camera,
            faults=parse_faults(args.fault, args.drones),
        )
        launcher_gone = serve_until_stopped(server, args, stop)
    if launcher_gone and args.record:
        write_orphan_report(Path(args.record).parent, server, graph.mission, args.seed)
    return 0


def write_orphan_report(run_dir: Path, server: WorldServer, mission: str, seed: int) -> None:
    """report.json when the launcher died (it writes the report otherwise): the world's ground
    truth, without the agents' summaries, so ``imavctl report`` still works on the run."""
    import json

    from imavctl.runtime.run_report import report_head

    path = run_dir / "report.json"
    if path.exists():
        return
    world = server.report()
    report = {
        **report_head(
            mission,
            server.arena.name,
            seed,
            server.n,
            runtime="run",
            stop_reason="launcher died",
            written_by="world",
        ),
        "sim_time_s": world["sim_time_s"],
        "collisions": world.get("collisions"),
        "drone_drone_collisions": world.get("drone_drone_collisions"),
        "collision_events": world.get("collision_events", []),
        "min_separation_m": world.get("min_separation_m"),
        "per_drone": world["per_drone"],
        "world": {k: v for k, v in world.items() if k != "per_drone"},
        "run_dir": str(run_dir),
    }
    try:
        path.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    except (OSError, ValueError) as error:
        log.error("cannot write %s: %s", path, error)


def server_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The command line the World's processes share (the world, the fleet server)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--mission", required=True)
    parser.add_argument("--arena", default=None)
    parser.add_argument("--swarm", default="swarm")
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--record", default=None, help="write the run log (MCAP) here")
    parser.add_argument("--foxglove", default=None, help="HOST:PORT: serve the run log live")
    parser.add_argument("--foxglove-ready", default=None, help="write the live URL here")
    parser.add_argument("--parent-pid", type=int, default=None)
    return parser


def run_server(
    serve: Callable[[argparse.Namespace], int], args: argparse.Namespace, name: str
) -> int:
    """``serve(args)`` with the process's logging (``IMAVCTL_LOG``, lines prefixed ``name``) and
    its exit code (an ImavError printed, not a traceback)."""
    logging.basicConfig(
        level=os.environ.get("IMAVCTL_LOG", "WARNING"), format=f"{name}: %(levelname)s %(message)s"
    )
    return exit_code_of(lambda: serve(args))


def main(argv: list[str] | None = None) -> int:
    parser = server_parser(
        "python -m imavctl.runtime.world_process",
        "The simulated world of `imavctl run` (started by it).",
    )
    parser.add_argument("--drones", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--camera",
        choices=("geometric", "render"),
        default="geometric",
        help="geometric: marker observations; render: 640x360 frames (JPEG) for the agents' ArUco detector",
    )
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        help="as `imavctl run --fault` (blind, battery, link here)",
    )
    args = parser.parse_args(argv)
    if not args.listen and not args.connect:
        args.listen = ["tcp/127.0.0.1:7447"]
    return run_server(serve, args, "world")


if __name__ == "__main__":
    raise SystemExit(main())
