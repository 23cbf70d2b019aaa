"""End to end: `imavctl emulate` + `imavctl run --fleet` fly a mission with two emulated drones
through the real drivers, their video decoding and the ArUco detector: two mixed fleets
(tests/data/fleet-emulated-mixed-{a,b}.toml: a MAVLink PX4 and an AR Drone 2.0, a Tello and a
MAVLink ArduPilot, each an example fleet's drone, from the pads they fly from there) fly
tests/data/one_lap.imav (examples/short.imav with one lap instead of 40 s of laps: the same
take-off, window, lap round pole P2 and landing; the second lap checked nothing the first does
not, and each flight decodes video in real time for its whole length), and two AR Drones fly
short.imav itself where the run is cut before its end (the link pull: drone 1 still flies when it
is cut). Two mixed flights instead of one per platform (three): every emulated drone still flies
the whole mission, and a fleet of several platforms is flown too.

The emulators listen on loopback addresses of their own (127.0.0.50-53 for the mixed fleets,
127.0.0.6-7 for the link pull, 127.0.0.9-10 answer nothing: the tests may run at once); every
driver socket is OS-chosen. The example fleets (examples/fleet-emulated-*.toml) are loaded by
tests/test_fleet_file.py and by the mixed fleets' test below. The deadlines only catch hangs.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 900.0
SHORT = ROOT / "examples" / "short.imav"
ONE_LAP = ROOT / "tests" / "data" / "one_lap.imav"
MIXED = {k: ROOT / "tests" / "data" / f"fleet-emulated-mixed-{k}.toml" for k in ("a", "b")}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _start_emulators(fleet: Path, log: Path, extra: list[str] | None = None) -> subprocess.Popen:
    """`imavctl emulate` until it says every drone listens (or it exits: the test fails)."""
    out = open(log, "wb")  # noqa: SIM115 - closed with the process below
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "imavctl.cli.main",
            "emulate",
            "--fleet",
            str(fleet),
            *(extra or []),
        ],
        stdout=out,
        stderr=subprocess.STDOUT,
        env=_env(),
        start_new_session=True,
    )
    out.close()
    deadline = time.monotonic() + HANG_S
    while "emulated drone(s) running" not in log.read_text(errors="replace"):
        if process.poll() is not None:
            pytest.fail(f"imavctl emulate exited ({process.returncode}): {log.read_text()}")
        if time.monotonic() > deadline:
            process.kill()
            pytest.fail("hang: the emulators did not start")
        time.sleep(0.1)
    return process


def _diagnosis(out: Path, emulate_log: Path, truth: Path | None = None) -> str:
    """What a failed flight leaves behind: each drone's events from run.mcap, the emulated
    firmware's mode changes from the truth file, the emulator's log (for the failure message)."""
    lines = []
    try:
        from imavctl.record.reader import read_run

        data = read_run(out)
        for drone_id in data.drone_ids:
            lines += [
                f"drone {e.drone_id} {e.t_s:.1f}s {e.text}" for e in data.drones[drone_id].events
            ]
        lines += [f"run {e.t_s:.1f}s {e.text}" for e in data.events]
    except Exception as error:  # a diagnosis must not hide the failure
        lines.append(f"(run.mcap unreadable: {error})")
    if truth is not None and truth.exists():
        rows = [json.loads(line) for line in truth.read_text().splitlines()]
        last: dict[int, str] = {}
        for row in rows:
            if last.get(row["id"]) != row["mode"]:
                last[row["id"]] = row["mode"]
                t_s = row["t"] - rows[0]["t"]
                lines.append(f"truth drone {row['id']} +{t_s:.1f}s {row['mode']} z {row['z']:.2f}")
    for log in sorted(out.glob("agent*.log")):  # every agent event, even if a status was lost
        lines += [f"{log.name}:", *log.read_text(errors="replace").splitlines()[-15:]]
    lines += ["emulate.log:", *emulate_log.read_text(errors="replace").splitlines()[-20:]]
    return "\n".join(lines)


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


def _fly(
    mission: Path, fleet: Path, tmp_path: Path, emulate_args: list[str], run_args: list[str]
) -> subprocess.CompletedProcess:
    """`imavctl emulate --fleet FLEET` (with ``emulate_args``), then `imavctl run MISSION
    --fleet FLEET --yes --no-tui --json --out tmp_path/run` (with ``run_args``); the emulators
    are stopped whatever happens."""
    emulators = _start_emulators(fleet, tmp_path / "emulate.log", emulate_args)
    try:
        return subprocess.run(
            [
                sys.executable,
                "-m",
                "imavctl.cli.main",
                "run",
                str(mission),
                "--fleet",
                str(fleet),
                "--yes",
                "--no-tui",
                "--json",
                *run_args,
                "--out",
                str(tmp_path / "run"),
            ],
            capture_output=True,
            text=True,
            env=_env(),
            timeout=HANG_S,
        )
    finally:
        _stop(emulators)


def _airborne_separations(truth: Path) -> list[float]:
    """True distances (m) between every two drones while both fly, from `emulate --truth` rows
    sampled together (0.1 s apart)."""
    by_time: dict[float, dict[int, dict]] = {}
    for line in truth.read_text().splitlines():
        row = json.loads(line)
        by_time.setdefault(round(row["t"], 1), {})[row["id"]] = row
    return [
        math.dist((a["x"], a["y"], a["z"]), (b["x"], b["y"], b["z"]))
        for rows in by_time.values()
        for a, b in itertools.combinations(sorted(rows.values(), key=lambda r: r["id"]), 2)
        if a["mode"] != "landed" and b["mode"] != "landed"
    ]


def _autopilot(drone) -> str | None:
    return drone.mavlink.autopilot if drone.mavlink is not None else None


def test_the_mixed_fleets_are_the_example_fleets_drones():
    """Each drone of the two mixed fleets is an example fleet's drone (platform, autopilot,
    settings, camera) on an address of its own; together they are every example drone."""
    from imavctl.platform.fleet import load_fleet

    examples = {}
    for name in ("ardrone", "tello", "mavlink"):
        example = load_fleet(ROOT / "examples" / f"fleet-emulated-{name}.toml", arena_pads=4)
        for drone in example.drones:
            examples[(drone.platform, _autopilot(drone))] = drone
    flown = []
    for path in MIXED.values():
        mixed = load_fleet(path, arena_pads=4)
        assert len(mixed.platforms) == 2 and [d.pad for d in mixed.drones] == [1, 2]
        for drone in mixed.drones:
            example = examples[(drone.platform, _autopilot(drone))]
            assert drone.camera == example.camera and drone.ports == example.ports
            assert drone.mavlink == example.mavlink
            assert drone.address not in {d.address for d in examples.values()}
            flown.append((drone.platform, _autopilot(drone)))
    assert sorted(flown, key=str) == sorted(examples, key=str)


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.parametrize(
    ("fleet_name", "platforms"),
    [("a", ["mavlink", "ardrone2"]), ("b", ["tello", "mavlink"])],
    ids=["px4+ardrone", "tello+ardupilot"],
)
def test_an_emulated_mixed_fleet_flies_a_whole_mission(
    tmp_path: Path, fleet_name: str, platforms: list[str]
):
    """Two drones of different platforms in one fleet (between the two fleets: every example
    drone, the AR Drone 2.0, the Tello and the MAVLink PX4 and ArduPilot): each flies the whole
    mission through its own driver, protocol, video decoding and the ArUco detector."""
    fleet = MIXED[fleet_name]
    truth = tmp_path / "truth.jsonl"
    out = tmp_path / "run"
    run = _fly(ONE_LAP, fleet, tmp_path, ["--truth", str(truth)], [])
    assert run.returncode == 0, (
        run.stderr[-3000:] + "\n" + _diagnosis(out, tmp_path / "emulate.log", truth)
    )
    assert "pre-flight" in run.stderr and "NOT READY" not in run.stderr
    report = json.loads(run.stdout)
    assert report == json.loads((out / "report.json").read_text())
    assert report["fleet"] == str(fleet) and report["camera"] == "fleet"
    assert [d["platform"] for d in report["per_drone"]] == platforms
    assert all(d["mission_completed"] for d in report["per_drone"]), report["per_drone"]
    assert report["all_missions_completed"] and report["stop_reason"] == "all landed"
    # no ground truth: its metrics are null, not invented; what the agents know is there
    assert report["collisions"] is None and report["min_separation_m"] is None
    for drone in report["per_drone"]:
        assert drone["localization_rms_m"] is None and drone["odometry_rms_m"] is None
        assert drone["tracking_samples"] > 0 and drone["rms_cross_track_m"] is not None
        assert drone["neighbour_poses_received"] > 0
    assert "collisions not observable" in report["verdict"]
    assert (out / "run.mcap").stat().st_size > 0
    # what the run cannot observe, the emulators' truth shows: the two never came close
    separations = _airborne_separations(truth)
    assert separations and min(separations) > 0.5, min(separations)


@pytest.mark.process
def test_failed_preflight_arms_nothing(tmp_path: Path):
    """No drone answers at the fleet's address: the checklist says so and run exits 1."""
    text = (ROOT / "examples" / "fleet-emulated-ardrone.toml").read_text()
    text = text.replace("127.0.0.2", "127.0.0.9").replace("127.0.0.3", "127.0.0.10")
    text = text.replace('"cameras/', f'"{ROOT / "examples" / "cameras"}/')
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(text)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "imavctl.cli.main",
            "run",
            str(ROOT / "examples" / "short.imav"),
            "--fleet",
            str(fleet),
            "--yes",
            "--no-tui",
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=HANG_S,
    )
    assert run.returncode == 1
    output = run.stdout + run.stderr
    assert "[FAIL] link: down after" in output
    assert "pre-flight failed for drone(s) [1, 2]: nothing armed" in output
    assert not (tmp_path / "run" / "report.json").exists()


