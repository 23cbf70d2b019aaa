"""Deadlock-free deconfliction: shared intents, id priority over the wait-for relation, yielding.

The reproduction: the warehouse's dead-end bay (one way in and out, 3 m wide: one lane for the
1.5 m keep-out) with one drone at its end heading out and one at its mouth heading in. With the
paper's wait rule alone both wait forever (each occupies the other's goal)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from imavctl import messages as m
from imavctl.agent.supervisor import Supervisor
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.arena import load_arena
from imavctl.comms.codec import decode, encode
from imavctl.planning.costs import DroneDisc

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
            intent, heading = p.waiting_for_xy(), p.heading_for_xy()
            x, y = self.xy[j]
            gx, gy = intent or heading or (x, y)
            out.append(
                m.Neighbour(
                    j + 1, x, y, Z, self.t, True, intent is not None, gx, gy, 0.0, bool(heading)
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
    assert not plain.waiting and (plain.goal_x, plain.goal_y) == (1.0, 2.0)  # no goal: its place
    other.receive(2.0, [plain])
    assert not other.neighbours(2.0)[0].heading
    # rule 10: not waiting, the goal it flies to travels in the same fields
    flying = decode(
        encode(sup.pose_message(3.0, (1.0, 2.0, Z, 0.0, 0.0, 0.0), None, 0.0, (6.0, 7.0)))
    )
    assert not flying.waiting and (flying.goal_x, flying.goal_y) == (6.0, 7.0)
    other.receive(3.0, [flying])
    n = other.neighbours(3.0)
    assert n[0].heading and not n[0].waiting and (n[0].goal_x, n[0].goal_y) == (6.0, 7.0)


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


def test_a_drone_that_keeps_moving_gives_way_to_a_long_wait(warehouse):
    """Rule 7: drone 2 flies laps in the dead-end bay (it never waits, so rules 3-5 never ask it
    to yield); drone 1 waits at the bay's mouth for the bay's end. After drone 1 has waited
    ``WAIT_BOUND_S``, drone 2 gives way out of the bay, drone 1 gets in, and drone 2 resumes."""
    from imavctl.planning.deconfliction import WAIT_BOUND_S

    lap = [BAY_END, BAY_ENTRY]
    s = _Swarm(warehouse, [(8.0, 6.2), BAY_ENTRY], [BAY_END, BAY_END])
    arrived_s, sep = None, math.inf
    for _ in range(1500):
        s.step()
        sep = min(sep, s.min_separation())
        if s.at_goal(1) and not s.planners[1].give_way.state:
            lap.reverse()
            s.goals[1] = (lap[0][0], lap[0][1], Z)
        if s.at_goal(0):
            arrived_s = s.t
            break
    assert arrived_s is not None, (s.xy, [p.last_status for p in s.planners])
    assert s.planners[1].yields >= 1 and s.planners[0].yields == 0
    assert s.waited_s[0] < WAIT_BOUND_S + 30.0
    assert sep > 2 * s.planners[0].inflation_m


def test_a_neighbours_shared_uncertainty_grows_its_keep_out(warehouse):
    """A resumed agent not yet re-localized shares where its drone was before the gap, with how far
    it may be off: the pose goes through the bus and the supervisor, and the keep-out every rule
    uses grows by that figure (shared as if trusted, ``freeze:2@37-52`` on short.imav led drone 1
    within 0.24 m of drone 2)."""
    p = TrajectoryPlanner(warehouse, drone_id=3)
    now = 20.0
    sender, receiver = Supervisor(2), Supervisor(3)
    sender.in_system = True
    for uncertainty_m in (0.0, 2.5):
        shared = sender.pose_message(now, (8.0, 3.0, Z, 0.0, 0.0, 0.0), None, uncertainty_m)
        receiver.receive(now, [decode(encode(shared))])
        (n,) = receiver.neighbours(now)
        assert n.uncertainty_m == uncertainty_m
        assert p.neighbour_keepout_m(n, now) == p.keepout_m + uncertainty_m
        (disc,) = p.nearby_drones((9.0, 3.0), [n], now)
        assert disc.keepout_m == p.keepout_m + uncertainty_m


def test_a_stale_neighbours_grown_keep_out_is_the_one_every_rule_uses(warehouse):
    """One keep-out per neighbour: a neighbour whose last pose is stale gets a keep-out grown by
    its possible drift, and the take-off rule, the goal and path cover, the yield spots and the
    path around it all use that one figure (before, only the path did)."""
    from imavctl.planning.deconfliction import yield_spot

    p = TrajectoryPlanner(warehouse, drone_id=3)
    now = 20.0
    at = (8.0, 3.0)
    fresh = m.Neighbour(2, *at, Z, now, True, True, 8.0, 3.0)
    stale = m.Neighbour(2, *at, Z, now - 6.0, True, True, 8.0, 3.0)
    grown = p.neighbour_keepout_m(stale, now)
    assert p.neighbour_keepout_m(fresh, now) == p.keepout_m < grown
    (disc,) = p.nearby_drones((9.0, 3.0), [stale], now)
    assert disc.keepout_m == grown  # the path around it
    between = (at[0] + (p.keepout_m + grown) / 2.0, at[1])
    assert p.clear_to_take_off(between, [fresh], now)
    assert not p.clear_to_take_off(between, [stale], now)  # the take-off rule
    pose = (*between, Z, 0.0, 0.0, 0.0)
    p.step(now, pose, (14.0, 1.0, Z), None, [fresh])
    assert not p.give_way.covers(between, fresh)
    p.step(now + 0.05, pose, (14.0, 1.0, Z), None, [stale])  # the cycle's keep-outs
    assert p.give_way.covers(between, stale)  # goal and path cover
    # yield spots: the nearest spot with the fixed keep-out lies where the stale drone may have
    # drifted to; the planner's spot keeps the grown one
    far = (14.0, 1.0)
    path = np.array([far, far])
    fixed = DroneDisc(2, *at, p.keepout_m)
    me = (9.7, 3.0)
    spot = yield_spot(
        p.roadmap, p._static_costs(), me, far, path, [fixed], p.keepout_m, **_spot_args(p)
    )
    assert spot is not None and p.keepout_m <= math.dist(spot, at) < grown, spot
    spot = p.give_way.find_spot(me, far, path, [stale], 1)
    assert spot is not None and math.dist(spot, at) >= grown, spot


@pytest.mark.slow
def test_take_off_waits_while_a_flying_drone_is_over_the_pad():
    """Rule 0: drones on the ground are not reported, so the one taking off is the one to wait.
    Drone 1's agent holds its take-off while drone 2 flies 1 m from its pad, then takes off."""

    from tests.sim_agent import one_sim_agent

    world, agent, network, arena = one_sim_agent(ROOT / "examples" / "short.imav")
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


