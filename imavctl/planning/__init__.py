"""2-D path planning: PRM roadmap + potential-field edge costs + A*.

- ``roadmap``: nodes/edges built once per arena (cached), per-edge samples and obstacle columns.
- ``field``: the potential field on straight segments (cost, clearances), compiled.
- ``costs``: static/mapped obstacle costs per edge (cached columns), other drones as discs.
- ``astar``: the compiled A* (ALT heuristic, the drones' potential added on the fly).
- ``search``: start/goal links, A*, shortcuts: ``plan_path`` (pure).
- ``reachability``: ``check_leg`` for ``imavctl validate``.
The agent module wrapping this with the paper's replan rules is imavctl.agent.trajectory_planner.
"""

from __future__ import annotations

from pydantic import Field

from imavctl.arena.model import Arena
from imavctl.config import FiniteFloat, StrictModel
from imavctl.planning.costs import DroneDisc, Element, elements_from_arena, static_costs
from imavctl.planning.roadmap import Roadmap, RoadmapConfig, get_roadmap
from imavctl.planning.search import PlanResult, plan_path


class PlannerConfig(StrictModel):
    """Every planner parameter, with its origin."""

    roadmap: RoadmapConfig = Field(default_factory=RoadmapConfig)
    potential_weight: FiniteFloat = Field(
        default=4.0,
        ge=0.0,
        description="w in cost = length + w * integral of U; ours (the original's A = 1e10 made costs span 10 decades)",
    )
    potential_sharpness_per_m: FiniteFloat = Field(
        default=8.0,
        gt=0.0,
        description="k in U = 1/(1+exp(k d)), d metric (original k = 20 on a dimensionless implicit function)",
    )
    k_connect: int = Field(
        default=10,
        ge=1,
        le=40,
        description="start/goal linked to this many nearest visible nodes (original: 5)",
    )
    simplify: bool = Field(
        default=True, description="shortcut the A* path (original postCost rule)"
    )
    neighbour_radius_m: FiniteFloat = Field(
        default=5.0,
        gt=0.0,
        description="other drones nearer than this are obstacles (original DISTANCE_NEAR_ROBOT 5.0 m; paper text 2.5 m)",
    )
    other_drone_radius_m: FiniteFloat | None = Field(
        default=None,
        ge=0.0,
        description="another drone's radius before inflation; None: the arena's drone.neighbour_radius_m (AR Drone: the original OTHERS_QR_RADIUS 1.0 m; keep-out 1.0 + 0.5 m)",
    )
    stale_neighbour_after_s: FiniteFloat = Field(
        default=0.5,
        ge=0.0,
        description="a neighbour's shared pose older than this grows its keep-out (poses come at 10-30 Hz; ours)",
    )
    stale_neighbour_drift_mps: FiniteFloat = Field(
        default=0.1,
        ge=0.0,
        description="how fast a drone nobody commands may drift from its last shared pose: its firmware's hover holds a speed, not a place, and a draft moves it (the simulator's real profile drifts a hovering AR Drone 0.07-0.1 m/s; ours)",
    )
    stale_neighbour_margin_max_m: FiniteFloat = Field(
        default=1.0,
        ge=0.0,
        description="the growth of a stale neighbour's keep-out stops here (about the failsafe's hover time at the drift speed; ours)",
    )
    off_path_tolerance_m: FiniteFloat = Field(
        default=0.6,
        gt=0.0,
        description="replan when farther than this from the path (original PRECISSION_IN_TRAJECTORY 0.6 m)",
    )
    goal_change_tolerance_m: FiniteFloat = Field(
        default=0.01, ge=0.0, description="a goal moved less than this is the same goal"
    )
    empty_before_replan: bool = Field(
        default=True,
        description="publish an empty trajectory (hover) on a needed replan, the new path next cycle (original convention)",
    )

    def keepout_m(self, inflation_m: float, arena_neighbour_radius_m: float = 1.0) -> float:
        """Centre distance kept from another drone: its radius (config, else the arena's) + inflation."""
        radius = (
            self.other_drone_radius_m
            if self.other_drone_radius_m is not None
            else arena_neighbour_radius_m
        )
        return radius + inflation_m

    def stale_margin_m(self, age_s: float) -> float:
        """Extra keep-out (m) of a neighbour whose last shared pose is ``age_s`` old: the drift
        it may have made since (zero while its poses are fresh)."""
        # asked for every neighbour on every cycle: max(0.0, .) and min(cap, .) written out (the
        # same choices, a NaN included)
        late_s = age_s - self.stale_neighbour_after_s
        if not late_s > 0.0:
            late_s = 0.0
        margin_m, cap_m = self.stale_neighbour_drift_mps * late_s, self.stale_neighbour_margin_max_m
        return margin_m if margin_m < cap_m else cap_m


def ground_truth_elements(arena: Arena) -> list[Element]:
    """Everything as it really is: all poles, every window open."""
    return elements_from_arena(arena, include_unknown_poles=True, open_windows=None)


def plan_ground_truth(
    arena: Arena,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    drones_xy: list[tuple[float, float]] | None = None,
    config: PlannerConfig | None = None,
    roadmap: Roadmap | None = None,
) -> PlanResult:
    """One plan on the ground-truth arena (CLI, validate). ``drones_xy`` are other drones, all counted."""
    config = config or PlannerConfig()
    roadmap = roadmap or get_roadmap(arena, config.roadmap)
    static = static_costs(
        roadmap,
        ground_truth_elements(arena),
        config.potential_weight,
        config.potential_sharpness_per_m,
    )
    keepout = config.keepout_m(roadmap.inflation_m, arena.drone.neighbour_radius_m)
    drones = [
        DroneDisc(k + 1, float(x), float(y), keepout) for k, (x, y) in enumerate(drones_xy or [])
    ]
    return plan_path(
        roadmap,
        static,
        start_xy,
        goal_xy,
        drones,
        weight=config.potential_weight,
        sharpness_per_m=config.potential_sharpness_per_m,
        k_connect=config.k_connect,
        simplify=config.simplify,
    )


# what other packages import from here (the rest from its module)
__all__ = ["PlannerConfig", "get_roadmap", "ground_truth_elements", "plan_ground_truth"]
