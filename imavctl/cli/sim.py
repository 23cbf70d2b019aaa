"""``imavctl sim``: deterministic, seeded, faster-than-real-time dry runs of N drones."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from imavctl.cli.common import cli_errors, stderr, stdout
from imavctl.errors import UsageError


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else "-"
    return str(value)


def summary_table(report: dict) -> Table:
    table = Table(title=f"{report['mission']} on {report['arena']}: {report['drones']} drone(s), seed {report['seed']}")
    columns = [
        ("drone", "id", 0), ("done", "mission_completed", 0), ("time s", "completion_time_s", 1),
        ("RMS e_ct m", "rms_cross_track_m", 3), ("RMS horiz m", "rms_horizontal_m", 3),
        ("RMS vert m", "rms_vertical_m", 3), ("RMS yaw deg", "rms_yaw_deg", 1),
        ("loc RMS m", "localization_rms_m", 3), ("odom RMS m", "odometry_rms_m", 3),
        ("wait s", "time_waiting_s", 1), ("conflicts", "conflicts", 0), ("replans", "replans", 0),
        ("min clear m", "min_obstacle_clearance_m", 2), ("collisions", "collisions", 0),
    ]
    for title, _, _ in columns:
        table.add_column(title, justify="right")
    for d in report["per_drone"]:
        table.add_row(*[_fmt(d.get(key), digits) for _, key, digits in columns])
    table.caption = (
        f"sim {report['sim_time_s']:.1f} s in {report['wall_time_s']:.1f} s wall "
        f"({_fmt(report['real_time_factor'], 1)}x real time) · collisions {report['collisions']} · "
        f"min separation {_fmt(report['min_separation_m'], 2)} m · makespan {_fmt(report['makespan_s'], 1)} s"
        + (" · TIMED OUT" if report.get("timed_out") else "")
    )
    return table


def sim(
    mission: Path = typer.Argument(..., help="The .imav mission file."),
    arena: Optional[Path] = typer.Option(None, "--arena", help="Arena TOML (default: the mission header's arena under arenas/)."),
    drones: int = typer.Option(1, "--drones", min=1, max=64, help="Number of drones (each takes off from the next pad)."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random stream of the run."),
    duration: Optional[float] = typer.Option(None, "--duration", min=0.1, help="Cap on simulated seconds (default: until all landed or a safety timeout)."),
    stagger: float = typer.Option(15.0, "--stagger", min=0.0, help="Seconds between launches (the paper launched every ~15 s)."),
    controller: Optional[Path] = typer.Option(None, "--controller", help="Controller profile TOML (default: the original IMAV 2013 values; see `imavctl tune`)."),
    camera: str = typer.Option("geometric", "--camera", help="geometric (fast marker sensor) or render (640x360 frames + real ArUco detection)."),
    fault: list[str] = typer.Option([], "--fault", help="Inject a fault (repeatable): silent:D@T, loss:P[@D], latency:S[~J], blind:D@T0-T1, battery:DxF, link:D@T0-T1."),
    odometry_only: bool = typer.Option(False, "--odometry-only", help="Fly on the odometry EKF alone (no marker localization)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Run directory (default: runs/<mission>-s<seed>-n<drones>-<time>)."),
    record: bool = typer.Option(True, "--record/--no-record", help="Write DIR/run.mcap (Foxglove-readable)."),
    report: bool = typer.Option(False, "--report", help="Also write plots and report.md (imavctl report)."),
    json_out: bool = typer.Option(False, "--json", help="Print report.json on stdout."),
) -> None:
    """Fly a mission in the simulator with the real agent code, faster than real time."""
    _sim(mission, arena, drones, seed, duration, stagger, controller, camera, fault, odometry_only, out, record, report, json_out)


@cli_errors
def _sim(mission, arena, drones, seed, duration, stagger, controller, camera, fault, odometry_only, out, record, report, json_out):
    from imavctl.agent.controller_profile import load_controller_profile
    from imavctl.dsl.compiler import load_mission
    from imavctl.runtime.faults import parse_fault
    from imavctl.runtime.lockstep import SimOptions, run_simulation

    if camera not in ("geometric", "render"):
        raise UsageError(f"--camera must be 'geometric' or 'render', not {camera!r}")
    graph, arena_model = load_mission(mission, arena)
    if drones > len(arena_model.pads):
        raise UsageError(
            f"arena {arena_model.name!r} has {len(arena_model.pads)} take-off pads, --drones {drones} needs more",
            hint="add [[pads]] to the arena file or fly fewer drones",
        )
    profile = load_controller_profile(controller) if controller is not None else None
    faults = [parse_fault(spec, drones) for spec in fault]
    run_dir = out or Path("runs") / f"{graph.mission}-s{seed}-n{drones}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir.mkdir(parents=True, exist_ok=True)
    options = SimOptions(
        drones=drones,
        seed=seed,
        duration_s=duration,
        stagger_s=stagger,
        camera=camera,  # type: ignore[arg-type]
        faults=faults,
        controller_profile=profile,
        use_localization=not odometry_only,
        record_path=run_dir / "run.mcap" if record else None,
        mission_text=mission.read_text(encoding="utf-8", errors="replace"),
    )
    with Progress(
        TextColumn("[bold]sim[/bold] {task.description}"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
        TimeElapsedColumn(), console=stderr, transient=True, disable=not stderr.is_terminal,
    ) as bar:
        task = bar.add_task(graph.mission, total=1.0)

        def progress(now_s: float, limit_s: float) -> None:
            bar.update(task, completed=now_s, total=limit_s)

        result = run_simulation(graph, arena_model, options, progress)
    result.report["run_dir"] = str(run_dir)
    (run_dir / "report.json").write_text(json.dumps(result.report, indent=2, allow_nan=False) + "\n")
    if report:
        from imavctl.analysis.plots import make_report

        make_report(run_dir)
    if json_out:
        print(json.dumps(result.report, indent=2, allow_nan=False))
    else:
        stdout.print(summary_table(result.report))
        stdout.print(f"run directory: {run_dir}")
    if result.report.get("timed_out"):
        stderr.print("[yellow]warning[/yellow]: the safety timeout stopped the run before every drone landed")

