"""SwarmMetrics: the compiled truth geometry (clearances, separations, contacts) against the
brute-force oracle of tests/oracles/swarm_truth.py; flight phases and the verdict."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from imavctl.analysis.metrics import SwarmMetrics
from tests.oracles.swarm_truth import Frame, TruthFigures, truth_figures


def _compare(metrics: SwarmMetrics, oracle: TruthFigures) -> None:
    """SwarmMetrics' report figures against the oracle's (1e-9 m: physical, not bit-exact)."""
    for i, expected in enumerate(oracle.per_drone):
        got = metrics.per_drone(i)
        for key, value in expected.items():
            if value is None or isinstance(value, int):
                assert got[key] == value, (i, key)
            else:
                assert got[key] == pytest.approx(value, rel=0, abs=1e-9), (i, key)
    summary = metrics.swarm_summary()
    if oracle.min_separation_m is None:
        assert summary["min_separation_m"] is None
    else:
        assert summary["min_separation_m"] == pytest.approx(oracle.min_separation_m, abs=1e-9)
    assert summary["drone_drone_collisions"] == oracle.drone_drone_collisions
    obstacle = sum(d["obstacle_collisions"] for d in oracle.per_drone)
    assert summary["collisions"] == oracle.drone_drone_collisions + obstacle

    def key(e: dict) -> tuple:
        return (e["t_s"], e["drone"], e["with"])

    assert sorted(metrics.collision_events, key=key) == sorted(oracle.collision_events, key=key)


_N = 4
_coord = st.floats(-1.0, 1.0)
_frame = st.tuples(
    st.lists(
        st.tuples(
            st.floats(-2.5, 10.5), st.floats(-0.5, 10.5), st.floats(0.0, 2.6), st.floats(-4.0, 4.0)
        ),
        min_size=_N,
        max_size=_N,
    ),
    st.lists(st.booleans(), min_size=_N, max_size=_N),
    st.lists(st.sampled_from(["none", "loc", "odo", "both"]), min_size=_N, max_size=_N),
)


@settings(max_examples=80, deadline=None)
@given(st.lists(_frame, min_size=1, max_size=6), st.floats(0.0, 0.3), st.booleans())
def test_sample_equals_the_textbook_oracle(imav_arena, frames, spread_m, read_only_view):
    """Random fleets over the IMAV arena (inside and around the walls, windows and poles, drones
    close to each other, some landed, with and without estimates): the clearances, separations,
    contacts, events and estimate errors of a brute-force oracle. truth may be the World's
    read-only (N, 6) view."""
    metrics = SwarmMetrics(imav_arena, _N)
    replay = []
    for k, (poses, airborne, estimates) in enumerate(frames):
        state = np.zeros((_N, 12))
        for i, (x, y, z, yaw) in enumerate(poses):
            # a cluster: drones 1.. near drone 0 at spread_m, so that pairs come into contact
            state[i, :4] = (
                (x, y, z, yaw)
                if i == 0 or spread_m == 0.0
                else (
                    poses[0][0] + spread_m * math.cos(i),
                    poses[0][1] + spread_m * math.sin(i),
                    z,
                    yaw,
                )
            )
        truth = state[:, :6]
        if read_only_view:
            truth.flags.writeable = False
        else:
            truth = truth.copy()
        loc = [
            tuple(state[i, :6] + 0.05 * i) if estimates[i] in ("loc", "both") else None
            for i in range(_N)
        ]
        odo = [
            tuple(state[i, :6] - 0.03 * i) if estimates[i] in ("odo", "both") else None
            for i in range(_N)
        ]
        metrics.sample(0.05 * k, truth, np.array(airborne), loc, odo)
        replay.append(Frame(0.05 * k, state[:, :6].tolist(), list(airborne), loc, odo))
    oracle = truth_figures(imav_arena, replay, metrics.sample_period_s)
    assume(oracle.margin_m > 1e-9)  # a contact decided by rounding is no test of either side
    _compare(metrics, oracle)


def test_a_drone_through_a_window_frame_collides(imav_arena):
    """Inside the big window's opening at the wrong height: a collision; at the right height: none."""
    wall, window = next((w, win) for w, win in imav_arena.windows if win.name == "big_window")
    along = (window.from_m + window.to_m) / 2
    x, y = wall.point_at(along)
    metrics = SwarmMetrics(imav_arena, 1)
    metrics.sample(
        0.0,
        np.array([[x, y, (window.bottom_m + window.top_m) / 2, 0.0, 0.0, 0.0]]),
        np.array([True]),
        [None],
        [None],
    )
    assert metrics.per_drone(0)["obstacle_collisions"] == 0
    metrics.sample(
        0.05, np.array([[x, y, window.top_m, 0.0, 0.0, 0.0]]), np.array([True]), [None], [None]
    )
    assert metrics.per_drone(0)["obstacle_collisions"] == 1
    # the real figure, not a sentinel: at the top edge the drone is in the wall by its radius
    assert metrics.per_drone(0)["min_obstacle_clearance_m"] == pytest.approx(
        -imav_arena.drone.radius_m
    )


