"""``imavctl run``: the swarm on the wall clock, one process per agent over Zenoh, a live view."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import typer

from imavctl.cli import common
from imavctl.cli.common import check_run_dir, cli_errors, finish_run, save_report, stderr, stdout


@cli_errors
def run(
    mission: Path = typer.Argument(..., help="The .imav mission file."),
    drones: int = typer.Option(
        1, "--drones", min=1, max=32, help="Number of drones: one agent process each."
    ),
    arena: common.ArenaOption = None,
    duration: common.DurationOption = None,
    no_tui: bool = typer.Option(
        False, "--no-tui", help="Plain status lines every second instead of the live view."
    ),
    json_out: bool = typer.Option(
        False, "--json", help="Print report.json on stdout (status lines go to stderr)."
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Run directory (default: runs/<mission>-run-n<drones>-<time>)."
    ),
    seed: int = typer.Option(
        0, "--seed", min=0, help="Seed of the simulated world's random streams (0 or more)."
    ),
    stagger: common.StaggerOption = 15.0,
    swarm: str = typer.Option(
        "swarm", "--swarm", help="Swarm name (Zenoh key prefix imav/<swarm>/...)."
    ),
    listen: str | None = typer.Option(
        None,
        "--listen",
        help="World endpoint (default tcp/127.0.0.1:<free port>: loopback only). Use tcp/0.0.0.0:7447 to accept agents from other machines.",
    ),
    external: list[int] = typer.Option(
        [], "--external", help="Drone id whose agent runs elsewhere (`imavctl agent`); repeatable."
    ),
    record: bool = typer.Option(
        True,
        "--record/--no-record",
        help="Write DIR/run.mcap (ground truth, estimates, status, events).",
    ),
    controller: common.ControllerOption = None,
    camera: str = typer.Option(
        "geometric",
        "--camera",
        help="geometric (marker observations) or render (640x360 frames sent as JPEG over Zenoh; each agent runs the real ArUco detector on them).",
    ),
    fault: list[str] = typer.Option(
        [],
        "--fault",
        help="Inject a fault (repeatable), as in sim: silent:D@T, freeze:D@T0-T1, loss:P[@D], latency:S[~J] (agents); blind:D@T0-T1, battery:DxF, link:D@T0-T1 (drones). Times are mission seconds.",
    ),
    fleet: Path | None = typer.Option(
        None,
        "--fleet",
        help="Fly real (or emulated) drones from this fleet file through their drivers instead of the simulated World; pre-flight checks first.",
    ),
    yes: bool = typer.Option(
        False, "--yes", help="With --fleet: arm after passed pre-flight checks without asking."
    ),
    foxglove: bool = typer.Option(
        False,
        "--foxglove",
        help="Serve the run live to Foxglove (ws://127.0.0.1:8765): the channels of run.mcap.",
    ),
    live_host: str = typer.Option("127.0.0.1", "--live-host", help="With --foxglove: interface."),
    live_port: int = typer.Option(
        8765, "--live-port", min=0, max=65535, help="With --foxglove: port (0: any free one)."
    ),
) -> None:
    """Fly a mission on the wall clock: a World process plus one agent process per drone over Zenoh."""
    foxglove_at = (live_host, live_port) if foxglove else None
    from imavctl.comms.zenoh_bus import check_endpoint
    from imavctl.runtime.processes import (
        LAND_ALL_REPEAT_S,
        LAND_ALL_TIMEOUT_S,
        RunOptions,
        SwarmLauncher,
    )
    from imavctl.tui.live import KeyReader, SwarmView

    if listen is not None:
        check_endpoint(listen)
    check_run_dir(out)
    if foxglove_at is not None:
        from imavctl.extras import require

        require("foxglove", "live", "imavctl run --foxglove")  # here, not in the world process
    from imavctl.bundled import resolve_mission_path
    from imavctl.dsl.compiler import load_mission

    mission = resolve_mission_path(mission)  # a bundled mission by name too
    graph, _arena = load_mission(mission, arena)
    lines_out = stderr if json_out else stdout
    if fleet is not None:
        drones = fleet_preflight(fleet, _arena, drones, yes, lines_out)
    run_dir = (
        out or Path("runs") / f"{graph.mission}-run-n{drones}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    options = RunOptions(
        mission=mission,
        arena=arena,
        drones=drones,
        duration_s=duration,
        seed=seed,
        stagger_s=stagger,
        swarm=swarm,
        listen=listen,
        out_dir=run_dir,
        record=record,
        external=set(external),
        faults=list(fault),
        camera=camera,
        controller=controller,
        fleet=fleet,
        foxglove=foxglove_at,
    )
    use_tui = not no_tui and stdout.is_terminal and not json_out
    events: dict[int, str] = {}
    message = {"text": ""}

    from imavctl.jit import prepare_kernels

    # checks every option (faults, camera, profile) before anything starts
    launcher = SwarmLauncher(options)
    # compile here, once: N agent processes would otherwise all compile the same kernels at once
    prepare_kernels(stderr)
    with launcher:
        limit = launcher.limit_s()

        def view():
            statuses, ages = launcher.snapshot()
            return SwarmView(
                statuses,
                ages,
                drones,
                launcher.mission_time_s(),
                limit,
                title=f"imavctl run · {graph.mission} · {drones} drones · {launcher.world_endpoint}",
                events=events,
                message=message["text"],
            )

        def print_lines() -> None:
            for line in view().lines():
                lines_out.print(line, markup=False, highlight=False)

        def on_key(command: str, target: int | None) -> None:
            if target is not None and target > drones:
                message["text"] = f"no drone {target}"
                return
            if command == "land" and target is None:
                launcher.land_all()
            else:
                launcher.operator(target, command)
            message["text"] = (
                f"sent {command} to {'all drones' if target is None else f'drone {target}'}"
            )

        def terminate(*_args) -> None:
            raise KeyboardInterrupt  # SIGTERM/SIGHUP: the same orderly landing as Ctrl-C

        signal.signal(signal.SIGTERM, terminate)
        signal.signal(signal.SIGHUP, terminate)
        # A launcher started by a script's `&` inherits SIGINT ignored (POSIX asks that of a
        # non-interactive shell's background commands) and Python then leaves it ignored: the
        # land order of a flying swarm must never be, so Ctrl-C is taken explicitly.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        launcher.start()
        if not json_out:
            stderr.print(
                f"world and {drones - len(external)} agent process(es) started; waiting for the agents…"
            )
        announced = False

        # one plain line on stderr, as sim --live (scripts read it)
        def announce_foxglove() -> None:
            nonlocal announced
            url = launcher.foxglove_url()
            if url is not None and not announced:
                announced = True
                print(f"foxglove: {url}", file=sys.stderr, flush=True)

        launcher.wait_ready(tick=announce_foxglove if foxglove_at is not None else None)
        if foxglove_at is not None:
            announce_foxglove()
        launcher.start_clock()
        landing_deadline: float | None = None
        next_land_s = 0.0

        def loop(render) -> None:
            nonlocal landing_deadline, next_land_s
            while not launcher.done():
                if landing_deadline is not None:
                    now = time.monotonic()
                    if now > landing_deadline:
                        launcher.stop_reason = "land timeout after Ctrl-C"
                        return
                    if now >= next_land_s:
                        # said again every second until all are down: one lost message (a
                        # loaded host, a publisher declared just now) must not leave a drone
                        # flying; an agent obeys the first and ignores the rest
                        next_land_s = now + LAND_ALL_REPEAT_S
                        launcher.land_all()
                render()

        def fly(render) -> None:
            """The loop until done; after a Ctrl-C, every drone lands (a second one stops)."""
            nonlocal landing_deadline, next_land_s
            try:
                loop(render)
            except KeyboardInterrupt:
                launcher.land_all()
                next_land_s = time.monotonic() + LAND_ALL_REPEAT_S
                message["text"] = "Ctrl-C: landing every drone (Ctrl-C again to stop at once)"
                landing_deadline = time.monotonic() + LAND_ALL_TIMEOUT_S
                if not use_tui:
                    stderr.print(message["text"])
                loop(render)

        try:
            if use_tui:
                from rich.live import Live

                with (
                    Live(view(), console=stdout, refresh_per_second=4, transient=False) as live,
                    KeyReader(on_key, on_feedback=lambda text: message.update(text=text)),
                ):

                    def render() -> None:
                        live.update(view())
                        time.sleep(0.25)

                    fly(render)
            else:
                next_print = 0.0

                def render() -> None:
                    nonlocal next_print
                    if time.monotonic() >= next_print:
                        next_print = time.monotonic() + 1.0
                        print_lines()
                    time.sleep(0.1)

                fly(render)
        except KeyboardInterrupt:
            launcher.stop_reason = "interrupted twice"
        launcher.stop()
        report = launcher.report()
    text = save_report(report, run_dir)
    last_line = f"stopped: {report['stop_reason']} · run directory: {run_dir}"
    finish_run(report, text, json_out, last_line)


def fleet_preflight(fleet_path: Path, arena, drones: int, yes: bool, lines_out) -> int:
    """``run --fleet``: the fleet's pre-flight checks, then the operator's go (or ``--yes``);
    returns the number of drones. Raises ImavError (nothing armed) if a check fails or the
    operator says no."""
    from imavctl.errors import ImavError, UsageError
    from imavctl.platform.fleet import load_fleet
    from imavctl.runtime.preflight import checklist_lines, run_preflight

    fleet = load_fleet(fleet_path, arena_pads=len(arena.pads))
    if drones not in (1, len(fleet.drones)):
        raise UsageError(f"--drones {drones}, but {fleet_path} has {len(fleet.drones)} drones")
    lines_out.print(f"pre-flight checks of {fleet_path} (no motor starts)…", markup=False)
    results = run_preflight(fleet, arena)
    for line in checklist_lines(results):
        lines_out.print(line, markup=False, highlight=False)
    failed = [r.drone_id for r in results if not r.ok]
    if failed:
        raise ImavError(
            f"pre-flight failed for drone(s) {failed}: nothing armed",
            hint="fix what the checklist says FAIL, then `imavctl preflight --fleet` again",
        )
    if not yes:
        if not sys.stdin.isatty():
            raise UsageError(
                "pre-flight passed; arming needs the operator's confirmation",
                hint="run from a terminal to answer the prompt, or pass --yes",
            )
        if not typer.confirm(f"pre-flight passed: arm and fly {len(fleet.drones)} drone(s)?"):
            raise ImavError("not armed: the operator said no")
    return len(fleet.drones)
