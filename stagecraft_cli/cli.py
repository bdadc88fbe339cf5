"""The ``stagecraft`` command. One thin function per subcommand lives in ``commands/<name>.py``;
each module exposes ``register(app)``. Heavy libraries are imported inside the commands."""

from __future__ import annotations

import importlib
import sys

import typer

from stagecraft_cli import __version__
from stagecraft_cli.errors import StageCraftError
from stagecraft_cli.util.console import err_console

app = typer.Typer(
    name="stagecraft",
    help="Decide from recorded rollouts which objects to remove from a scene before a robot "
    "policy runs, find them in 3D, and remove them.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)

# The order here is the order in --help.
COMMANDS = ["record", "label", "reason", "audit", "ground", "execute", "eval", "demo", "inspect",
            "scene"]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"stagecraft {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """StageCraft."""


for _name in COMMANDS:
    importlib.import_module(f"stagecraft_cli.commands.{_name}").register(app)


def main(argv: list[str] | None = None) -> None:
    try:
        app(args=argv, prog_name="stagecraft", standalone_mode=True)
    except StageCraftError as e:
        err_console.print(f"[bold red]error:[/] {e.message}", highlight=False, soft_wrap=True)
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        err_console.print("[bold red]interrupted[/]")
        sys.exit(130)
