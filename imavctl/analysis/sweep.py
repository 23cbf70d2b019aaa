"""The tables of ``imavctl sweep``: the paper's Sec. 4 study (how many drones fit the arena?)
over N = a..b drones, K seeds and any parameter values.

One row per run (its parameters, drones, seed and every report.json metric); per parameter
combination and N: completion rate, makespan (median and quartiles), fraction of drone flight
time spent waiting, conflicts per drone-minute, minimum separation, collisions. The recommended N
of a combination is the largest whose runs all complete without a collision or a failure and
whose waiting fraction stays under a threshold (the paper: "the robotic agents tend to execute
their individual missions almost with no interruptions"; optimum 5); the recommended combination
is the one with the largest such N, ties going to the shortest median makespan.
"""

from __future__ import annotations

import csv
import json
import math
import re
import statistics
from pathlib import Path
from typing import Any

from imavctl.errors import UsageError


def parse_range(text: str) -> list[int]:
    """'2..7' -> [2, 3, 4, 5, 6, 7]; '3' -> [3]; '2,4,6' -> [2, 4, 6]."""
    try:
        if ".." in text:
            a, b = (int(v) for v in text.split("..", 1))
            values = list(range(a, b + 1))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(
            f"--drones {text!r}: expected a range like 2..7 or a list like 2,4,6"
        ) from None
    if not values or min(values) < 1:
        raise UsageError(f"--drones {text!r}: drone counts must be >= 1 and the range not empty")
    return values


RULE = (
    "the largest size whose runs all completed without a collision while waiting at most "
    "{threshold:.0f} % of their flight time"
)
COMBINATION_RULE = (
    "; across parameter values: the combination with the largest such size, ties to the "
    "shortest median makespan"
)
# report.json figures that are not results of the run (or are its inputs): not in the table,
# which then depends on nothing but the run's inputs (the same on one worker or many)
_NOT_METRICS = {"schema_version", "seed", "drones", "wall_time_s", "real_time_factor"}
_PER_DRONE_NOT_METRICS = {"id", "launch_time_s"}


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not (
        isinstance(value, float) and not math.isfinite(value)
    )


def run_row(
    drones: int,
    seed: int,
    report: dict,
    params: dict[str, str] | None = None,
    run_key: str = "",
) -> dict:
    """One run of the sweep (a row of sweep_runs.csv) from its report.json document: its
    parameters, the swarm totals, every scalar report metric and the per-drone metrics'
    means (``mean_<name>``); wall-clock figures are left out."""
    per_drone = report["per_drone"]
    row: dict[str, Any] = dict(params or {})
    row |= {
        "drones": drones,
        "seed": seed,
        "status": "ok",
        "completed": sum(1 for d in per_drone if d["mission_completed"]),
        "all_completed": report["all_missions_completed"],
        "makespan_s": report["makespan_s"],
        "flight_time_s": sum(d.get("flight_time_s") or 0.0 for d in per_drone),
        "waiting_s": sum(d.get("time_waiting_s") or 0.0 for d in per_drone),
        "conflicts": sum(d.get("conflicts") or 0 for d in per_drone),
        "min_separation_m": report["min_separation_m"],
        "collisions": report["collisions"],
        "timed_out": report["timed_out"],
        "sim_time_s": report["sim_time_s"],
    }
    for key, value in report.items():
        if key not in row and key not in _NOT_METRICS and (_number(value) or value is None):
            row[key] = value
    names = [
        k
        for k, v in (per_drone[0].items() if per_drone else ())
        if k not in _PER_DRONE_NOT_METRICS and _number(v) and not isinstance(v, bool)
    ]
    for name in names:
        values = [d[name] for d in per_drone if _number(d.get(name))]
        row[f"mean_{name}"] = sum(values) / len(values) if values else None
    row["error"] = ""
    row["run_key"] = run_key
    return row


def failed_row(drones: int, seed: int, params: dict[str, str], run_key: str, error: str) -> dict:
    """A run that raised: recorded with its error, no metrics."""
    return {
        **params,
        "drones": drones,
        "seed": seed,
        "status": "failed",
        "error": error,
        "run_key": run_key,
    }


