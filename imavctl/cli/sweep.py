"""``imavctl sweep``: drones x seeds x parameter values, on every core or a Dask cluster."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from imavctl.cli import common
from imavctl.cli.common import cli_errors, fmt_value, stderr, stdout


@cli_errors
def sweep(
    mission: Path = typer.Argument(..., help="The .imav mission file."),
    drones: str = typer.Option(
        "2..7", "--drones", help="Swarm sizes: a range 2..7 or a list 2,4,6."
    ),
    seeds: int = typer.Option(3, "--seeds", min=1, help="Seeds per combination (1..K)."),
    param: list[str] = typer.Option(
        [],
        "--param",
        help='NAME=V1,V2,...: a mission setting ("offline grace=5,20") or a config key path '
        '("planner.neighbour_radius_m=2.5,5"); repeat it: the full cross product runs.',
    ),
    jobs: int | None = typer.Option(
        None, "--jobs", min=1, help="Local worker processes (default: every core)."
    ),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        envvar="DASK_SCHEDULER_ADDRESS",
        help="Run on this Dask scheduler (tcp://HOST:8786) instead of local processes; "
        "needs pip install 'imavctl[cluster]'.",
    ),
    arena: common.ArenaOption = None,
    stagger: common.StaggerOption = 15.0,
    duration: common.DurationOption = None,
    max_waiting: float = typer.Option(
        0.05,
        "--max-waiting",
        min=0.0,
        max=1.0,
        help='Waiting fraction above which a size is too crowded (default 5 %: the paper\'s "almost with no interruptions").',
    ),
    out: Path = typer.Option(
        Path("runs/sweep"),
        "--out",
        help="Output directory (CSV, JSON, PNG; runs/ keeps finished runs: re-running skips them).",
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the sweep JSON on stdout."),
    realism: common.RealismOption = "real",
) -> None:
    """How many drones fit, and with which settings? Completion, waiting, conflicts and
    separation per parameter combination and swarm size."""
    from imavctl.analysis.sweep import parse_range, summarize, write_outputs
    from imavctl.dsl.compiler import compile_mission, load_mission
    from imavctl.errors import UsageError
    from imavctl.inputs import read_input_file
    from imavctl.runtime.run_options import require_pads
    from imavctl.runtime.sweep import make_tasks, resolve_params, run_sweep
    from imavctl.sim.realism import load_realism

    counts = parse_range(drones)
    profile = load_realism(realism)
    params = resolve_params(param)  # every name and config value checked before anything runs
    compiled = compile_mission(mission, arena_path=arena)
    if compiled.graph is None or compiled.arena is None or compiled.arena_file is None:
        load_mission(mission, arena)  # raises the located error of `sim`
        raise UsageError(f"{mission}: the mission could not be compiled")
    require_pads(compiled.arena, max(counts))
    arena_text = read_input_file(compiled.arena_file, "arena file").decode()
    tasks = make_tasks(
        compiled.source,
        arena_text,
        params,
        counts,
        seeds,
        stagger,
        duration,
        profile.model_dump_json(),
    )
    names = [n for n, _ in params]

    with Progress(
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs{task.description}"),
        TimeElapsedColumn(),
        console=stderr,
        transient=False,
        disable=not stderr.is_terminal,
    ) as bar:
        bar_id = bar.add_task("", total=len(tasks))
        printed = {"done": -1}

        def progress(done: int, total: int, skipped: int) -> None:
            note = f" ({skipped} already done, skipped)" if skipped else ""
            bar.update(bar_id, completed=done, total=total, description=note)
            if not stderr.is_terminal and done != printed["done"]:  # a pipe or a log: plain lines
                printed["done"] = done
                stderr.print(f"sweep: {done}/{total} runs done{note}", markup=False)

        runs, skipped = run_sweep(tasks, out, jobs, scheduler, progress)
    rows, recommendation = summarize(runs, max_waiting, names)
    paths = write_outputs(out, runs, rows, recommendation, names)
    failed = [r for r in runs if r["status"] != "ok"]
    if json_out:
        print(
            json.dumps(
                {
                    "parameters": names,
                    "realism": profile.name,
                    "runs": len(runs),
                    "skipped": skipped,
                    "failed": len(failed),
                    "summary": rows,
                    "recommendation": recommendation,
                    "files": [str(p) for p in paths],
                },
                indent=2,
                allow_nan=False,
            )
        )
        return
    title = f"sweep: {mission.name}, seeds 1..{seeds}, realism {profile.name}"
    table = Table(title=title)
    for col in (
        *names,
        "drones",
        "runs",
        "completion",
        "makespan s (q1-q3)",
        "waiting %",
        "conflicts/drone-min",
        "min sep m",
        "collisions",
        "timeouts",
        "failed",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            *(str(r[n]) for n in names),
            str(r["drones"]),
            str(r["runs"]),
            f"{r['completion_rate'] * 100:.0f} %",
            f"{fmt_value(r['median_makespan_s'], 0)} ({fmt_value(r['makespan_q1_s'], 0)}-{fmt_value(r['makespan_q3_s'], 0)})",
            fmt_value(None if r["waiting_fraction"] is None else 100 * r["waiting_fraction"], 1),
            fmt_value(r["conflicts_per_drone_minute"], 2),
            fmt_value(r["min_separation_m"], 2),
            str(r["collisions"]),
            str(r["timeouts"]),
            str(r["failed"]),
        )
    stdout.print(table)
    for r in failed:
        stdout.print(
            f"failed: {r['drones']} drones seed {r['seed']}: {r['error']}",
            markup=False,
        )
    stdout.print(f"{skipped} of {len(runs)} runs were already done in {out} (skipped)")
    stdout.print(
        f"recommended: [bold]{recommendation['drones']}[/bold] — {recommendation['reason']}"
    )
    stdout.print(f"rule: {recommendation['rule']}", markup=False)
    stdout.print("files: " + ", ".join(str(p) for p in paths))
