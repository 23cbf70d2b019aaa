"""One real Agent on one simulated drone (World, geometric sensor, in-process bus): the set-up of
the tests that step an agent and its world by hand."""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from imavctl.agent.agent import Agent
from imavctl.agent.agent_config import AgentConfig
from imavctl.comms.bus import InProcessNetwork
from imavctl.dsl.compiler import load_mission
from imavctl.sim.driver import sim_drone
from imavctl.sim.world import World


class SimAgent(NamedTuple):
    world: World
    agent: Agent
    network: InProcessNetwork  # set its ``now_s`` as the world's clock advances
    arena: Any


def one_sim_agent(mission: Path, seed: int = 1, realism=None) -> SimAgent:
    """Drone 1 of ``mission`` on its pad; ``realism`` a RealismProfile (None: the World's
    default, ideal)."""
    graph, arena = load_mission(mission)
    world = World(arena, 1, seed) if realism is None else World(arena, 1, seed, realism=realism)
    drone = sim_drone(world, 0, "geometric", seed)
    network = InProcessNetwork([1], np.random.default_rng(seed))
    agent = Agent(
        1,
        arena,
        graph,
        drone.driver,
        network.endpoint(1),
        AgentConfig(),
        observation_source=drone.observation_source,
    )
    return SimAgent(world, agent, network, arena)
