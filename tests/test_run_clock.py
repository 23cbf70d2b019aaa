"""The agent's clock follows the world's heartbeats: delay filtered, lag drops followed."""

from __future__ import annotations

import pytest

from imavctl.comms.codec import WorldClock
from imavctl.runtime.world_clock import OFFSET_WINDOW_S, WorldClockFollower


def test_offset_is_the_least_delayed_heartbeat_of_the_window():
    clock = WorldClockFollower()
    assert clock.now(100.0) is None
    clock.on_clock("", WorldClock(0.0, False, False, 3), mono=100.0)  # not running yet: no time
    assert clock.now(100.0) is None and clock.n_drones == 3 and not clock.running
    # heartbeats sent at world time t arrive 5..40 ms later; the world started at mono 100.0
    for k, delay in enumerate((0.040, 0.005, 0.020, 0.030)):
        clock.on_clock("", WorldClock(0.2 * k, True, False, 3), mono=100.0 + 0.2 * k + delay)
    assert clock.running
    assert clock.now(101.0) == pytest.approx(
        1.0 - 0.005, abs=1e-9
    )  # off by the smallest delay only


def test_offset_follows_a_world_that_dropped_lag():
    clock = WorldClockFollower()
    for k in range(10):
        clock.on_clock("", WorldClock(0.2 * k, True, False, 1), mono=50.0 + 0.2 * k)
    assert clock.now(52.0) == pytest.approx(2.0)
    # the world fell behind and skipped 0.5 s of its time: heartbeats now say 0.5 s less
    for k in range(10, 10 + int(OFFSET_WINDOW_S / 0.2) + 2):
        clock.on_clock("", WorldClock(0.2 * k - 0.5, True, False, 1), mono=50.0 + 0.2 * k)
    t = 50.0 + 0.2 * (10 + int(OFFSET_WINDOW_S / 0.2) + 1)
    assert clock.now(t) == pytest.approx(t - 50.0 - 0.5)


def test_stopping_is_sticky_and_silence_measured():
    clock = WorldClockFollower()
    assert clock.silent_s(10.0) == float("inf")
    clock.on_clock("", WorldClock(1.0, True, True, 1), mono=10.0)
    clock.on_clock("", WorldClock(1.2, True, False, 1), mono=10.2)
    assert clock.stopping
    assert clock.silent_s(12.7) == pytest.approx(2.5)
