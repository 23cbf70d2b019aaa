"""The ``imavctl`` command: one module per sub-command, each thin (parse, call the library, render)."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="imavctl",
    help="Decentralized quadrotor swarm missions: validate, simulate, plan, run, analyse, tune.",
    no_args_is_help=True,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, pwsh)
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click help: wraps at any width, prints [..] literally
)

# Each command module registers itself here (one line each; keep the order of the README).
from imavctl.cli import validate as _validate  # noqa: E402

app.command("validate", short_help="Check a mission against its arena.")(_validate.validate)
from imavctl.cli import sim as _sim_cmd  # noqa: E402

app.command("sim", short_help="Fly a mission in the simulator (faster than real time).")(
    _sim_cmd.sim
)
from imavctl.cli import plan as _plan_cmd  # noqa: E402

app.command("plan", short_help="Plan one path on the ground-truth arena.")(_plan_cmd.plan)
from imavctl.cli import run as _run_cmd  # noqa: E402

app.command("run", short_help="Fly a mission on the wall clock, one process per agent.")(
    _run_cmd.run
)
from imavctl.cli import agent_cmd as _agent_cmd  # noqa: E402

app.command("agent", short_help="Run one agent (for agents on other machines).")(_agent_cmd.agent)
from imavctl.cli.report import report_command  # noqa: E402

app.command("report", short_help="Plots and Table 1 of a run directory.")(report_command)
from imavctl.cli import sweep as _sweep_cmd  # noqa: E402

app.command("sweep", short_help="How many drones fit? The swarm-size study.")(_sweep_cmd.sweep)
from imavctl.cli import calibrate as _calibrate_cmd  # noqa: E402

app.command("calibrate", short_help="Calibrate a camera from a ChArUco board.")(
    _calibrate_cmd.calibrate
)
from imavctl.cli import preflight as _preflight_cmd  # noqa: E402

app.command("preflight", short_help="Pre-flight checks of a fleet of real drones.")(
    _preflight_cmd.preflight
)
from imavctl.cli import emulate as _emulate_cmd  # noqa: E402

app.command("emulate", short_help="Emulated drones on loopback for a fleet file.")(
    _emulate_cmd.emulate
)
from imavctl.cli.log import log_app  # noqa: E402

app.add_typer(log_app, name="log", short_help="Inspect and convert run logs (run.mcap).")
from imavctl.cli.tune import tune_command as _tune_command  # noqa: E402

app.command("tune", short_help="Tune the controller profile (casadi).")(_tune_command)
from imavctl.cli.arenas import arenas as _arenas_cmd  # noqa: E402

app.command("arenas", short_help="List the bundled arenas and missions.")(_arenas_cmd)


def _print_version(value: bool) -> None:
    if value:
        from imavctl import __version__

        typer.echo(f"imavctl {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(
        False,
        "--version",
        callback=_print_version,
        is_eager=True,
        help="Print the version and exit.",
    ),
) -> None:
    """imavctl: missions for teams of small quadrotors (IMAV 2013 indoor challenge and others)."""


if __name__ == "__main__":
    app()
