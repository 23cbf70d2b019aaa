"""`imavctl run` when a process dies: the record survives and report.json is still written.

- kill -9 of the world 40 s into a run: the launcher writes report.json (stop_reason "world
  died ..."), run.mcap holds at least the first 38 s (the recorder syncs a chunk every second)
  and `imavctl report` works on the directory;
- kill -9 or SIGSTOP (15 s) of an agent: its drone is never forgotten while it may fly, so no
  collision (the others keep it as an obstacle until the failsafe has landed it); the frozen
  agent, resumed, notices the gap, hovers until re-localized on markers and flies on. The resumed
  process is first handed what its transport held from before the stop (a detection from where
  the drone was): before the agent dropped such data, it could snap the widened estimate back
  there and fly on it 1.3 m off (once, under load, into drone 3).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from imavctl.record.reader import read_run

HANG_S = 600.0  # deadlines only catch hangs


class _Run:
    """`imavctl run ... --no-tui --json` as a child; its status lines (stderr) are followed."""

    def __init__(self, root: Path, out: Path, drones: int):
        cmd = [sys.executable, "-m", "imavctl.cli.main", "run", "examples/short.imav"]
        cmd += ["--drones", str(drones), "--no-tui", "--json", "--out", str(out)]
        self.process = subprocess.Popen(
            cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.mission_time_s = 0.0
        self.stderr: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.stderr.append(line)
            match = re.match(r"^t (\d+(?:\.\d+)?)", line)
            if match:
                self.mission_time_s = float(match.group(1))

    def wait_mission_time(self, t_s: float) -> None:
        end = time.monotonic() + HANG_S
        while self.mission_time_s < t_s:
            assert self.process.poll() is None, "".join(self.stderr[-20:])
            assert time.monotonic() < end, "the run never got there"
            time.sleep(0.1)

    def child(self, marker: str) -> int:
        """pid of the launcher's child whose command line holds ``marker``."""
        pid = self.process.pid
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        for child in children:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            if marker in cmdline:
                return int(child)
        raise AssertionError(f"no child with {marker!r}")

    def finish(self) -> dict:
        stdout, _ = self.process.communicate(timeout=HANG_S)
        self._reader.join(timeout=5.0)
        return json.loads(stdout)


@pytest.mark.process
@pytest.mark.slow
def test_killing_the_world_keeps_the_record_and_the_report(tmp_path: Path, root: Path):
    out = tmp_path / "run"
    run = _Run(root, out, drones=1)
    run.wait_mission_time(40.0)
    os.kill(run.child("world_server"), signal.SIGKILL)
    report = run.finish()
    assert report["stop_reason"].startswith("world died"), report["stop_reason"]
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["stop_reason"] == report["stop_reason"]
    recorded = read_run(out)
    truth = recorded.drones[1].poses["truth"]
    assert recorded.truncated and truth.t_s[-1] >= 38.0, truth.t_s[-1]
    result = subprocess.run(
        [sys.executable, "-m", "imavctl.cli.main", "report", str(out), "--quiet"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.process
@pytest.mark.slow
@pytest.mark.parametrize("how", ["kill", "freeze"])
def test_a_killed_or_frozen_agent_causes_no_collision(tmp_path: Path, root: Path, how: str):
    run = _Run(root, tmp_path / "run", drones=3)
    run.wait_mission_time(40.0)
    agent = run.child("--id 2")
    if how == "kill":
        os.kill(agent, signal.SIGKILL)
    else:
        os.kill(agent, signal.SIGSTOP)
        run.wait_mission_time(55.0)
        os.kill(agent, signal.SIGCONT)
    report = run.finish()
    assert report["collisions"] == 0, report["collision_events"]
    assert report["drone_drone_collisions"] == 0
    if how == "freeze":  # it noticed the gap itself, re-localized and completed its mission
        frozen = report["per_drone"][1]
        gaps_s = [g["gap_s"] for g in frozen["step_gaps"]]  # a loaded machine may add short ones
        assert any(13.0 <= g <= 17.0 for g in gaps_s), gaps_s
        assert frozen["mission_completed"], frozen
