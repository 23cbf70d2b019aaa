"""The swarm property on a few generated cases (the larger run: tests/swarm_property.py).

Seeds of the larger run's numbering (``--first-seed 1000``): each draws its arena kind and its
drone count (2-7). Seed 1001 (walls, 3 drones) was a deadlock: the yield spot of the drone giving
way lay behind the window that the drone it gave way to was blocking, so it could never reach
it, and re-chose the same spot every hold time (yield spots are now reachable ones). Seed 1002
(mixed, 6 drones) brought two drones 0.11 m apart: a yield spot on the take-off pad of a drone
not yet launched (yield spots now keep clear of the other drones' pads and the landing spots).
Seeds 1079 (mixed, 7 drones: drone 1 waited 698 s and no drone completed) and 1182 (poles, 7
drones: a wait of 63.1 s) were gridlocks started by yield spots on the ways of other waiting
drones (rule 8 of the deconfliction rules: spots keep clear of those paths when they can); with
rule 8 alone, seed 1145 (poles, 6 drones) waited 60.9 s (rule 4 now counts the longer wait).
Seed 1194 (bay, 6 drones: a wait of 60.3 s) came from a holder on the way of two drones of lower
priority that began to wait after its spot was chosen (rule 8 now holds during the hold), and
seed 2101 (bay, 7 drones, ``--first-seed 2000``'s range: a wait of 64.3 s) from a drone backing
off for a trapped one only after its own bound, added to the trapped one's wait (rule 5 now
counts the longer wait)."""

from __future__ import annotations

import pytest
from swarm_property import run_case


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1000, 1001, 1002, 1003, 1079, 1145, 1182, 1194, 2101])
def test_generated_swarm_completes_without_collision_or_endless_wait(seed):
    r = run_case(seed)
    assert r.problems == [], r
