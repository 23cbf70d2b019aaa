"""Report figures of one run (matplotlib, Agg: no screen needed), after paper Figs. 10, 12, 13.

Each function takes a RunData and a path stem and writes ``stem.png`` and ``stem.svg``.
Figure sizes are fixed (no tight bbox) so a PNG's pixel size is ``figsize * dpi``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon, Rectangle

from imavctl.analysis.log_metrics import (
    best_pose,
    mapped_window_markers,
    pole_estimates,
    position_error,
    tracking_errors,
)
from imavctl.arena.model import Arena
from imavctl.record.foxglove import drone_color
from imavctl.record.reader import DroneData, PoseSeries, RunData

DPI = 110
OVERVIEW_SIZE_IN = (8.0, 8.5)
LOCALIZATION_SIZE_IN = (8.0, 11.0)
MAP_AXES = (0.08, 0.07, 0.58, 0.87)
LOCALIZATION_MAP_AXES = (0.08, 0.29, 0.58, 0.67)
LOCALIZATION_ERROR_AXES = (0.1, 0.05, 0.85, 0.17)
TIMESERIES_SIZE_IN = (9.0, 10.0)
LINESTYLES = ("-", "-.", "--", ":")
ESTIMATE_RED = "#d62728"


def drone_style(drone_id: int) -> dict:
    """Distinct colour and line style per drone (paper Fig. 11: solid, dash-dot, dashed ...)."""
    return {
        "color": drone_color(drone_id),
        "linestyle": LINESTYLES[(max(1, drone_id) - 1) % len(LINESTYLES)],
    }


def draw_arena(ax: plt.Axes, arena: Arena, *, faded: bool = False) -> None:
    """Walls (solid pieces filled, windows as gaps), nets, known poles in black, unknown poles'
    true position as dashed outlines, pads, landing zone, bounds."""
    alpha = 0.45 if faded else 1.0
    b = arena.bounds
    ax.add_patch(
        Rectangle(
            (b.x_min, b.y_min),
            b.x_max - b.x_min,
            b.y_max - b.y_min,
            fill=False,
            edgecolor="0.6",
            linewidth=0.8,
            linestyle=":",
        )
    )
    shown: set[str] = set()

    def once(name: str) -> str | None:
        """The legend label for the first patch of a kind (None once shown)."""
        if name in shown:
            return None
        shown.add(name)
        return name

    for wall in arena.walls:
        ux, uy = wall.direction
        nx, ny = -uy * wall.thickness_m / 2, ux * wall.thickness_m / 2
        is_net = "net" in wall.name.lower()
        for a, c in wall.solid_pieces():
            (x0, y0), (x1, y1) = wall.point_at(a), wall.point_at(c)
            poly = [(x0 + nx, y0 + ny), (x1 + nx, y1 + ny), (x1 - nx, y1 - ny), (x0 - nx, y0 - ny)]
            ax.add_patch(
                Polygon(
                    poly,
                    closed=True,
                    facecolor="0.75" if is_net else "black",
                    edgecolor="0.5" if is_net else "black",
                    hatch="//" if is_net else None,
                    alpha=alpha,
                    label=once("net (planner-only wall)" if is_net else "wall"),
                )
            )
        for window in wall.windows:
            (x0, y0), (x1, y1) = wall.point_at(window.from_m), wall.point_at(window.to_m)
            ax.plot(
                [x0, x1],
                [y0, y1],
                color="#1f77b4",
                linewidth=2.5,
                alpha=alpha,
                solid_capstyle="butt",
                label=once("window"),
            )
            ax.annotate(
                window.name,
                ((x0 + x1) / 2, (y0 + y1) / 2),
                textcoords="offset points",
                xytext=(0, 6),
                ha="center",
                fontsize=7,
                color="#1f77b4",
            )
    for pole in arena.poles:
        if pole.known:
            style: dict = {"facecolor": "black", "label": once("known pole")}
        else:
            style = {"fill": False, "linestyle": "--", "linewidth": 1.0}
            style["label"] = once("unknown pole (true position)")
        ax.add_patch(Circle(pole.center, pole.radius_m, edgecolor="black", alpha=alpha, **style))
        ax.annotate(pole.name, pole.center, textcoords="offset points", xytext=(6, 6), fontsize=7)
    for k, pad in enumerate(arena.pads):
        ax.add_patch(
            Rectangle(
                (pad.x - 0.3, pad.y - 0.3),
                0.6,
                0.6,
                fill=False,
                edgecolor="0.5",
                linewidth=0.7,
                label="take-off pads" if k == 0 else None,
            )
        )
    zone = arena.landing_zone
    if zone is not None:
        ax.add_patch(
            Rectangle(
                (zone.center[0] - zone.size[0] / 2, zone.center[1] - zone.size[1] / 2),
                zone.size[0],
                zone.size[1],
                fill=False,
                edgecolor="0.4",
                linestyle="--",
                linewidth=0.8,
                label="landing zone",
            )
        )
    ax.set_xlim(b.x_min - 0.5, b.x_max + 0.5)
    ax.set_ylim(b.y_min - 0.5, b.y_max + 0.5)


def _draw_estimates(ax: plt.Axes, run: RunData, drone_id: int) -> None:
    estimates = pole_estimates(run, drone_id)
    for k, (_, x, y, r) in enumerate(estimates):
        ax.add_patch(
            Circle(
                (x, y),
                r,
                facecolor=ESTIMATE_RED,
                edgecolor=ESTIMATE_RED,
                alpha=0.85,
                label=f"mapped pole (drone{drone_id})" if k == 0 else None,
            )
        )
    windows = mapped_window_markers(run, drone_id)
    if windows:
        xs, ys = zip(*windows)
        ax.plot(
            xs,
            ys,
            "x",
            color=ESTIMATE_RED,
            markersize=6,
            label=f"mapped window marker (drone{drone_id})",
        )


def _save(fig: plt.Figure, stem: Path) -> list[Path]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    fig.savefig(paths[0], dpi=DPI)
    fig.savefig(paths[1])
    plt.close(fig)
    return paths


def _finish_map(ax: plt.Axes, title: str) -> None:
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m] (along the window wall)")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)


def plot_overview(run: RunData, stem: Path, estimates_of: int | None = None) -> list[Path]:
    """Fig. 8/10: the arena and every drone's flown trajectory (ground truth when recorded)."""
    fig = plt.figure(figsize=OVERVIEW_SIZE_IN)
    ax = fig.add_axes(MAP_AXES)
    if run.arena is not None:
        draw_arena(ax, run.arena)
    kinds = set()
    n = len(run.drone_ids)
    for k, drone_id in enumerate(run.drone_ids):
        found = best_pose(run.drones[drone_id])
        if found is None:
            continue
        kind, series = found
        kinds.add(kind)
        style = drone_style(drone_id)
        # drones flying the same laps overlap exactly: earlier drones are drawn wider and below,
        # so each one shows as a coloured band around the next
        width = 1.3 + 2.2 * (n - 1 - k)
        ax.plot(
            series.x,
            series.y,
            linewidth=width,
            zorder=2 + k,
            label=f"drone{drone_id}",
            solid_capstyle="round",
            **style,
        )
        ax.plot(series.x[:1], series.y[:1], "o", color=style["color"], markersize=4, zorder=10)
        ax.plot(series.x[-1:], series.y[-1:], "s", color=style["color"], markersize=4, zorder=10)
    _mark_incidents(ax, run)
    if run.drone_ids:
        _draw_estimates(ax, run, estimates_of if estimates_of is not None else run.drone_ids[0])
    source = "/".join(sorted(kinds)) or "no poses"
    _finish_map(ax, f"{run.arena_name}: trajectories ({source}); o start, \u25a1 end")
    return _save(fig, stem)