# --- yield spots: route order, third drones, holding drones (the swarm property's seeds 1088,
# 1182 and 1194 of ``tests/swarm_property.py``) -----------------------------------------------


def _wall_arena():
    """16 x 10 m with a wall across at y = 5 m and no window: nothing behind it can be reached."""
    from imavctl.arena.model import Arena

    return Arena.model_validate(
        {
            "name": "one-wall",
            "bounds": {"x_min": 0, "x_max": 16, "y_min": 0, "y_max": 10, "ceiling_m": 3.5},
            "walls": [
                {
                    "name": "wall1",
                    "start": [0, 5],
                    "end": [16, 5],
                    "thickness_m": 0.2,
                    "height_m": 3.5,
                }
            ],
            "poles": [],
            "markers": [],
            "pads": [{"name": "pad1", "x": 1.0, "y": 1.0}],
        }
    )


@pytest.fixture(scope="module")
def wall_arena():
    return _wall_arena()


def _spot_args(p: TrajectoryPlanner):
    c = p.config
    return {
        "weight": c.potential_weight,
        "sharpness_per_m": c.potential_sharpness_per_m,
        "k_connect": c.k_connect,
    }


def test_yield_spots_are_tried_nearest_by_route_not_by_straight_line(wall_arena):
    """Drone 4 sits on the goal of drone 1 (waiting south of it), with drones 2 and 3 on either
    side, against a wall without a window. The candidates nearest in a straight line are all
    behind the wall (they were tried first, a dozen of them, and none could be reached: no
    spot); by route they are unreachable and the spot is one south of the wall."""
    from imavctl.planning.deconfliction import route_lengths, yield_spot

    p = TrajectoryPlanner(wall_arena, drone_id=4)
    me = goal = (8.0, 4.3)
    path = np.array([(8.0, 1.0), goal])
    others = [
        DroneDisc(k, x, y, p.keepout_m)
        for k, x, y in ((1, 8.0, 1.0), (2, 6.0, 3.8), (3, 10.0, 3.8))
    ]
    static = p._static_costs()
    spot = yield_spot(p.roadmap, static, me, goal, path, others, p.keepout_m, **_spot_args(p))
    assert spot is not None and spot[1] < 5.0, spot
    assert all(math.hypot(spot[0] - q.x, spot[1] - q.y) >= p.keepout_m for q in others)
    route = route_lengths(p.roadmap, static, me, others, p.config.k_connect)
    nodes = np.asarray(p.roadmap.nodes)
    assert np.isinf(route[nodes[:, 1] > 5.0]).all()
    assert np.isfinite(route[nodes[:, 1] < 5.0]).any()


