"""Table 1 of the paper for one run, in the terminal (rich) and in ``report.md``, plus the plots.

Metrics come from ``report.json`` when the runtime wrote one; otherwise they are recomputed from
``run.mcap`` by ``analysis.log_metrics.recompute_metrics`` (the same tracking samples; the phases
each figure covers are in the docstring of ``imavctl.analysis.metrics``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from rich.markup import escape
from rich.table import Table

from imavctl.analysis import plots
from imavctl.analysis.log_metrics import recompute_metrics
from imavctl.record.reader import RunData, read_run

PLOTS_DIR = "plots"
TABLE_CAPTION = (
    "RMS; tracking errors (estimate vs reference, as the paper's Table 1) from the first task "
    "after take-off, once settled at its height, until landing starts; estimates vs truth "
    "while airborne"
)

# (key in report.json per_drone, row label, decimals; -1 = yes/no)
TABLE1_ROWS: tuple[tuple[str, str, int], ...] = (
    ("rms_cross_track_m", "e_ct [m]", 4),
    ("rms_horizontal_m", "horiz_ct [m]", 4),
    ("rms_vertical_m", "vert_ct [m]", 4),
    ("rms_yaw_deg", "yaw_error [deg]", 2),
    ("localization_rms_m", "localization vs truth [m]", 4),
    ("localization_yaw_rms_deg", "localization yaw vs truth [deg]", 2),
    ("odometry_rms_m", "odometry vs truth [m]", 4),
)
OUTCOME_ROWS: tuple[tuple[str, str, int], ...] = (
    ("mission_completed", "mission completed", -1),
    ("completion_time_s", "completion time [s]", 1),
    ("time_waiting_s", "time waiting [s]", 1),
    ("conflicts", "conflicts", 0),
    ("replans", "replans", 0),
    ("min_obstacle_clearance_m", "min obstacle clearance [m]", 3),
    ("poles_mapped", "unknown poles mapped", -1),
    ("pole_error_mean_m", "mapped pole error, mean [m]", 3),
    ("collisions", "collisions", 0),
)


def _pole_summary(poles: Any) -> dict[str, Any]:
    """ "k/n" unknown poles with an estimate and their mean error, from report.json's unknown_poles."""
    if not isinstance(poles, list) or not poles:
        return {}
    errors = [
        p["error_m"]
        for p in poles
        if isinstance(p, dict) and isinstance(p.get("error_m"), (int, float))
    ]
    return {
        "poles_mapped": f"{len(errors)}/{len(poles)}",
        "pole_error_mean_m": sum(errors) / len(errors) if errors else None,
    }


def _report_rows(
    report: dict[str, Any], recomputed: dict[Any, dict[str, Any]]
) -> list[dict[str, Any]]:
    """report.json's per-drone entries as table rows, ``recomputed`` filling what they lack."""
    rows = []
    for entry in report.get("per_drone") or []:
        if not isinstance(entry, dict) or "id" not in entry:
            continue
        row = dict(recomputed.get(entry["id"], {}))
        row.update({k: v for k, v in entry.items() if v is not None})
        row.update(_pole_summary(entry.get("unknown_poles")))
        rows.append(row)
    return rows


def run_metrics(run: RunData) -> tuple[dict[str, Any], list[dict[str, Any]], str]:
    """(run summary, per-drone rows, source) with source "report.json" or "run.mcap"."""
    recomputed = {row["id"]: row for row in recompute_metrics(run)}
    if run.report and isinstance(run.report.get("per_drone"), list):
        summary = {k: v for k, v in run.report.items() if k != "per_drone"}
        return summary, _report_rows(run.report, recomputed), "report.json"
    summary = {
        "mission": run.metadata.get("mission", ""),
        "arena": run.arena_name,
        "seed": run.metadata.get("seed", ""),
        "drones": len(run.drone_ids),
    }
    return summary, list(recomputed.values()), "run.mcap"


