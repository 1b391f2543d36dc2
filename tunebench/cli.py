"""The command line: thin Typer commands, each calling one library function."""

from __future__ import annotations

from typing import Annotated

import typer

import tunebench

app = typer.Typer(
    name="tunebench",
    help="Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"tunebench {tunebench.__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version.")
    ] = False,
) -> None:
    """Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""
