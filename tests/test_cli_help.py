"""Every ``hme`` command's ``--help``: plain, with types only where a value is expected."""

from __future__ import annotations

import importlib

import pytest
from typer.testing import CliRunner

from hme.cli import COMMAND_MODULES, app

for _module in COMMAND_MODULES:
    importlib.import_module(_module)

COMMANDS = sorted(command.name or command.callback.__name__ for command in app.registered_commands)


def test_every_command_is_listed() -> None:
    assert {"train", "eval", "render", "report", "demo"} <= set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_shows_no_type_for_flags(command: str) -> None:
    result = CliRunner().invoke(app, [command, "--help"])
    assert result.exit_code == 0, result.output
    assert "<bool>" not in result.output and "--help" in result.output
