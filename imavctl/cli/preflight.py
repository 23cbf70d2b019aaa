"""``imavctl preflight``: the pre-flight checklist of every drone of a fleet file (no motor starts)."""

from __future__ import annotations

from pathlib import Path

import typer

from imavctl.cli.common import cli_errors, stdout


@cli_errors
def preflight(
    fleet: Path = typer.Option(..., "--fleet", help="The fleet file (TOML)."),
    arena: Path | None = typer.Option(
        None, "--arena", help="Arena TOML (default: the fleet file's arena)."
    ),
    window: float = typer.Option(
        3.0, "--window", min=0.5, help="Seconds of listening per drone for the rates."
    ),
) -> None:
    """Check each drone on the ground (link, navdata rate, battery, calibration, frames, pad); exit 1 if any fails."""
    from imavctl.runtime.preflight import checklist_lines, run_preflight

    fleet_model, arena_model = load_fleet_and_arena(fleet, arena)
    results = run_preflight(fleet_model, arena_model, window_s=window)
    for line in checklist_lines(results):
        stdout.print(line, markup=False, highlight=False)
    failed = [r.drone_id for r in results if not r.ok]
    if failed:
        stdout.print(f"pre-flight FAILED for drone(s) {failed}: do not fly", markup=False)
        raise typer.Exit(1)
    stdout.print(f"pre-flight passed: {len(results)} drone(s) ready", markup=False)


def load_fleet_and_arena(fleet_path: Path, arena_path: Path | None):
    """The fleet file and the arena it flies (``--arena``, else the fleet's, else imav2013)."""
    from imavctl.arena import load_arena
    from imavctl.errors import UsageError
    from imavctl.platform.fleet import load_fleet

    fleet = load_fleet(fleet_path)
    path = arena_path or fleet_arena_path(fleet, fleet_path)
    if path is None:
        raise UsageError(
            f"{fleet_path} names no arena", hint='add arena = "imav2013" to it, or give --arena'
        )
    arena = load_arena(path)
    fleet = load_fleet(fleet_path, arena_pads=len(arena.pads))
    return fleet, arena


def fleet_arena_path(fleet, fleet_path: Path) -> Path | None:
    """The file of the fleet's ``arena`` (a TOML path, or a name found as a mission header's)."""
    from imavctl.arena.files import find_arena_file
    from imavctl.errors import ConfigError

    if fleet.arena is None:
        return None
    candidate = Path(fleet.arena)
    if candidate.suffix == ".toml":
        return candidate if candidate.is_absolute() else (fleet_path.parent / candidate).resolve()
    found = find_arena_file(fleet.arena, fleet_path)
    if found is None:
        raise ConfigError(f"{fleet_path}: arena: no arena called {fleet.arena!r}")
    return found
