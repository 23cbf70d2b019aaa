"""What ``imavctl run`` is asked to do (``RunOptions``), and the command lines it starts from it.

The world (``runtime.world_process``, or ``runtime.fleet_server`` for real drones) and one agent
per drone (``imavctl agent``) each get their options on the command line; their credentials
come separately (``runtime/children.py``). Used by ``runtime/processes.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from imavctl.errors import UsageError


@dataclass
class RunOptions:
    mission: Path
    arena: Path | None = None
    drones: int = 1
    duration_s: float | None = None
    seed: int = 0
    stagger_s: float = 15.0
    swarm: str = "swarm"
    listen: str | None = None  # world endpoint; default tcp/127.0.0.1:<free port>
    out_dir: Path | None = None
    record: bool = True
    external: set[int] = field(default_factory=set)  # drone ids whose agents run elsewhere
    # --fault specs (checked against the run's drones)
    faults: list[str] = field(default_factory=list)
    camera: str = "geometric"  # or "render": frames over Zenoh, ArUco in the agents
    controller: Path | None = None  # controller profile TOML for every agent
    fleet: Path | None = None  # fleet file: real drones, the fleet server instead of the World
    foxglove: tuple[str, int] | None = None  # (host, port): run.mcap served live (port 0: any)


def require_pads(arena: Any, drones: int) -> None:
    """A UsageError unless ``arena`` has a take-off pad for each of ``drones`` drones (``sim``,
    ``run``, ``sweep``, ``validate --drones``)."""
    if drones > len(arena.pads):
        raise UsageError(
            f"arena {arena.name!r} has {len(arena.pads)} take-off pads, --drones {drones} needs more",
            hint="add [[pads]] to the arena file (one per drone) or fly fewer drones",
        )


def launch_s(o: RunOptions, drone_id: int) -> float:
    """When drone ``drone_id`` (1-based) takes off, in mission seconds (``stagger_s`` apart)."""
    return (drone_id - 1) * o.stagger_s


def world_server_argv(
    py: str, o: RunOptions, connect: str, parent: str, world_faults: list[str]
) -> list[str]:
    """The command line of the World process, or with ``--fleet`` of
    ``imavctl.runtime.fleet_server`` (the World's place in a fleet run)."""
    module = "world_process" if o.fleet is None else "fleet_server"
    argv = [py, "-m", f"imavctl.runtime.{module}", "--mission", str(o.mission)]
    argv += ["--swarm", o.swarm, "--connect", connect, "--parent-pid", parent]
    if o.arena is not None:
        argv += ["--arena", str(o.arena)]
    if o.record and o.out_dir is not None:
        argv += ["--record", str(o.out_dir / "run.mcap")]
    if o.fleet is not None:  # real drones: clock, log and report without a simulator
        return [*argv, "--fleet", str(o.fleet)]
    argv += ["--drones", str(o.drones), "--seed", str(o.seed)]
    for spec in world_faults:
        argv += ["--fault", spec]
    return [*argv, "--camera", o.camera]


def agent_argv(
    py: str, o: RunOptions, drone_id: int, connect: str, parent: str, agent_faults: list[str]
) -> list[str]:
    """The command line of drone ``drone_id``'s agent process."""
    argv = [py, "-m", "imavctl.cli.main", "agent", "--id", str(drone_id)]
    argv += ["--mission", str(o.mission), "--swarm", o.swarm]
    argv += ["--connect", connect, "--launch-at", repr(launch_s(o, drone_id))]
    argv += ["--parent-pid", parent]
    if o.arena is not None:
        argv += ["--arena", str(o.arena)]
    for spec in agent_faults:
        argv += ["--fault", spec]
    argv += ["--seed", str(o.seed)]
    if o.controller is not None:
        argv += ["--controller", str(o.controller)]
    if o.fleet is not None:
        argv += ["--fleet", str(o.fleet)]
    return argv
