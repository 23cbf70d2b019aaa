"""Swarm deconfliction over generated arenas and missions (tests/generators.py), planner level.

Each drone flies the compiled mission's moves (laps bodies once) from its own pad, launched every
``STAGGER_S`` (later while a flying drone is over its pad: the agent's take-off rule), with the real TrajectoryPlanner of each agent and the shared poses and intents of
the others; a drone follows its published path at ``SPEED_MPS`` (a perfect controller, a
virtual clock). A case passes when every drone finishes within ``CAP_S``, no drone waits
(waiting or no path) longer than ``WAIT_BOUND_S`` in a row, and no two flying drones come nearer
than twice the drone radius. Finished drones leave (the landing spots are tested elsewhere).

Larger run: ``python tests/swarm_property.py --cases 200`` (prints every failing case).
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from generators import KINDS, random_arena, random_mission

from imavctl import messages as m
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.dsl.compiler import compile_mission

DT_S = 0.1
SPEED_MPS = 1.0
STAGGER_S = 5.0
CAP_S = 900.0
WAIT_BOUND_S = 60.0
REACHED_M = 0.3


class Swarm:
    """Planners stepped in lockstep on a virtual clock; ``legs[i]``: drone i's goals (x, y), or
    (x, y, z) to fly one at its own altitude (the planner closes the windows it cannot pass
    there; ``altitude_m`` otherwise)."""

    def __init__(self, arena, starts, legs, altitude_m=1.2, stagger_s=0.0, speed_mps=2.5):
        self.planners = [TrajectoryPlanner(arena, drone_id=i + 1) for i in range(len(starts))]
        self.xy = [tuple(map(float, s)) for s in starts]
        self.legs = [list(leg) for leg in legs]
        self.z = altitude_m
        self.paths: list[list] = [[] for _ in starts]
        self.launch_s = [i * stagger_s for i in range(len(starts))]
        self.launched = [False for _ in starts]
        self.step_m = speed_mps * DT_S
        self.wait_run_s = [0.0 for _ in starts]
        self.max_wait_s = [0.0 for _ in starts]
        self.min_separation_m = math.inf
        self.t = 0.0

    def flying(self, i):
        return self.launched[i] and bool(self.legs[i])

    def _launch(self):
        """A drone due takes off when its pad is clear of the flying drones (the agent's rule)."""
        for i, p in enumerate(self.planners):
            if not self.launched[i] and self.t >= self.launch_s[i]:
                self.launched[i] = p.clear_to_take_off(self.xy[i], self.neighbours(i))

    def neighbours(self, i):
        out = []
        for j, p in enumerate(self.planners):
            if j == i or not self.flying(j):
                continue
            intent, heading = p.waiting_for_xy(), p.heading_for_xy()
            x, y = self.xy[j]
            gx, gy = intent or heading or (x, y)
            out.append(
                m.Neighbour(
                    j + 1,
                    x,
                    y,
                    self.z,
                    self.t,
                    True,
                    intent is not None,
                    gx,
                    gy,
                    0.0,
                    bool(heading),
                )
            )
        return out

    def step(self):
        self._launch()
        for i, p in enumerate(self.planners):
            if not self.flying(i):
                continue
            leg = self.legs[i][0]
            goal = (leg[0], leg[1], leg[2] if len(leg) > 2 else self.z)
            pose = (self.xy[i][0], self.xy[i][1], self.z, 0.0, 0.0, 0.0)
            traj = p.step(self.t, pose, goal, None, self.neighbours(i))
            if traj is not None:
                self.paths[i] = [w[:2] for w in traj.waypoints]
            if p.waiting:  # waiting, no path, or making room to wait (rule 9)
                self.wait_run_s[i] += DT_S
                self.max_wait_s[i] = max(self.max_wait_s[i], self.wait_run_s[i])
            else:
                self.wait_run_s[i] = 0.0
        for i in range(len(self.xy)):
            if self.flying(i):
                self._advance(i)
                if math.dist(self.xy[i], self.legs[i][0][:2]) < REACHED_M:
                    self.legs[i].pop(0)
        flying = [i for i in range(len(self.xy)) if self.flying(i)]
        for a, i in enumerate(flying):
            for j in flying[a + 1 :]:
                self.min_separation_m = min(
                    self.min_separation_m, math.dist(self.xy[i], self.xy[j])
                )
        self.t = round(self.t + DT_S, 9)

    def _advance(self, i):
        budget = self.step_m
        while self.paths[i] and budget > 0:
            tx, ty = self.paths[i][0]
            x, y = self.xy[i]
            d = math.hypot(tx - x, ty - y)
            if d <= budget:
                self.xy[i] = (tx, ty)
                self.paths[i].pop(0)
                budget -= d
            else:
                self.xy[i] = (x + (tx - x) * budget / d, y + (ty - y) * budget / d)
                budget = 0.0

    def done(self):
        return not any(self.legs)


@dataclass
class CaseResult:
    seed: int
    kind: str
    drones: int
    completed: bool
    max_wait_s: float
    min_separation_m: float
    sim_s: float
    problems: list[str] = field(default_factory=list)


def run_case(seed: int, kind: str | None = None, drones: int | None = None) -> CaseResult:
    """One generated arena and mission, 2-7 drones (from ``seed`` unless given)."""
    rng = random.Random(seed)
    kind = kind or rng.choice(KINDS)
    drones = drones or rng.randint(2, 7)
    arena = random_arena(rng, kind)
    result = compile_mission(random_mission(rng, arena, drones), arena=arena)
    assert result.valid and result.graph is not None
    targets = [tuple(mv.target[:3]) for mv in result.graph.flat_moves() if not mv.keep_xy]
    starts = [(arena.pads[i].x, arena.pads[i].y) for i in range(drones)]
    swarm = Swarm(
        arena,
        starts,
        [list(targets) for _ in range(drones)],
        altitude_m=result.graph.settings.altitude_m,
        stagger_s=STAGGER_S,
        speed_mps=SPEED_MPS,
    )
    while not swarm.done() and swarm.t < CAP_S:
        swarm.step()
    contact = 2 * arena.drone.radius_m
    out = CaseResult(
        seed, kind, drones, swarm.done(), max(swarm.max_wait_s), swarm.min_separation_m, swarm.t
    )
    if not out.completed:
        out.problems.append(
            f"not completed in {CAP_S:g} s: legs left {[len(x) for x in swarm.legs]}"
        )
    if out.max_wait_s > WAIT_BOUND_S:
        out.problems.append(f"a drone waited {out.max_wait_s:.1f} s in a row")
    if out.min_separation_m < contact:
        out.problems.append(f"separation {out.min_separation_m:.2f} m < {contact:.2f} m")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200)
    parser.add_argument("--first-seed", type=int, default=1000)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    failed = 0
    for seed in range(args.first_seed, args.first_seed + args.cases):
        r = run_case(seed)
        status = "ok" if not r.problems else "FAIL " + "; ".join(r.problems)
        failed += bool(r.problems)
        print(
            f"seed {seed} {r.kind:8s} {r.drones} drones: {status} (max wait {r.max_wait_s:.1f} s, "
            f"min sep {r.min_separation_m:.2f} m, {r.sim_s:.0f} s)",
            flush=True,
        )
    print(f"{args.cases - failed}/{args.cases} passed in {time.perf_counter() - start:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