# ---- phases of the tracking errors and the verdict --------------------------------------------


@dataclasses.dataclass
class _Out:
    task_index: int
    task_kind: str = "goto"
    finished: bool = False


def test_flight_phases_exclude_the_take_off_transient_and_the_landing(root):
    from imavctl.analysis.metrics import FlightPhases
    from imavctl.dsl.compiler import load_mission
    from imavctl.messages import FlightMode

    graph, _ = load_mission(root / "examples" / "short.imav")
    kinds = [t.kind for t in graph.tasks]
    phases = FlightPhases(graph)
    first = phases.first_mission_index
    assert kinds[:first] == ["take_off", "goto"]  # the take-off and the climb in place
    flying = FlightMode.FLYING
    assert phases.phase(None, FlightMode.LANDED, 0.0) == "take-off"
    assert phases.phase(_Out(0, "take_off"), FlightMode.TAKING_OFF, 0.8) == "take-off"
    assert phases.phase(_Out(1), flying, 0.4) == "take-off"  # the climb
    # the first move, until the height settles within 5 cm, then for good
    assert phases.phase(_Out(first), flying, 0.3) == "take-off"
    assert phases.phase(_Out(first), flying, 0.04) == "mission"
    assert phases.phase(_Out(first + 1), flying, 0.3) == "mission"
    assert phases.phase(_Out(first + 1, "land"), flying, 0.0) == "landing"
    assert phases.phase(_Out(first + 1), FlightMode.LANDING, 0.0) == "landing"
    assert phases.phase(_Out(first + 1, finished=True), FlightMode.LANDED, 0.0) == "landing"


def test_only_mission_phase_tracking_samples_are_scored(imav_arena):
    metrics = SwarmMetrics(imav_arena, 1)
    sample = {
        "cross_track_error_m": 0.3,
        "horizontal_error_m": 0.0,
        "vertical_error_m": 0.3,
        "yaw_error_deg": 10.0,
    }
    assert not metrics.add_tracking(0, {**sample, "phase": "take-off"})
    assert metrics.add_tracking(0, {**sample, "phase": "mission"})
    assert metrics.add_tracking(0, {**sample, "cross_track_error_m": 0.1, "phase": "mission"})
    assert not metrics.add_tracking(0, {**sample, "vertical_error_m": "x", "phase": "mission"})
    assert not metrics.add_tracking(0, {"phase": "mission"})
    entry = metrics.per_drone(0)
    assert entry["tracking_samples"] == 2
    assert entry["rms_cross_track_m"] == pytest.approx(math.sqrt((0.09 + 0.01) / 2))
    assert entry["rms_yaw_deg"] == pytest.approx(10.0)


def _report(**drone):
    entry = {"id": 1, "mission_completed": True, "collisions": 0, **drone}
    return {"per_drone": [entry], "makespan_s": 80.0, "sim_time_s": 80.0}


def test_the_verdict_passes_only_completed_missions_without_collisions():
    from imavctl.analysis.verdict import verdict

    passed = verdict(_report())
    assert passed.passed and passed.exit_code == 0
    assert passed.line == "PASSED: 1 mission completed without a collision (makespan 80.0 s)"
    collided = verdict(_report(collisions=2))
    assert collided.exit_code == 1 and collided.line == "FAILED: drone 1: 2 collisions"
    timed_out = verdict({**_report(mission_completed=False), "timed_out": True})
    assert timed_out.line == "FAILED: drone 1: mission not completed (safety timeout at 80.0 s)"
    silent = verdict(_report(mission_completed=False, silenced=True))
    assert silent.line == "FAILED: drone 1: mission not completed (its agent fell silent)"
    interrupted = verdict({**_report(mission_completed=False), "stop_reason": "interrupted twice"})
    assert interrupted.line == "FAILED: drone 1: mission not completed (interrupted twice)"
    assert not verdict({"per_drone": []}).passed
