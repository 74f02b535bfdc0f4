"""Command-line entry point ``hme``.

Each module in :data:`COMMAND_MODULES` registers its commands on the shared Typer app when imported;
they are imported only when the CLI runs, so ``import hme`` stays light.
"""

from __future__ import annotations

import importlib

from hme.cli.app import app

COMMAND_MODULES: tuple[str, ...] = (
    "hme.cli.train_commands",
    "hme.cli.config_command",
    "hme.cli.goal_commands",
    "hme.cli.env_commands",
    "hme.cli.demo_command",
    "hme.cli.fingerprint_command",
    "hme.cli.beta_command",
)


def main() -> None:
    """Run the ``hme`` command line."""
    for name in COMMAND_MODULES:
        importlib.import_module(name)
    app()


__all__ = ["app", "main"]
