"""The recorded results still come out: the first epoch of three recorded runs, rerun, gives the committed
rows.

Rows are bit-identical for the same seed only on the same machine type with the same library versions
(docs/running.md, "Determinism"): on another CPU type they differ from the first updates on. So the test
first compares this machine's fingerprint (``hme fingerprint``, :mod:`hme.fingerprint`) with the one
committed beside the results, and skips, naming both, when they differ (the one skip besides the CUDA
tests'). Where it runs, it fails when a change to the code changes what the recorded runs give.

The runs are ``hme train`` commands in fresh processes, as a user would type them (no state left by
other tests: global RNGs, thread settings), side by side. The fingerprint is computed here: it sets its
own thread count and seeds, and equals ``hme fingerprint``'s.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hme.fingerprint import describe

RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"
FINGERPRINT = RESULTS / "machine_fingerprint.json"

FETCH_TINY = [
    *("--preset", "individual", "--scale", "tiny", "--seed", "0"),
    *("--set", "trainer.physics_threads=1"),
]
RUNS = {
    # about 80 s on the idle machine: the untrained evaluation (epoch 0), then 5 cycles of collection
    # and 720 SAC updates (epoch 1)
    "fetch-individual-tiny": (
        FETCH_TINY,
        RESULTS / "fetch_social" / "individual" / "seed0" / "metrics.csv",
    ),
    # about 80 s: the lifting study's gate (half the training episodes start with a block held, HER
    # future), recorded from its own worktree at an earlier commit
    "fetch-lifting-held-tiny": (
        [*FETCH_TINY, "--set", "trainer.starts.held=0.5", "--set", "trainer.her.strategy=future"],
        RESULTS / "fetch_lifting" / "gate1_held_future_s0" / "metrics.csv",
    ),
    # about 15 s: one paper-size epoch (4 000 mini-episodes) of the demo's run with the partner
    "maze-four-rooms-p10": (
        ["--preset", "maze-four-rooms-p10", "--scale", "paper", "--seed", "0"],
        RESULTS / "demo_four_rooms" / "maze-four-rooms-p10" / "metrics.csv",
    ),
}
EPOCHS = 1
COMMAND = [sys.executable, "-c", "from hme.cli import main; main()"]


def _summary(info: dict) -> str:
    versions = info.get("versions", {})
    return (
        f"{info['fingerprint']} ({info.get('cpu')}, torch {versions.get('torch')} "
        f"{info.get('torch_cpu_capability')}, numpy {versions.get('numpy')}, mujoco {versions.get('mujoco')})"
    )


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _differences(rerun: list[dict[str, str]], recorded: list[dict[str, str]]) -> list[str]:
    """Every recorded column, as written (the repr of the floats), timing aside; a rerun may add columns."""
    if [row["epoch"] for row in rerun] != [row["epoch"] for row in recorded]:
        return [f"epochs {[row['epoch'] for row in rerun]} instead of {[row['epoch'] for row in recorded]}"]
    found = []
    for new, old in zip(rerun, recorded, strict=True):
        columns = [c for c in old if c != "wall_s" and not c.startswith("profile/")]
        differ = {c: (new.get(c), old[c]) for c in columns if new.get(c) != old[c]}
        if differ:
            found.append(f"epoch {old['epoch']}: (rerun, recorded) {differ}")
    return found


@pytest.mark.slow(first=True)  # the longest test: three runs side by side
def test_reruns_give_the_recorded_rows(tmp_path: Path) -> None:
    recorded_machine = json.loads(FINGERPRINT.read_text())
    here = describe()
    if here["fingerprint"] != recorded_machine["fingerprint"]:
        parts = recorded_machine.get("parts", {})
        differ = [name for name, digest in here["parts"].items() if parts.get(name) != digest]
        pytest.skip(
            f"the recorded rows come from machine fingerprint {_summary(recorded_machine)}; this machine's "
            f"is {_summary(here)}, with other bits in its {', '.join(differ)} part. Rows are bit-identical "
            "only on the same machine type and library versions; elsewhere statistics over seeds carry "
            "over, not rows (docs/running.md)"
        )
    # all runs at once, one process each: running beside another process changes nothing in the rows
    processes = {}
    for name, (options, _) in RUNS.items():
        command = [*COMMAND, "train", *options, "--epochs", str(EPOCHS), "--out", str(tmp_path / name)]
        processes[name] = subprocess.Popen(
            [*command, "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
    problems = []
    for name, process in processes.items():
        output, _ = process.communicate(timeout=1200)
        assert process.returncode == 0, f"{name}:\n{output[-3000:]}"
        recorded = _rows(RUNS[name][1])[: EPOCHS + 1]
        rerun = _rows(tmp_path / name / "metrics.csv")
        problems += [f"{name} {line}" for line in _differences(rerun, recorded)]
    assert not problems, "\n".join(problems)


def test_fingerprint_command_compares_with_a_recorded_file(tmp_path: Path) -> None:
    import importlib

    from typer.testing import CliRunner

    from hme.cli import COMMAND_MODULES, app

    for module in COMMAND_MODULES:  # registers the commands, as ``hme`` does
        importlib.import_module(module)

    other = tmp_path / "other.json"
    other.write_text(json.dumps({"fingerprint": "0" * 16}))
    result = CliRunner().invoke(app, ["fingerprint", "--compare", str(other)])
    assert result.exit_code == 1, result.output
    assert "another machine type" in result.output and "torch" in result.output
    lines = dict(line.split(None, 1) for line in result.output.splitlines() if line.startswith("fingerprint"))
    assert len(lines["fingerprint"].split()[0]) == 16
    broken = tmp_path / "broken.json"
    broken.write_text("{}")
    result = CliRunner().invoke(app, ["fingerprint", "--compare", str(broken)])
    assert result.exit_code == 2 and "cannot read a fingerprint" in result.output
