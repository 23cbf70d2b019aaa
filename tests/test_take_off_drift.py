"""The estimators see the take-off: a drone that drifts while it climbs (the real profile's
drafts) starts its estimate where it is, not at the pad.

The reproduction: the lab example (examples/lab_short.imav), seed 3 of the real profile. The
drone drifts about 0.4 m west while taking off; with the estimators started only once it hovers
(the original's rule), the estimate began at the pad, 0.4 m off with a 5 cm sigma, the
localization gated out the door's markers that would have corrected it, and the drone flew into
the door frame."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from imavctl import messages as m

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_estimate_follows_the_drift_of_the_take_off():
    from imavctl.sim.realism import real_profile
    from tests.sim_agent import one_sim_agent

    world, agent, network, arena = one_sim_agent(
        ROOT / "examples" / "lab_short.imav", seed=3, realism=real_profile()
    )
    pad = arena.pad_for(0)
    dt = 1.0 / 200.0
    hovering_s = None
    while world.time_s < 8.0:
        world.step(dt)
        now = world.time_s
        network.now_s = now
        if now + 1e-9 >= agent.next_due_s:
            agent.step(now)
        if hovering_s is None and world.flight_mode(0) in (
            m.FlightMode.HOVERING,
            m.FlightMode.FLYING,
        ):
            hovering_s = now
            truth = world.truth_pose(0)
            estimate = agent.pose()
            drift = math.hypot(truth[0] - pad.x, truth[1] - pad.y)
            error = math.hypot(truth[0] - estimate[0], truth[1] - estimate[1])
            assert drift > 0.2  # the case: the climb drifted
            assert error < 0.5 * drift, (truth, estimate)
    assert hovering_s is not None
