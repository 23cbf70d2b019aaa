"""Deconfliction between drones: who waits, who gives way, and where to (decentralized).

Every drone evaluates the same rules on the same shared data (the others' poses and intents:
``Neighbour.waiting`` with the goal ``goal_x, goal_y`` it waits for, or ``Neighbour.heading``
with the goal it flies to) over the same arena map,
so no negotiation is needed. One drone's side of them (which goal to plan for: the mission's
or a yield spot, and the state the rules keep between cycles) is
:class:`imavctl.planning.giving_way.GiveWay`, which the agent's trajectory planner
(:mod:`imavctl.agent.trajectory_planner`) asks each cycle; this module holds the geometry and
the argument.

Rules
-----
0. *Take-off*: a drone takes off only when no flying drone is within the keep-out of its pad
   (:func:`pad_clear`); drones on the ground are not reported, so a drone flying over a pad
   cannot avoid the one that would climb into it.
1. *Wait* (the paper's rule [ref §2.1]): a goal occupied by another drone, or contested (inside
   its keep-out) with a drone nearer to it (:func:`right_of_way`), means an empty trajectory,
   status "waiting"; no path around the other drones means "no_path". Both are a *wait*, and a
   waiting drone shares its intent.
2. *Priority*: the drone ids are a total order, the lower id first.
3. *Yield to a blocked higher-priority drone*: a drone L that waits and *covers* a waiting drone
   H of higher priority (L lies within the keep-out of H's goal or of H's drone-free path to it,
   :func:`covers`) gives way at once: it flies to a *yield spot* (:func:`yield_spot`) and holds
   there until H has reached its goal or ``YIELD_HOLD_S`` has passed, then resumes its own goal.
4. *Bounded wait*: a drone that waits yields to any nearby waiting drone of higher priority,
   covered or not, once either of the two has waited longer than ``WAIT_BOUND_S`` in a row (its
   own wait, or the other's since it has seen it waiting): a gridlock of "no path" where no
   single drone covers another's path. The other's wait counts too: a drone that starts
   waiting late (it was holding a yield spot) otherwise adds its own bound to a wait already
   long (the swarm property's seed 1145, poles, 6 drones: 30 s of holds, then 20 s more, a
   60.9 s wait).
5. *Trapped blocker*: when L cannot yield (no reachable yield spot: a dead end behind H), H
   backs off instead: a drone that waits and covers a waiting drone of lower priority yields to
   it, by the same yield spots, once either of the two has waited longer than
   ``INVERSION_BOUND_S`` in a row. The bound is larger than ``WAIT_BOUND_S`` so that rules 3 and
   4 act first wherever they can. As in rule 4 the longer of the two waits counts: L's trap is
   measured by L's wait, and a drone that comes to wait at the trap's mouth late otherwise adds
   its own bound to it (the swarm property's seed 2101, bay, 7 drones: drone 5 in the pocket
   beside the bay, on drone 4's goal; drone 4 at the pocket's mouth covered drone 5's way out
   but had no reachable spot while drone 3 waited in the corridor behind it, and drone 3,
   covering that way too, backed off only after 30 s of its own wait: drone 5 waited 64.3 s).
6. *A yield blocks no one before us*: a yield spot keeps clear of the goals of the other waiting
   drones of higher priority than the yielding one (when a spot that does exists), and a drone
   holding a yield spot that comes to cover the goal or path of another waiting drone of higher
   priority re-chooses its spot, clear of that goal too (once per drone and yield). Without it,
   the spot found for one drone could sit on a third drone's goal for the whole hold, and that
   third drone's wait would outlast every bound (the swarm property's seeds 1088, 1182, 1194).
7. *A moving blocker gives way too*: a drone that does not wait (it flies its mission, or holds
   at its goal) and covers a waiting drone of higher priority that it has seen waiting longer
   than ``WAIT_BOUND_S`` without a break yields to it as in rule 3, once per such wait. Rules
   3-5 ask only waiting drones to move, so a drone flying laps in a dead-end bay made the one
   waiting at the bay's mouth wait out its whole laps task (the warehouse example needed a
   150 s stuck timeout). A search that finds no spot is tried again every second while the wait
   lasts (``giving_way.SPOT_RETRY_S``; before, once per wait): drones holding the bay's exits
   left the blocker no spot at first, and the waiting drone was landed by its stuck timeout
   (the warehouse example, 5 drones, seed 4).
8. *A yield blocks no waiting drone's way*: a yield spot keeps clear (the keep-out plus
   ``YIELD_MARGIN_M``) of the drone-free path (the one every agent computes alike from the
   shared pose and intent) of every other waiting drone, of any priority, when a spot that does
   exists (after rule 6's goals; else this is dropped). Rules 3-7 kept a spot clear of the drone
   yielded to and of the higher-priority goals only, so a spot could sit on the one way out of
   another waiting drone that had no spot of its own: in the swarm property's seed 1079 (mixed
   arena, 7 drones, one bay off the only corridor) yield spots at the bay's mouth and in the
   corridor lay on the ways of two to five waiting drones, and each yield there started the
   next jam (drone 1 waited 698 s); in seed 1182 (poles, 7 drones) a wait of 63.1 s came from
   the same. Preferring spots with a marker in view or with room (below) made such spots likelier
   (they lie farther by route), but the gap was this rule's. The rule holds for the whole hold,
   as rule 6 does: a drone holding a yield spot that comes to cover the goal or path of another
   waiting drone, of any priority, re-chooses its spot clear of it too (once per drone and
   yield). A spot is chosen before some drones wait (they have not taken off yet), and one then
   on their way holds them up for the whole hold, and with them whatever they block in turn:
   in seed 1194 (bay, 6 drones) drone 2 held a spot for drone 1 on the way of drones 3 and 4,
   which, unable to pass, blocked drone 1's way into the bay; drone 1 waited out the hold and
   then another (60.3 s).
9. *A wait is held where there is room*: a drone that must wait (rule 1's "waiting" or "no
   path", not giving way) with less than ``HOLD_ROOM_M - ROOM_AT_M`` of room beyond the
   inflation clearance of the static obstacles (in a window's opening, beside a wall, at a
   wall's end) first flies to the nearest spot by route with ``HOLD_ROOM_M`` of room
   (:func:`room_spot`: a roadmap node clear of the other drones, the pads and landing spots and,
   when it can, of the other waiting drones' paths) and waits there; it is still waiting (its
   intent is shared, its wait counts on), only the place changes. No spot, or the way there
   blocked: it waits where it is and searches again a second later. A hover drifts, and a wait
   is a hover of unknown length: with the paper's rule a drone waited 0.4 m from the warehouse's
   dock wall ("no path" while the bay was full), drifted into it with a draft (5 drones, seed
   6), and on the IMAV arena drones waited in the big window's opening, 0.82 m from its edges at
   best, and passed 0.07-0.10 m from them with the localization error of a blind leg.
10. *A contested free goal*: every drone shares the goal it flies to, not only the one it waits
    for (``Neighbour.heading``: the same two fields, with ``waiting`` false), and of two drones
    heading for goals within the keep-out of each other, one goes first (:func:`contest_wait`):
    the one nearer to its goal in a straight line, within ``CONTEST_TIE_M`` of each other the
    lower id. The other waits (rule 1's "waiting", so rules 3-9 count it) once it comes within
    the keep-out plus ``YIELD_MARGIN_M`` of either goal or of the drone that goes first, and
    goes on when that drone waits itself, has reached its goal and moved on, or has left that
    distance. Rule 1 covers a goal that another drone is at or inside the keep-out of; two
    drones converging on a free goal side by side (each inside the other's keep-out, which then
    only stops them closing in) both kept their paths until both were within about a metre of
    it, where rule 1 held one and then the other while the first went on again, each within
    the other's "occupied" distance (the IMAV sweep's 7 drones, seed 2: drones 1 and 6 touched
    at the lap waypoint (-0.3, 1.7), 0.51 m apart, their estimates within 0.05 m of the
    truth). The decision uses only shared figures, and a band (not a point) for the tie, so
    that a pose shared a cycle late does not let both go.
11. *A yield spot at the bare keep-out*: when no reachable yield spot keeps the keep-out plus
    ``YIELD_MARGIN_M`` from the goal and path it clears, one that keeps the bare keep-out is
    taken (in the same order, with the same preferences): the drones still stay a keep-out
    apart, only the margin for a hover's drift goes. Without it a drone that found no spot
    with the margin did not yield at all: in the swarm property's seed 4062 (mixed arena, 6
    drones) drone 1 waited in a bay and drone 2 at its mouth against the arena's bound, and
    neither had a spot with the margin until a third drone moved (a wait of 61.1 s; 102.4 s
    with rule 10).

A drone *holding* (waiting, or at its yield spot) has no direction of travel to watch: its yaw
commander turns the camera to the known markers (:mod:`imavctl.agent.yaw_commander`), and yield
spots are chosen where that helps (below): a hover on odometry alone drifts.

Giving way adds flights the mission does not have: to a spot and back, often round a wall's end
at the mouth of a bay, and a hold whose yaw turn to the markers is a fast one. Two margins that
belong to the agent, not to these rules, keep those flights off the obstacles (both found on the
warehouse example in the real profile, with rules that made drones yield more than these): the
planner replans a drone that a draft pushed into a static obstacle's inflation buffer
(:data:`imavctl.agent.trajectory_planner.BUFFER_GUARD_M`), and the localization grows its own
covariance when every known marker in view is gated out frame after frame (its lock-out,
:mod:`imavctl.agent.localization`), so a hold does not end with an estimate that the markers in
view can no longer correct.

A yield spot is a roadmap node that (a) keeps the keep-out plus ``YIELD_MARGIN_M`` from the goal
and the path it clears (the bare keep-out when no reachable node does: rule 11), (b) keeps the
keep-out from every other drone and from every other drone's take-off pad and the landing spots (a drone not yet flying is not reported, and one
taking off there would meet the yielding drone at its pad), (c) keeps the inflation clearance
from the static obstacles, (d) is *reachable*: the planner finds a path to it around the other
drones as they are now, (e) by rule 6, keeps clear of the goals of the waiting drones of
higher priority when it can, and (f) by rule 8, of the paths of the other waiting drones when
it can. Among the ``YIELD_VIEW_CANDIDATES`` nearest by route, the spots with
``YIELD_MARGIN_M`` of room beyond the inflation clearance come first, then those with a known
marker in view from some heading (the visibility model of the marker sensor,
:func:`imavctl.planning.visibility.best_view_yaw`): a holding drone drifts, and a spot at the
bare clearance of a rack put one into it. Candidates are tried nearest *by route* first
(:func:`route_lengths`: the roadmap distance around the static obstacles and the other drones'
keep-outs; the straight-line nearest can all lie behind a wall, and trying a dozen of those
found no spot where a reachable one existed); a spot that becomes unreachable while the drone
flies there is replaced by the next (or the yield ends). Room comes before a marker in view: a
spot 0.11 m beyond the dock wall's clearance, chosen for its marker, let its holder drift to
0.17 m of hull clearance (the warehouse example, 5 drones, seed 6).

Why waits end
-------------
Take the wait-for relation: A -> B when A waits and B covers A's goal or path (or, for a "no
path", is near A). In every cycle of it the member of lowest priority, L, waits and covers its
predecessor, of higher priority: by rule 3 L leaves at once when it has a yield spot, and by
rule 5 its predecessor leaves after ``INVERSION_BOUND_S`` when L has none, so no cycle lasts.
Rule 9 moves a waiting drone without ending its wait (the others count it on), to a spot off the
other waiting drones' paths when one exists, once per place it must leave: it adds no edge.
Rule 10 adds an edge A -> B only to a drone B that does not wait and goes first by an order
of the shared figures alone (distance to its goal, then id), and drops it when B waits: it
closes no cycle.
A chain without a cycle ends at a drone that does not wait: it is moving along its path (or
hovering at its goal for a bounded task), so the chain shortens; and when that drone keeps
covering the waiting one for longer than ``WAIT_BOUND_S`` (a task of laps through it), rule 7
makes it yield. The drone yielded to never
waits for the yielding one (the spot is clear of its goal and path), and a yield lasts at most
``YIELD_HOLD_S``; after it the drones' goals are re-evaluated from scratch. A drone holding a
yield spot is neither waiting nor moving: by rules 6 and 8 it moves off the goal or path of a
waiting drone when it has a spot clear of it, so such a drone never waits on a holder for long;
a holder with no such spot may still cover it, for at most ``YIELD_HOLD_S``, after which it is
a waiting drone like any other and the argument above applies. What the rules
cannot undo is a geometric impasse: two drones in a corridor with no side pocket, no spot to
back into on either side and each one's goal beyond the other; the agent's stuck timeout then
lands them (`stuck timeout` mission setting). The remaining gap: yields can repeat (a drone may
yield again after its hold ends), and nothing here bounds how often, so the bound on a wait is
measured (the swarm property, three runs of 200 generated cases: the README), not proved. The
assumptions:
the shared intents are current (the codec carries them with every pose) and the drones plan on
the same map (the arena's known obstacles; mapped poles can differ between drones, making a free
path differ, so the rules also re-check on every cycle).

Every rule measures a neighbour with one keep-out, the planner's figure for it this cycle
(:meth:`imavctl.agent.trajectory_planner.TrajectoryPlanner.neighbour_keepout_m`: grown by the
drift a neighbour with a stale pose may have made): the path around it, the spots clear of it,
the cover of its goal and path, the pad it may be over and the closing-in replan.

Checked by ``tests/test_deconfliction.py`` (the dead-end bay, both ways; route order, third
drones' goals, a holder moving off one, a drone flying laps giving way, the stale neighbour's
keep-out in every rule, the other waiting drones' paths, a holder moving off one, a moving
blocker's retried search, room before a marker, a wait beside a wall moved to room, two drones
converging on one free goal, a spot at the bare keep-out) and the
swarm property over generated arenas
(``tests/swarm_property.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from imavctl.planning.costs import DroneDisc, StaticCosts
from imavctl.planning.roadmap import Roadmap
from imavctl.planning.routes import clear_of, far_from_paths, route_lengths
from imavctl.planning.routes import polyline_distance as _polyline_distance
from imavctl.planning.search import plan_path

XY = tuple[float, float]

YIELD_HOLD_S = 30.0  # a yielding drone resumes its own goal after this long (s) at the latest
WAIT_BOUND_S = 20.0  # after this long waiting in a row, any nearby waiting drone of higher priority
INVERSION_BOUND_S = 30.0  # after this long waiting in a row, back off for a trapped lower one
YIELD_MARGIN_M = 0.3  # a yield spot is this much beyond the keep-out of the goal and path
YIELD_TRIES = 12  # yield spot candidates whose path is planned before giving up
YIELD_VIEW_CANDIDATES = 40  # nearest candidates (by route) asked whether a marker is in view
HOLD_ROOM_M = 0.6  # rule 9: a wait is held with this much room (m) beyond the inflation clearance
ROOM_AT_M = 0.15  # rule 9: this near its spot a drone is there; it moves where it has less room
CONTEST_TIE_M = 0.3  # rule 10: distances to the goals this close are a tie (the lower id first)


def polyline_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``points`` (n, 2) to the polyline ``path`` (k, 2), k >= 1."""
    return _polyline_distance(_xy_array(points), _xy_array(path))