def _lost_link_supervisor():
    from imavctl.agent.supervisor import Supervisor, SupervisorState

    sup = Supervisor(2)
    sup.state, sup.in_system = SupervisorState.OFF_BOARD_CONTROL, True
    sup.pose_message(0.0, (1.0, 2.0, 1.5, 0.0, 0.0, 0.0))  # last known altitude 1.5 m
    return sup


def test_a_link_lost_for_good_ends_the_flight_once_the_failsafe_has_landed_the_drone():
    """No navdata ever again: the agent hovers (it can command nothing), keeps sharing its last
    pose as in flight until the platform's failsafe must have landed the drone (hover, land,
    descend, + margin), then says it is down: the others stop avoiding it, its spot stays taken."""
    from imavctl.agent.supervisor import SupervisorState
    from imavctl.messages import FlightMode, ModeCommand

    sup = _lost_link_supervisor()
    out = sup.step(10.0, FlightMode.FLYING, False, 80.0)
    assert out.mode_commands == (ModeCommand.HOVER,) and sup.link_losses == [[10.0, None]]
    on_ground_s = sup.config.failsafe.on_ground_after_s(1.5) + sup.config.failsafe_margin_s
    sup.step(10.0 + on_ground_s - 0.1, FlightMode.FLYING, False, 80.0)
    assert sup.state == SupervisorState.LINK_LOST_HOVERING and sup.in_system
    out = sup.step(10.0 + on_ground_s, FlightMode.FLYING, False, 80.0)
    assert sup.state == SupervisorState.LANDED and not sup.in_system
    assert sup.grounded is not None and sup.grounded.startswith("link lost at 10.0 s")
    sup.request("take_off")  # nothing flies again on a link it cannot see
    assert sup.step(60.0, FlightMode.FLYING, False, 80.0).mode_commands == ()


