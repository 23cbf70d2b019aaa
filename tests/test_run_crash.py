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

The three flights mostly wait on the wall clock (the agents and the world sleep between steps),
so they fly at once: the module's fixture starts every flight its selected tests need, each in
its own thread, and each test checks its own (the module is one xdist group: one worker, one
start). The agent faults fly tests/data/one_lap.imav (short.imav with one lap instead of 40 s of
laps): at 40 s drone 2 has just begun its lap, drone 1 is on its lap and drone 3 on its way to
the window, as in short.imav, but the others land one lap sooner. The world kill flies
short.imav (killed at 40 s, long before its end).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

from imavctl.record.reader import read_run

HANG_S = 600.0  # deadlines only catch hangs
SHORT = "examples/short.imav"
ONE_LAP = "tests/data/one_lap.imav"

pytestmark = [pytest.mark.process, pytest.mark.slow, pytest.mark.xdist_group("test_run_crash")]


class _Run:
    """`imavctl run ... --no-tui --json` as a child; its status lines (stderr) are followed."""

    def __init__(self, root: Path, out: Path, drones: int, mission: str):
        cmd = [sys.executable, "-m", "imavctl.cli.main", "run", mission]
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

    def kill(self) -> None:
        """After a failure: the launcher and its children go (they leave with their launcher)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=60.0)


def _fly_and_kill_the_world(root: Path, out: Path) -> dict:
    run = _Run(root, out, drones=1, mission=SHORT)
    try:
        run.wait_mission_time(40.0)
        os.kill(run.child("world_process"), signal.SIGKILL)
        return run.finish()
    finally:
        run.kill()


def _fly_and_fault_agent_2(root: Path, out: Path, how: str) -> dict:
    run = _Run(root, out, drones=3, mission=ONE_LAP)
    agent = None
    try:
        run.wait_mission_time(40.0)
        agent = run.child("--id 2")
        if how == "kill":
            os.kill(agent, signal.SIGKILL)
        else:
            os.kill(agent, signal.SIGSTOP)
            run.wait_mission_time(55.0)
            os.kill(agent, signal.SIGCONT)
        return run.finish()
    finally:
        if agent is not None and how == "freeze":
            with contextlib.suppress(ProcessLookupError):
                os.kill(agent, signal.SIGCONT)  # a failed test leaves no stopped process
        run.kill()


_FLIGHTS: dict[str, Callable[[Path, Path], dict]] = {
    "world": _fly_and_kill_the_world,
    "kill": lambda root, out: _fly_and_fault_agent_2(root, out, "kill"),
    "freeze": lambda root, out: _fly_and_fault_agent_2(root, out, "freeze"),
}


def _flight_of(item: pytest.Item) -> str:
    callspec = getattr(item, "callspec", None)
    return callspec.params["how"] if callspec is not None else "world"


@pytest.fixture(scope="module")
def flights(request: pytest.FixtureRequest, root: Path, tmp_path_factory):
    """{flight: (its run directory, the future of its report)} for the flights that this
    session's selected tests of this module check, all started at once."""
    wanted = sorted(
        {_flight_of(item) for item in request.session.items if item.module is request.module}
    )
    # on a cold kernel cache (this module alone, after an edit) each launcher would compile every
    # kernel at the same time; `python -m imavctl.jit` fills the cache once (warm: it loads them)
    jit = subprocess.run(
        [sys.executable, "-m", "imavctl.jit"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert jit.returncode == 0, jit.stdout + jit.stderr
    with ThreadPoolExecutor(max_workers=len(wanted)) as pool:
        started: dict[str, tuple[Path, Future[dict]]] = {}
        for name in wanted:
            out = tmp_path_factory.mktemp(f"crash-{name}") / "run"
            started[name] = (out, pool.submit(_FLIGHTS[name], root, out))
        yield started


def test_killing_the_world_keeps_the_record_and_the_report(flights, root: Path):
    out, flight = flights["world"]
    report = flight.result()  # each wait inside it has its own hang deadline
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


@pytest.mark.parametrize("how", ["kill", "freeze"])
def test_a_killed_or_frozen_agent_causes_no_collision(flights, how: str):
    _, flight = flights[how]
    report = flight.result()  # each wait inside it has its own hang deadline
    assert report["collisions"] == 0, report["collision_events"]
    assert report["drone_drone_collisions"] == 0
    if how == "kill":  # the flight went on past the fault's end: the world's watchdog landed it
        landings = [e for e in report["world"]["watchdog_events"] if e["action"].startswith("land")]
        assert [e["drone"] for e in landings] == [2], report["world"]["watchdog_events"]
    if how == "freeze":  # it noticed the gap itself, re-localized and completed its mission
        frozen = report["per_drone"][1]
        gaps_s = [g["gap_s"] for g in frozen["step_gaps"]]  # a loaded machine may add short ones
        assert any(13.0 <= g <= 17.0 for g in gaps_s), gaps_s
        assert frozen["mission_completed"], frozen