def _xy_array(points: np.ndarray) -> np.ndarray:
    """(n, 2) float64 C-contiguous, as the compiled geometry takes points."""
    return np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)


def covers(xy: XY, goal_xy: XY, path: np.ndarray, reach_m: float) -> bool:
    """True when ``xy`` lies within ``reach_m`` of the goal ``goal_xy`` or of the polyline
    ``path`` ((k, 2) m) leading to it: a drone there blocks the drone that flies that path."""
    if math.hypot(goal_xy[0] - xy[0], goal_xy[1] - xy[1]) < reach_m:
        return True
    return bool(polyline_distance(np.array([xy], dtype=float), path)[0] < reach_m)


def right_of_way(
    drone_id: int,
    xy: XY,
    goal_xy: XY,
    drones: list[DroneDisc],
    occupied_m: float,
    margin_m: float,
) -> tuple[bool, list[DroneDisc]]:
    """Rule 1's contested goal: must drone ``drone_id`` at ``xy`` (m) wait for ``goal_xy`` (m)?

    A goal within ``occupied_m`` of another drone is occupied: wait. A goal inside another
    drone's keep-out but not occupied is contested, and the right of way is decided from the
    shared poses alone: the drone nearer to the goal goes first (within a centimetre: the lower
    id), the others wait. Every agent evaluates this on the same poses, so two drones heading for
    one waypoint (a lap start that is also a window exit) do not wait for each other forever.

    Returns
    -------
    (bool, list of DroneDisc)
        Whether to wait, and the drones as this one may plan around them: the keep-out of a
        drone it has the right of way over shrinks (to ``margin_m`` + 2 cm inside the goal's
        distance, never below ``occupied_m``) so the goal lies just outside it.
    """
    out = []
    d_me = math.dist(xy, goal_xy)
    for q in drones:
        dq = math.hypot(goal_xy[0] - q.x, goal_xy[1] - q.y)
        if dq >= q.keepout_m:
            out.append(q)
            continue
        tie = abs(dq - d_me) < 0.01
        if dq < occupied_m or (q.drone_id < drone_id if tie else dq < d_me):
            return True, drones
        out.append(DroneDisc(q.drone_id, q.x, q.y, max(occupied_m, dq - margin_m - 0.02)))
    return False, out