def plot_localization(run: RunData, drone_id: int, stem: Path) -> list[Path]:
    """Fig. 12: odometry vs localization vs ground truth of one drone, known map black, mapped red."""
    fig = plt.figure(figsize=LOCALIZATION_SIZE_IN)
    ax = fig.add_axes(LOCALIZATION_MAP_AXES)
    if run.arena is not None:
        draw_arena(ax, run.arena, faded=True)
    data = run.drones.get(drone_id, DroneData(drone_id))
    styles: dict[str, dict[str, Any]] = {
        "localization": {
            "color": "#2ca02c",
            "linewidth": 1.2,
            "linestyle": "-",
            "label": "localization (drift-free)",
        },
        "odometry": {
            "color": "#1f4fd8",
            "linewidth": 1.2,
            "linestyle": "-.",
            "label": "odometry (pose estimator)",
        },
        # drawn last and on top: the truth stays visible where an estimate lies on it
        "truth": {
            "color": "black",
            "linewidth": 0.8,
            "linestyle": (0, (4, 2)),
            "label": "ground truth",
            "zorder": 6,
        },
    }
    for kind, style in styles.items():
        series = data.pose_series(kind)
        if series is not None:
            ax.plot(series.x, series.y, **style)
            ax.plot(series.x[-1:], series.y[-1:], "D", color=style["color"], markersize=4)
    planned = [tr for tr in data.trajectories if len(tr.waypoints) >= 2]
    if planned:  # the paper's thick green line: the trajectory commanded last
        last = planned[-1]
        ax.plot(
            last.waypoints[:, 0],
            last.waypoints[:, 1],
            color="#2ca02c",
            linewidth=3.0,
            alpha=0.45,
            label=f"last commanded trajectory (t = {last.t_s:.0f} s)",
        )
    _draw_estimates(ax, run, drone_id)
    _finish_map(ax, f"drone{drone_id}: odometry vs localization vs ground truth")
    _error_panel(fig.add_axes(LOCALIZATION_ERROR_AXES), data, styles)
    return _save(fig, stem)


