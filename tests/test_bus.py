import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.comms.bus import InProcessNetwork, LinkQuality
from imavctl.messages import PoseShare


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


def _message_classes():
    import dataclasses

    from imavctl import messages

    return [
        c for c in vars(messages).values() if isinstance(c, type) and dataclasses.is_dataclass(c)
    ]


@pytest.mark.parametrize("cls", _message_classes(), ids=lambda c: c.__name__)
def test_messages_fast_init_is_the_dataclass_init(cls):
    """Every message (fast __init__ through the slot descriptors): positional and keyword arguments,
    defaults and default factories as the plain frozen dataclass of the same fields; still frozen,
    equal, hashable when its fields are, picklable."""
    import dataclasses
    import pickle

    fields = dataclasses.fields(cls)
    plain = dataclasses.make_dataclass(
        cls.__name__, [(f.name, f.type, f) for f in fields], frozen=True, slots=True
    )
    required = [
        f
        for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    values = {f.name: (k + 1) * 1.5 for k, f in enumerate(fields)}
    # only the required fields: the defaults and factories fill the rest
    a = cls(*[values[f.name] for f in required])
    b = plain(*[values[f.name] for f in required])
    for f in fields:
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and np.array_equal(x, y)
        else:
            assert x == y, f.name
    factory_fields = [f.name for f in fields if f.default_factory is not dataclasses.MISSING]
    for name in factory_fields:  # a fresh object per instance
        assert getattr(a, name) is not getattr(cls(*[values[f.name] for f in required]), name)
    # every field given, by keyword
    full = cls(**values)
    assert [getattr(full, f.name) for f in fields] == list(values.values())
    assert full == cls(*values.values()) and full != cls(**{**values, fields[0].name: -1.0})
    assert hash(full) == hash(cls(**values))
    assert pickle.loads(pickle.dumps(full)) == full
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(full, fields[0].name, 0.0)
    with pytest.raises(TypeError):
        cls(*values.values(), 0.0)
    assert repr(full).startswith(cls.__name__ + "(")


class _QueuePerReceiver:
    """The in-process network's definition: every message pushed into each other receiver's
    priority queue at its delivery time (send order breaks ties), popped when due."""

    def __init__(self, ids, rng, quality):
        self.queues = {i: [] for i in ids}
        self.rng, self.quality, self.order, self.now_s = rng, quality, 0, 0.0
        self.sender_quality = {}

    def send(self, message):
        import heapq

        quality = self.sender_quality.get(message.drone_id, self.quality)
        for receiver, queue in self.queues.items():
            if receiver == message.drone_id:
                continue
            if quality.loss > 0.0 and self.rng.random() < quality.loss:
                continue
            delay = quality.latency_s
            if quality.jitter_s > 0.0:
                delay += abs(self.rng.normal(0.0, quality.jitter_s))
            self.order += 1
            heapq.heappush(queue, (self.now_s + delay, self.order, message))

    def receive(self, receiver, now_s):
        import heapq

        queue, out = self.queues[receiver], []
        while queue and queue[0][0] <= now_s:
            out.append(heapq.heappop(queue)[2])
        return out


_LINKS = st.sampled_from(
    [
        LinkQuality(),
        LinkQuality(latency_s=0.1),
        LinkQuality(latency_s=0.03, jitter_s=0.02),
        LinkQuality(loss=0.3),
        LinkQuality(loss=0.2, latency_s=0.05),
    ]
)


@given(
    seed=st.integers(0, 2**16),
    default=_LINKS,
    own=st.dictionaries(st.integers(1, 4), _LINKS, max_size=2),
    steps=st.lists(
        st.tuples(st.floats(0.0, 0.08), st.integers(1, 4), st.booleans(), st.integers(1, 4)),
        min_size=1,
        max_size=300,
    ),
)
@settings(max_examples=150, deadline=None)
def test_network_delivers_as_one_queue_per_receiver(seed, default, own, steps):
    """Whatever the senders' link qualities (the same for all or their own), the network hands
    each receiver the messages its own priority queue would, in the same order: the log shared by
    the receivers of a message without draws, its trimming (a small threshold here) included."""
    import imavctl.comms.bus as bus

    saved, bus._LOG_TRIM = bus._LOG_TRIM, 3
    try:
        ids = [1, 2, 3, 4]
        net = InProcessNetwork(ids, np.random.default_rng(seed), default)
        ref = _QueuePerReceiver(ids, np.random.default_rng(seed), default)
        net.sender_quality.update(own)
        ref.sender_quality.update(own)
        now_s = 0.0
        for seq, (advance_s, sender, receive, receiver) in enumerate(steps):
            now_s += advance_s
            net.now_s = ref.now_s = now_s
            message = PoseShare(sender, now_s, seq, float(sender), 0.0, 1.5, 0.0, True)
            net.endpoint(sender).publish(message)
            ref.send(message)
            if receive:
                got = net.endpoint(receiver).receive(now_s)
                assert [m.seq for m in got] == [m.seq for m in ref.receive(receiver, now_s)]
        for receiver in ids:
            got = net.endpoint(receiver).receive(now_s + 1.0)
            assert [m.seq for m in got] == [m.seq for m in ref.receive(receiver, now_s + 1.0)]
    finally:
        bus._LOG_TRIM = saved