def test_a_drone_landed_by_its_failsafe_during_a_link_loss_ends_the_flight():
    from imavctl.agent.supervisor import SupervisorState
    from imavctl.messages import FlightMode

    sup = _lost_link_supervisor()
    sup.step(10.0, FlightMode.FLYING, False, 80.0)
    sup.step(30.0, FlightMode.LANDED, True, 80.0)  # the link is back: the drone is down
    assert sup.state == SupervisorState.LANDED and not sup.in_system
    assert sup.grounded == "the drone landed on its own at 30.0 s (its link-loss failsafe)"
    assert sup.link_losses == [[10.0, 30.0]]


@pytest.mark.slow
@pytest.mark.process
def test_pulling_an_emulated_drones_link_lands_it_by_its_failsafe_and_the_other_avoids_it(
    tmp_path: Path,
):
    """Two emulated AR Drones (their own loopback addresses: the other fleet tests may run at
    once; the AR Drone's smaller video costs less than the Tello's); drone 2's link is pulled 8 s
    after its take-off for good: no navdata, no video, AT commands dropped. The real pair: the
    firmware hovers, declares the link lost after 2 s and lands 20 s later; the agent sees its
    driver's link go down, hovers (it can command nothing), keeps sharing its last pose, so drone
    1 keeps it as an obstacle, and ends the flight only once the failsafe must have landed the
    drone; the report says so. The run is cut at 55 s (drone 1 still flying)."""
    text = (ROOT / "examples" / "fleet-emulated-ardrone.toml").read_text()
    text = text.replace("127.0.0.2", "127.0.0.6").replace("127.0.0.3", "127.0.0.7")
    text = text.replace('"cameras/', f'"{ROOT / "examples" / "cameras"}/')
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(text)
    truth_path = tmp_path / "truth.jsonl"
    run = _fly(
        SHORT,
        fleet,
        tmp_path,
        ["--fault", "link:2@8-100000", "--truth", str(truth_path)],
        ["--duration", "55"],
    )
    assert "Traceback" not in run.stderr and run.stdout, (
        run.stderr[-3000:]
        + "\n"
        + _diagnosis(tmp_path / "run", tmp_path / "emulate.log", truth_path)
    )
    assert "drone 2: link pulled" in (tmp_path / "emulate.log").read_text()
    report = json.loads(run.stdout)
    one, two = report["per_drone"]
    # the agent saw the link go and never come back, and ended the flight on the failsafe's time
    (loss,) = two["link_losses"]
    assert loss["recovered_s"] is None, two["link_losses"]
    assert two["grounded"].startswith(f"link lost at {loss['lost_s']:.1f} s"), two["grounded"]
    assert not two["mission_completed"] and two["final_state"] == "landed"
    assert report["sim_time_s"] < 60.0  # cut by --duration, not by a hang
    # drone 1 kept hearing agent 2 (its last pose, in flight): never offline, so an obstacle
    assert not [d for d in one["offline_detections"] if d["drone"] == 2], one
    # the emulated firmware: the drone landed itself, before the agent assumed it had
    rows = [json.loads(line) for line in truth_path.read_text().splitlines()]
    track = {i: [r for r in rows if r["id"] == i] for i in (1, 2)}
    airborne = [r["t"] for r in track[2] if r["mode"] not in ("landed", "emergency")]
    took_off_s, down_s = airborne[0], airborne[-1]
    assert track[2][-1]["mode"] == "landed" and track[2][-1]["z"] < 0.05
    from imavctl.agent.supervisor import SupervisorConfig

    config = SupervisorConfig()
    failsafe = config.failsafe  # the AR Drone's: the emulator's timers
    assumed_after_s = failsafe.on_ground_after_s(1.5) + config.failsafe_margin_s
    landing_after_s = down_s - took_off_s
    assert 8.0 + failsafe.hover_after_s + failsafe.land_after_s - 1.0 < landing_after_s
    assert landing_after_s < 8.0 + assumed_after_s, landing_after_s
    # no collision between the two (the truth of both emulators, sampled together)
    separations = _airborne_separations(truth_path)
    assert separations and min(separations) > 0.5, min(separations)
