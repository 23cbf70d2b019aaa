"""The compiled A* against textbook Dijkstra and heapq A* (tests/oracles/graph_search.py) on the
roadmap and the costs it searches, and the drones' edge costs against their definition."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracles.graph_search import astar, dijkstra

from imavctl.arena.geometry import known_windows
from imavctl.planning import PlannerConfig, get_roadmap, ground_truth_elements
from imavctl.planning.astar import Links, astar_kernel, edge_cost_with_drones
from imavctl.planning.costs import DroneDisc, drone_array, elements_from_arena, static_costs
from imavctl.planning.field import DRONE_REACH_M

CONFIG = PlannerConfig()
W, K = CONFIG.potential_weight, CONFIG.potential_sharpness_per_m


@pytest.fixture(scope="module")
def roadmap(imav_arena):
    return get_roadmap(imav_arena, CONFIG.roadmap)


@pytest.fixture(scope="module", params=["ground_truth", "a_priori"])
def static(request, imav_arena, roadmap):
    """Both element sets the planner sees: the real arena, and an agent's a-priori map."""
    if request.param == "ground_truth":
        elements = ground_truth_elements(imav_arena)
    else:
        elements = elements_from_arena(
            imav_arena, include_unknown_poles=False, open_windows=known_windows(imav_arena)
        )
    return static_costs(roadmap, elements, W, K)


def edge_costs(roadmap, static, drones) -> np.ndarray:
    """Every edge's cost with these drones, by the production edge cost (one edge at a time)."""
    qs = drone_array(drones)
    return np.array(
        [
            edge_cost_with_drones(e, static.cost, roadmap.edge_geom, qs, W, K)
            for e in range(roadmap.n_edges)
        ]
    )


def oracle_graph(roadmap, costs):
    return {
        u: [(v, float(costs[e])) for v, e in pairs if math.isfinite(costs[e])]
        for u, pairs in enumerate(roadmap.adjacency)
    }


def test_csr_adjacency_is_the_adjacency_list(roadmap):
    for u, pairs in enumerate(roadmap.adjacency):
        a, b = roadmap.adj_start[u], roadmap.adj_start[u + 1]
        assert list(zip(roadmap.adj_node[a:b].tolist(), roadmap.adj_edge[a:b].tolist())) == pairs


node_pairs = st.tuples(st.integers(0, 10**6), st.integers(0, 10**6))
drone_spots = st.lists(
    st.tuples(st.floats(-1.0, 9.0), st.floats(-4.0, 14.0), st.floats(0.2, 1.6)), max_size=4
)


@settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(pair=node_pairs, spots=drone_spots)
def test_astar_cost_equals_dijkstra(roadmap, static, pair, spots):
    """Node to node with drones: the same optimal cost as Dijkstra and as a plain heapq A*
    (Euclidean heuristic) on the same costs; the chain is a path of that cost."""
    a, b = pair[0] % roadmap.n_nodes, pair[1] % roadmap.n_nodes
    drones = [DroneDisc(k + 2, x, y, r) for k, (x, y, r) in enumerate(spots)]
    costs = edge_costs(roadmap, static, drones)
    graph = oracle_graph(roadmap, costs)
    want, _ = dijkstra(graph, a, b)
    nodes = roadmap.nodes
    plain, _ = astar(graph, a, b, lambda v: float(np.hypot(*(nodes[v] - nodes[b]))))
    chain, gvals, _ = astar_kernel(
        static.graph(roadmap),
        drone_array(drones),
        W,
        K,
        np.array(nodes[a]),
        np.array(nodes[b]),
        Links(np.array([a], dtype=np.int64), np.zeros(1)),
        Links(np.array([b], dtype=np.int64), np.zeros(1)),
    )
    if not math.isfinite(want):
        assert len(chain) == 0 and math.isinf(plain)
        return
    assert plain == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert gvals[-1] == pytest.approx(want, rel=1e-9, abs=1e-12)
    inner = chain[1:-1].tolist()  # S, a, ..., b, G
    assert inner[0] == a and inner[-1] == b
    edge_of = {(u, v): e for u, pairs in enumerate(roadmap.adjacency) for v, e in pairs}
    walked = sum(costs[edge_of[u, v]] for u, v in itertools.pairwise(inner))
    assert walked == pytest.approx(want, rel=1e-9, abs=1e-12)


def test_astar_with_alt_expands_fewer_nodes_than_plain_astar(roadmap, static):
    """The landmark heuristic prunes: fewer expansions than Euclidean alone, same cost."""
    rng = np.random.default_rng(3)
    no_landmarks = np.zeros((roadmap.n_nodes, 0))
    fewer = 0
    for _ in range(15):
        a, b = (int(v) for v in rng.integers(0, roadmap.n_nodes, 2))
        runs = []
        for landmarks in (roadmap.node_landmarks, no_landmarks):
            graph = static.graph(roadmap)._replace(landmarks=np.ascontiguousarray(landmarks))
            runs.append(
                astar_kernel(
                    graph,
                    np.zeros((0, 3)),
                    W,
                    K,
                    np.array(roadmap.nodes[a]),
                    np.array(roadmap.nodes[b]),
                    Links(np.array([a], dtype=np.int64), np.zeros(1)),
                    Links(np.array([b], dtype=np.int64), np.zeros(1)),
                )
            )
        (_, g_alt, n_alt), (_, g_plain, n_plain) = runs
        assert len(g_alt) == len(g_plain) == 0 or g_alt[-1] == pytest.approx(g_plain[-1], rel=1e-9)
        assert n_alt <= n_plain
        fewer += n_alt < n_plain
    assert fewer >= 5


def _exact_distance(q, geometry):
    ax, ay, dx, dy, inv2, _ = geometry
    t = min(max(((q[0] - ax) * dx + (q[1] - ay) * dy) * inv2, 0.0), 1.0)
    return math.hypot(ax + t * dx - q[0], ay + t * dy - q[1])


def test_drone_edge_costs_block_exactly_the_keepout_and_only_add_nearby(roadmap, static):
    """An edge is blocked iff it enters a keep-out (exact distance); a drone adds cost only to
    edges within keep-out + DRONE_REACH_M of it, and never lowers one."""
    rng = np.random.default_rng(5)
    touched = 0
    for _ in range(4):
        drones = [
            DroneDisc(k + 2, rng.uniform(-1, 9), rng.uniform(-4, 14), rng.uniform(0.2, 1.6))
            for k in range(rng.integers(1, 5))
        ]
        costs = edge_costs(roadmap, static, drones)
        for e in range(roadmap.n_edges):
            if math.isinf(static.cost[e]):
                assert math.isinf(costs[e])
                continue
            gaps = [_exact_distance((q.x, q.y), roadmap.edge_geom[e]) - q.keepout_m for q in drones]
            assert math.isinf(costs[e]) == (min(gaps) <= 0.0)
            if math.isfinite(costs[e]):
                assert costs[e] >= static.cost[e]
                if min(gaps) >= DRONE_REACH_M:
                    assert costs[e] == static.cost[e]
                elif costs[e] > static.cost[e]:
                    touched += 1
    assert touched > 100  # the drones did change many costs