def _error_panel(ax: plt.Axes, data: DroneData, styles: dict[str, dict[str, Any]]) -> None:
    """The estimates' 3-D position error against the truth over time (what the map hides)."""
    truth = data.pose_series("truth")
    drawn = False
    for kind in ("localization", "odometry"):
        est = data.pose_series(kind)
        if est is None or truth is None or len(truth) < 2:
            continue
        inside, error = position_error(est, truth)
        t = est.t_s[inside]
        if len(t):
            rms = math.sqrt(float(np.mean(error * error)))
            style = styles[kind]
            ax.plot(
                t,
                error,
                color=style["color"],
                linestyle=style["linestyle"],
                linewidth=1.0,
                label=f"{kind} (RMS {rms:.3f} m over the recorded poses)",
            )
            drawn = True
    if drawn:
        ax.legend(loc="upper left", fontsize=7)
    else:
        ax.text(
            0.5, 0.5, "no ground truth recorded", ha="center", va="center", transform=ax.transAxes
        )
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error vs truth [m]")
    ax.grid(True, linewidth=0.3, alpha=0.5)


def _position_at(run: RunData, drone_id: int, t_s: float) -> tuple[float, float] | None:
    data = run.drones.get(drone_id)
    found = best_pose(data) if data is not None else None
    if found is None or not len(found[1]):
        return None
    series = found[1]
    return float(np.interp(t_s, series.t_s, series.x)), float(np.interp(t_s, series.t_s, series.y))