def contest_wait(
    drone_id: int,
    xy: XY,
    goal_xy: XY,
    heading: Iterable[tuple[int, float, float, float, float]],
    keepout_m: float,
) -> bool:
    """Rule 10's contested free goal: must drone ``drone_id`` at ``xy`` (m), heading for
    ``goal_xy`` (m), wait for a drone heading for a goal within ``keepout_m`` of it?

    ``heading`` lists the other drones that fly to a goal (not waiting): (drone id, x, y, goal x,
    goal y), m, as they share them. Of two such drones the one nearer to its goal goes first;
    within ``CONTEST_TIE_M`` of each other, the lower id (every agent decides alike from the
    shared poses and goals: a band, not a point, so that the few centimetres a shared pose lags
    behind do not let both go). The other waits once it comes within ``keepout_m`` plus
    ``YIELD_MARGIN_M`` of either goal or of the first drone (short of the goal, and before two
    drones converging on it fly side by side; not at once wherever it is).
    """
    gx, gy = goal_xy
    d_me = math.hypot(gx - xy[0], gy - xy[1])
    for q_id, qx, qy, qgx, qgy in heading:
        if math.hypot(qgx - gx, qgy - gy) >= keepout_m:
            continue
        dq = math.hypot(qgx - qx, qgy - qy)
        first = q_id < drone_id if abs(dq - d_me) < CONTEST_TIE_M else dq < d_me
        near_m = min(d_me, math.hypot(qgx - xy[0], qgy - xy[1]), math.hypot(qx - xy[0], qy - xy[1]))
        if first and near_m < keepout_m + YIELD_MARGIN_M:
            return True
    return False


