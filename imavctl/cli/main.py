"""The ``imavctl`` command: one module per sub-command, each thin (parse, call the library, render).

Sub-command modules are imported only when their command runs (or its own ``--help`` is asked
for): ``imavctl --help`` lists them from :data:`COMMANDS` without importing any, so it never pays
for numpy, numba, OpenCV or Zenoh, and ``imavctl validate`` pays only for what validating needs.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import typer
from typer.core import TyperGroup


@dataclass(frozen=True)
class CommandSpec:
    """Where a sub-command lives: ``module:attribute`` (a command function, or a ``typer.Typer``
    group for ``group=True``) and the one line ``imavctl --help`` shows."""

    target: str
    short_help: str
    group: bool = False


# Keep the order of the README (it is the order of `imavctl --help`).
COMMANDS: dict[str, CommandSpec] = {
    "validate": CommandSpec("imavctl.cli.validate:validate", "Check a mission against its arena."),
    "sim": CommandSpec(
        "imavctl.cli.sim:sim", "Fly a mission in the simulator (faster than real time)."
    ),
    "plan": CommandSpec("imavctl.cli.plan:plan", "Plan one path on the ground-truth arena."),
    "run": CommandSpec(
        "imavctl.cli.run:run", "Fly a mission on the wall clock, one process per agent."
    ),
    "agent": CommandSpec(
        "imavctl.cli.agent_cmd:agent", "Run one agent (for agents on other machines)."
    ),
    "report": CommandSpec(
        "imavctl.cli.report:report_command", "Plots and Table 1 of a run directory."
    ),
    "sweep": CommandSpec("imavctl.cli.sweep:sweep", "How many drones fit? The swarm-size study."),
    "calibrate": CommandSpec(
        "imavctl.cli.calibrate:calibrate", "Calibrate a camera from a ChArUco board."
    ),
    "preflight": CommandSpec(
        "imavctl.cli.preflight:preflight", "Pre-flight checks of a fleet of real drones."
    ),
    "emulate": CommandSpec(
        "imavctl.cli.emulate:emulate", "Emulated drones on loopback for a fleet file."
    ),
    "tune": CommandSpec("imavctl.cli.tune:tune_command", "Tune the controller profile (casadi)."),
    "arenas": CommandSpec("imavctl.cli.arenas:arenas", "List the bundled arenas and missions."),
    "log": CommandSpec(
        "imavctl.cli.log:log_app", "Inspect and convert run logs (run.mcap).", group=True
    ),
}

# The settings of every generated click command (as the eager app had them).
_TYPER_SETTINGS: dict[str, Any] = {
    "add_completion": False,
    "pretty_exceptions_enable": False,
    "rich_markup_mode": None,  # plain click help: wraps at any width, prints [..] literally
}


def load_command(name: str) -> Any:
    """Import the command's module and build its click command (as typer would in the app)."""
    spec = COMMANDS[name]
    module_name, _, attribute = spec.target.partition(":")
    target = getattr(importlib.import_module(module_name), attribute)
    holder = typer.Typer(**_TYPER_SETTINGS)
    holder.callback()(lambda: None)  # a group, so the command is built exactly as in one
    if spec.group:
        holder.add_typer(target, name=name, short_help=spec.short_help)
    else:
        holder.command(name, short_help=spec.short_help)(target)
    return typer.main.get_group(holder).commands[name]


class _LazyCommands(dict):
    """``name -> click command``: every name of :data:`COMMANDS` is a key from the start (its
    value None until then); its command is built on first access."""

    def __getitem__(self, name: str) -> Any:
        command = super().__getitem__(name)
        if command is None:
            command = self[name] = load_command(name)
        return command

    def get(self, name: str, default: Any = None) -> Any:  # dict.get does not call __getitem__
        try:
            return self[name]
        except KeyError:
            return default


class LazyGroup(TyperGroup):
    """The top-level group: lists its commands from :data:`COMMANDS` (in that order: typer lists
    a group's commands as its mapping has them) and imports one only when it is resolved (its
    name was typed)."""

    def __init__(self, **attrs: Any) -> None:
        super().__init__(**attrs)
        self.commands = _LazyCommands({**dict.fromkeys(COMMANDS), **self.commands})

    def _short_help(self, name: str) -> str:
        spec = COMMANDS.get(name)
        if spec is not None:
            return spec.short_help
        return self.commands[name].get_short_help_str()

    def format_commands(self, ctx: Any, formatter: Any) -> None:
        rows = [(name, self._short_help(name)) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    def shell_complete(self, ctx: Any, incomplete: str) -> list[Any]:
        from typer._click.shell_completion import CompletionItem

        names = [n for n in self.list_commands(ctx) if n.startswith(incomplete)]
        return [CompletionItem(n, help=self._short_help(n)) for n in names] + super(
            TyperGroup, self
        ).shell_complete(ctx, incomplete)


app = typer.Typer(
    name="imavctl",
    help="Decentralized quadrotor swarm missions: validate, simulate, plan, run, analyse, tune.",
    no_args_is_help=True,
    cls=LazyGroup,
    **{
        **_TYPER_SETTINGS,
        "add_completion": True,  # --install-completion / --show-completion (bash, zsh, fish, pwsh)
    },
)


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