def _quartiles(values: list[float]) -> tuple[float | None, float | None, float | None]:
    """(first quartile, median, third quartile); None without values."""
    if not values:
        return None, None, None
    if len(values) == 1:
        return values[0], values[0], values[0]
    q1, q2, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, q2, q3


def _size_row(n: int, group: list[dict], failed: int) -> dict:
    flight = sum(r["flight_time_s"] for r in group)
    makespans = [r["makespan_s"] for r in group if r.get("makespan_s") is not None]
    seps = [r["min_separation_m"] for r in group if r.get("min_separation_m") is not None]
    waits = [r["waiting_s"] / r["flight_time_s"] for r in group if r["flight_time_s"] > 0]
    q1, median, q3 = _quartiles(makespans)
    w1, _, w3 = _quartiles(waits)
    return {
        "drones": n,
        "runs": len(group) + failed,
        "failed": failed,
        "completion_rate": sum(r["completed"] for r in group) / (n * len(group)) if group else 0.0,
        "median_makespan_s": median,
        "makespan_q1_s": q1,
        "makespan_q3_s": q3,
        "waiting_fraction": (sum(r["waiting_s"] for r in group) / flight) if flight > 0 else None,
        "waiting_fraction_q1": w1,
        "waiting_fraction_q3": w3,
        "conflicts_per_drone_minute": (sum(r["conflicts"] for r in group) / (flight / 60.0))
        if flight > 0
        else None,
        "median_min_separation_m": statistics.median(seps) if seps else None,
        "min_separation_m": min(seps) if seps else None,
        "collisions": sum(r["collisions"] for r in group),
        "timeouts": sum(1 for r in group if r["timed_out"]),
    }


def _recommend(rows: list[dict], max_waiting_fraction: float) -> dict:
    ok = [
        row
        for row in rows
        if row["completion_rate"] == 1.0
        and row["failed"] == 0
        and row["collisions"] == 0
        and row["waiting_fraction"] is not None
        and row["waiting_fraction"] <= max_waiting_fraction
    ]
    if not ok:
        return {
            "drones": None,
            "reason": "no swarm size met the criteria (all complete, no collision or failed run, "
            "waiting under the threshold)",
        }
    best = max(ok, key=lambda row: row["drones"])
    reason = (
        f"{best['drones']} drones is the largest swarm whose runs all completed without a "
        f"collision while waiting {best['waiting_fraction'] * 100:.1f} % of their flight time "
        f"(threshold {max_waiting_fraction * 100:.0f} %)"
    )
    bigger = [row for row in rows if row["drones"] > best["drones"]]
    if bigger:
        nxt = bigger[0]
        why = []
        if nxt["failed"]:
            why.append(f"{nxt['failed']} failed runs")
        if nxt["completion_rate"] < 1.0:
            why.append(f"completion {nxt['completion_rate'] * 100:.0f} %")
        if nxt["collisions"]:
            why.append(f"{nxt['collisions']} collisions")
        if nxt["waiting_fraction"] is not None and nxt["waiting_fraction"] > max_waiting_fraction:
            why.append(f"waiting {nxt['waiting_fraction'] * 100:.1f} %")
        reason += f"; with {nxt['drones']}: " + ", ".join(why)
    else:
        reason += (
            f"; {best['drones']} is the largest size tried, so a larger swarm may fit too "
            "(sweep further to find the limit)"
        )
    return {
        "drones": best["drones"],
        "reason": reason,
        "largest_tried": not bigger,
        "median_makespan_s": best["median_makespan_s"],
    }


