"""Swarm behaviour in the lockstep sim, on the small lab arena (fast): offline detection, pose
loss, battery, blind camera and link faults. The IMAV acceptance runs (5 and 7 drones, seeds
1-5) are documented commands, too long for the test suite."""

import pytest

from imavctl.dsl.compiler import load_mission
from imavctl.runtime.faults import parse_fault
from imavctl.runtime.lockstep import SimOptions, run_simulation


@pytest.fixture(scope="module")
def lab(root):
    return load_mission(root / "examples" / "lab_short.imav")


def _run(lab, drones, faults=(), seed=1, **kw):
    graph, arena = lab
    options = SimOptions(
        drones=drones,
        seed=seed,
        stagger_s=4.0,
        faults=[parse_fault(f, drones) for f in faults],
        **kw,
    )
    return run_simulation(graph, arena, options).report


def test_three_drones_share_poses_and_finish_without_collision(lab):
    r = _run(lab, 3)
    assert r["all_missions_completed"] and r["collisions"] == 0
    assert r["min_separation_m"] > 2 * 0.15  # lab drone radius 0.15 m
    for d in r["per_drone"]:
        assert d["neighbour_poses_received"] > 100


def test_silent_agent_is_marked_offline_within_timeout_plus_half_a_second(lab):
    r = _run(lab, 3, ["silent:2@20"])
    assert r["faults"] == ["silent:2@20"]
    silent = r["per_drone"][1]
    assert silent["silenced"] and any("silent" in text for _, text in silent["events"])
    for d in (r["per_drone"][0], r["per_drone"][2]):
        detections = [o for o in d["offline_detections"] if o["drone"] == 2]
        assert len(detections) == 1
        assert 5.0 <= detections[0]["delay_s"] <= 5.5
        assert detections[0]["last_heard_s"] <= 20.0 + 1e-6
        assert d["mission_completed"]
    assert r["collisions"] == 0


def test_thirty_percent_pose_loss_still_finishes_without_collision(lab):
    r = _run(lab, 3, ["loss:0.3"])
    assert r["all_missions_completed"] and r["collisions"] == 0
    dropped = r["pose_messages_dropped"]
    delivered_or_dropped = r["pose_messages_sent"] * 2  # each message goes to 2 receivers
    assert dropped / delivered_or_dropped == pytest.approx(0.3, abs=0.04)
    for d in r["per_drone"]:
        assert d["offline_detections"] == []  # 30 % loss at 20 Hz never looks like 5 s of silence


def test_fast_battery_drain_lands_early_and_says_why(lab):
    r = _run(lab, 1, ["battery:1x60"])
    d = r["per_drone"][0]
    assert not d["mission_completed"]
    assert any("battery" in text for _, text in d["events"])
    assert d["final_state"] == "landed" and r["collisions"] == 0


def test_link_loss_hovers_then_resumes_and_completes(lab):
    r = _run(lab, 1, ["link:1@12-16"])
    d = r["per_drone"][0]
    texts = [text for _, text in d["events"]]
    assert any("link to the drone lost" in t for t in texts)
    assert any("link recovered" in t for t in texts)
    # the mission clock stops while the drone hovers without its agent
    assert any(t.startswith("mission suspended") for t in texts) and any(
        t.startswith("mission resumed") for t in texts
    )
    assert d["mission_completed"] and r["collisions"] == 0


def test_blind_camera_falls_back_on_odometry_and_still_completes(lab):
    clear = _run(lab, 1, seed=2)["per_drone"][0]
    blind = _run(lab, 1, ["blind:1@0-400"], seed=2)["per_drone"][0]
    assert blind["mission_completed"]
    assert blind["markers_detected"] == 0 and clear["markers_detected"] > 0
    # without markers the estimate is the odometry's, so its error against truth grows
    assert blind["localization_rms_m"] > clear["localization_rms_m"]


def test_agent_rate_keeps_the_phase_as_before():
    """ModuleRate.due (the agent's module rates) against the previous formula: same decisions and the
    same next_s to the bit over irregular, sometimes late, sometimes repeated call times."""
    import math

    import numpy as np

    from imavctl.agent.agent_config import ModuleRate

    for hz in (10.0, 20.0, 30.0, 7.3):
        rate, next_s, now = ModuleRate(hz), 0.0, 0.0
        period = 1.0 / hz
        rng = np.random.default_rng(int(hz * 10))
        for _ in range(3000):
            now += float(rng.choice([0.0, 1 / 200, 1 / 60, period, 3.7 * period]))
            expected = not now + 1e-9 < next_s
            if expected:
                next_s += period * max(1, math.floor((now - next_s) / period) + 1)
            assert rate.due(now) is expected
            assert rate.next_s == next_s


def test_agent_status_to_dict_equals_dataclasses_asdict():
    import dataclasses

    from imavctl.agent.status import AgentStatus

    neighbours = [{"id": 2, "x": 1.0, "offline": False}, {"id": 3, "x": -2.5, "offline": True}]
    status = AgentStatus(
        1,
        3.5,
        "flying",
        "flying",
        "goto",
        2,
        8,
        0,
        1.0,
        2.0,
        1.5,
        0.1,
        0.02,
        88.0,
        True,
        neighbours,
        "planned",
        False,
        1,
        2,
        False,
        False,
    )
    out = status.to_dict()
    assert out == dataclasses.asdict(status)
    out["neighbours"][0]["x"] = 99.0  # a copy: the status itself is not changed
    assert status.neighbours[0]["x"] == 1.0
