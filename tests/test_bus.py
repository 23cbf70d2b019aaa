import numpy as np
import pytest

from imavctl.agent.messages import PoseShare
from imavctl.comms.bus import InProcessNetwork, LinkQuality


def _msg(i, t=0.0):
    return PoseShare(i, t, 1, float(i), 0.0, 1.5, 0.0, True)


def test_broadcast_reaches_everyone_but_the_sender():
    net = InProcessNetwork([1, 2, 3], np.random.default_rng(0))
    buses = {i: net.endpoint(i) for i in (1, 2, 3)}
    buses[1].publish(_msg(1))
    assert buses[1].receive(0.0) == []
    assert [m.drone_id for m in buses[2].receive(0.0)] == [1]
    assert [m.drone_id for m in buses[3].receive(0.0)] == [1]
    assert buses[2].receive(0.0) == []  # each message delivered once


def test_latency_delays_delivery():
    net = InProcessNetwork([1, 2], np.random.default_rng(0), LinkQuality(latency_s=0.2))
    net.endpoint(1).publish(_msg(1))
    bus2 = net.endpoint(2)
    assert bus2.receive(0.19) == []
    assert len(bus2.receive(0.2)) == 1


def test_loss_rate_is_respected_and_seeded():
    def run(seed):
        net = InProcessNetwork([1, 2], np.random.default_rng(seed), LinkQuality(loss=0.3))
        for k in range(4000):
            net.endpoint(1).publish(_msg(1, k))
        return len(net.endpoint(2).receive(1.0))

    received = run(1)
    assert received == run(1)
    assert received / 4000 == pytest.approx(0.7, abs=0.03)


def test_silenced_sender_reaches_nobody():
    net = InProcessNetwork([1, 2], np.random.default_rng(0))
    net.silenced.add(1)
    net.endpoint(1).publish(_msg(1))
    assert net.endpoint(2).receive(1.0) == [] and net.dropped == 1