def fmt(value: Any, decimals: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if decimals < 0 or isinstance(value, bool):
        return "yes" if value is True else "no" if value is False else str(value)
    if isinstance(value, (int, float)):
        return f"{value:.{decimals}f}" if decimals else f"{round(value):d}"
    return str(value)


def _table_cells(per_drone: list[dict[str, Any]], rows) -> list[tuple[str, list[str]]]:
    return [(label, [fmt(entry.get(key), dec) for entry in per_drone]) for key, label, dec in rows]


def render_table(summary: dict[str, Any], per_drone: list[dict[str, Any]], source: str) -> Table:
    """Table 1 (RMS errors) and the mission outcome, drones as columns like the paper."""
    table = Table(
        title=f"Flight performance ({summary.get('mission') or 'run'}; from {source})",
        caption=TABLE_CAPTION,
    )
    table.add_column("metric")
    for entry in per_drone:
        table.add_column(f"drone{entry['id']}", justify="right")
    for label, cells in _table_cells(per_drone, TABLE1_ROWS):
        table.add_row(escape(label), *cells)
    table.add_section()
    for label, cells in _table_cells(per_drone, OUTCOME_ROWS):
        table.add_row(escape(label), *cells)
    return table


def _md_table(per_drone: list[dict[str, Any]], rows) -> list[str]:
    lines = [
        "| metric | " + " | ".join(f"drone{e['id']}" for e in per_drone) + " |",
        "|---|" + "---:|" * len(per_drone),
    ]
    lines += [
        f"| {label} | " + " | ".join(cells) + " |" for label, cells in _table_cells(per_drone, rows)
    ]
    return lines


def write_markdown(
    path: Path,
    run: RunData,
    summary: dict[str, Any],
    per_drone: list[dict[str, Any]],
    source: str,
    images: list[Path],
) -> Path:
    lines = [f"# Run report: {summary.get('mission') or run.path.name}", ""]
    facts = (
        ("arena", summary.get("arena") or run.arena_name),
        ("seed", summary.get("seed")),
        ("drones", summary.get("drones", len(run.drone_ids))),
        ("simulated time [s]", fmt(summary.get("sim_time_s"), 1)),
        ("wall time [s]", fmt(summary.get("wall_time_s"), 1)),
        ("real-time factor", fmt(summary.get("real_time_factor"), 1)),
        ("collisions", summary.get("collisions")),
        ("minimum separation [m]", fmt(summary.get("min_separation_m"), 3)),
    )
    lines += [f"- {name}: {value}" for name, value in facts if value not in (None, "", "–")]
    if run.truncated:
        lines.append("- run.mcap is unfinished (the run was killed?): plots show what was readable")
    lines += [f"- metrics from: {source}", "", "## Table 1: trajectory following (RMS)", ""]
    lines += _md_table(per_drone, TABLE1_ROWS)
    lines += [
        "",
        "Tracking errors are the estimate against the controller reference (as the paper, which",
        "had no ground truth), from the first task after take-off, once the drone has settled",
        "within 5 cm of its reference height, until landing starts (the climb from the take-off",
        "height is not scored); localization and odometry rows compare the estimates with",
        "ground truth over the whole time airborne.",
        "",
        "## Mission outcome",
        "",
    ]
    lines += _md_table(per_drone, OUTCOME_ROWS)
    lines += ["", "## Plots", ""]
    for image in images:
        if image.suffix == ".png":
            rel = image.relative_to(path.parent).as_posix()
            lines += [
                f"### {image.stem.replace('_', ' ')}",
                "",
                f"![{image.stem}]({rel}) ([svg]({rel[:-4]}.svg))",
                "",
            ]
    path.write_text("\n".join(lines) + "\n")
    return path


def make_report(
    run_dir: Path, drone_id: int | None = None, run: RunData | None = None
) -> list[Path]:
    """Write ``plots/*.png|svg`` and ``report.md`` into the run directory; returns the paths.

    ``drone_id`` picks the drone of the localization figure (default: the first one);
    ``run`` skips re-reading the MCAP when the caller already has it.
    """
    run = run if run is not None else read_run(run_dir)
    out = run.path / PLOTS_DIR
    written: list[Path] = []
    focus = drone_id if drone_id is not None else (run.drone_ids[0] if run.drone_ids else None)
    written += plots.plot_overview(run, out / "overview", estimates_of=focus)
    if focus is not None:
        written += plots.plot_localization(run, focus, out / f"localization_drone{focus}")
    for i in run.drone_ids:
        written += plots.plot_timeseries(run, i, out / f"tracking_drone{i}")
    summary, per_drone, source = run_metrics(run)
    written.append(write_markdown(run.path / "report.md", run, summary, per_drone, source, written))
    return written


def table_from_report(report: dict[str, Any]) -> Table:
    """Table 1 + outcome straight from a report.json document (what `sim` prints at the end)."""
    return render_table(report, _report_rows(report, {}), "report.json")


def report_table(run_dir: Path, run: RunData | None = None) -> Table:
    """The rich Table 1 of a run (for `imavctl report` and `sim --report`)."""
    return render_table(*run_metrics(run if run is not None else read_run(run_dir)))