def pad_clear(pad_xy: XY, flying: Iterable[tuple[float, float, float]]) -> bool:
    """True when none of the flying drones ``flying`` ((x, y, keep-out), m) is within its
    keep-out of the pad at ``pad_xy`` (m): taking off there keeps the drones apart."""
    return all(math.hypot(x - pad_xy[0], y - pad_xy[1]) >= r for x, y, r in flying)


def _far_from(
    nodes: np.ndarray, mask: np.ndarray, paths: list[np.ndarray], need_m: float
) -> np.ndarray:
    """``mask`` and at least ``need_m`` (m) from each of the polylines ``paths`` (each (k, 2),
    k >= 1): ``polyline_distance(nodes, path) >= need_m`` for every path, a node tested only
    while it passes."""
    if not paths:
        return mask.copy()
    arrays = [_xy_array(path) for path in paths]
    starts = np.cumsum([0] + [len(a) for a in arrays], dtype=np.int64)
    return far_from_paths(nodes, mask, np.concatenate(arrays), starts, float(need_m))


def yield_spot(
    roadmap: Roadmap,
    static: StaticCosts,
    xy: XY,
    clear_goal: XY,
    clear_path: np.ndarray,
    drones: list[DroneDisc],
    keepout_m: float,
    reserved: Iterable[XY] = (),
    *,
    weight: float,
    sharpness_per_m: float,
    k_connect: int,
    avoid_goals: Iterable[XY] = (),
    in_view: Callable[[XY], bool] | None = None,
    avoid_paths: Iterable[np.ndarray] = (),
) -> XY | None:
    """The nearest reachable yield spot (see the module docstring) for a drone at ``xy`` (m).

    Parameters
    ----------
    roadmap, static
        The arena's roadmap and the drone's static costs (its map).
    xy
        The yielding drone's position (m).
    clear_goal, clear_path
        The goal (m) and the path ((k, 2) m) to keep clear, those of the drone yielded to.
    drones
        The other drones near ``xy`` as the yielding drone plans around them (keep-out discs,
        each with its own keep-out: a stale neighbour's is grown); the spot keeps each one's
        keep-out from it, and the path to it avoids them.
    keepout_m
        The keep-out (m) of the drone yielded to: the spot keeps it plus ``YIELD_MARGIN_M`` from
        that drone's goal and path (it alone when no reachable spot does: rule 11); and the
        centre distance kept from the pads and spots.
    reserved
        Points (m) a drone may appear at without being reported: the other drones' take-off pads
        and the landing spots; the spot keeps ``keepout_m`` from each.
    weight, sharpness_per_m, k_connect
        The planner's parameters (as :func:`imavctl.planning.search.plan_path`).
    avoid_goals
        The goals (m) other waiting drones of higher priority wait for: a spot keeps the
        keep-out plus ``YIELD_MARGIN_M`` from them too when any candidate does (rule 3's spot
        must not block a third drone), else they are ignored.
    avoid_paths
        The drone-free paths ((k, 2) m each) of the other waiting drones, of any priority: a spot
        keeps the keep-out plus ``YIELD_MARGIN_M`` from them too when any candidate left by
        ``avoid_goals`` does (rule 8: a holder must not close another waiting drone's way), else
        they are ignored.
    in_view
        ``in_view(spot)``: a marker of the drone's map is in view from the spot at some heading
        (a drone holding a spot turns its camera to the markers; where none is in view it hovers
        on odometry alone and drifts): among the ``YIELD_VIEW_CANDIDATES`` nearest candidates by
        route, those with a marker in view are tried first. None: not asked.

    Returns
    -------
    (x, y) or None
        The roadmap node (m), or None when no candidate is reachable.
    """
    nodes = _xy_array(roadmap.nodes)
    if not len(nodes):
        return None
    # the routes first: in a crowd the drone reaches few nodes (none when boxed in), and each
    # test of a candidate is of that node alone, so they are made only at the nodes reached
    route = route_lengths(roadmap, static, xy, drones, k_connect)
    reached = np.flatnonzero(np.isfinite(route))
    if not len(reached):
        return None
    at = nodes[reached]
    others = [(q.x, q.y, q.keepout_m) for q in drones] + [(x, y, keepout_m) for x, y in reserved]
    base = clear_of(at, np.array(others, dtype=float).reshape(-1, 3))
    base &= static.node_clearance(roadmap)[reached] >= roadmap.inflation_m
    # rule 11: the margin first; with none reachable, the bare keep-out (still clear of contact)
    for need in (keepout_m + YIELD_MARGIN_M, keepout_m):
        near = base & (np.hypot(at[:, 0] - clear_goal[0], at[:, 1] - clear_goal[1]) >= need)
        ok = np.zeros(len(nodes), dtype=bool)
        ok[reached] = _far_from(at, near, [clear_path], need)
        if not ok.any():  # none reachable (what follows only orders and prefers among these)
            continue
        spot = _first_reachable(
            roadmap,
            static,
            xy,
            nodes,
            _yield_order(
                roadmap, static, nodes, ok, route, need, avoid_goals, avoid_paths, in_view
            ),
            drones,
            weight,
            sharpness_per_m,
            k_connect,
        )
        if spot is not None:
            return spot
    return None


