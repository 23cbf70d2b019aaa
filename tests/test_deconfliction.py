"""Deadlock-free deconfliction: shared intents, id priority over the wait-for relation, yielding.

The reproduction: the warehouse's dead-end bay (one way in and out, 3 m wide: one lane for the
1.5 m keep-out) with one drone at its end heading out and one at its mouth heading in. With the
paper's wait rule alone both wait forever (each occupies the other's goal)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from imavctl import messages as m
from imavctl.agent.supervisor import Supervisor
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.arena import load_arena
from imavctl.comms.codec import decode, encode

ROOT = Path(__file__).resolve().parents[1]
Z = 1.2
BAY_ENTRY, BAY_END = (11.5, 6.2), (11.5, 9.0)


@pytest.fixture(scope="module")
def warehouse():
    return load_arena(ROOT / "arenas" / "warehouse.toml")


class _Swarm:
    """Planners stepped in lockstep; each drone flies its published path perfectly (one waypoint
    a cycle, at most ``step_m``) and shares its pose and intent with the others."""

    def __init__(self, arena, starts, goals, step_m=0.25):
        self.planners = [TrajectoryPlanner(arena, drone_id=i + 1) for i in range(len(starts))]
        self.xy = [tuple(s) for s in starts]
        self.goals = [(g[0], g[1], Z) for g in goals]
        self.paths: list[list] = [[] for _ in starts]
        self.step_m = step_m
        self.waited_s = [0.0 for _ in starts]
        self.t = 0.0

    def neighbours(self, i):
        out = []
        for j, p in enumerate(self.planners):
            if j == i:
                continue
            intent = p.waiting_for_xy()
            gx, gy = intent if intent is not None else (0.0, 0.0)
            out.append(
                m.Neighbour(
                    j + 1, self.xy[j][0], self.xy[j][1], Z, self.t, True, intent is not None, gx, gy
                )
            )
        return out

    def step(self, dt=0.1):
        for i, p in enumerate(self.planners):
            pose = (self.xy[i][0], self.xy[i][1], Z, 0.0, 0.0, 0.0)
            traj = p.step(self.t, pose, self.goals[i], None, self.neighbours(i))
            if traj is not None:
                self.paths[i] = [w[:2] for w in traj.waypoints]
            if p.last_status in ("waiting", "no_path"):
                self.waited_s[i] += dt
        for i in range(len(self.xy)):
            self._advance(i)
        self.t = round(self.t + dt, 9)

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
                budget = 0

    def at_goal(self, i, tol=0.3):
        return math.dist(self.xy[i], self.goals[i][:2]) < tol

    def min_separation(self):
        n = len(self.xy)
        return min(math.dist(self.xy[a], self.xy[b]) for a in range(n) for b in range(a + 1, n))


def test_head_on_in_the_dead_end_bay_resolves(warehouse):
    """Drone 1 leaves the bay and goes on; drone 2 enters it and comes back out (its lap)."""
    legs = [[BAY_ENTRY, (14.5, 4.0)], [BAY_END, BAY_ENTRY]]
    s = _Swarm(warehouse, [BAY_END, BAY_ENTRY], [leg[0] for leg in legs])
    sep = math.inf
    for _ in range(3000):
        s.step()
        sep = min(sep, s.min_separation())
        for i, leg in enumerate(legs):
            if leg and s.at_goal(i):
                leg.pop(0)
                if leg:
                    s.goals[i] = (leg[0][0], leg[0][1], Z)
        if not any(legs):
            break
    assert not any(legs), (s.xy, [p.last_status for p in s.planners])
    assert s.planners[1].yields >= 1 and s.planners[0].yields == 0  # the higher id gave way
    assert max(s.waited_s) < 30.0
    assert sep > 2 * s.planners[0].inflation_m


def test_without_a_conflict_nothing_yields(warehouse):
    s = _Swarm(warehouse, [BAY_END, (4.0, 3.8)], [BAY_ENTRY, (4.0, 6.2)])
    for _ in range(300):
        s.step()
    assert s.at_goal(0) and s.at_goal(1)
    assert all(p.yields == 0 for p in s.planners) and max(s.waited_s) == 0.0


def test_only_a_waiting_higher_priority_drone_is_yielded_to(warehouse):
    """The lower id never yields to a higher id; nobody yields to a drone that is not waiting."""
    p = TrajectoryPlanner(warehouse, drone_id=1)
    pose = (BAY_ENTRY[0], BAY_ENTRY[1], Z, 0.0, 0.0, 0.0)
    waiting_two = m.Neighbour(2, BAY_END[0], BAY_END[1], Z, 0.0, True, True, *BAY_ENTRY)
    p.step(0.0, pose, (BAY_END[0], BAY_END[1], Z), None, [waiting_two])
    assert p.last_status == "waiting"
    for k in range(20):
        p.step(0.1 * k, pose, (BAY_END[0], BAY_END[1], Z), None, [waiting_two])
    assert p.yields == 0 and p.waiting_for_xy() == BAY_END
    q = TrajectoryPlanner(warehouse, drone_id=3)
    moving_one = m.Neighbour(1, BAY_END[0], BAY_END[1], Z, 0.0, True, False, *BAY_ENTRY)
    for k in range(20):
        q.step(0.1 * k, pose, (BAY_END[0], BAY_END[1], Z), None, [moving_one])
    assert q.yields == 0


def test_the_intent_travels_with_the_pose(warehouse):
    sup = Supervisor(4)
    sup.in_system = True  # flying: reported as a neighbour
    msg = sup.pose_message(1.0, (1.0, 2.0, Z, 0.0, 0.0, 0.0), (3.5, 4.5))
    back = decode(encode(msg))
    assert back.waiting and (back.goal_x, back.goal_y) == (3.5, 4.5)
    other = Supervisor(5)
    other.receive(1.0, [back])
    n = other.neighbours(1.0)
    assert len(n) == 1 and (n[0].waiting and (n[0].goal_x, n[0].goal_y) == (3.5, 4.5))
    plain = decode(encode(sup.pose_message(2.0, (1.0, 2.0, Z, 0.0, 0.0, 0.0))))
    assert not plain.waiting


def test_trapped_blocker_the_higher_priority_drone_backs_off(warehouse):
    """Drone 2 at the bay's end cannot yield (every way out passes drone 1 at the mouth, heading
    in): after the inversion bound drone 1 backs off, drone 2 leaves, drone 1 goes in."""
    legs = [[BAY_END], [BAY_ENTRY, (14.5, 4.0)]]
    s = _Swarm(warehouse, [BAY_ENTRY, BAY_END], [leg[0] for leg in legs])
    sep = math.inf
    for _ in range(3000):
        s.step()
        sep = min(sep, s.min_separation())
        for i, leg in enumerate(legs):
            if leg and s.at_goal(i):
                leg.pop(0)
                if leg:
                    s.goals[i] = (leg[0][0], leg[0][1], Z)
        if not any(legs):
            break
    assert not any(legs), (s.xy, [p.last_status for p in s.planners])
    assert s.planners[0].yields >= 1  # the higher priority gave way: drone 2 had no spot
    assert max(s.waited_s) < 60.0
    assert sep > 2 * s.planners[0].inflation_m


@pytest.mark.slow
def test_take_off_waits_while_a_flying_drone_is_over_the_pad():
    """Rule 0: drones on the ground are not reported, so the one taking off is the one to wait.
    Drone 1's agent holds its take-off while drone 2 flies 1 m from its pad, then takes off."""
    import numpy as np

    from imavctl.agent.agent import Agent, AgentConfig
    from imavctl.comms.bus import InProcessNetwork
    from imavctl.dsl.compiler import load_mission
    from imavctl.sim.driver import sim_drone
    from imavctl.sim.world import World

    graph, arena = load_mission(ROOT / "examples" / "short.imav")
    world = World(arena, 1, 1)
    drone = sim_drone(world, 0, "geometric", 1)
    network = InProcessNetwork([1], np.random.default_rng(1))
    agent = Agent(
        1,
        arena,
        graph,
        drone.driver,
        network.endpoint(1),
        AgentConfig(),
        observation_source=drone.observation_source,
    )
    pad = arena.pad_for(0)
    other = Supervisor(2)
    other.in_system = True
    dt, held_until = 1.0 / 200.0, None
    while world.time_s < 20.0:
        world.step(dt)
        now = world.time_s
        network.now_s = now
        over_pad = now < 8.0
        xy = (pad.x + 1.0, pad.y) if over_pad else (pad.x + 4.0, pad.y)
        agent.supervisor.receive(now, [other.pose_message(now, (*xy, Z, 0.0, 0.0, 0.0))])
        if now + 1e-9 >= agent.next_due_s:
            agent.step(now)
        if over_pad:
            assert world.flight_mode(0) == m.FlightMode.LANDED, now
        elif held_until is None and world.flight_mode(0) != m.FlightMode.LANDED:
            held_until = now
    assert held_until is not None and held_until < 12.0  # took off once the pad was clear
