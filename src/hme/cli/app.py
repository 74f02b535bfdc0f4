"""The ``hme`` Typer application; command modules attach their commands to :data:`app`."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="hme",
    help="Help Me Explore: train and evaluate autotelic agents with a social partner.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
"""Plain help (Click's layout): Typer's rich panels print a stray ``<bool>`` type beside every flag."""


def fail(message: str, code: int) -> typer.Exit:
    """Print ``error: message`` (one red line on stderr); returns the Exit to raise, with status ``code``."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(code)