def _yield_order(
    roadmap: Roadmap,
    static: StaticCosts,
    nodes: np.ndarray,
    ok: np.ndarray,
    route: np.ndarray,
    need: float,
    avoid_goals: Iterable[XY],
    avoid_paths: Iterable[np.ndarray],
    in_view: Callable[[XY], bool] | None,
) -> np.ndarray:
    """The yield spot candidates ``ok`` (a mask over ``nodes``) in the order they are tried:
    clear of ``avoid_goals`` (rule 6) and ``avoid_paths`` (rule 8) by ``need`` (m) when any is,
    by ``route``, the nearest ``YIELD_VIEW_CANDIDATES`` with room first, then with a marker
    ``in_view``."""
    polite = ok.copy()
    for gx, gy in avoid_goals:
        polite &= np.hypot(nodes[:, 0] - gx, nodes[:, 1] - gy) >= need
    if not polite.any():
        polite = ok
    order = _by_route(nodes, polite, route, avoid_paths, need)
    # A drone holding a spot hovers there for up to YIELD_HOLD_S, and a hover drifts: among the
    # nearest candidates by route, those with room beyond the inflation clearance (YIELD_MARGIN_M
    # more) come first, then those with a marker in view, each group by route.
    head = order[:YIELD_VIEW_CANDIDATES]
    roomy = static.node_clearance(roadmap)[head] >= roadmap.inflation_m + YIELD_MARGIN_M
    seen = np.ones(len(head), dtype=bool)
    if in_view is not None:
        seen = np.array([in_view((float(nodes[k, 0]), float(nodes[k, 1]))) for k in head], bool)
    head = head[np.lexsort((np.arange(len(head)), ~seen, ~roomy))]
    return np.concatenate([head, order[YIELD_VIEW_CANDIDATES:]])


