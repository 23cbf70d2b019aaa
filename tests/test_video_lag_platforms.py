"""The video lag of the real drivers: a platform figure, set from the platform in `run --fleet`,
and served by the emulators (emulate/video.py)."""

from __future__ import annotations

import math

import pytest

from imavctl.emulate.video import DelayedFrames
from imavctl.platform.registry import platform_info
from imavctl.sim.realism import real_profile


@pytest.mark.parametrize("platform", ["ardrone2", "tello"])
def test_the_platform_lag_is_the_simulators(platform):
    # one figure: what the simulator's real profile delays the video by, behind the navdata
    assert platform_info(platform).video_lag_s == pytest.approx(
        real_profile(platform).video_lag_s()
    )
    assert platform_info(platform).video_lag_s > 0.0


def test_every_real_platform_has_a_lag_and_the_world_none():
    assert platform_info("mavlink").video_lag_s > 0.0
    assert platform_info("sim").video_lag_s == 0.0  # `run --drones N`: the ideal World


def test_frames_leave_the_lag_after_they_were_rendered_in_order():
    delayed: DelayedFrames[str] = DelayedFrames(0.075)
    assert delayed.next_due_s() == math.inf and delayed.due(10.0) == []
    delayed.push(1.0, "a")
    delayed.push(1.05, "b")
    assert delayed.next_due_s() == pytest.approx(1.075)
    assert delayed.due(1.07) == []
    assert delayed.due(1.08) == ["a"]
    assert delayed.due(2.0) == ["b"]
    delayed.push(3.0, "c")
    delayed.clear()  # the link went down: what was on its way is lost
    assert delayed.due(10.0) == []
    with pytest.raises(ValueError):
        DelayedFrames(-0.1)
