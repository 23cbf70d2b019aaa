"""`imavctl validate MISSION`: compile a mission, print diagnostics like a compiler and a summary.

With ``--drones N [--seeds K]`` the mission is also flown in the lockstep simulator (geometric
marker sensor, no recording) on seeds 1..K in parallel worker processes: predicted completion,
makespan, waiting fraction, minimum separation and collisions per seed. Without ``--drones`` the
check stays static and never imports the simulator (the runtime is imported lazily).

Exit 0 valid (warnings allowed), 1 findings (errors, or a seed that collides or does not
complete), 2 usage or unreadable file.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from imavctl.cli import common, output_cache
from imavctl.cli.common import cli_errors, stderr, stdout
from imavctl.errors import UsageError

if TYPE_CHECKING:  # imported where used: a cached validate replays its output without them
    from imavctl.arena.model import Arena
    from imavctl.dsl.compiler import CompileResult
    from imavctl.dsl.summary import MissionSummary
    from imavctl.dsl.taskgraph import TaskGraph


SHOWN_PER_CODE = 20
"""Diagnostics of one code printed in full; the rest are counted in one line (``--json`` has them
all): 10,000 repeated settings are 20,000 warnings, and printing them took 9 s."""


def _print_diagnostics(result: CompileResult) -> None:
    from collections import Counter

    from rich.text import Text

    from imavctl.dsl.diagnostics import Diagnostic, render

    lines = (
        result.source.replace("\r\n", "\n").replace("\r", "\n").split("\n")
        if result.source
        else None
    )
    shown: Counter[str] = Counter()
    hidden: dict[str, list[Diagnostic]] = {}
    for d in result.diagnostics:
        shown[d.code] += 1
        if shown[d.code] > SHOWN_PER_CODE:
            hidden.setdefault(d.code, []).append(d)
            continue
        _head, _, rest = render(d, lines).partition("\n")
        styled = Text()
        styled.append(f"{d.location()}: ", style="bold")
        styled.append(f"{d.severity}[{d.code}]", style="bold red" if d.is_error else "bold yellow")
        styled.append(f": {d.message}", style="bold")
        stderr.print(styled)
        for line in rest.split("\n") if rest else []:
            if line.lstrip().startswith("help:"):
                style = "cyan"
            elif "^" in line and line.strip().startswith("|"):
                style = "bold red" if d.is_error else "bold yellow"
            else:
                style = ""
            stderr.print(Text(line, style=style))
        stderr.print()
    for code, omitted in hidden.items():
        kind = f"{omitted[0].severity}{'s' if len(omitted) > 1 else ''}"
        note = f"note: {len(omitted)} more {kind}[{code}] not shown, the first here (`--json` lists them all)"
        stderr.print(Text(f"{omitted[0].location()}: {note}"))


def _print_summary(summary: MissionSummary, result: CompileResult) -> None:
    from rich.table import Table
    from rich.text import Text

    from imavctl.dsl.summary import format_duration
    from imavctl.platform.ardrone import ARDRONE_BATTERY

    n_warn = len(result.warnings)
    title = Text()
    title.append("valid", style="bold green")
    title.append(f": mission '{summary.mission}' in arena '{summary.arena}'")
    if n_warn:
        title.append(f" ({n_warn} warning{'s' if n_warn > 1 else ''})", style="yellow")
    stdout.print(title)
    table = Table(show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    table.add_row("tasks", str(summary.tasks))
    table.add_row("waypoints", f"{summary.waypoints} ({summary.laps_waypoints} in laps)")
    laps_note = (
        f" (one lap of {summary.lap_length_m:.1f} m counted once)" if summary.laps_budget_s else ""
    )
    table.add_row("path length", f"{summary.path_length_m:.1f} m{laps_note}")
    if summary.laps_budget_s:
        table.add_row(
            "laps", f"{summary.laps} in a {format_duration(summary.laps_budget_s)} budget"
        )
    table.add_row(
        "estimated duration",
        f"{format_duration(summary.estimated_duration_s)} at {summary.cruise_speed_mps:g} m/s cruise speed",
    )
    if summary.per_drone_duration_s:
        per = ", ".join(
            f"{i + 1}: {format_duration(t)}" for i, t in enumerate(summary.per_drone_duration_s)
        )
        table.add_row("per drone", per)
    if summary.battery_usable_s is not None:
        table.add_row(
            "battery",
            f"{format_duration(ARDRONE_BATTERY.flight_time_s)} flight time, "
            f"{ARDRONE_BATTERY.reserve_fraction:.0%} reserve: "
            f"{format_duration(summary.battery_usable_s)} usable",
        )
    stdout.print(table)


def _predict_seed(
    graph: TaskGraph, arena: Arena, drones: int, seed: int, realism: Any = None
) -> dict:
    """One seed of the swarm prediction (in a worker process): the lockstep simulator with the
    geometric marker sensor and the ``realism`` profile (None: ideal), no recording; the figures
    validate reports."""
    from imavctl.jit import warm_up
    from imavctl.runtime.lockstep import SimOptions, run_simulation

    warm_up()
    options = SimOptions(drones=drones, seed=seed, camera="geometric", realism=realism)
    report = run_simulation(graph, arena, options).report
    per = report.get("per_drone", [])
    flying = sum(float(d.get("flight_time_s") or 0.0) for d in per)
    waiting = sum(float(d.get("time_waiting_s") or 0.0) for d in per)
    completed = (
        bool(report.get("all_missions_completed"))
        and not report.get("timed_out")
        and not any(d.get("stuck") for d in per)
    )
    return {
        "seed": seed,
        "completed": completed,
        "makespan_s": report.get("makespan_s"),
        "waiting_fraction": waiting / flying if flying > 0 else 0.0,
        "min_separation_m": report.get("min_separation_m"),
        "collisions": int(report.get("collisions") or 0)
        + int(report.get("drone_drone_collisions") or 0),
        "stuck": [e for d in per for e in (d.get("events") or []) if "stuck" in str(e).lower()][:3],
        "drift": drifted(per, min(graph.settings.tolerance.x_m, graph.settings.tolerance.y_m)),
    }


def drifted(per_drone: list[dict], tolerance_m: float) -> list[dict]:
    """The drones of a report's ``per_drone`` whose position estimate was ever farther from the
    truth (m) than ``tolerance_m`` (the mission's horizontal tolerance): where the swarm flew
    them (giving way, waiting, detours) the camera saw too few markers, which the knowledge
    replay (W507, W509), flying each drone alone along its plan, cannot see."""
    return [
        {"drone": d.get("id"), "localization_max_m": err, "tolerance_m": tolerance_m}
        for d in per_drone
        if (err := d.get("localization_max_m")) is not None and err > tolerance_m
    ]


def predict_swarm(
    graph: TaskGraph, arena: Arena, drones: int, seeds: int, realism: Any = None
) -> list[dict]:
    """Fly the mission with ``drones`` drones on seeds 1..``seeds`` in parallel worker processes
    (one per core at most) with the ``realism`` profile (None: ideal), with a progress bar on a
    terminal; results in seed order."""
    import os
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    workers = max(1, min(seeds, os.cpu_count() or 1))
    results: list[dict] = []
    with (
        Progress(
            TextColumn("[bold]predicting[/bold] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=stderr,
            transient=True,
            disable=not stderr.is_terminal,
        ) as bar,
        ProcessPoolExecutor(max_workers=workers) as pool,
    ):
        task = bar.add_task(f"{drones} drone(s), {seeds} seed(s)", total=seeds)
        futures = [
            pool.submit(_predict_seed, graph, arena, drones, seed, realism)
            for seed in range(1, seeds + 1)
        ]
        for future in as_completed(futures):
            results.append(future.result())
            bar.advance(task)
    return sorted(results, key=lambda r: r["seed"])


def _prediction_ok(results: list[dict]) -> bool:
    return all(r["completed"] and r["collisions"] == 0 for r in results)


def _print_prediction(results: list[dict], drones: int, realism: str = "ideal") -> None:
    from rich.table import Table
    from rich.text import Text

    from imavctl.dsl.summary import format_duration

    table = Table(
        title=f"swarm prediction: {drones} drone(s), simulator (geometric sensor, {realism})"
    )
    for name in ("seed", "completed", "makespan", "waiting", "min separation", "collisions"):
        table.add_column(name)
    for r in results:
        sep = r["min_separation_m"]
        table.add_row(
            str(r["seed"]),
            "yes" if r["completed"] else "[red]no[/red]",
            format_duration(r["makespan_s"]) if r["makespan_s"] is not None else "-",
            f"{r['waiting_fraction']:.0%}",
            f"{sep:.2f} m" if sep is not None else "-",
            str(r["collisions"]) if not r["collisions"] else f"[red]{r['collisions']}[/red]",
        )
    stdout.print(table)
    for r in results:
        for event in r["stuck"]:
            stdout.print(Text(f"seed {r['seed']}: {event}", style="yellow"))
        for d in r.get("drift", []):
            stdout.print(
                Text(
                    f"seed {r['seed']}: drone {d['drone']}'s position estimate was up to "
                    f"{d['localization_max_m']:.2f} m from the truth, more than the "
                    f"{d['tolerance_m']:g} m tolerance: its camera saw too few markers where "
                    "the simulator flew it (the swarm's waits, yields and detours, which the "
                    f"knowledge replay does not fly); trace it with `imavctl sim MISSION --drones "
                    f"{drones} --seed {r['seed']}`",
                    style="yellow",
                )
            )
    ok = _prediction_ok(results)
    stdout.print(
        Text(
            "predicted: every seed completes without collision"
            if ok
            else "predicted: some seed collides or does not complete",
            style="bold green" if ok else "bold red",
        )
    )


@cli_errors
def validate(
    mission: Path = typer.Argument(..., help="the .imav mission file", show_default=False),
    arena: common.ArenaOption = None,
    as_json: bool = typer.Option(
        False, "--json", help="print one JSON document (diagnostics, valid, summary)"
    ),
    emit: str | None = typer.Option(
        None, "--emit", help="'graph': print the compiled TaskGraph as JSON"
    ),
    drones: int | None = typer.Option(
        None,
        "--drones",
        min=1,
        max=64,
        help="also fly the mission with N drones in the fast simulator (swarm prediction)",
    ),
    seeds: int = typer.Option(
        3, "--seeds", min=1, max=64, help="with --drones: seeds 1..K, in parallel"
    ),
    realism: common.RealismOption = "real",
) -> None:
    """Check a mission: syntax, names, arena geometry, task order, what the drones can see,
    battery; with --drones N also predict the swarm in the simulator. Exit 0 valid, 1 findings
    (or a predicted collision or unfinished mission), 2 usage."""
    if emit is not None and emit != "graph":
        raise UsageError(f"unknown --emit value {emit!r}", hint="the only value is --emit graph")
    # the static check: replayed from the output cache when nothing it depends on changed
    from imavctl.bundled import resolve_mission_path

    mission_path = resolve_mission_path(mission)
    source = output_cache.file_digest(mission_path) if drones is None else None
    if source is None:  # a swarm prediction (not cached), or an unreadable file: the check says so
        code, _ = _validate(mission, arena, as_json, emit, drones, seeds, realism)
        raise typer.Exit(code)
    key = output_cache.context_key(
        "validate", str(mission), str(mission_path), str(arena), str(as_json), str(emit), source
    )
    entry = output_cache.lookup(key, arena, mission_path)
    if entry is not None:
        raise typer.Exit(output_cache.replay(entry))
    with output_cache.recording() as chunks:
        code, result = _validate(mission, arena, as_json, emit, drones, seeds, realism)
    # not when the arena was not found (the hint lists the arena files there are)
    if result.arena_file is not None and output_cache.file_digest(mission_path) == source:
        output_cache.store(key, chunks, code, result.arena_file, result.arena_name)
    raise typer.Exit(code)


def _validate(
    mission: Path,
    arena: Path | None,
    as_json: bool,
    emit: str | None,
    drones: int | None,
    seeds: int,
    realism: str,
) -> tuple[int, CompileResult]:
    """The check itself: (validate's exit code, what the compiler found)."""
    from rich.text import Text

    from imavctl.dsl.battery import per_drone_durations
    from imavctl.dsl.compiler import compile_mission
    from imavctl.dsl.summary import summarize
    from imavctl.platform.ardrone import ARDRONE_BATTERY

    result = compile_mission(mission, arena_path=arena)
    summary = (
        dataclasses.replace(
            summarize(result.graph, result.arena),
            per_drone_duration_s=per_drone_durations(result.graph, result.arena),
            battery_usable_s=ARDRONE_BATTERY.usable_s,
        )
        if result.valid and result.graph is not None and result.arena is not None
        else None
    )
    prediction: list[dict] | None = None
    if drones is not None and result.valid and result.graph is not None and result.arena:
        from imavctl.runtime.run_options import require_pads
        from imavctl.sim.realism import load_realism

        require_pads(result.arena, drones)

        profile = load_realism(realism)
        prediction = predict_swarm(result.graph, result.arena, drones, seeds, profile)
    if as_json:
        doc = {
            "file": result.file,
            "arena_file": str(result.arena_file) if result.arena_file else None,
            "valid": result.valid,
            "diagnostics": [d.to_dict() for d in result.diagnostics],
            "summary": summary.to_dict() if summary else None,
        }
        if drones is not None:
            doc["prediction"] = (
                {
                    "drones": drones,
                    "realism": profile.name,
                    "seeds": prediction,
                    "ok": _prediction_ok(prediction),
                }
                if prediction is not None
                else None
            )
        if emit == "graph":
            doc["graph"] = result.graph.model_dump(mode="json") if result.graph else None
        typer.echo(json.dumps(doc, indent=2, allow_nan=False))
    else:
        _print_diagnostics(result)
        if emit == "graph":
            if result.graph is not None:
                typer.echo(result.graph.model_dump_json(indent=2))
        elif summary is not None:
            _print_summary(summary, result)
        if prediction is not None and drones is not None:
            _print_prediction(prediction, drones, profile.name)
        if not result.valid:
            n = len(result.errors)
            stderr.print(
                Text(
                    f"{result.file}: {n} error{'s' if n != 1 else ''}, {len(result.warnings)} warning{'s' if len(result.warnings) != 1 else ''}",
                    style="bold red",
                )
            )
    ok = result.valid and (prediction is None or _prediction_ok(prediction))
    return (0 if ok else 1), result
