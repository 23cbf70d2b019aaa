"""``imavctl agent``: one agent process (its own ground station, as in the paper) over Zenoh."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import typer

from imavctl.cli import common
from imavctl.cli.common import cli_errors, stderr
from imavctl.errors import UsageError


@cli_errors
def agent(
    drone_id: int = typer.Option(
        ...,
        "--id",
        min=1,
        max=999,
        help="This agent's drone id (1-based; drone k takes off from pad k).",
    ),
    mission: Path = typer.Option(
        ..., "--mission", help="The .imav mission file (the same on every machine)."
    ),
    arena: common.ArenaOption = None,
    connect: list[str] = typer.Option(
        [],
        "--connect",
        help="Zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable; default tcp/127.0.0.1:7447).",
    ),
    listen: list[str] = typer.Option(
        [],
        "--listen",
        help="Without credentials only (an unauthenticated peer): Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:0, loopback only; a routable address is refused).",
    ),
    credentials: Path | None = typer.Option(
        None,
        "--credentials",
        help="This agent's bus credentials file (0600; `imavctl run --external N` writes it). Default: $IMAVCTL_BUS_CREDENTIALS. With it the agent is an authenticated client of the world.",
    ),
    swarm: str = typer.Option(
        "swarm",
        "--swarm",
        help="Swarm name: the key prefix imav/<swarm>/... shared by the whole run.",
    ),
    launch_at: float = typer.Option(
        0.0, "--launch-at", min=0.0, help="Mission time (s) at which this agent starts its mission."
    ),
    odometry_only: common.OdometryOnlyOption = False,
    parent_pid: int | None = typer.Option(
        None,
        "--parent-pid",
        hidden=True,
        help="Exit when this process is gone (set by `imavctl run`).",
    ),
    fault: list[str] = typer.Option(
        [],
        "--fault",
        help="Inject a fault (repeatable), as `imavctl run --fault`: this agent applies silent:D@T (if D is its id), loss:P[@D], latency:S[~J] to the poses it sends.",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the injected pose loss and jitter."),
    controller: common.ControllerOption = None,
    fleet: Path | None = typer.Option(
        None,
        "--fleet",
        help="Fleet file: fly this id's real drone through its platform's driver (not the World).",
    ),
) -> None:
    """Run one agent: it follows the world's clock, shares its pose and flies its mission."""
    from imavctl.comms.security import credentials_from_env, require_auth_beyond_loopback
    from imavctl.comms.zenoh_bus import DEFAULT_LISTEN, check_endpoint, check_swarm
    from imavctl.runtime.realtime import AgentProcessOptions, run_agent_process

    check_swarm(swarm)
    for endpoint in [*connect, *listen]:
        check_endpoint(endpoint)
    logging.basicConfig(
        level=os.environ.get("IMAVCTL_LOG", "WARNING"),
        format=f"agent {drone_id}: %(levelname)s %(message)s",
    )
    options = AgentProcessOptions(
        drone_id=drone_id,
        mission=mission,
        arena=arena,
        swarm=swarm,
        connect=list(connect) or [DEFAULT_LISTEN],
        listen=list(listen) or ["tcp/127.0.0.1:0"],
        launch_s=launch_at,
        parent_pid=parent_pid,
        use_localization=not odometry_only,
        faults=list(fault),  # parsed, like the profile, by the process before it opens a session
        seed=seed,
        controller=controller,
        credentials=credentials_from_env(credentials),
        fleet=fleet,
    )
    if options.credentials is not None and options.credentials.user != f"agent{drone_id}":
        raise UsageError(
            f"these bus credentials are {options.credentials.user!r}'s, not agent{drone_id}'s",
            hint="give each agent the credentials file written for its own drone id",
        )
    if options.credentials is None:
        require_auth_beyond_loopback(options.listen, None)
    if parent_pid is None:  # started by hand: say what it waits for (run's agents stay quiet)
        stderr.print(
            f"agent {drone_id}: connecting to {', '.join(options.connect)}; waiting for the world "
            f"clock on imav/{swarm}/world/clock (the world of `imavctl run ... --external "
            f"{drone_id}`); the mission starts when the world starts its clock",
            markup=False,
            highlight=False,
        )
    code = run_agent_process(options)
    if code:
        raise typer.Exit(code)
