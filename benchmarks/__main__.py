"""``python -m benchmarks [--quick] [--json] [--only NAME ...] [--baseline DIR] [--camera-only]``:
run the benchmarks, print a table of rates and ratios with the targets (reporting, never
asserting), or one JSON document. ``--baseline DIR`` (a checkout of older code, e.g. ``git
worktree add /tmp/base COMMIT``) measures the start-up, sim and memory benchmarks of that tree
too, in the same run, with this harness: the table gets its figures next to ours (an A/B).
``--camera-only`` limits the sim benchmark to its camera-in-the-loop run."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from benchmarks import machine_info

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("startup", "inputs", "estimators", "camera", "planner", "zenoh", "sim", "memory")
# what --baseline measures again on the old tree (the others have no A/B)
BASELINE_NAMES = ("startup", "sim", "memory")

# (key, label, unit, target op, target value); None op: reported without a target
ROWS = [
    ("cli_help_s", "imavctl --help (fresh process)", "s", "<=", 0.3),
    ("cli_validate_s", "imavctl validate imav2013 (fresh process)", "s", "<=", 0.5),
    ("first_run_s", "first run after pip install -e . (fresh venv)", "s", "<=", 10.0),
    ("first_run_cached_s", "the same, run again", "s", None, None),
    ("first_run_cold_s", "first run, kernel cache cold (a source edited)", "s", None, None),
    ("install_s", "pip install -e . (fresh venv, clean copy)", "s", None, None),
    ("install_kernels_s", "its extra time (against IMAVCTL_BUILD_KERNELS=0)", "s", None, None),
    ("install_kernels_compile_s", "its kernel compile (the backend's own clock)", "s", None, None),
    ("validate_5mb_s", "imavctl validate, a 5 MB mission (fresh process)", "s", "<=", 10.0),
    ("sim_rtf.1", "sim 1 drone", "x real time", None, None),
    ("sim_rtf.3", "sim 3 drones", "x real time", None, None),
    ("sim_rtf.5", "sim 5 drones (one core)", "x real time", ">=", 50.0),
    ("sim_rtf.7", "sim 7 drones", "x real time", None, None),
    ("sim_rtf.15", "sim 15 drones", "x real time", None, None),
    ("sim_rtf.30", "sim 30 drones", "x real time", ">=", 10.0),
    ("sim_rtf_camera.3", "sim 3 drones, camera in the loop", "x real time", ">=", 2.0),
    ("roadmap_build_s", "roadmap build", "s", None, None),
    ("replan_ms_p50", "replan p50 (worst of 0-6 drones)", "ms", None, None),
    ("replan_ms_p99", "replan p99 (worst of 0-6 drones)", "ms", "<=", 5.0),
    ("ekf_step_us", "odometry EKF step", "us", None, None),
    ("localization_update_us", "localization correct, 3 markers", "us", None, None),
    ("marker_sensor_us_per_frame", "geometric marker sensor", "us/frame", None, None),
    ("render_ms_per_frame", "render 640x360", "ms/frame", None, None),
    ("detect_ms_per_frame", "ArUco detect", "ms/frame", None, None),
    ("zenoh_pose_latency_ms_p50", "Zenoh pose latency p50", "ms", None, None),
    ("zenoh_pose_latency_ms_p99", "Zenoh pose latency p99", "ms", "<=", 5.0),
    ("sim7_peak_rss_mb", "peak RSS, 7-drone sim", "MB", "<=", 226.0),
]
# the CPU-time twin of a row (robust on a shared machine), shown next to it
CPU_TWIN = {"sim_rtf": "sim_rtf_cpu", "sim_rtf_camera": "sim_rtf_camera_cpu"}
CPU_OF = {  # start-up rows: the process's CPU time next to the wall time
    "cli_help_s": "cli_help_cpu_s",
    "cli_validate_s": "cli_validate_cpu_s",
    "first_run_s": "first_run_cpu_s",
    "first_run_cold_s": "first_run_cold_cpu_s",
    "install_s": "install_cpu_s",
    "install_kernels_s": "install_kernels_cpu_s",
    "validate_5mb_s": "validate_5mb_cpu_s",
}
WALL_TWIN = {
    "ekf_step_us": "ekf_step_wall_us",
    "localization_update_us": "localization_update_wall_us",
    "marker_sensor_us_per_frame": "marker_sensor_wall_us_per_frame",
    "render_ms_per_frame": "render_wall_ms_per_frame",
    "detect_ms_per_frame": "detect_wall_ms_per_frame",
}


def lookup(doc: dict, dotted: str):
    value = doc
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


def verdict(value, op, target) -> str:
    if op is None:
        return ""
    if not isinstance(value, (int, float)):
        return "n/a"
    ok = value >= target if op == ">=" else value <= target
    return "pass" if ok else "miss"


def targets(doc: dict) -> list[dict]:
    out = []
    for key, label, unit, op, target in ROWS:
        if op is None:
            continue
        value = lookup(doc, key)
        entry = {
            "key": key,
            "label": label,
            "value": value,
            "target": f"{op} {target:g} {unit}",
            "result": verdict(value, op, target),
        }
        head = key.split(".")[0]
        if head in CPU_TWIN:
            cpu = lookup(doc, CPU_TWIN[head] + "." + key.split(".")[1])
            entry["value_cpu_time"] = cpu
            entry["result_cpu_time"] = verdict(cpu, op, target)
        out.append(entry)
    return out


def git_commit(tree: Path = ROOT) -> str | None:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                cwd=tree,
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        return None


def collect(
    names: list[str],
    quick: bool,
    log,
    duration_s: float | None = None,
    core: int | None = None,
    tree: Path = ROOT,
    camera_only: bool = False,
) -> dict:
    doc: dict = {
        "schema_version": 1,
        "quick": quick,
        "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(tree),
        "machine": machine_info(),
    }
    details: dict = {}
    timings: dict = {}
    for name in names:
        log(f"[benchmarks] {name} ...")
        t0 = time.perf_counter()
        try:
            if name == "startup":
                from benchmarks import bench_startup

                # the cold compile and a fresh install once, for this tree (minutes on a loaded
                # machine; the install uses pip's index as configured here)
                r = bench_startup.run(quick, tree=tree, first_run=tree == ROOT)
                details["startup_runs"] = r.pop("startup_runs")
                doc.update(r)
            elif name == "inputs":
                from benchmarks import bench_inputs

                doc.update(bench_inputs.run(quick))
            elif name == "estimators":
                from benchmarks import bench_estimators

                r = bench_estimators.run(quick)
                doc.update(r)
            elif name == "camera":
                from benchmarks import bench_camera

                r = bench_camera.run(quick)
                doc.update(r)
            elif name == "planner":
                from benchmarks import bench_planner

                r = bench_planner.run(quick)
                details["planner"] = r
                doc["roadmap_build_s"] = r["roadmap_build_s"]
                for q in ("p50", "p99"):
                    by_n = r[f"replan_ms_{q}"]
                    doc[f"replan_ms_{q}"] = max(by_n.values())
                    doc[f"replan_ms_{q}_by_other_drones"] = by_n
                    doc[f"mission_replan_ms_{q}"] = max(r[f"mission_replan_ms_{q}"].values())
            elif name == "zenoh":
                from benchmarks import bench_zenoh

                doc.update(bench_zenoh.run(quick))
            elif name == "sim":
                from benchmarks import bench_sim

                counts = () if camera_only else bench_sim.COUNTS
                r = bench_sim.run(quick, counts, duration_s=duration_s, core=core, tree=tree)
                details["sim_runs"] = r.pop("sim_runs")
                details["sim_camera_run"] = r.pop("sim_camera_run", None)
                doc.update(r)
                doc.setdefault("roadmap_build_s", r.get("sim_roadmap_build_s"))
            elif name == "memory":
                if "sim7_peak_rss_mb" in doc:
                    log("[benchmarks] memory: reusing the 7-drone run of the sim benchmark")
                else:
                    from benchmarks import bench_memory

                    r = bench_memory.run(quick, duration_s=duration_s, core=core, tree=tree)
                    details["sim7_memory_run"] = r.pop("sim7_memory_run")
                    doc.update(r)
        except Exception as exc:
            doc.setdefault("errors", {})[name] = f"{type(exc).__name__}: {exc}"
            log(f"[benchmarks] {name} failed: {type(exc).__name__}: {exc}")
        timings[name] = round(time.perf_counter() - t0, 1)
    doc["targets"] = targets(doc)
    doc["machine"]["load_avg_1min_end"] = round(__import__("os").getloadavg()[0], 2)
    doc["benchmark_wall_s"] = timings
    doc["details"] = details
    return doc


def fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
    return str(value)


def table_rows(doc: dict) -> list[tuple[str, str, str, str, str, str, str]]:
    """(metric, value, other clock, unit, target, result, baseline) for each row with a value."""
    base = doc.get("baseline")
    rows = []
    for key, label, unit, op, target in ROWS:
        value = lookup(doc, key)
        if value is None:
            continue  # not run (see --only) or failed (see errors)
        head = key.split(".")[0]
        other, base_text = "", ""
        if head in CPU_TWIN:
            cpu = lookup(doc, CPU_TWIN[head] + "." + key.split(".")[1])
            other = f"{fmt(cpu)} cpu"
            if op is not None:
                other += f" ({verdict(cpu, op, target)})"
        elif key in CPU_OF:
            other = f"{fmt(doc.get(CPU_OF[key]))} cpu"
        elif key in WALL_TWIN:
            other = f"{fmt(doc.get(WALL_TWIN[key]))} wall"
        if base is not None:
            old = lookup(base, key)
            if old is not None:
                base_text = fmt(old)
                if head in CPU_TWIN:
                    base_text += (
                        f" ({fmt(lookup(base, CPU_TWIN[head] + '.' + key.split('.')[1]))} cpu)"
                    )
                elif key in CPU_OF:
                    base_text += f" ({fmt(base.get(CPU_OF[key]))} cpu)"
        rows.append(
            (
                label,
                fmt(value),
                other,
                unit,
                f"{op} {target:g}" if op else "",
                verdict(value, op, target),
                base_text,
            )
        )
    return rows


def print_table(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    m = doc["machine"]
    table = Table(
        title=f"imavctl benchmarks{' (quick)' if doc['quick'] else ''} - {m['cpu_model']}, "
        f"{m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, load {m['load_avg_1min']}"
    )
    columns = ["metric", "value", "other clock", "unit", "target", "result"]
    if doc.get("baseline") is not None:
        columns.append(f"baseline {doc['baseline'].get('git_commit') or ''}".strip())
    for col in columns:
        table.add_column(
            col, justify="left" if col in ("metric", "unit", "target", "result") else "right"
        )
    for label, value, other, unit, target, res, base in table_rows(doc):
        style = {"pass": "green", "miss": "red"}.get(res, "")
        cells = [label, value, other, unit, target, f"[{style}]{res}[/{style}]" if style else res]
        table.add_row(*cells, *([base] if len(columns) == 7 else []))
    console = Console(width=max(110, Console().width))
    console.print(table)
    console.print(
        "sim: wall-clock RTF in a process pinned to one core; 'cpu' = sim time / process CPU time "
        "(what one dedicated core would give). Start-up: min wall of fresh processes, their CPU "
        "time next to it. Micro-benchmarks: process CPU time, wall next to it."
    )
    if doc.get("errors"):
        console.print(f"[red]errors: {doc['errors']}[/red]")
    if doc.get("baseline", {}).get("errors"):
        console.print(f"[red]baseline errors: {doc['baseline']['errors']}[/red]")


def markdown_table(doc: dict) -> str:
    """The figures as a Markdown table (for benchmarks/README.md), with the machine."""
    m = doc["machine"]
    base = doc.get("baseline")
    lines = [
        f"Machine: {m['cpu_model']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, "
        f"load average {m['load_avg_1min']} at start, {m.get('load_avg_1min_end')} at the end; "
        f"commit {doc.get('git_commit')}, {doc['started_utc']}{' (--quick)' if doc['quick'] else ''}"
        + (f"; baseline: commit {base.get('git_commit')}." if base else "."),
        "",
        "| metric | value | other clock | unit | target | result |"
        + (" baseline |" if base else ""),
        "|---|---:|---:|---|---|---|" + ("---:|" if base else ""),
    ]
    for label, value, other, unit, target, res, old in table_rows(doc):
        lines.append(
            f"| {label} | {value} | {other} | {unit} | {target} | {res} |"
            + (f" {old} |" if base else "")
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument(
        "--quick", action="store_true", help="short runs (about 3 minutes instead of 30)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    parser.add_argument(
        "--only",
        action="append",
        choices=NAMES,
        metavar="NAME",
        help=f"run only this benchmark (repeatable): {', '.join(NAMES)}",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated seconds per sim run (default 60, quick 20)",
    )
    parser.add_argument(
        "--markdown",
        metavar="JSON",
        default=None,
        help="print the Markdown results table of a saved --json output and exit",
    )
    parser.add_argument(
        "--core", type=int, default=None, help="core to pin sim runs to (default: the last one)"
    )
    parser.add_argument(
        "--baseline",
        metavar="DIR",
        type=Path,
        default=None,
        help="also measure start-up, sim and memory on this checkout of older code (A/B)",
    )
    parser.add_argument(
        "--camera-only",
        action="store_true",
        help="sim: only the camera-in-the-loop run (3 drones), not the geometric-sensor runs",
    )
    args = parser.parse_args(argv)
    if args.markdown:
        print(markdown_table(json.loads(Path(args.markdown).read_text())))
        return 0
    names = [n for n in NAMES if not args.only or n in args.only]

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    options = {"duration_s": args.duration, "core": args.core, "camera_only": args.camera_only}
    doc = collect(names, args.quick, log, **options)
    if args.baseline is not None:
        tree = args.baseline.resolve()
        log(f"[benchmarks] baseline {tree} ...")
        base_names = [n for n in names if n in BASELINE_NAMES]
        doc["baseline"] = collect(base_names, args.quick, log, tree=tree, **options)
        doc["baseline"]["tree"] = str(tree)
        doc["baseline"]["git_commit"] = git_commit(tree)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print_table(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
