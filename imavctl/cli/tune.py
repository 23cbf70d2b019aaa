"""``imavctl tune``: choose the trajectory controller's saturations by optimization (casadi + IPOPT).

Writes a controller profile that ``sim`` and ``run`` accept with ``--controller`` and prints the
model's predictions (default vs tuned) next to every constraint. Results are cached by a SHA-256 of
the inputs, so a second run with the same inputs is instant.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.table import Table

from imavctl.cli import common
from imavctl.cli.common import cli_errors, fmt_value, stderr, stdout
from imavctl.errors import ImavError, SourceLocation, UsageError

DEFAULT_OUT = Path("tuned_controller.toml")


@cli_errors
def tune_command(
    arena: Path | None = typer.Option(
        None, "--arena", help="Arena TOML (its drone safety margin bounds the cross-track error)."
    ),
    mission: Path | None = typer.Option(
        None,
        "--mission",
        help="Tune on this mission's legs (default: the representative IMAV 2013 lap).",
    ),
    out: Path = typer.Option(
        DEFAULT_OUT, "--out", help="Where to write the tuned controller profile (TOML)."
    ),
    base: Path | None = typer.Option(
        None, "--base", help="Base controller profile (default: the packaged IMAV 2013 values)."
    ),
    json_out: bool = typer.Option(
        False, "--json", help="Print the result as JSON on stdout instead of tables."
    ),
    max_yaw_rate: float | None = typer.Option(
        None,
        "--max-yaw-rate",
        help="Yaw-rate limit in rad/s (default: from motion blur, 3 px / (564.4 px x 10 ms) = 0.53 rad/s).",
    ),
    max_speed: float | None = typer.Option(
        None,
        "--max-speed",
        help="Optical-flow speed limit in m/s (default 2.0, [ref §4.4]; lower it for a practical bound).",
    ),
    exposure: float | None = typer.Option(
        None, "--exposure", help="Camera exposure in s for the blur limits (default 0.010)."
    ),
    gains: bool = typer.Option(
        False,
        "--gains",
        help="Also tune the speed-loop PI gains (default: saturations + position kp).",
    ),
    no_cache: bool = typer.Option(
        False, "--no-cache", help="Solve even if a cached result exists (and do not store it)."
    ),
    cache_dir: Path | None = typer.Option(
        None,
        "--cache-dir",
        help="Cache directory (default: $IMAVCTL_CACHE_DIR/tune or ~/.cache/imavctl/tune).",
    ),
    sim_default: Path | None = typer.Option(
        None,
        "--sim-default",
        help="report.json (or run dir) of `imavctl sim` with the default profile: print simulated next to predicted.",
    ),
    sim_tuned: Path | None = typer.Option(
        None,
        "--sim-tuned",
        help="report.json (or run dir) of `imavctl sim` with the tuned profile (same mission and seed).",
    ),
    simulate: int = typer.Option(
        0,
        "--simulate",
        min=0,
        max=20,
        help="Also fly --mission in `sim` with the default and the tuned profile on seeds 1..K (one drone) and print simulated next to predicted.",
    ),
    realism: common.RealismOption = "real",
) -> None:
    """Tune the controller's saturations (and position gain) with IPOPT on the identified AR Drone model."""
    from imavctl.agent.controller_profile import load_controller_profile
    from imavctl.arena.model import load_arena
    from imavctl.extras import require

    require("casadi", "tune", "imavctl tune")  # a clear message without the [tune] extra
    from imavctl.tuning.api import build_spec, compare_with_simulation, tune, write_profile
    from imavctl.tuning.spec import DEFAULT_FREE, TuneConstraints

    _positive("--max-yaw-rate", max_yaw_rate)
    _positive("--max-speed", max_speed)
    _positive("--exposure", exposure)
    reports = (_read_report(sim_default), _read_report(sim_tuned))
    if simulate and mission is None:
        raise UsageError("--simulate needs --mission: the mission to fly with both profiles")
    realism_profile = None
    if simulate:
        from imavctl.sim.realism import load_realism

        realism_profile = load_realism(realism)
    base_profile = load_controller_profile(base)
    graph = arena_model = None
    if mission is not None:
        from imavctl.dsl.compiler import load_mission

        graph, arena_model = load_mission(mission, arena)
    elif arena is not None:
        arena_model = load_arena(arena)
    limits = {"flow_max_speed_mps": max_speed, "exposure_s": exposure}
    constraints = TuneConstraints.model_validate({k: v for k, v in limits.items() if v is not None})
    free = list(DEFAULT_FREE) + (["speed_kp", "speed_ki"] if gains else [])
    spec = build_spec(
        base_profile,
        arena=arena_model,
        graph=graph,
        mission_label=str(mission) if mission else None,
        max_yaw_rate_radps=max_yaw_rate,
        free=free,
        constraints=constraints,
    )
    result = tune(spec, cache_dir=cache_dir, use_cache=not no_cache)
    if not result.success:
        raise ImavError(
            f"IPOPT did not find a feasible tuning ({result.status})",
            SourceLocation(str(mission) if mission else "tune"),
            hint="the constraints may be contradictory (e.g. --max-speed below 0.3 m/s, the slowest allowed "
            "v_at_max); relax them or check the base profile",
        )
    write_profile(result.profile, out)
    simulated: tuple[dict, dict] | None = None
    if simulate:
        simulated = _simulate_both(
            graph,
            arena_model,
            base_profile,
            load_controller_profile(out),
            simulate,
            realism_profile,
        )
        reports = simulated
    comparison = compare_with_simulation(result.predicted_default, result.predicted_tuned, *reports)
    safety = None
    if simulated is not None:
        safety = {
            label: {
                k: r[k] for k in ("completed", "runs", "collisions", "min_obstacle_clearance_m")
            }
            for label, r in zip(("default", "tuned"), simulated)
        }
    if json_out:
        print(
            json.dumps(
                dict(
                    result.to_json(), out=str(out), comparison=comparison, simulated_safety=safety
                ),
                indent=2,
                allow_nan=False,
            )
        )
        return
    _render(result, out)
    if any(r is not None for r in reports):
        _render_comparison(comparison)
    if safety:
        for label, v in safety.items():
            stdout.print(
                f"simulated {label}: {v['completed']}/{v['runs']} missions completed, "
                f"{v['collisions']} collisions, minimum obstacle clearance {fmt_value(v['min_obstacle_clearance_m'])} m"
            )


