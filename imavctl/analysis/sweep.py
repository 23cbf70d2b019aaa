"""The paper's Sec. 4 study: how many drones fit the arena? Runs N = a..b drones over K seeds.

For each N: completion rate, median makespan, fraction of drone flight time spent waiting,
conflicts per drone-minute, minimum separation and collisions. The recommended N is the largest
whose runs all complete without a collision and whose waiting fraction stays under a threshold
(the paper: "the robotic agents tend to execute their individual missions almost with no
interruptions"; optimum 5).
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from pathlib import Path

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


def run_row(drones: int, seed: int, report: dict) -> dict:
    """One run of the sweep (a row of sweep_runs.csv) from its report.json document."""
    per_drone = report["per_drone"]
    return {
        "drones": drones,
        "seed": seed,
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
        "wall_time_s": report["wall_time_s"],
    }


def summarize(runs: list[dict], max_waiting_fraction: float) -> tuple[list[dict], dict]:
    rows = []
    for n in sorted({r["drones"] for r in runs}):
        group = [r for r in runs if r["drones"] == n]
        flight = sum(r["flight_time_s"] for r in group)
        makespans = [r["makespan_s"] for r in group if r["makespan_s"] is not None]
        seps = [r["min_separation_m"] for r in group if r["min_separation_m"] is not None]
        rows.append(
            {
                "drones": n,
                "runs": len(group),
                "completion_rate": sum(r["completed"] for r in group) / (n * len(group)),
                "median_makespan_s": statistics.median(makespans) if makespans else None,
                "waiting_fraction": (sum(r["waiting_s"] for r in group) / flight)
                if flight > 0
                else None,
                "conflicts_per_drone_minute": (sum(r["conflicts"] for r in group) / (flight / 60.0))
                if flight > 0
                else None,
                "min_separation_m": min(seps) if seps else None,
                "collisions": sum(r["collisions"] for r in group),
                "timeouts": sum(1 for r in group if r["timed_out"]),
            }
        )
    ok = [
        row
        for row in rows
        if row["completion_rate"] == 1.0
        and row["collisions"] == 0
        and row["waiting_fraction"] is not None
        and row["waiting_fraction"] <= max_waiting_fraction
    ]
    if ok:
        best = max(ok, key=lambda row: row["drones"])
        reason = (
            f"{best['drones']} drones is the largest swarm whose runs all completed without a collision while "
            f"waiting {best['waiting_fraction'] * 100:.1f} % of their flight time (threshold {max_waiting_fraction * 100:.0f} %)"
        )
        bigger = [row for row in rows if row["drones"] > best["drones"]]
        if bigger:
            nxt = bigger[0]
            why = []
            if nxt["completion_rate"] < 1.0:
                why.append(f"completion {nxt['completion_rate'] * 100:.0f} %")
            if nxt["collisions"]:
                why.append(f"{nxt['collisions']} collisions")
            if (
                nxt["waiting_fraction"] is not None
                and nxt["waiting_fraction"] > max_waiting_fraction
            ):
                why.append(f"waiting {nxt['waiting_fraction'] * 100:.1f} %")
            reason += f"; with {nxt['drones']}: " + ", ".join(why)
        else:
            reason += (
                f"; {best['drones']} is the largest size tried, so a larger swarm may fit too "
                "(sweep further to find the limit)"
            )
        recommendation = {
            "drones": best["drones"],
            "reason": reason,
            "largest_tried": not bigger,
        }
    else:
        recommendation = {
            "drones": None,
            "reason": "no swarm size met the criteria (all complete, no collision, waiting under the threshold)",
        }
    recommendation["rule"] = RULE.format(threshold=max_waiting_fraction * 100)
    recommendation["max_waiting_fraction"] = max_waiting_fraction
    return rows, recommendation


def write_outputs(
    out_dir: Path, runs: list[dict], rows: list[dict], recommendation: dict
) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in (("sweep_runs.csv", runs), ("sweep.csv", rows)):
        path = out_dir / name
        with path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(data[0].keys()))
            writer.writeheader()
            writer.writerows(data)
        paths.append(path)
    path = out_dir / "sweep.json"
    path.write_text(
        json.dumps(
            {"summary": rows, "runs": runs, "recommendation": recommendation},
            indent=2,
            allow_nan=False,
        )
        + "\n"
    )
    paths.append(path)
    paths.append(_plot(out_dir / "sweep.png", rows, recommendation))
    return paths


def _plot(path: Path, rows: list[dict], recommendation: dict) -> Path:
    """Waiting, conflicts and makespan against the swarm size, the recommendation and its rule."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["drones"] for r in rows]
    threshold_pct = 100 * recommendation.get("max_waiting_fraction", 0.05)
    waiting = [100 * (r["waiting_fraction"] or 0) for r in rows]
    conflicts = [r["conflicts_per_drone_minute"] or 0 for r in rows]
    makespan = [r["median_makespan_s"] or math.nan for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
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
    axes[0].set(xlabel="drones", ylabel="% of flight time waiting", title="time spent waiting")
    axes[1].plot(n, conflicts, "o-", color="tab:orange")
    axes[1].set_ylim(0, max(1.0, 1.15 * max(conflicts, default=0)))
    axes[1].set(xlabel="drones", ylabel="conflicts / drone-minute", title="conflicts")
    axes[2].plot(n, makespan, "o-", color="tab:green")
    finite = [m for m in makespan if math.isfinite(m)]
    axes[2].set_ylim(0, 1.15 * max(finite) if finite else 1.0)
    axes[2].set(xlabel="drones", ylabel="s", title="median makespan")
    for ax in axes:
        ax.set_xticks(n)  # swarm sizes are whole drones
        ax.set_xlim(min(n) - 0.5, max(n) + 0.5)
        ax.grid(True, linewidth=0.3, alpha=0.5)
        if recommendation.get("drones"):
            ax.axvline(recommendation["drones"], color="grey", ls="--", lw=1)
    best = recommendation.get("drones")
    title = f"swarm size sweep; recommended: {best if best else 'none'}"
    if best and recommendation.get("largest_tried"):
        title += " (the largest size tried)"
    fig.suptitle(title)
    rule = recommendation.get("rule") or ""
    fig.text(0.5, 0.015, f"rule: {rule}", ha="center", fontsize=8, color="0.3")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
