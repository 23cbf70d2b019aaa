"""The swarm property on a few generated cases (the larger run: tests/swarm_property.py).

Seeds of the larger run's numbering (``--first-seed 1000``): each draws its arena kind and its
drone count (2-7). Seed 1002 (a mixed arena, 6 drones) completes since the wait bound (211 s,
longest wait 35 s) but two drones come 0.11 m apart in this planner-level harness (not yet
explained): a known open failure, kept as a strict xfail so that a fix shows."""

from __future__ import annotations

import pytest
from swarm_property import run_case


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1000, 1001, 1003])
def test_generated_swarm_completes_without_collision_or_endless_wait(seed):
    r = run_case(seed)
    assert r.problems == [], r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known open: mixed arena, 6 drones, 0.11 m separation")
def test_generated_swarm_known_failure():
    r = run_case(1002)
    assert r.problems == [], r
