"""Robustness of `imavctl run`: agents killed (SIGKILL) or frozen (SIGSTOP) are marked offline by the
others within the neighbour timeout (+0.5 s), and the launcher still ends every process."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from proc_helpers import alive

from imavctl.comms.zenoh_bus import key
from imavctl.runtime.processes import RunOptions, SwarmLauncher


def _neighbour(status: dict | None, drone: int) -> dict | None:
    for n in (status or {}).get("neighbours") or []:
        if n.get("id") == drone:
            return n
    return None


def test_killed_and_frozen_agents_go_offline(tmp_path: Path, root: Path, monkeypatch):
    monkeypatch.chdir(root)
    options = RunOptions(
        mission=Path("examples/short.imav"),
        drones=3,
        duration_s=40.0,
        stagger_s=0.5,
        out_dir=tmp_path / "run",
        record=False,
    )
    with SwarmLauncher(options) as launcher:
        launcher.start()
        launcher.wait_ready()
        launcher.start_clock()
        timeout_s = launcher.graph.settings.neighbour_timeout_s
        # everyone hears everyone (the deadlines of this test only catch hangs: a loaded machine
        # delays what the launcher sees; the timing itself is checked in mission time below)
        end = time.monotonic() + 300.0
        while time.monotonic() < end:
            statuses, _ = launcher.snapshot()
            if all(
                (_neighbour(statuses.get(i), j) or {}).get("online")
                for i in (1, 2, 3)
                for j in (1, 2, 3)
                if i != j
            ):
                break
            time.sleep(0.1)
        else:
            raise AssertionError(f"agents never all online: {launcher.snapshot()[0]}")
        agents = {c.drone_id: c for c in launcher.children if c.drone_id is not None}
        # garbage on agent 1's inputs from the launcher (identity "operator"): access control
        # drops it on the keys the operator may not publish (pose, navdata, camera); the garbage
        # on the operator key gets through and is rejected and counted; the agent keeps flying
        for leaf, payload in (
            ("pose", b'{"t":"pose","v":1,"d":{"drone_id":1,"x":NaN}}'),
            ("navdata", b"\xff" * 10),
            ("operator", b'{"t":"operator","v":1,"d":{"command":"self-destruct"}}'),
            ("camera", b'{"t":"camera","v":9,"d":{}}'),
        ):
            launcher.session.put(key("swarm", 1, leaf), payload)
        killed_at = time.monotonic()
        os.kill(agents[2].pid, signal.SIGKILL)
        os.kill(agents[3].pid, signal.SIGSTOP)
        detected: dict[int, float] = {}
        while time.monotonic() < killed_at + 300.0 and len(detected) < 2:
            statuses, _ = launcher.snapshot()
            for j in (2, 3):
                n = _neighbour(statuses.get(1), j)
                if j not in detected and n is not None and not n["online"]:
                    detected[j] = time.monotonic() - killed_at
            time.sleep(0.05)
        assert set(detected) == {2, 3}, detected
        print(f"offline detected after (s): {detected}")
        # not offline before the timeout (mission time runs no faster than the wall's)
        for j, delay in detected.items():
            assert delay >= timeout_s - 0.5, (j, delay)
        # agent 1 is still alive and flying its mission
        assert agents[1].alive()
        pids = [c.pid for c in launcher.children]
        launcher.stop()
        report = launcher.report()
    entry = report["per_drone"][0]
    assert entry["summary_received"]
    # agent 1's own record: offline within the timeout + 0.5 s of the last pose it heard
    delays = {o["drone"]: o["delay_s"] for o in entry["offline_detections"]}
    assert set(delays) >= {2, 3}, entry["offline_detections"]
    for j in (2, 3):
        assert timeout_s <= delays[j] <= timeout_s + 0.5, (j, delays[j])
    assert entry["messages_rejected"] == 1, entry["messages_rejected"]
    assert entry["rejected_messages"] == {"malformed": 1}, entry["rejected_messages"]
    assert entry["exit_reason"] == "world stopped"
    # the world hovered the two silent drones after 2 s (what an AR Drone does without its station)
    hovered = {
        e["drone"] for e in report["world"]["watchdog_events"] if e["action"].startswith("hover")
    }
    assert hovered == {2, 3}, report["world"]["watchdog_events"]
    assert {d["drone"] for d in entry["offline_detections"]} >= {2, 3}
    for pid in pids:
        assert not alive(pid), f"process {pid} left behind"