def test_a_yield_spot_keeps_off_a_third_waiting_drones_goal(wall_arena):
    """The spot found for one drone is moved off the goal of another waiting drone of higher
    priority when a spot clear of both exists (``avoid_goals``), and ignored when none does."""
    from imavctl.planning.deconfliction import YIELD_MARGIN_M, yield_spot

    p = TrajectoryPlanner(wall_arena, drone_id=5)
    me = (10.0, 3.0)
    goal = (13.0, 3.0)
    path = np.array([(14.5, 3.0), goal])
    args = (p.roadmap, p._static_costs(), me, goal, path, [], p.keepout_m)
    first = yield_spot(*args, **_spot_args(p))
    assert first is not None
    second = yield_spot(*args, **_spot_args(p), avoid_goals=[first])
    assert second is not None
    assert math.dist(second, first) >= p.keepout_m + YIELD_MARGIN_M
    everywhere = [tuple(n) for n in np.asarray(p.roadmap.nodes)[::3]]
    assert yield_spot(*args, **_spot_args(p), avoid_goals=everywhere) is not None


def test_a_yield_spot_keeps_off_the_paths_of_the_other_waiting_drones(wall_arena):
    """Rule 8: the spot keeps the keep-out plus the margin from the drone-free path of another
    waiting drone (``avoid_paths``) when a spot clear of it exists, and the path is ignored when
    none does (a spot is still found)."""
    from imavctl.planning.deconfliction import YIELD_MARGIN_M, polyline_distance, yield_spot

    p = TrajectoryPlanner(wall_arena, drone_id=5)
    me = (10.0, 3.0)
    goal = (13.0, 3.0)
    path = np.array([(14.5, 3.0), goal])
    args = (p.roadmap, p._static_costs(), me, goal, path, [], p.keepout_m)
    first = yield_spot(*args, **_spot_args(p))
    assert first is not None
    # another waiting drone's way runs through the first spot
    way = np.array([(first[0] - 3.0, first[1]), (first[0] + 3.0, first[1])])
    second = yield_spot(*args, **_spot_args(p), avoid_paths=[way])
    assert second is not None
    need = p.keepout_m + YIELD_MARGIN_M
    assert polyline_distance(np.array([second]), way)[0] >= need
    nodes = np.asarray(p.roadmap.nodes)
    everywhere = [np.array([n, n]) for n in nodes[::2]] + [np.array([n, n]) for n in nodes[1::2]]
    assert yield_spot(*args, **_spot_args(p), avoid_paths=everywhere) == first