def summarize(
    runs: list[dict], max_waiting_fraction: float, param_names: list[str] | None = None
) -> tuple[list[dict], dict]:
    """The aggregate table (one row per parameter combination and swarm size, in the order the
    combinations first appear) and the recommendation with its rule and reason."""
    names = param_names or []
    combos: dict[tuple[str, ...], list[dict]] = {}  # in the order they first appear
    for r in runs:
        combos.setdefault(tuple(str(r[n]) for n in names), []).append(r)
    rows: list[dict] = []
    per_combination = []
    for combo, mine in combos.items():
        params = dict(zip(names, combo, strict=True))
        sizes = []
        for n in sorted({r["drones"] for r in mine}):
            group = [r for r in mine if r["drones"] == n]
            ok = [r for r in group if r.get("status", "ok") == "ok"]
            sizes.append(params | _size_row(n, ok, len(group) - len(ok)))
        rows.extend(sizes)
        per_combination.append({"params": params} | _recommend(sizes, max_waiting_fraction))
    found = [c for c in per_combination if c["drones"] is not None]
    if found:
        best = max(
            found,
            key=lambda c: (c["drones"], -(c.get("median_makespan_s") or math.inf)),
        )
    else:
        best = per_combination[0] if per_combination else {"drones": None, "params": {}}
        best = dict(best) | {
            "reason": "no swarm size met the criteria for any parameter values (all complete, "
            "no collision or failed run, waiting under the threshold)"
            if names
            else best.get("reason", "no runs")
        }
    recommendation = dict(best)
    if names and best["drones"] is not None:
        values = ", ".join(f"{k}={v}" for k, v in best["params"].items())
        recommendation["reason"] = f"with {values}: " + recommendation["reason"]
    recommendation["rule"] = RULE.format(threshold=max_waiting_fraction * 100) + (
        COMBINATION_RULE if names else ""
    )
    recommendation["max_waiting_fraction"] = max_waiting_fraction
    if names:
        recommendation["per_combination"] = per_combination
    return rows, recommendation


def _write_csv(path: Path, data: list[dict]) -> Path:
    fields: dict[str, None] = {}
    for row in data:
        fields |= dict.fromkeys(row)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(fields), restval="")
        writer.writeheader()
        writer.writerows(data)
    return path


def write_outputs(
    out_dir: Path,
    runs: list[dict],
    rows: list[dict],
    recommendation: dict,
    param_names: list[str] | None = None,
) -> list[Path]:
    """sweep_runs.csv/.json (one row per run), sweep.csv (the aggregate), sweep.json (all of
    it and the recommendation), sweep.png and sweep_<param>.png (one plot per parameter)."""
    names = param_names or []
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [
        _write_csv(out_dir / "sweep_runs.csv", runs),
        _write_csv(out_dir / "sweep.csv", rows),
    ]
    documents = (
        ("sweep_runs.json", {"runs": runs}),
        (
            "sweep.json",
            {
                "parameters": names,
                "summary": rows,
                "runs": runs,
                "recommendation": recommendation,
            },
        ),
    )
    for name, doc in documents:
        path = out_dir / name
        path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        paths.append(path)
    best = recommendation.get("params") or {}
    main_rows = [r for r in rows if all(str(r[k]) == str(v) for k, v in best.items())]
    if main_rows:
        paths.append(_plot(out_dir / "sweep.png", main_rows, recommendation))
    for name in names:
        others = {k: v for k, v in best.items() if k != name}
        sliced = [r for r in rows if all(str(r[k]) == str(v) for k, v in others.items())]
        if sliced:
            slug = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
            paths.append(_plot_param(out_dir / f"sweep_{slug}.png", name, sliced, recommendation))
    return paths