def _simulate_both(
    graph, arena, default_profile, tuned_profile, seeds: int, realism=None
) -> tuple[dict, dict]:
    """Fly the mission with each profile on seeds 1..K with the ``realism`` profile (None:
    ideal); per_drone entries of all seeds pooled."""
    from imavctl.jit import prepare_kernels
    from imavctl.runtime.lockstep import SimOptions, run_simulation

    prepare_kernels(stderr)
    pooled = []
    for label, profile in (("default", default_profile), ("tuned", tuned_profile)):
        per_drone, collisions, clearance = [], 0, []
        for seed in range(1, seeds + 1):
            stderr.print(f"tune: flying the {label} profile, seed {seed}", highlight=False)
            report = run_simulation(
                graph,
                arena,
                SimOptions(drones=1, seed=seed, controller_profile=profile, realism=realism),
            ).report
            per_drone += report["per_drone"]
            collisions += report["collisions"]
            clearance += [
                d["min_obstacle_clearance_m"]
                for d in report["per_drone"]
                if d["min_obstacle_clearance_m"] is not None
            ]
        pooled.append(
            {
                "per_drone": per_drone,
                "collisions": collisions,
                "min_obstacle_clearance_m": min(clearance) if clearance else None,
                "completed": sum(1 for d in per_drone if d["mission_completed"]),
                "runs": len(per_drone),
            }
        )
    return pooled[0], pooled[1]


def _read_report(path: Path | None) -> dict | None:
    if path is None:
        return None
    file = path / "report.json" if path.is_dir() else path
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(
            f"cannot read sim report: {exc.strerror or exc}", SourceLocation(str(file))
        ) from None
    except ValueError as exc:
        raise UsageError(f"not a JSON sim report: {exc}", SourceLocation(str(file))) from None
    if not isinstance(data, dict) or not isinstance(data.get("per_drone"), list):
        raise UsageError(
            "not a sim report (no per_drone list)",
            SourceLocation(str(file)),
            hint="pass the report.json that `imavctl sim` writes in its run directory",
        )
    return data


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UsageError(f"{name} must be a positive number, not {value}")