def test_a_holding_drone_moves_off_a_higher_priority_drones_goal(wall_arena):
    """Drone 7 holds a yield spot for drone 4; then drone 2 waits for a goal at that spot. Drone
    7 re-chooses its spot clear of drone 2's goal (before, it held it until the hold time)."""
    from imavctl.planning.deconfliction import YIELD_MARGIN_M
    from imavctl.planning.giving_way import YieldState

    p = TrajectoryPlanner(wall_arena, drone_id=7)
    me = (10.0, 3.0)
    pose = (me[0], me[1], Z, 0.0, 0.0, 0.0)
    four_goal = (13.0, 3.0)
    p.give_way.state = YieldState(me, 4, four_goal, np.array([(14.5, 3.0), four_goal]), 0.0)
    p.last_status = "planned"
    four = m.Neighbour(4, 14.5, 3.0, Z, 0.0, True, True, *four_goal)
    two = m.Neighbour(2, 10.0, 0.8, Z, 0.0, True, True, 10.2, 3.1)
    p.step(0.1, pose, (1.2, 2.5, Z), None, [four])
    assert p.give_way.state is not None and p.give_way.state.spot == me  # nothing to clear yet
    p.step(0.2, pose, (1.2, 2.5, Z), None, [four, two])
    assert p.give_way.state is not None
    assert math.dist(p.give_way.state.spot, (10.2, 3.1)) >= p.keepout_m + YIELD_MARGIN_M
    assert math.dist(p.give_way.state.spot, four_goal) >= p.keepout_m + YIELD_MARGIN_M


def test_a_holding_drone_moves_off_a_lower_priority_drones_way(wall_arena):
    """Rule 8 while holding: drone 7 holds a yield spot for drone 4; then drone 9 (of lower
    priority) waits with its way through that spot. Drone 7 re-chooses its spot clear of drone
    9's way (before, only drones of higher priority were cleared: the swarm property's seed
    1194, where such a holder kept two drones from passing and they blocked the drone it gave
    way to)."""
    from imavctl.planning.deconfliction import YIELD_MARGIN_M, polyline_distance
    from imavctl.planning.giving_way import YieldState

    p = TrajectoryPlanner(wall_arena, drone_id=7)
    me = (10.0, 3.0)
    pose = (me[0], me[1], Z, 0.0, 0.0, 0.0)
    four_goal = (13.0, 3.0)
    p.give_way.state = YieldState(me, 4, four_goal, np.array([(14.5, 3.0), four_goal]), 0.0)
    p.last_status = "planned"
    four = m.Neighbour(4, 14.5, 3.0, Z, 0.0, True, True, *four_goal)
    nine = m.Neighbour(9, 6.0, 3.0, Z, 0.0, True, True, 11.0, 2.0)
    p.step(0.1, pose, (1.2, 2.5, Z), None, [four])
    assert p.give_way.state is not None and p.give_way.state.spot == me  # nothing to clear yet
    way = p.give_way.free_path(nine)
    assert polyline_distance(np.array([me]), way)[0] < p.keepout_m  # drone 7 is on it
    p.step(0.2, pose, (1.2, 2.5, Z), None, [four, nine])
    spot = p.give_way.state.spot if p.give_way.state is not None else None
    assert spot is not None and spot != me
    need = p.keepout_m + YIELD_MARGIN_M
    assert polyline_distance(np.array([spot]), way)[0] >= need
    assert math.dist(spot, four_goal) >= need


def test_a_trapped_drones_wait_counts_for_the_drone_that_comes_to_block_it(wall_arena):
    """Rule 5 counts the longer of the two waits: drone 5 waits against the wall (its way out
    south), on the goal of drone 2; drone 2 comes to wait there after drone 5 has waited longer
    than the inversion bound, and backs off at once instead of after a bound of its own (the
    swarm property's seed 2101: a 64.3 s wait)."""
    from imavctl.planning.deconfliction import INVERSION_BOUND_S

    p = TrajectoryPlanner(wall_arena, drone_id=2)
    pose = (8.0, 2.5, Z, 0.0, 0.0, 0.0)

    def five(t):
        return m.Neighbour(5, 8.0, 4.3, Z, t, True, True, 8.0, 0.5)

    assert p.step(0.0, pose, (14.0, 2.0, Z), None, [five(0.0)]).status == "planned"
    late = INVERSION_BOUND_S + 1.0
    p.step(late, pose, (8.0, 4.3, Z), None, [five(late)])  # the path ends: "replanning"
    assert p.step(late + 0.1, pose, (8.0, 4.3, Z), None, [five(late + 0.1)]).status == "waiting"
    p.step(late + 0.2, pose, (8.0, 4.3, Z), None, [five(late + 0.2)])
    assert p.give_way.state is not None and p.give_way.state.to_drone == 5


