"""The command line: thin Typer commands, each calling one library function.

Bad input raises :class:`~tunebench.errors.TunebenchError` somewhere below; :func:`_fail`
turns it into one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Annotated

import typer

import tunebench
from tunebench.errors import TunebenchError

app = typer.Typer(
    name="tunebench",
    help="Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@contextlib.contextmanager
def _fail() -> Iterator[None]:
    """Bad input -> 'error: <one line>' on stderr, exit code 2."""
    try:
        yield
    except (TunebenchError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None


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
