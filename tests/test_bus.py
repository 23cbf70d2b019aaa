import numpy as np
import pytest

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