def room_spot(
    roadmap: Roadmap,
    static: StaticCosts,
    xy: XY,
    drones: list[DroneDisc],
    keepout_m: float,
    reserved: Iterable[XY] = (),
    *,
    weight: float,
    sharpness_per_m: float,
    k_connect: int,
    avoid_paths: Iterable[np.ndarray] = (),
) -> XY | None:
    """Rule 9's spot: the nearest reachable roadmap node (by route) with ``HOLD_ROOM_M`` of room
    beyond the inflation clearance, where a drone at ``xy`` (m) that must wait holds.

    The node keeps each of ``drones`` (keep-out discs) by its keep-out and the points
    ``reserved`` (m) by ``keepout_m``, as a yield spot does; it keeps clear of the paths
    ``avoid_paths`` ((k, 2) m, the other waiting drones' drone-free paths) by ``keepout_m`` plus
    ``YIELD_MARGIN_M`` when any candidate does. None when no candidate is reachable. The other
    parameters are :func:`yield_spot`'s.
    """
    nodes = _xy_array(roadmap.nodes)
    if not len(nodes):
        return None
    ok = static.node_clearance(roadmap) >= roadmap.inflation_m + HOLD_ROOM_M
    others = [(q.x, q.y, q.keepout_m) for q in drones] + [(x, y, keepout_m) for x, y in reserved]
    ok &= clear_of(nodes, np.array(others, dtype=float).reshape(-1, 3))
    if not ok.any():
        return None
    route = route_lengths(roadmap, static, xy, drones, k_connect)
    if np.isfinite(route[ok]).any():
        ok &= np.isfinite(route)
    else:  # from inside the inflation buffer no link is open; the planner's path leads out
        route = np.hypot(nodes[:, 0] - xy[0], nodes[:, 1] - xy[1])
    order = _by_route(nodes, ok, route, avoid_paths, keepout_m + YIELD_MARGIN_M)
    return _first_reachable(
        roadmap, static, xy, nodes, order, drones, weight, sharpness_per_m, k_connect
    )


