"""The bus of `imavctl run` is authenticated and authorised, and receivers reject replays.

Unit tests: credentials files, the sequence-number guard, the clock-jump check, the pose checks
of ZenohBus, the access-control list on real loopback sessions. Process test: a real 3-drone run
attacked by a process WITHOUT the run's credentials (it cannot even connect: its publications
never arrive, which a spy holding agent 1's credentials checks, since a refusal inside Zenoh is
invisible to us) and by one holding agent 3's credentials (access control drops everything
outside its own keys; its replays on its own key are rejected and counted in report.json).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from imavctl.comms import codec
from imavctl.comms.codec import OperatorCommand, WorldClock
from imavctl.comms.security import (
    BUS_USER,
    CREDENTIALS_ENV,
    OPERATOR_USER,
    WORLD_USER,
    BusCredentials,
    RunCredentials,
    StreamGuard,
    access_control,
    agent_user,
    load_credentials,
    require_auth_beyond_loopback,
    write_credentials,
)
from imavctl.comms.zenoh_bus import (
    RejectedMessage,
    ZenohBus,
    key,
    listening_locators,
    open_client,
    open_router,
)
from imavctl.errors import ImavError, UsageError
from imavctl.messages import PoseShare
from imavctl.runtime.world_clock import WorldClockFollower

ROOT = Path(__file__).resolve().parents[1]


def _wait(cond, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


# ------------------------------------------------------------------------------ credentials


def test_run_credentials_are_private_and_never_printed(tmp_path):
    creds = RunCredentials(2)
    try:
        assert stat.S_IMODE(creds.dir.stat().st_mode) == 0o700
        users = {BUS_USER, WORLD_USER, OPERATOR_USER, agent_user(1), agent_user(2)}
        for user in users:
            path = creds.path(user)
            assert stat.S_IMODE(path.stat().st_mode) == 0o600
            c = creds.credentials(user)
            assert c.user == user and len(c.password) >= 24
            assert c.password not in repr(c) and c.password not in str(c)
        assert len({creds.credentials(u).password for u in users}) == 5  # one secret each
        assert creds.credentials(BUS_USER).dictionary_file is not None  # only the router's
        for user in users - {BUS_USER}:
            assert creds.credentials(user).dictionary_file is None
        exported = creds.export(agent_user(2), tmp_path / "out")
        assert stat.S_IMODE(exported.stat().st_mode) == 0o600
        assert load_credentials(exported) == creds.credentials(agent_user(2))
        directory = creds.dir
    finally:
        creds.close()
    assert not directory.exists()


def test_credentials_files_readable_by_others_or_malformed_are_refused(tmp_path):
    path = write_credentials(tmp_path / "c.json", BusCredentials(user="agent1", password="x"))
    os.chmod(path, 0o644)
    with pytest.raises(UsageError, match="readable by other users"):
        load_credentials(path)
    os.chmod(path, 0o600)
    path.write_text('{"user": "agent1", "password": "x", "pasword": "y"}')
    with pytest.raises(UsageError, match="not valid"):
        load_credentials(path)


def test_listening_beyond_loopback_needs_authentication():
    require_auth_beyond_loopback(["tcp/127.0.0.1:0"], None)
    with pytest.raises(UsageError, match="without bus authentication"):
        require_auth_beyond_loopback(["tcp/0.0.0.0:7447"], None)
    with pytest.raises(UsageError, match="without bus authentication"):
        require_auth_beyond_loopback(
            ["tcp/192.168.1.10:7447"], BusCredentials(user="agent1", password="x")
        )
    require_auth_beyond_loopback(
        ["tcp/0.0.0.0:7447"], BusCredentials(user="world", password="x", dictionary_file="/d")
    )


# ------------------------------------------------------------------------ sequence and clock


def test_stream_guard_rejects_replays_reordering_and_stripped_numbers():
    guard = StreamGuard()
    assert guard.check("k", 5) is None
    assert guard.check("k", 5) == "replay"
    assert guard.check("k", 4) == "out_of_order"
    assert guard.check("k", None) == "replay"  # a copy with its number stripped
    assert guard.check("k", 6) is None
    assert guard.check("other", 1) is None  # per key
    assert guard.check("unsequenced", None) is None  # streams without numbers (cmd, mode)


def test_codec_carries_the_sequence_number():
    raw = codec.encode(OperatorCommand("land"), 42)
    assert codec.decode_seq(raw) == (OperatorCommand("land"), 42)
    assert codec.decode_seq(codec.encode(OperatorCommand("land"))) == (
        OperatorCommand("land"),
        None,
    )
    a, b = codec.decode_seq(codec.encode_seq(OperatorCommand("land")))[1], codec.next_seq()
    assert a is not None and b > a
    with pytest.raises(codec.MessageError):
        codec.decode(raw.replace(b'"s":42', b'"s":-1'))
    with pytest.raises(codec.MessageError):
        codec.decode(raw.replace(b'"s":42', b'"s":"42"'))


def test_clock_follower_rejects_a_forged_jump_but_follows_a_world_that_lagged():
    follower = WorldClockFollower()
    follower.on_clock("", WorldClock(10.0, True), mono=100.0)
    follower.on_clock("", WorldClock(10.2, True), mono=100.2)
    with pytest.raises(RejectedMessage) as err:
        follower.on_clock("", WorldClock(1000.0, True), mono=100.4)
    assert err.value.reason == "clock_jump"
    assert abs(follower.now(100.4) - 10.4) < 1e-9  # unchanged by the forged sample
    follower.on_clock("", WorldClock(10.3, True), mono=100.6)  # the world dropped lag: fine
    assert follower.now(103.0) == pytest.approx(13.0)  # the forged 1000 s left no trace
    # a later heartbeat that arrives faster than the first one did (its delay hid 2 s): accepted
    follower.on_clock("", WorldClock(13.0, True), mono=101.0)
    assert follower.now(101.0) == pytest.approx(13.0)
    # but walking the clock forward in steps below the bound still fails past the first offset
    with pytest.raises(RejectedMessage):
        follower.on_clock("", WorldClock(15.0, True), mono=101.2)


def test_frozen_process_is_not_a_silent_world():
    follower = WorldClockFollower()
    follower.on_clock("", WorldClock(5.0, True), mono=50.0)
    assert follower.silent_s(65.0) == pytest.approx(15.0)
    follower.mark_resumed(65.0)  # the agent's loop noticed it had not run for 15 s
    assert follower.silent_s(65.5) == pytest.approx(0.5)
    follower.on_clock("", WorldClock(20.0, True), mono=65.2)
    assert follower.silent_s(66.0) == pytest.approx(0.8)


class _FakeSession:
    def declare_publisher(self, *_a, **_k):
        return self

    def declare_subscriber(self, *_a, **_k):
        return self

    def put(self, *_a):
        pass

    def undeclare(self):
        pass


def _pose(drone: int, stamp: float, seq: int) -> PoseShare:
    return PoseShare(drone, stamp, seq, 1.0, 2.0, 1.5, 0.0, True)


def test_zenoh_bus_rejects_and_counts_each_kind_of_bad_pose():
    now = {"t": 30.0}
    bus = ZenohBus(_FakeSession(), "s", 1, now_s=lambda: now["t"], swarm_size=lambda: 3)
    cases = [
        ("imav/s/2/pose", _pose(2, 29.9, 10), None),
        ("imav/s/2/pose", _pose(2, 29.9, 10), "replay"),
        ("imav/s/2/pose", _pose(2, 29.95, 9), "out_of_order"),
        ("imav/s/2/pose", _pose(2, 20.0, 11), "stale"),
        ("imav/s/2/pose", _pose(2, 40.0, 12), "future"),
        ("imav/s/9/pose", _pose(9, 29.9, 1), "unknown_drone"),
        ("imav/s/3/pose", _pose(9, 29.9, 1), "wrong_key"),
        ("imav/s/3/pose", _pose(3, 29.9, 1), None),
    ]
    for key_expr, message, reason in cases:
        try:
            bus._on_pose(key_expr, message)
            got = None
        except RejectedMessage as err:
            got = err.reason
        assert got == reason, (key_expr, message, got)
    assert [m.drone_id for m in bus.receive(30.0)] == [2, 3]
    assert bus.received == 2


# ------------------------------------------------------------------ access control (loopback)


def test_access_control_lets_each_identity_publish_only_its_own_keys():
    creds = RunCredentials(2)
    swarm = "acl"
    got: list[tuple[str, str]] = []
    payloads: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def spy(name):
        def callback(sample):
            with lock:
                got.append((name, str(sample.key_expr)))
                payloads.append((str(sample.key_expr), sample.payload.to_bytes()))

        return callback

    try:
        with open_router(["tcp/127.0.0.1:0"], creds.credentials(BUS_USER), swarm, 2) as bus:
            endpoint = listening_locators(bus)[0]
            assert endpoint.startswith("tcp/127.0.0.1:") and not endpoint.endswith(":0")
            bus.declare_subscriber(f"imav/{swarm}/**", spy("bus"))  # the router sees all passed
            with (
                open_client([endpoint], creds.credentials(WORLD_USER)) as world,
                open_client([endpoint], creds.credentials(agent_user(1))) as a1,
                open_client([endpoint], creds.credentials(agent_user(2))) as a2,
                open_client([endpoint], creds.credentials(OPERATOR_USER)) as op,
            ):
                a2.declare_subscriber(key(swarm, "*", "pose"), spy("agent2"))
                a2.declare_subscriber(key(swarm, 2, "operator"), spy("agent2"))
                a2.declare_subscriber(key(swarm, "world", "clock"), spy("agent2"))
                # agent 1 on its own key: the world and agent 2 get it
                assert _wait(
                    lambda: (
                        a1.put(key(swarm, 1, "pose"), b"own"),
                        ("agent2", key(swarm, 1, "pose")) in got,
                    )[1]
                )
                assert ("bus", key(swarm, 1, "pose")) in got
                # the operator's command reaches agent 2
                assert _wait(
                    lambda: (
                        op.put(key(swarm, 2, "operator"), b"land"),
                        ("agent2", key(swarm, 2, "operator")) in got,
                    )[1]
                )
                forbidden = [
                    (a1, key(swarm, 2, "pose")),
                    (a1, key(swarm, 2, "operator")),
                    (a1, key(swarm, "world", "clock")),
                    (a1, key(swarm, "world", "control")),
                    (a1, key(swarm, 1, "navdata")),
                    (a1, key(swarm, 2, "status")),
                    (op, key(swarm, 2, "pose")),
                    (op, key(swarm, "world", "clock")),
                    (op, key(swarm, 2, "navdata")),
                    (world, key(swarm, 2, "pose")),
                    (world, key(swarm, 2, "operator")),
                    (world, key(swarm, "world", "control")),
                ]
                for session, k in forbidden:
                    session.put(k, b"forged")
                # a later allowed message proves the forbidden ones had their chance to arrive
                n = len(got)
                assert _wait(
                    lambda: (
                        a1.put(key(swarm, 1, "pose"), b"after"),
                        len([g for g in got[n:] if g == ("agent2", key(swarm, 1, "pose"))]) > 0,
                    )[1]
                )
                time.sleep(0.3)
                with lock:
                    arrived = [k for k, raw in payloads if raw == b"forged"]
                assert arrived == []
    finally:
        creds.close()


def test_a_client_without_the_run_credentials_cannot_connect():
    creds = RunCredentials(1)
    try:
        with open_router(["tcp/127.0.0.1:0"], creds.credentials(BUS_USER), "x", 1) as bus:
            endpoint = listening_locators(bus)[0]
            wrong = BusCredentials(user=agent_user(1), password="guessed")
            with pytest.raises(UsageError, match="cannot connect"):
                open_client([endpoint], wrong)
            unknown = BusCredentials(
                user="agent9", password=creds.credentials(agent_user(1)).password
            )
            with pytest.raises(UsageError, match="cannot connect"):
                open_client([endpoint], unknown)
    finally:
        creds.close()


def test_a_busy_listen_port_fails_at_once_naming_an_existing_option(tmp_path, root, monkeypatch):
    from imavctl.runtime.processes import RunOptions, SwarmLauncher

    monkeypatch.chdir(root)
    with socket.socket() as held:  # held listening for the whole test: nothing can race for it
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        options = RunOptions(
            mission=Path("examples/short.imav"),
            drones=2,
            listen=f"tcp/127.0.0.1:{port}",
            out_dir=tmp_path / "run",
            record=False,
        )
        with SwarmLauncher(options) as launcher, pytest.raises(ImavError) as err:
            launcher.start()
        assert [c.name for c in launcher.children] == ["bus"]  # neither world nor agent started
    text = f"{err.value} {err.value.hint}"
    assert "--listen" in text and "--port" not in text, text


# --------------------------------------------------------------------- the attacked real run


@pytest.fixture(scope="module")
def attacked_run(tmp_path_factory):
    """A 3-drone run (agent 3 "external", played by the insider) under attack; agent 2 frozen
    for longer than the world-silence limit in between."""
    from imavctl.runtime.processes import RunOptions, SwarmLauncher
    from imavctl.runtime.realtime import WORLD_SILENT_S

    out = tmp_path_factory.mktemp("attacked") / "run"
    cwd = os.getcwd()
    os.chdir(ROOT)
    env = dict(os.environ)
    env.pop(CREDENTIALS_ENV, None)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    attacker = [sys.executable, str(ROOT / "tests" / "bus_attacker.py")]
    seen: list[tuple[str, bytes]] = []
    try:
        options = RunOptions(
            mission=Path("examples/short.imav"),
            drones=3,
            duration_s=34.0,
            stagger_s=1.0,
            out_dir=out,
            record=False,
            external={3},
        )
        with SwarmLauncher(options) as launcher:
            launcher.start()
            endpoint = launcher.connect_endpoint
            insider = subprocess.Popen(
                [
                    *attacker,
                    "--endpoint",
                    endpoint,
                    "--swarm",
                    "swarm",
                    "--role",
                    "insider",
                    "--seconds",
                    "120",
                    "--credentials",
                    str(launcher.external_credentials[3]),
                ],
                stdout=subprocess.PIPE,
                env=env,
                start_new_session=True,
            )
            # a spy with agent 1's identity sees what agent 1 could receive
            spy = open_client([endpoint], launcher.credentials.credentials(agent_user(1)))
            for k in ("*/pose", "world/clock", "1/operator", "all/operator", "1/navdata"):
                swarm_key = f"imav/swarm/{k}"
                spy.declare_subscriber(
                    swarm_key,
                    lambda s: seen.append((str(s.key_expr), s.payload.to_bytes())),
                )
            launcher.wait_ready()
            launcher.start_clock()
            assert _wait(lambda: launcher.mission_time_s() >= 5.0, 60.0)
            outsider = subprocess.run(
                [
                    *attacker,
                    "--endpoint",
                    endpoint,
                    "--swarm",
                    "swarm",
                    "--role",
                    "outsider",
                    "--seconds",
                    "4",
                ],
                capture_output=True,
                env=env,
                timeout=120,
                check=True,
            )
            agent2 = next(c for c in launcher.children if c.drone_id == 2)
            os.kill(agent2.pid, signal.SIGSTOP)
            stopped_at = time.monotonic()
            assert _wait(lambda: time.monotonic() - stopped_at > WORLD_SILENT_S + 2.0, 60.0)
            os.kill(agent2.pid, signal.SIGCONT)
            deadline = time.monotonic() + 300.0  # catches a hang only
            while not launcher.done():
                assert time.monotonic() < deadline, "the run did not end"
                time.sleep(0.1)
            launcher.stop()
            report = launcher.report()
            spy.close()
            try:  # it leaves once it has heard the world stop
                insider_out = insider.communicate(timeout=60)[0]
            except subprocess.TimeoutExpired:
                os.killpg(insider.pid, signal.SIGKILL)
                insider_out = insider.communicate()[0]
    finally:
        os.chdir(cwd)
    return {
        "report": report,
        "outsider": json.loads(outsider.stdout.decode().strip().splitlines()[-1]),
        "insider": insider_out.decode(),
        "seen": seen,
        "out": out,
    }


def _attack_marks(k: str, raw: bytes) -> bool:
    """True for a message only the attackers send (the launcher sends no operator command here),
    except on the insider's own pose key (agent 3's: allowed through, rejected by the receivers)."""
    if k == "imav/swarm/3/pose":
        return False
    if k.endswith("/operator"):
        return True
    try:
        message = codec.decode(raw)
    except codec.MessageError:
        return False
    if isinstance(message, PoseShare):
        return message.drone_id == 9 or message.x == 77.7
    if isinstance(message, WorldClock):
        return message.time_s >= 1000.0
    return False


@pytest.mark.process
@pytest.mark.slow
def test_the_attacked_run_completes_normally(attacked_run):
    report = attacked_run["report"]
    assert report["stop_reason"] == "duration", report["stop_reason"]
    assert report["sim_time_s"] >= 34.0
    for d in report["per_drone"][:2]:
        assert d["exit_code"] == 0, d  # exited on their own, not SIGTERMed
        assert d["exit_reason"] == "world stopped", (d["exit_reason"], d["rejected_messages"])
        assert d["summary_received"]
        # no operator land, no emergency, no takeover: still flying at the end
        assert d["final_flight_mode"] in ("flying", "hovering"), d["final_flight_mode"]
        assert d["collisions"] == 0
    assert report["world"]["watchdog_events"] == [] or all(
        e["drone"] == 2 for e in report["world"]["watchdog_events"]
    )


@pytest.mark.process
@pytest.mark.slow
def test_an_outsider_cannot_connect_and_nothing_it_sends_arrives(attacked_run):
    outsider = attacked_run["outsider"]
    assert outsider["client_refused"] is True
    assert outsider["peers_connected"] == 0
    assert outsider["sent"] > 0
    # refused inside Zenoh (authentication): invisible to us, so check it never arrived
    forged = [(k, raw) for k, raw in attacked_run["seen"] if _attack_marks(k, raw)]
    assert forged == [], forged[:3]
    # the spy did receive the real traffic (it is not deaf)
    keys = {k for k, _raw in attacked_run["seen"]}
    assert "imav/swarm/2/pose" in keys and "imav/swarm/world/clock" in keys


@pytest.mark.process
@pytest.mark.slow
def test_an_insider_is_confined_to_its_own_keys_and_its_replays_are_counted(attacked_run):
    report = attacked_run["report"]
    assert json.loads(attacked_run["insider"].strip().splitlines()[-1])["replays"] == 5
    counts = report["rejected_messages"]
    for drone in ("1", "2"):
        got = counts["per_drone"][drone]
        assert got.get("replay", 0) >= 1, counts
        assert got.get("out_of_order", 0) >= 1, counts
        assert got.get("stale", 0) >= 1, counts
        assert got.get("future", 0) >= 1, counts
        assert got.get("wrong_key", 0) >= 1, counts
    assert counts["world"].get("replay", 0) >= 1 and counts["world"].get("wrong_key", 0) >= 1
    total = counts["total"]
    assert total.get("replay", 0) >= 3
    # nothing of its attacks on the other drones' keys, the clock or the operator keys arrived
    assert [k for k, raw in attacked_run["seen"] if _attack_marks(k, raw)] == []


@pytest.mark.process
@pytest.mark.slow
def test_a_frozen_agent_resumes_instead_of_quitting_world_silent(attacked_run):
    d = attacked_run["report"]["per_drone"][1]
    log = (attacked_run["out"] / "agent2.log").read_text(errors="replace")[-2000:]
    assert d["exit_reason"] == "world stopped", (d["exit_reason"], d["rejected_messages"], log)
    assert d["exit_code"] == 0


@pytest.mark.process
@pytest.mark.slow
def test_no_secret_on_command_lines_in_logs_or_the_report(attacked_run):
    out: Path = attacked_run["out"]
    text = (out / "report.json").read_text() if (out / "report.json").exists() else ""
    text += json.dumps(attacked_run["report"])
    for log in out.glob("*.log"):
        text += log.read_text(errors="replace")
    assert "password" not in text.lower()
    files = list((out / "credentials").glob("*.json"))
    assert [f.name for f in files] == ["agent3.credentials.json"]
    secret = load_credentials(files[0]).password
    assert secret not in text


def test_the_operator_may_receive_navdata_but_never_publish_it():
    # the launcher's live view shows each drone's own mode and altitude from its navdata
    rules = {r["id"]: r for r in access_control("swarm", 2)["rules"]}
    assert "imav/swarm/*/navdata" in rules["operator-receives"]["key_exprs"]
    assert "imav/swarm/*/navdata" in rules["operator-subscribes"]["key_exprs"]
    assert not any("navdata" in k for k in rules["operator-publishes"]["key_exprs"])
