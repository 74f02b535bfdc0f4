"""Every ``--set`` of the README, docs/ and benchmarks/ parses, and documented error output is what prints."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from hme.config.presets import resolve
from hme.config.run import ConfigError

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "benchmarks").rglob("*.md")])
SET_OPTION = re.compile(r"--set[ =]+([A-Za-z_][\w.]*)=(\[[^\]]*\]|[^\s`\"',;)]+)")
PLACEHOLDER = re.compile(r"^[A-Z]$")  # `trainer.physics_threads=N`: the key is checked with a number
PRESETS = ("individual", "maze-four-rooms-p10")  # one of each trainer kind
SCALES = ("tiny", "small")  # 2 and 3 blocks: some options need three


def documented_commands() -> list[tuple[str, str, list[str]]]:
    """(where, ``key=value``, every ``key=value`` of its command) for every ``--set`` written in the
    documents; a command runs on over lines that end with a backslash."""
    commands: list[list[tuple[str, str]]] = []
    for path in DOCUMENTS:
        continued = False
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if not continued:
                commands.append([])
            continued = line.rstrip().endswith("\\")
            if line.startswith("$ "):  # a documented session: its exact output is checked below
                continue
            for key, value in SET_OPTION.findall(line):
                if key == "key.sub":  # the syntax itself
                    continue
                value = "2" if PLACEHOLDER.match(value) else value.rstrip(".:")
                commands[-1].append((f"{path.relative_to(ROOT)}:{number}", f"{key}={value}"))
    found = [
        (where, override, [o for _, o in command]) for command in commands for where, override in command
    ]
    return found


def test_the_documents_hold_set_examples() -> None:
    assert len(documented_commands()) >= 30


@pytest.mark.parametrize(
    ("override", "command"),
    [
        pytest.param(override, command, id=f"{where}-{override}")
        for where, override, command in documented_commands()
    ],
)
def test_every_documented_set_parses(override: str, command: list[str]) -> None:
    """Each ``--set`` parses alone, or, where it depends on others (a share of starts that must be drawn),
    with the rest of its command."""
    errors = []
    for overrides in ([override], command):
        for preset in PRESETS:
            for scale in SCALES:
                try:
                    resolve(preset, scale, overrides)
                    return
                except ConfigError as err:
                    errors.append(f"{preset} ({scale}, {' '.join(overrides)}): {err}")
    refused = f"--set {override} is refused by every trainer kind and scale, alone and in its command:\n"
    pytest.fail(refused + "\n".join(errors))


def documented_sessions() -> list[tuple[str, str, str]]:
    """(where, command, expected output) of each fenced block that starts with ``$ hme ...``."""
    sessions = []
    for path in DOCUMENTS:
        text = path.read_text()
        for match in re.finditer(r"```[a-z]*\n\$ (hme [^\n]+)\n(.*?)```", text, flags=re.S):
            line = text[: match.start()].count("\n") + 1
            sessions.append((f"{path.relative_to(ROOT)}:{line}", match.group(1), match.group(2).strip()))
    return sessions


def test_the_documents_hold_error_sessions() -> None:
    assert documented_sessions()


@pytest.mark.parametrize(("where", "command", "expected"), documented_sessions())
def test_documented_output_is_what_the_command_prints(where: str, command: str, expected: str) -> None:
    argv = shlex.split(command)[1:]
    result = subprocess.run(
        [sys.executable, "-c", "from hme.cli import main; main()", *argv],
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
    )
    printed = (result.stdout + result.stderr).strip()
    assert printed == expected, f"{where}: `{command}` printed\n{printed}"
