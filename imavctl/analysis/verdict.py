"""The one-line verdict of a run and its exit code: what ``sim`` and ``run`` end with.

A run passes (exit 0) only when every drone completed its mission and no drone collided. Any
other outcome fails (exit 1) and the line names each failing drone and why. Usage errors (exit 2)
are raised before a run starts and never reach this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

EXIT_PASSED = 0
EXIT_FAILED = 1


@dataclass(frozen=True)
class Verdict:
    passed: bool
    line: str

    @property
    def exit_code(self) -> int:
        return EXIT_PASSED if self.passed else EXIT_FAILED


def _stop_reason(report: dict[str, Any]) -> str:
    """Why the run stopped before a drone finished, in words."""
    if report.get("timed_out"):
        return f"safety timeout at {_seconds(report.get('sim_time_s'))}"
    reason = str(report.get("stop_reason") or "")
    if reason == "duration":
        return f"stopped by --duration at {_seconds(report.get('sim_time_s'))}"
    if reason and reason not in ("all landed", "stopped"):
        return reason
    return ""


def _seconds(value: Any) -> str:
    return f"{value:.1f} s" if isinstance(value, (int, float)) else "?"


def drone_failure(entry: dict[str, Any], report: dict[str, Any]) -> str | None:
    """Why one drone's entry of report.json fails the run, or None when it passed."""
    reasons = []
    collisions = entry.get("collisions") or 0
    if collisions:
        reasons.append(f"{collisions} collision{'s' if collisions != 1 else ''}")
    if not entry.get("mission_completed"):
        why = []
        if entry.get("silenced"):
            why.append("its agent fell silent")
        stop = _stop_reason(report)
        if stop:
            why.append(stop)
        state = entry.get("final_state")
        if not why and state:
            why.append(f"final state {state}")
        reasons.append("mission not completed" + (f" ({'; '.join(why)})" if why else ""))
    if not reasons:
        return None
    return f"drone {entry.get('id', '?')}: " + ", ".join(reasons)


def verdict(report: dict[str, Any]) -> Verdict:
    """PASSED/FAILED of a report.json document (sim's or run's schema) with the reasons."""
    per_drone = [d for d in report.get("per_drone") or [] if isinstance(d, dict)]
    # a drone's collisions include those with other drones (SwarmMetrics.collisions_of)
    failures = [f for f in (drone_failure(d, report) for d in per_drone) if f is not None]
    if not per_drone:
        failures.append("no drone reported")
    if failures:
        return Verdict(False, "FAILED: " + "; ".join(failures))
    n = len(per_drone)
    makespan = report.get("makespan_s")
    # a fleet run has no ground truth: collisions are not observed, so not claimed
    unseen = report.get("collisions") is None and report.get("fleet") is not None
    how = "(collisions not observable without ground truth)" if unseen else "without a collision"
    line = f"PASSED: {n} mission{'s' if n != 1 else ''} completed {how}" + (
        f" (makespan {makespan:.1f} s)" if isinstance(makespan, (int, float)) else ""
    )
    return Verdict(True, line)
