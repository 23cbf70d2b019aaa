"""An agent that did not run for a while (SIGSTOP, a starved process, a suspended laptop) notices the
gap itself, does not fly on the estimate it had, hovers until the markers have re-localized it,
then goes on; the same code in `sim` (fault ``freeze:D@T0-T1``) and `run` (tests/test_run_crash.py
freezes a real agent process with SIGSTOP).

Before: the odometry integrated the last command over the whole gap and the localization, whose
covariance had not grown, gated out every marker afterwards: the resumed drone flew its mission
about 9 m off and collided.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from imavctl.agent.supervisor import Supervisor, SupervisorConfig, SupervisorState
from imavctl.dsl.compiler import load_mission
from imavctl.messages import FlightMode, ModeCommand
from imavctl.runtime.faults import freeze_windows, parse_fault, parse_faults
from imavctl.runtime.lockstep import SimOptions, run_simulation

ROOT = Path(__file__).resolve().parents[1]
S = SupervisorState


def _flying_supervisor() -> Supervisor:
    sup = Supervisor(1, SupervisorConfig(relocalize_timeout_s=5.0))
    sup.state = S.OFF_BOARD_CONTROL
    sup.in_system = True
    return sup


def test_an_untrusted_pose_hovers_the_drone_until_it_is_trusted_again():
    sup = _flying_supervisor()
    out = sup.step(10.0, FlightMode.FLYING, True, 90.0, pose_trusted=False)
    assert out.mode_commands == (ModeCommand.HOVER,) and not out.controller_active
    assert sup.state == S.RELOCALIZING
    sup.request("move")  # the scheduler's requests wait
    out = sup.step(11.0, FlightMode.HOVERING, True, 90.0, pose_trusted=False)
    assert out.mode_commands == () and sup.state == S.RELOCALIZING
    out = sup.step(12.0, FlightMode.HOVERING, True, 90.0, pose_trusted=True)
    assert out.mode_commands == (ModeCommand.MOVE,) and out.start_controller
    assert out.controller_active and sup.state == S.OFF_BOARD_CONTROL


def test_a_drone_hovering_without_a_trusted_pose_keeps_hovering_after_it():
    sup = _flying_supervisor()
    sup.state = S.ON_BOARD_HOVERING
    out = sup.step(10.0, FlightMode.HOVERING, True, 90.0, pose_trusted=False)
    assert out.mode_commands == () and sup.state == S.RELOCALIZING
    out = sup.step(11.0, FlightMode.HOVERING, True, 90.0, pose_trusted=True)
    assert out.mode_commands == () and sup.state == S.ON_BOARD_HOVERING


def test_never_re_localized_lands_in_place_and_ignores_later_requests():
    sup = _flying_supervisor()
    sup.step(10.0, FlightMode.FLYING, True, 90.0, pose_trusted=False)
    out = sup.step(14.0, FlightMode.HOVERING, True, 90.0, pose_trusted=False)
    assert out.mode_commands == ()
    out = sup.step(15.0, FlightMode.HOVERING, True, 90.0, pose_trusted=False)
    assert out.mode_commands == (ModeCommand.LAND,) and (sup.grounded or "").startswith(
        "landed in place at 15.0 s: not re-localized"
    )
    assert any(
        text.startswith("15.0s re-localization timed out: landed in place")
        and "not re-localized after 5.0 s" in text
        for text in out.events
    ), out.events
    sup.request("move")  # a scheduler that still wants to fly is not obeyed
    sup.step(16.0, FlightMode.LANDING, True, 90.0, pose_trusted=False)
    out = sup.step(19.0, FlightMode.LANDED, True, 90.0, pose_trusted=False)
    assert sup.state == S.LANDED and not sup.in_system and out.request_done


def test_link_recovery_with_an_untrusted_pose_does_not_resume_control():
    sup = _flying_supervisor()
    out = sup.step(10.0, FlightMode.FLYING, False, 90.0, pose_trusted=False)
    assert out.mode_commands == (ModeCommand.HOVER,) and sup.state == S.LINK_LOST_HOVERING
    out = sup.step(11.0, FlightMode.HOVERING, True, 90.0, pose_trusted=False)
    assert out.mode_commands == () and sup.state == S.RELOCALIZING and not out.controller_active
    out = sup.step(12.0, FlightMode.HOVERING, True, 90.0, pose_trusted=True)
    assert out.mode_commands == (ModeCommand.MOVE,) and sup.state == S.OFF_BOARD_CONTROL


def test_a_drone_that_went_to_its_own_hover_is_told_to_move_again():
    """Its command watchdog (or the world's, after a stalled agent) hovered it: our commands do
    nothing until MOVE; a just-sent MOVE gets time to show in the navdata."""
    sup = Supervisor(1)
    sup.state = S.ON_BOARD_HOVERING
    sup.request("move")
    out = sup.step(0.0, FlightMode.HOVERING, True, 90.0)
    assert out.mode_commands == (ModeCommand.MOVE,)
    out = sup.step(0.5, FlightMode.HOVERING, True, 90.0)  # navdata not caught up yet
    assert out.mode_commands == ()
    out = sup.step(1.0, FlightMode.FLYING, True, 90.0)
    # an AR Drone's watchdog hover that the next command ends: nothing to do
    for t_s in (3.0, 3.6, 4.2):
        assert sup.step(t_s, FlightMode.HOVERING, True, 90.0).mode_commands == ()
        assert sup.step(t_s + 0.3, FlightMode.FLYING, True, 90.0).mode_commands == ()
    out = sup.step(5.0, FlightMode.HOVERING, True, 90.0)
    assert out.mode_commands == ()
    out = sup.step(6.05, FlightMode.HOVERING, True, 90.0)  # hovering for more than a second
    assert out.mode_commands == (ModeCommand.MOVE,) and out.start_controller
    out = sup.step(6.5, FlightMode.HOVERING, True, 90.0)
    assert out.mode_commands == ()


def test_freeze_fault_syntax():
    fault = parse_fault("freeze:2@40-55", 3)
    assert (fault.kind, fault.drone, fault.t0_s, fault.t1_s) == ("freeze", 2, 40.0, 55.0)
    faults = parse_faults(["freeze:2@60-61", "freeze:2@40-55", "freeze:1@3-4"], 3)
    assert freeze_windows(faults, 2) == [(40.0, 55.0), (60.0, 61.0)]


@pytest.mark.slow
def test_a_frozen_agent_re_localizes_before_it_flies_on_in_sim():
    """short.imav, 2 drones: agent 2 frozen 40-55 s (its drone held the last command, then
    hovered, drifting 1.3 m from where the agent last knew it), then run again until 80 s,
    handed first the detection it had not read before the freeze (as `run` hands it over)."""
    graph, arena = load_mission(ROOT / "examples" / "short.imav")
    options = SimOptions(drones=2, duration_s=80.0, faults=[parse_fault("freeze:2@40-55", 2)])
    result = run_simulation(graph, arena, options)
    report = result.report
    assert report["collisions"] == 0, report["collision_events"]
    frozen = report["per_drone"][1]
    texts = [text for _, text in frozen["events"]]
    assert any(text.startswith("no step for 15.0 s") for text in texts), texts
    assert any("re-localized on markers" in text for text in texts), texts
    assert any("pose trusted again" in text for text in texts), texts
    agent = result.agents[1]
    assert agent.step_gap.gaps and math.isclose(agent.step_gap.gaps[0][1], 15.0, abs_tol=0.1)
    # the held-over detection (from where the drone was at 40 s) was dropped, not corrected on:
    # before, it collapsed the widened estimate there and the drone flew on 1.3 m off
    assert agent.step_gap.stale_dropped == 1
    # flying on again, on a good estimate (before the fix it stayed about 9 m off)
    truth = np.array(result.world.truth_pose(1)[:2])
    assert math.dist(agent.pose()[:2], truth) < 0.3
    assert (
        agent.supervisor.state == S.OFF_BOARD_CONTROL and agent.step_gap.untrusted_since_s is None
    )