def test_a_drone_that_must_wait_beside_a_wall_waits_where_it_has_room(warehouse):
    """Rule 9: drone 2 must wait (drone 1 is on its goal) 0.45 m from the dock wall, inside the
    inflation buffer: it flies to the nearest spot with ``HOLD_ROOM_M`` of room beyond the
    inflation clearance and waits there, its intent shared all the while (before, it hovered
    where it was: the warehouse example, 5 drones, seed 6, drifted into the wall that way)."""
    from imavctl.planning.deconfliction import HOLD_ROOM_M

    p = TrajectoryPlanner(warehouse, drone_id=2)
    goal = (8.0, 6.5, Z)
    one = m.Neighbour(1, 8.0, 6.6, Z, 0.0, True, False, 0.0, 0.0)
    me = (12.0, 5.55)
    assert p._clearance_m(me) < p.inflation_m
    t = p.step(0.0, (*me, Z, 0.0, 0.0, 0.0), goal, None, [one])
    assert t.status == "waiting" and not t.waypoints
    t = p.step(0.1, (*me, Z, 0.0, 0.0, 0.0), goal, None, [one])
    assert t is not None and t.status == "planned" and t.waypoints, t
    spot = t.waypoints[-1][:2]
    assert p._clearance_m(spot) >= p.inflation_m + HOLD_ROOM_M - 1e-9
    assert math.dist(spot, (one.x, one.y)) >= p.keepout_m
    assert p.waiting and p.waiting_for_xy() == goal[:2]  # still a wait, shared as one
    # there, it waits for its goal again
    p.step(10.0, (*spot, Z, 0.0, 0.0, 0.0), goal, None, [one])
    t = p.step(10.1, (*spot, Z, 0.0, 0.0, 0.0), goal, None, [one])
    assert p.give_way.state is None and p.last_status == "waiting", t


def test_a_yield_spot_with_room_comes_before_one_with_a_marker_in_view(wall_arena):
    """A holder drifts: among the nearest candidates the spots with ``YIELD_MARGIN_M`` of room
    beyond the inflation clearance come first, a marker in view second (the warehouse example,
    5 drones, seed 6: a spot 0.11 m beyond the clearance of the dock wall, chosen for its
    marker, and the holder drifted to 0.17 m of hull clearance)."""
    from imavctl.planning.deconfliction import YIELD_MARGIN_M, yield_spot

    p = TrajectoryPlanner(wall_arena, drone_id=5)
    static = p._static_costs()
    room = p.inflation_m + YIELD_MARGIN_M

    def in_view(xy):  # only the spots without room see a marker
        return p._clearance_m(xy) < room

    me, goal = (10.0, 3.5), (13.0, 3.5)
    args = (p.roadmap, static, me, goal, np.array([(14.5, 3.5), goal]), [], p.keepout_m)
    spot = yield_spot(*args, **_spot_args(p), in_view=in_view)
    assert spot is not None and p._clearance_m(spot) >= room


def test_a_moving_blocker_that_found_no_spot_tries_again(warehouse, monkeypatch):
    """Rule 7 retries: drone 2 flies in the bay and covers drone 1, which has waited past the
    bound; its first search finds no spot (the drones around it leave none free), and it
    searches again ``SPOT_RETRY_S`` later (before, once per wait: the warehouse example, 5
    drones, seed 4, a drone landed by the stuck timeout)."""
    from imavctl.planning.deconfliction import WAIT_BOUND_S
    from imavctl.planning.giving_way import SPOT_RETRY_S

    p = TrajectoryPlanner(warehouse, drone_id=2)
    results = [None, (8.0, 6.0)]
    monkeypatch.setattr(p.give_way, "find_spot", lambda *a, **k: results.pop(0))
    one = m.Neighbour(1, BAY_ENTRY[0], BAY_ENTRY[1] - 0.2, Z, 0.0, True, True, *BAY_END)
    here, lap = (11.5, 8.0, Z, 0.0, 0.0, 0.0), (BAY_END[0], BAY_END[1], Z)
    p.step(0.0, here, lap, None, [one])
    t = WAIT_BOUND_S + 1.0
    p.step(t, here, lap, None, [one])
    assert p.give_way.state is None and len(results) == 1  # searched, found none
    p.step(t + SPOT_RETRY_S / 2, here, lap, None, [one])
    assert len(results) == 1  # not before the retry time
    p.step(t + SPOT_RETRY_S + 0.1, here, lap, None, [one])
    assert p.give_way.state is not None and p.give_way.state.spot == (8.0, 6.0)


