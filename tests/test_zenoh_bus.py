"""ZenohBus between two real peer sessions on 127.0.0.1 (multicast scouting off)."""

from __future__ import annotations

import itertools
import math
import time

import pytest

from imavctl.comms import codec
from imavctl.comms.zenoh_bus import (
    ZenohBus,
    key,
    open_listening_session,
    open_session,
    session_config,
)
from imavctl.errors import UsageError
from imavctl.messages import PoseShare


def _wait(predicate, timeout_s: float = 15.0) -> bool:  # generous: CI machines are busy
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_config_is_loopback_without_multicast():
    given = session_config(connect=["tcp/127.0.0.1:7998"], listen=["tcp/127.0.0.1:7999"])
    assert given.get_json("listen/endpoints") == '["tcp/127.0.0.1:7999"]'
    assert given.get_json("connect/endpoints") == '["tcp/127.0.0.1:7998"]'
    assert given.get_json("scouting/multicast/enabled") == "false"
    config = session_config()
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert config.get_json("transport/link/tx/lease") == "1000"
    with pytest.raises(UsageError, match="not of the form"):
        session_config(listen=["127.0.0.1"])


def test_two_sessions_exchange_poses_and_count_malformed():
    s1, endpoint = open_listening_session()
    with (
        s1,
        open_session(connect=[endpoint], listen=["tcp/127.0.0.1:0"]) as s2,
    ):
        bus1 = ZenohBus(s1, "t", 1)
        bus2 = ZenohBus(s2, "t", 2)
        attacker = s2.declare_publisher(key("t", 3, "pose"))
        probe = itertools.count(1)  # warm-up probes: each its own sequence number, below 1000
        # wait until the subscription is known to the other side (first message through)
        assert _wait(
            lambda: (
                bus2.publish(PoseShare(2, 0.0, next(probe), 0.0, 0.0, 0.0, 0.0, True)),
                bus1.received > 0,
            )[1]
        )
        assert _wait(
            lambda: (
                bus1.publish(PoseShare(1, 0.0, next(probe), 0.0, 0.0, 0.0, 0.0, True)),
                bus2.received > 0,
            )[1]
        )
        bus1.receive(0.0)
        bus2.receive(0.0)

        for seq in range(1001, 1011):
            bus2.publish(PoseShare(2, 0.1 * (seq - 1000), seq, seq - 999.0, 2.0, 1.5, 0.25, True))
        attacker.put(b'{"t":"pose","v":1,"d":{"drone_id":3,"x":NaN}}')
        attacker.put(b"\x00garbage")
        attacker.put(
            codec.encode(PoseShare(4, 1.0, 1, 0.0, 0.0, 0.0, 0.0, True))
        )  # key says 3, payload 4
        bus1.publish(PoseShare(1, 1.0, 1011, 5.0, 5.0, 1.0, 0.0, True))
        assert _wait(lambda: bus1.rejected >= 3 and bus1.received >= 11)
        # warm-up poses may still trickle in after the drain above: not part of the check
        got = [m for m in bus1.receive(1.0) if m.seq > 1000]
        assert [m.seq for m in got] == list(range(1001, 1011))
        assert got[-1] == PoseShare(2, 1.0, 1010, 11.0, 2.0, 1.5, 0.25, True)
        assert bus1.rejected == 3
        assert bus1.rejects.counts() == {"malformed": 2, "wrong_key": 1}
        assert "drone 4" in (bus1.last_rejection or "")
        assert [m for m in bus1.receive(2.0) if m.seq > 1000] == []  # each message once
        # own poses are not delivered back to the sender; the agent still works after rejects
        assert _wait(lambda: bus2.received >= 2)
        assert all(m.drone_id == 1 for m in bus2.receive(3.0))
        bus1.close()
        bus2.close()


def test_unsendable_poses_are_counted_and_yaw_is_wrapped():
    s1, endpoint = open_listening_session()
    with (
        s1,
        open_session(connect=[endpoint], listen=["tcp/127.0.0.1:0"]) as s2,
    ):
        bus1 = ZenohBus(s1, "u", 1)
        bus2 = ZenohBus(s2, "u", 2)
        probe = itertools.count(1)
        assert _wait(
            lambda: (
                bus2.publish(PoseShare(2, 0.0, next(probe), 0.0, 0.0, 0.0, 0.0, True)),
                bus1.received > 0,
            )[1]
        )
        bus1.receive(0.0)
        nan = PoseShare(2, 1.0, 1001, float("nan"), 0.0, 1.0, 0.0, True)  # a diverged estimate
        bus2.publish(nan)
        bus2.publish(PoseShare(2, 1.0, 1002, 1.0, 0.0, 1.0, 250.0, True))  # yaw beyond +-100 rad
        assert bus2.unsendable == 1 and bus2.published >= 2
        # late copies of the probes may still arrive: collect until seq 1002 is in
        got: list = []
        assert _wait(
            lambda: (got.extend(m for m in bus1.receive(1.0) if m.seq == 1002), len(got) > 0)[1]
        )
        assert len(got) == 1 and abs(got[0].yaw_rad - math.remainder(250.0, math.tau)) < 1e-9
        assert abs(got[0].yaw_rad) <= math.pi
        assert bus1.rejected == 0