def _render_comparison(rows: list[dict]) -> None:
    table = Table(title="Predicted (model) vs simulated (imavctl sim reports)")
    for col in ("metric", "pred def", "pred tuned", "pred chg", "sim def", "sim tuned", "sim chg"):
        table.add_column(col, justify="left" if col == "metric" else "right")
    for r in rows:

        def pct(v):
            return "-" if v is None else f"{100.0 * v:+.1f} %"

        table.add_row(
            r["metric"],
            fmt_value(r["predicted_default"]),
            fmt_value(r["predicted_tuned"]),
            pct(r["predicted_change"]),
            fmt_value(r["simulated_default"]),
            fmt_value(r["simulated_tuned"]),
            pct(r["simulated_change"]),
        )
    table.caption = "time: predicted legs time vs simulated mission completion time (same legs plus take-off and landing)"
    stdout.print(table)


def _pct(before: float, after: float) -> str:
    if not before:
        return "-"
    return f"{100.0 * (after - before) / before:+.1f} %"


def _render(result, out: Path) -> None:
    from imavctl.tuning.spec import TUNABLE

    if result.cached:
        stderr.print(f"[green]cache hit[/green] ({result.key[:16]}): no solve, {result.cache_path}")
    else:
        stderr.print(
            f"solved cold in {result.solve_time_s:.2f} s ({result.iterations} IPOPT iterations, {result.status})"
        )
    params = Table(title="Tuned parameters")
    for col in ("parameter", "default", "tuned", "change"):
        params.add_column(col, justify="left" if col == "parameter" else "right")
    for name, tuned in result.tuned_values.items():
        section, key, _, _ = TUNABLE[name]
        before = result.default_values[name]
        params.add_row(
            f"{section}.{key}", fmt_value(before, 4), fmt_value(tuned, 4), _pct(before, tuned)
        )
    sat = result.profile["saturations"]
    params.add_row(
        "saturations.vxy_max_mps (= v_at + v_ct)", "-", fmt_value(sat["vxy_max_mps"], 4), ""
    )
    stdout.print(params)

    d, t = result.predicted_default, result.predicted_tuned
    perf = Table(title=f"Predicted by the model ({result.spec['legs_source']})")
    for col in ("metric", "default", "tuned", "change"):
        perf.add_column(col, justify="left" if col == "metric" else "right")
    rows: list[tuple[str, str | None, int]] = [
        ("legs / lap time s", "legs_time_s", 2),
        ("mean leg time s", None, 2),
        ("offset-leg time s", "offset_leg_time_s", 2),
        ("RMS cross-track m (legs)", "rms_cross_track_m", 4),
        ("RMS cross-track m (offset leg)", "offset_leg_rms_cross_track_m", 4),
        ("peak cross-track m (all, incl. offset)", "peak_cross_track_m", 3),
        ("peak cross-track m (legs, corners)", "peak_cross_track_legs_m", 3),
        ("peak speed m/s", "peak_speed_mps", 3),
        ("peak tilt rad", "peak_tilt_rad", 3),
        ("peak yaw rate rad/s", "peak_yaw_rate_radps", 3),
    ]
    for label, metric, digits in rows:
        if metric is None:
            a = sum(d["leg_times_s"]) / max(1, len(d["leg_times_s"]))
            b = sum(t["leg_times_s"]) / max(1, len(t["leg_times_s"]))
        else:
            a, b = d[metric], t[metric]
        perf.add_row(label, fmt_value(a, digits), fmt_value(b, digits), _pct(a, b))
    stdout.print(perf)

    cons = Table(
        title="Constraints (margin = limit - value of the tuned profile; red: the default violates it)"
    )
    for col in ("constraint", "limit", "default", "tuned", "margin", "ok"):
        cons.add_column(col, justify="left" if col == "constraint" else "right")
    for row_d, row_t in zip(d["constraints"], t["constraints"]):
        ok = row_t["margin"] >= -1e-6
        default_text = (
            fmt_value(row_d["value"])
            if row_d["margin"] >= -1e-6
            else f"[red]{fmt_value(row_d['value'])}[/red]"
        )
        cons.add_row(
            f"{row_t['name']} [{row_t['unit']}]",
            fmt_value(row_t["limit"]),
            default_text,
            fmt_value(row_t["value"]),
            fmt_value(row_t["margin"]),
            "[green]yes[/green]" if ok else "[red]NO[/red]",
        )
    stdout.print(cons)
    stdout.print(
        f"wrote {out} (name {result.profile['name']!r}); fly it with "
        f"`imavctl sim MISSION --controller {out}`"
    )
