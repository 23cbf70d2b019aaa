"""A drone whose position uncertainty grew on a blind stretch turns its camera to known markers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from imavctl.agent.safety_relocalize import (
    LOST_SIGMA_M,
    RELOCALIZED_SIGMA_M,
    RelocalizeWatch,
    position_std_m,
)
from imavctl.messages import LocalizationEstimate

ROOT = Path(__file__).resolve().parents[1]


def _estimate(std_m: float) -> LocalizationEstimate:
    cov = np.diag([std_m**2 / 2, std_m**2 / 2, 0.01, 0.01, 0.01, 0.01])
    return LocalizationEstimate(0.0, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), cov)


def test_position_std_is_the_horizontal_one():
    assert position_std_m(_estimate(0.3)) == pytest.approx(0.3)
    cov = np.diag([np.inf, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert position_std_m(LocalizationEstimate(0.0, (0.0,) * 6, cov)) == math.inf


def test_the_watch_has_hysteresis_and_says_when_it_changes():
    watch = RelocalizeWatch()
    assert watch.step(_estimate(LOST_SIGMA_M - 0.01)) == (False, None)
    lost, text = watch.step(_estimate(LOST_SIGMA_M + 0.01))
    assert lost and text and "camera on the known markers" in text
    # between the two thresholds it keeps looking, and says nothing more
    assert watch.step(_estimate(RELOCALIZED_SIGMA_M + 0.01)) == (True, None)
    lost, text = watch.step(_estimate(RELOCALIZED_SIGMA_M - 0.01))
    assert not lost and text and "re-localized" in text
    assert watch.step(_estimate(RELOCALIZED_SIGMA_M + 0.05)) == (False, None)
    # no estimate (not flying under the agent's control): no, and it starts afresh
    watch.step(_estimate(1.0))
    assert watch.step(None) == (False, None) and not watch.active
    with pytest.raises(ValueError):
        RelocalizeWatch(0.1, 0.2)


def test_a_drone_lost_on_a_blind_leg_looks_at_markers_and_relocalizes():
    """no_marker_in_view.imav flies the east side facing the net (W507): with the default real
    profile the odometry drifts and the position std grows past LOST_SIGMA_M. The agent then
    turns the camera away from the mission's 0 deg to the known markers, re-localizes and
    goes back to the mission's yaw. Without the rule the std grows for the whole leg."""
    from imavctl.sim.realism import real_profile
    from tests.sim_agent import one_sim_agent

    world, agent, network, _ = one_sim_agent(
        ROOT / "examples" / "broken" / "no_marker_in_view.imav", seed=1, realism=real_profile()
    )
    dt = 1.0 / 200.0
    lost_at = back_at = None
    yaw_while_lost: list[float] = []
    while world.time_s < 90.0 and back_at is None:
        world.step(dt)
        now = network.now_s = world.time_s
        if now + 1e-9 < agent.next_due_s:
            continue
        agent.step(now)
        if agent.relocalize.active:
            lost_at = lost_at if lost_at is not None else now
            yaw_while_lost.append(agent.yaw_ref_rad)
        elif lost_at is not None:
            back_at = now
    assert lost_at is not None, "the position std never passed the threshold"
    assert back_at is not None, "never re-localized"
    events = [text for _, text in agent.events]
    assert any("camera on the known markers" in t for t in events)
    assert any("re-localized" in t for t in events)
    # looked elsewhere than the mission's "facing 0 deg" while lost, and 0 deg again after
    assert max(abs(y) for y in yaw_while_lost) > math.radians(45.0)
    assert position_std_m(agent.estimate) < RELOCALIZED_SIGMA_M
    assert agent.yaw_ref_rad == pytest.approx(0.0)