def _by_route(
    nodes: np.ndarray,
    candidates: np.ndarray,
    route: np.ndarray,
    avoid_paths: Iterable[np.ndarray],
    need_m: float,
) -> np.ndarray:
    """Indices of the ``candidates`` (a mask over ``nodes``) nearest first by ``route``, only
    those ``need_m`` (m) clear of every path of ``avoid_paths`` when any is (rule 8's order, for
    yield and room spots alike)."""
    kind = _far_from(nodes, candidates, list(avoid_paths), need_m)
    index = np.flatnonzero(kind if kind.any() else candidates)
    return index[np.argsort(route[index], kind="stable")]


def _first_reachable(
    roadmap: Roadmap,
    static: StaticCosts,
    xy: XY,
    nodes: np.ndarray,
    order: np.ndarray,
    drones: list[DroneDisc],
    weight: float,
    sharpness_per_m: float,
    k_connect: int,
) -> XY | None:
    """The first of ``nodes[order]`` (at most ``YIELD_TRIES``) that the planner finds a path to
    from ``xy`` (m) around ``drones``, or None."""
    for k in order[:YIELD_TRIES]:
        spot = (float(nodes[k, 0]), float(nodes[k, 1]))
        result = plan_path(
            roadmap,
            static,
            xy,
            spot,
            drones,
            weight=weight,
            sharpness_per_m=sharpness_per_m,
            k_connect=k_connect,
        )
        if result.ok:
            return spot
    return None
