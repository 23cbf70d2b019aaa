"""``imavctl sweep``: the paper's Sec. 4 swarm-size study over seeds, on every core."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.table import Table

from imavctl.cli.common import cli_errors, stderr, stdout


def sweep(
    mission: Path = typer.Argument(..., help="The .imav mission file."),
    drones: str = typer.Option(
        "2..7", "--drones", help="Swarm sizes: a range 2..7 or a list 2,4,6."
    ),
    seeds: int = typer.Option(3, "--seeds", min=1, help="Seeds per swarm size (1..K)."),
    jobs: int | None = typer.Option(
        None, "--jobs", min=1, help="Worker processes (default: every core)."
    ),
    arena: Path | None = typer.Option(
        None, "--arena", help="Arena TOML (default: from the mission header)."
    ),
    stagger: float = typer.Option(15.0, "--stagger", min=0.0, help="Seconds between launches."),
    max_waiting: float = typer.Option(
        0.05,
        "--max-waiting",
        min=0.0,
        max=1.0,
        help='Waiting fraction above which a size is too crowded (default 5 %: the paper\'s "almost with no interruptions").',
    ),
    out: Path = typer.Option(
        Path("runs/sweep"), "--out", help="Output directory (CSV, JSON, PNG)."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the sweep JSON on stdout."),
) -> None:
    """How many drones fit? Completion, waiting, conflicts and separation per swarm size."""
    _sweep(mission, drones, seeds, jobs, arena, stagger, max_waiting, out, json_out)


@cli_errors
def _sweep(mission, drones, seeds, jobs, arena, stagger, max_waiting, out, json_out):
    from imavctl.analysis.sweep import parse_range, summarize, write_outputs
    from imavctl.dsl.compiler import load_mission
    from imavctl.runtime.sweep import run_sweep

    counts = parse_range(drones)
    _, arena_model = load_mission(mission, arena)  # fail fast on a bad mission, before forking
    if max(counts) > len(arena_model.pads):
        from imavctl.errors import UsageError

        raise UsageError(
            f"the arena has {len(arena_model.pads)} pads; --drones {drones} needs {max(counts)}"
        )

    def progress(done: int, total: int, running: dict[str, float]) -> None:
        within = ", ".join(f"{name} {share * 100:.0f} %" for name, share in sorted(running.items()))
        stderr.print(
            f"sweep: {done}/{total} runs done" + (f"; running: {within}" if within else ""),
            highlight=False,
            markup=False,
        )

    runs = run_sweep(mission, arena, counts, seeds, jobs, stagger, progress)
    rows, recommendation = summarize(runs, max_waiting)
    paths = write_outputs(out, runs, rows, recommendation)
    if json_out:
        print(
            json.dumps(
                {
                    "summary": rows,
                    "recommendation": recommendation,
                    "files": [str(p) for p in paths],
                },
                indent=2,
            )
        )
        return
    table = Table(title=f"swarm size sweep: {mission.name}, seeds 1..{seeds}")
    for col in (
        "drones",
        "completion",
        "median makespan s",
        "waiting %",
        "conflicts/drone-min",
        "min sep m",
        "collisions",
        "timeouts",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            str(r["drones"]),
            f"{r['completion_rate'] * 100:.0f} %",
            _f(r["median_makespan_s"], 0),
            _f(None if r["waiting_fraction"] is None else 100 * r["waiting_fraction"], 1),
            _f(r["conflicts_per_drone_minute"], 2),
            _f(r["min_separation_m"], 2),
            str(r["collisions"]),
            str(r["timeouts"]),
        )
    stdout.print(table)
    stdout.print(
        f"recommended: [bold]{recommendation['drones']}[/bold] — {recommendation['reason']}"
    )
    stdout.print("files: " + ", ".join(str(p) for p in paths))


def _f(value, digits):
    return (
        "-"
        if value is None or (isinstance(value, float) and not math.isfinite(value))
        else f"{value:.{digits}f}"
    )
