import pytest

from imavctl.errors import UsageError
from imavctl.runtime.faults import parse_fault


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("silent:2@60", {"kind": "silent", "drone": 2, "t0_s": 60.0}),
        ("loss:0.3", {"kind": "loss", "drone": None, "value": 0.3}),
        ("loss:0.5@3", {"kind": "loss", "drone": 3, "value": 0.5}),
        ("latency:0.2~0.05", {"kind": "latency", "value": 0.2, "jitter_s": 0.05}),
        ("blind:1@30-60", {"kind": "blind", "drone": 1, "t0_s": 30.0, "t1_s": 60.0}),
        ("battery:2x3", {"kind": "battery", "drone": 2, "value": 3.0}),
        ("link:1@40-45.5", {"kind": "link", "drone": 1, "t0_s": 40.0, "t1_s": 45.5}),
    ],
)
def test_fault_specs_parse(spec, expected):
    fault = parse_fault(spec, 3)
    for key, value in expected.items():
        assert getattr(fault, key) == value


@pytest.mark.parametrize(
    "spec",
    ["crash:1", "silent:9@1", "loss:1.5", "blind:1@5-2", "battery:1x0", "silent:two@3", "loss:nan"],
)
def test_bad_fault_specs_are_usage_errors_with_a_hint(spec):
    with pytest.raises(UsageError) as err:
        parse_fault(spec, 3)
    assert spec in err.value.message
