"""``imavctl sim``: deterministic, seeded, faster-than-real-time dry runs of N drones."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import typer
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

from imavctl.cli import common
from imavctl.cli.common import check_run_dir, cli_errors, finish_run, save_report, stderr, stdout
from imavctl.errors import UsageError


@cli_errors
def sim(
    mission: Path = typer.Argument(..., help="The .imav mission file."),
    arena: common.ArenaOption = None,
    drones: int = typer.Option(
        1, "--drones", min=1, max=64, help="Number of drones (each takes off from the next pad)."
    ),
    seed: int = typer.Option(
        0, "--seed", min=0, help="Seed of every random stream of the run (0 or more)."
    ),
    duration: common.DurationOption = None,
    stagger: common.StaggerOption = 15.0,
    controller: common.ControllerOption = None,
    camera: str = typer.Option(
        "geometric",
        "--camera",
        help="geometric (fast marker sensor) or render (640x360 frames + real ArUco detection).",
    ),
    fault: list[str] = typer.Option(
        [],
        "--fault",
        help="Inject a fault (repeatable): silent:D@T, loss:P[@D], latency:S[~J], blind:D@T0-T1, battery:DxF, link:D@T0-T1, freeze:D@T0-T1.",
    ),
    odometry_only: common.OdometryOnlyOption = False,
    realism: common.RealismOption = "real",
    out: Path | None = typer.Option(
        None, "--out", help="Run directory (default: runs/<mission>-s<seed>-n<drones>-<time>)."
    ),
    record: bool = typer.Option(
        True, "--record/--no-record", help="Write DIR/run.mcap (Foxglove-readable)."
    ),
    report: bool = typer.Option(
        False, "--report", help="Also write plots and report.md (imavctl report)."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print report.json on stdout."),
    live: bool = typer.Option(
        False,
        "--live",
        help="Serve the run live to Foxglove (ws://127.0.0.1:8765) at real time (see --speed).",
    ),
    speed: float = typer.Option(
        1.0, "--speed", min=0.01, help="With --live: simulated seconds per wall second."
    ),
    live_host: str = typer.Option("127.0.0.1", "--live-host", help="With --live: interface."),
    live_port: int = typer.Option(
        8765, "--live-port", min=0, max=65535, help="With --live: port (0: any free one)."
    ),
) -> None:
    """Fly a mission in the simulator with the real agent code, faster than real time."""
    from imavctl.agent.controller_profile import load_controller_profile
    from imavctl.bundled import resolve_mission_path
    from imavctl.dsl.compiler import load_mission
    from imavctl.runtime.faults import parse_fault
    from imavctl.runtime.lockstep import SimOptions, run_simulation
    from imavctl.runtime.run_options import require_pads
    from imavctl.sim.realism import load_realism

    if camera not in ("geometric", "render"):
        raise UsageError(f"--camera must be 'geometric' or 'render', not {camera!r}")
    if report and not record:
        raise UsageError(
            "--report needs the run log: --no-record and --report conflict",
            hint="drop --no-record (the report's plots are drawn from run.mcap)",
        )
    if live and not record:
        raise UsageError(
            "--live serves what is recorded: --no-record and --live conflict",
            hint="drop --no-record",
        )
    check_run_dir(out)
    realism_profile = load_realism(realism)
    mission = resolve_mission_path(mission)  # a bundled mission by name too
    graph, arena_model = load_mission(mission, arena)
    require_pads(arena_model, drones)
    profile = load_controller_profile(controller) if controller is not None else None
    faults = [parse_fault(spec, drones) for spec in fault]
    run_dir = (
        out or Path("runs") / f"{graph.mission}-s{seed}-n{drones}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    options = SimOptions(
        drones=drones,
        seed=seed,
        duration_s=duration,
        stagger_s=stagger,
        camera="render" if camera == "render" else "geometric",  # checked above
        faults=faults,
        controller_profile=profile,
        use_localization=not odometry_only,
        record_path=run_dir / "run.mcap" if record else None,
        mission_text=mission.read_text(encoding="utf-8", errors="replace"),
        realism=realism_profile,
    )
    live_sink = None
    if live:
        from imavctl.record.live import FoxgloveSink

        live_sink = FoxgloveSink(live_host, live_port)
        options.live_sinks, options.pace_speed = (live_sink,), speed
        # one plain line on stderr (scripts read the port when --live-port 0)
        print(f"foxglove: {live_sink.url} (speed {speed:g})", file=sys.stderr, flush=True)
    from imavctl.jit import prepare_kernels

    # compiled before the clock starts, so the real-time factor is the sim's
    prepare_kernels(stderr)
    with Progress(
        TextColumn("[bold]sim[/bold] {task.description}"),
        BarColumn(),
        TaskProgressColumn(),
        TextColumn("of the tasks · {task.fields[sim_s]:.0f} s simulated"),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
        disable=not stderr.is_terminal,
    ) as bar:
        task = bar.add_task(graph.mission, total=1.0, sim_s=0.0)

        def progress(now_s: float, done: float) -> None:
            bar.update(task, completed=done, sim_s=now_s)

        previous = signal.signal(signal.SIGTERM, _terminate)  # close the log cleanly when killed
        try:
            result = run_simulation(graph, arena_model, options, progress)
        finally:
            signal.signal(signal.SIGTERM, previous)
            if live_sink is not None:
                live_sink.close()
    text = save_report(result.report, run_dir)
    if report:
        from imavctl.analysis.report_md import make_report, report_table

        paths = make_report(run_dir)
        if not json_out:
            stdout.print(report_table(run_dir))
            stdout.print(f"report: {run_dir / 'report.md'} ({len(paths)} files)")
    # --report already printed Table 1 read back from the log
    finish_run(result.report, text, json_out, f"run directory: {run_dir}", table=not report)


def _terminate(signum, frame):
    raise KeyboardInterrupt  # unwinds through run_simulation's finally, which closes run.mcap