def test_two_drones_heading_for_one_free_goal_the_farther_waits_short_of_it(warehouse):
    """Rule 10: drones 1 and 2 converge on the same free goal (the IMAV sweep's 7 drones, seed
    2: both planned, neither waited, and they touched at the goal). Every drone shares the goal
    it flies to; the farther one (drone 1: the distance decides, not the id) waits while drone
    2 is still beyond the keep-out of the goal, short of it, and goes on when drone 2 has moved
    on."""
    goal = (9.0, 2.8)
    s = _Swarm(warehouse, [(3.2, 3.2), (4.0, 2.1)], [goal, goal])  # inside each other's keep-out
    keepout = s.planners[0].keepout_m
    early_wait = False
    for _ in range(80):
        s.step()
        two_out = math.dist(s.xy[1], goal) > keepout
        if s.planners[0].waiting and two_out:
            early_wait = True
            assert math.dist(s.xy[0], goal) > keepout  # short of the goal
        assert not s.planners[1].waiting  # the nearer one never waits
        if s.at_goal(1):
            break
    assert early_wait and s.at_goal(1)
    s.goals[1] = (11.0, 2.0, Z)  # drone 2 moves on: drone 1 may go
    for _ in range(200):
        s.step()
        if s.at_goal(0):
            break
    assert s.at_goal(0)
    assert s.min_separation() > keepout - 0.1


def test_of_two_drones_heading_for_goals_close_together_never_both_wait():
    """Rule 10 decides alike in every agent: whatever the poses and goals (within keep-out of
    each other), one of the two goes first, and it never waits for the other."""
    from hypothesis import given
    from hypothesis import strategies as st

    from imavctl.planning.deconfliction import contest_wait

    coord = st.floats(-5.0, 5.0)

    @given(coord, coord, coord, coord, coord, coord, st.floats(0.0, 1.49), st.floats(0.0, 6.3))
    def check(ax, ay, bx, by, gx, gy, apart, angle):
        ga, gb = (gx, gy), (gx + apart * math.cos(angle), gy + apart * math.sin(angle))
        a_waits = contest_wait(1, (ax, ay), ga, [(2, bx, by, *gb)], 1.5)
        b_waits = contest_wait(2, (bx, by), gb, [(1, ax, ay, *ga)], 1.5)
        assert not (a_waits and b_waits)

    check()


def test_with_no_spot_keeping_the_margin_a_spot_at_the_bare_keep_out_is_taken():
    """Rule 11: in a strip 4 m wide, a drone on the path of the drone it yields to has no spot
    with the keep-out plus ``YIELD_MARGIN_M`` of that path (the strip is too narrow), but one at
    the bare keep-out (the swarm property's seed 4062: no spot with the margin, a wait of 61.1
    s until a third drone moved)."""
    from imavctl.arena.model import Arena
    from imavctl.planning.deconfliction import YIELD_MARGIN_M, polyline_distance, yield_spot

    strip = Arena.model_validate(
        {
            "name": "strip",
            "bounds": {"x_min": 0, "x_max": 16, "y_min": 0, "y_max": 4, "ceiling_m": 3.5},
            "walls": [],
            "poles": [],
            "markers": [],
            "pads": [{"name": "pad1", "x": 1.0, "y": 1.0}],
        }
    )
    p = TrajectoryPlanner(strip, drone_id=2)
    path = np.array([(0.6, 1.75), (15.4, 1.75)])
    far = polyline_distance(p.roadmap.nodes, path)
    assert far.max() < p.keepout_m + YIELD_MARGIN_M  # no node keeps the margin
    static = p._static_costs()
    spot = yield_spot(
        p.roadmap, static, (8.0, 1.75), (12.0, 1.75), path, [], p.keepout_m, **_spot_args(p)
    )
    assert spot is not None
    assert polyline_distance(np.array([spot]), path)[0] >= p.keepout_m
    assert math.dist(spot, (12.0, 1.75)) >= p.keepout_m