def _mark_incidents(ax: plt.Axes, run: RunData) -> None:
    """Collisions (report.json's collision_events) and conflicts (where a drone's conflict
    counter in its status channel went up) as markers on the map."""
    collisions = []
    for event in (run.report or {}).get("collision_events") or []:
        if isinstance(event, dict) and isinstance(event.get("t_s"), (int, float)):
            where = _position_at(run, int(event.get("drone", 0)), float(event["t_s"]))
            if where is not None:
                collisions.append(where)
    conflicts = []
    for data in run.drones.values():
        status = data.status
        if not len(status):
            continue
        count = status.column("conflicts")
        x, y = status.column("x"), status.column("y")
        previous = 0.0
        for k in range(len(count)):
            if np.isfinite(count[k]) and count[k] > previous:
                previous = count[k]
                if np.isfinite(x[k]) and np.isfinite(y[k]):
                    conflicts.append((x[k], y[k]))
    for points, marker, color, size, zorder, what in (
        (collisions, "*", "red", 13, 12, "collision"),
        (conflicts, "^", "orange", 7, 11, "conflict"),
    ):
        if points:
            xs, ys = zip(*points)
            style: dict[str, Any] = {"color": color, "markeredgecolor": "black", "markersize": size}
            ax.plot(xs, ys, marker, zorder=zorder, label=f"{what} ({len(points)})", **style)


def _break_wraps(t: np.ndarray, yaw_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN where yaw jumps across +-180 deg so the plot shows no false vertical lines."""
    jumps = np.nonzero(np.abs(np.diff(yaw_deg)) > 180.0)[0] + 1
    return np.insert(t.astype(float), jumps, np.nan), np.insert(yaw_deg, jumps, np.nan)


def _shade_unscored(ax: plt.Axes, t: np.ndarray, scored: np.ndarray) -> None:
    """Grey spans where the samples are outside the phase the report's RMS covers (each from its
    first unscored sample to the next scored one, or the last sample)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([1], np.asarray(scored, dtype=np.int8), [1]))))
    for k, (start, stop) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(
            t[start],
            t[min(stop, len(t) - 1)],
            color="0.85",
            zorder=0,
            label="not scored (take-off, landing)" if k == 0 else None,
        )


def plot_timeseries(run: RunData, drone_id: int, stem: Path) -> list[Path]:
    """Fig. 13: x, y, z, yaw estimates with their references (and truth), and e_cross_track."""
    data = run.drones.get(drone_id, DroneData(drone_id))
    fig, axes = plt.subplots(5, 1, figsize=TIMESERIES_SIZE_IN, sharex=True)
    fig.subplots_adjust(left=0.1, right=0.97, top=0.95, bottom=0.06, hspace=0.15)
    colour = drone_color(drone_id)
    est = best_pose(data, ("localization", "odometry", "truth"))
    ref = data.pose_series("reference")
    truth = data.pose_series("truth")
    fields = (("x", "X [m]"), ("y", "Y [m]"), ("z", "Z [m]"), ("yaw", "yaw [deg]"))
    for ax, (name, ylabel) in zip(axes, fields):

        def series(s: PoseSeries, name: str = name) -> tuple[np.ndarray, np.ndarray]:
            if name == "yaw":
                return _break_wraps(s.t_s, np.degrees(s.yaw))
            return s.t_s, getattr(s, name)

        if truth is not None and (est is None or est[0] != "truth"):
            ax.plot(*series(truth), color="0.6", linewidth=0.8, label="ground truth")
        if est is not None:
            ax.plot(*series(est[1]), color=colour, linewidth=1.1, label=f"{est[0]} estimate")
        if ref is not None:
            ax.plot(*series(ref), color="black", linewidth=1.0, linestyle="--", label="reference")
        ax.set_ylabel(ylabel)
        ax.grid(True, linewidth=0.3, alpha=0.5)
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    errors = tracking_errors(data)
    ax = axes[4]
    if errors is not None:
        _shade_unscored(ax, errors["t_s"], errors["scored"])
        ax.plot(errors["t_s"], errors["e_ct_m"], color=colour, linewidth=1.0, label="e_cross_track")
        if np.isfinite(errors["e_horizontal_m"]).any():
            ax.plot(
                errors["t_s"],
                errors["e_horizontal_m"],
                color="0.4",
                linewidth=0.7,
                linestyle=":",
                label="horizontal",
            )
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("e_ct [m]")
    ax.set_xlabel("time [s]")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    axes[0].set_title(f"drone{drone_id}: flight performance (estimate vs reference)", fontsize=10)
    return _save(fig, stem)
