"""`imavctl run` end to end: a World process and three agent processes over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from proc_helpers import alive


def test_three_agents_exchange_poses_and_leave_nothing_behind(tmp_path: Path, root: Path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "imavctl.cli.main",
        "run",
        "examples/short.imav",
        "--drones",
        "3",
        "--no-tui",
        "--json",
        "--duration",
        "10",
        "--stagger",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600)
    # cut short by --duration, no mission completes: the verdict fails the run (exit 1)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "mission not completed (stopped by --duration" in proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["runtime"] == "run" and report["transport"] == "zenoh"
    assert report["world_endpoint"].startswith("tcp/127.0.0.1:")
    per_drone = report["per_drone"]
    assert [d["id"] for d in per_drone] == [1, 2, 3]
    pids = [d["pid"] for d in per_drone]
    assert len(set(pids)) == 3 and os.getpid() not in pids and report["world_pid"] not in pids
    for d in per_drone:
        assert d["summary_received"], d
        assert d["neighbour_poses_received"] > 0, d
        assert d["launch_time_s"] == 2.0 * (d["id"] - 1)
    # 10 s of mission time, stopped by --duration (the clock ran; no safety timeout)
    assert report["stop_reason"] == "duration" and not report["timed_out"]
    assert 9.9 <= report["sim_time_s"] <= 11.0
    # the same top-level keys as sim's report.json
    for key in (
        "schema_version",
        "mission",
        "arena",
        "drones",
        "sim_time_s",
        "wall_time_s",
        "collisions",
        "min_separation_m",
        "per_drone",
        "all_missions_completed",
        "makespan_s",
    ):
        assert key in report
    assert (out / "report.json").exists() and (out / "run.mcap").stat().st_size > 1000
    # the status lines went to stderr (stdout is pure JSON)
    assert "drone=1 | mode=" in proc.stderr
    for pid in [*pids, report["world_pid"]]:
        assert not alive(pid), f"process {pid} left behind"


def test_plain_output_ends_with_table_1(tmp_path: Path, root: Path):
    cmd = [
        sys.executable,
        "-m",
        "imavctl.cli.main",
        "run",
        "examples/short.imav",
        "--drones",
        "2",
        "--no-tui",
        "--duration",
        "6",
        "--stagger",
        "1",
        "--out",
        str(tmp_path / "run"),
        "--no-record",
    ]
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600)
    # cut short by --duration, no mission completes: the verdict fails the run (exit 1)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "mission not completed (stopped by --duration" in proc.stdout + proc.stderr
    assert "Flight performance" in proc.stdout and "drone2" in proc.stdout
    assert "collisions 0" in proc.stdout