def _figure(makespan_title: str) -> tuple[Any, Any]:
    """The sweep figure: waiting, conflicts and makespan panels against the swarm size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    axes[0].set(xlabel="drones", ylabel="% of flight time waiting", title="time spent waiting")
    axes[1].set(xlabel="drones", ylabel="conflicts / drone-minute", title="conflicts")
    axes[2].set(xlabel="drones", ylabel="s", title=makespan_title)
    return fig, axes


def _finish(fig: Any, axes: Any, sizes: list[int], path: Path, recommendation: dict) -> Path:
    """Whole-drone ticks and a grid on every panel, the rule as the footer; written and closed."""
    import matplotlib.pyplot as plt

    for ax in axes:
        ax.set_xticks(sizes)  # swarm sizes are whole drones
        ax.set_xlim(min(sizes) - 0.5, max(sizes) + 0.5)
        ax.grid(True, linewidth=0.3, alpha=0.5)
    rule = recommendation.get("rule") or ""
    fig.text(0.5, 0.015, f"rule: {rule}", ha="center", fontsize=8, color="0.3")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


def _plot_param(path: Path, name: str, rows: list[dict], recommendation: dict) -> Path:
    """Waiting, conflicts and makespan (median, quartile bars) against the swarm size, one line
    per value of ``name``, the other parameters at their recommended values."""
    threshold_pct = 100 * recommendation.get("max_waiting_fraction", 0.05)
    fig, axes = _figure("makespan (median, quartiles)")
    values = list(dict.fromkeys(str(r[name]) for r in rows))
    sizes = sorted({r["drones"] for r in rows})
    for value in values:
        mine = [r for r in rows if str(r[name]) == value]
        n = [r["drones"] for r in mine]
        waiting = [100 * (r["waiting_fraction"] or 0) for r in mine]
        conflicts = [r["conflicts_per_drone_minute"] or 0 for r in mine]
        med = [_or(r["median_makespan_s"], math.nan) for r in mine]
        low = [m - _or(r["makespan_q1_s"], m) for m, r in zip(med, mine, strict=True)]
        high = [_or(r["makespan_q3_s"], m) - m for m, r in zip(med, mine, strict=True)]
        label = f"{name} = {value}"
        axes[0].plot(n, waiting, "o-", label=label)
        axes[1].plot(n, conflicts, "o-", label=label)
        axes[2].errorbar(n, med, yerr=[low, high], fmt="o-", capsize=3, label=label)
    axes[0].axhline(threshold_pct, color="tab:red", ls=":", lw=1.2)
    for ax in axes:
        ax.set_ylim(bottom=0)
    axes[0].legend(fontsize=8)
    others = ", ".join(
        f"{k}={v}" for k, v in (recommendation.get("params") or {}).items() if k != name
    )
    fig.suptitle(f"sweep over {name}" + (f" ({others})" if others else ""))
    return _finish(fig, axes, sizes, path, recommendation)


def _plot(path: Path, rows: list[dict], recommendation: dict) -> Path:
    """Waiting, conflicts and makespan against the swarm size, the recommendation and its rule."""
    n = [r["drones"] for r in rows]
    threshold_pct = 100 * recommendation.get("max_waiting_fraction", 0.05)
    waiting = [100 * (r["waiting_fraction"] or 0) for r in rows]
    conflicts = [r["conflicts_per_drone_minute"] or 0 for r in rows]
    makespan = [r["median_makespan_s"] or math.nan for r in rows]
    fig, axes = _figure("median makespan")
    axes[0].plot(n, waiting, "o-")
    axes[0].axhline(threshold_pct, color="tab:red", ls=":", lw=1.2)
    axes[0].annotate(
        f"threshold {threshold_pct:.0f} %",
        (n[0], threshold_pct),
        textcoords="offset points",
        xytext=(2, 3),
        fontsize=8,
        color="tab:red",
    )
    # not zoomed into noise: the waiting axis always shows the threshold with room above
    axes[0].set_ylim(0, max(2 * threshold_pct, 1.15 * max(waiting, default=0)))
    axes[1].plot(n, conflicts, "o-", color="tab:orange")
    axes[1].set_ylim(0, max(1.0, 1.15 * max(conflicts, default=0)))
    axes[2].plot(n, makespan, "o-", color="tab:green")
    finite = [m for m in makespan if math.isfinite(m)]
    axes[2].set_ylim(0, 1.15 * max(finite) if finite else 1.0)
    best = recommendation.get("drones")
    if best:
        for ax in axes:
            ax.axvline(best, color="grey", ls="--", lw=1)
    title = f"swarm size sweep; recommended: {best if best else 'none'}"
    if best and recommendation.get("largest_tried"):
        title += " (the largest size tried)"
    fig.suptitle(title)
    return _finish(fig, axes, n, path, recommendation)
