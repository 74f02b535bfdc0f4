"""The console during training: a legend of the printed fields, per-cycle progress with an ETA, the
Fetch skill score beside the paper's SR; the rows stay those of a run without a progress line."""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console
from rich.progress import Progress

from fetch_settings import SMALL_FETCH, comparable_rows
from hme.config.presets import resolve
from hme.train.run_dir import RunPaths, read_metrics
from hme.train.runner import _duration, run


def _recorded_run(config: Any, out: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[list[str], list[str]]:
    """Run with the progress line on; every text it showed beside the bar, in order, and the console's
    lines (the log, then the last frame: the bar and the metrics line under it)."""
    shown: list[str] = []
    update = Progress.update

    def recording(self: Progress, task: Any, **fields: Any) -> None:
        if fields.get("description") is not None:
            shown.append(fields["description"])
        update(self, task, **fields)

    monkeypatch.setattr(Progress, "update", recording)
    console = Console(file=io.StringIO(), width=250)
    run(config, out, progress=True, console=console)
    monkeypatch.setattr(Progress, "update", update)
    return shown, console.file.getvalue().splitlines()  # type: ignore[attr-defined]


def test_fetch_progress_counts_cycles_with_an_eta_and_shows_nontrivial_sr(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = resolve("individual", "tiny", SMALL_FETCH, seed=0, epochs=2)
    shown, lines = _recorded_run(config, tmp_path / "progress", monkeypatch)
    run(config, tmp_path / "plain", progress=False)
    assert comparable_rows(read_metrics(tmp_path / "progress")) == comparable_rows(
        read_metrics(tmp_path / "plain")
    )
    cycles = [re.match(r"(warm-up episodes|cycle) (\d+)/(\d+)", text) for text in shown]
    steps = [(m.group(1), int(m.group(2)), int(m.group(3))) for m in cycles if m is not None]
    assert steps == [
        ("warm-up episodes", 4, 4),
        ("cycle", 1, 2),
        ("cycle", 2, 2),
        ("cycle", 1, 2),
        ("cycle", 2, 2),
    ]
    assert all("ETA " in text for text in shown[:-1]) and "ETA" not in shown[-1]  # none once finished
    assert re.search(r"ETA \d+(m\d\ds|s)", shown[-2])  # a measured ETA, not "?", within epoch 2
    assert shown[0] == "warm-up episodes 4/4  ETA ?"  # no pace measured yet
    under_bar = [line for line in lines if line.startswith("episodes ")]
    assert len(under_bar) == 1 and re.fullmatch(
        r"episodes \d+  global_sr \S+  global_sr_nontrivial \S+  known_goals \d+  social_fraction \S+",
        under_bar[0],
    )
    log = RunPaths(tmp_path / "progress").log.read_text()
    legend = [line for line in log.splitlines() if "progress fields:" in line]
    assert len(legend) == 1
    assert "global_sr: success rate over every evaluation goal, the paper's SR" in legend[0]
    assert "global_sr_nontrivial: Fetch: success rate over goals not already true at the start" in legend[0]
    assert "coverage" not in legend[0]  # only the fields this trainer reports
    epoch_lines = [line for line in log.splitlines() if " epoch=" in line]
    assert len(epoch_lines) == 3 and all("global_sr_nontrivial=" in line for line in epoch_lines)
    assert [" eta=" in line for line in epoch_lines] == [False, True, False]  # eta while epochs remain


def test_maze_progress_counts_cycles_and_keeps_the_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = resolve("maze-four-rooms-p10", "tiny", epochs=1)
    shown, lines = _recorded_run(config, tmp_path / "progress", monkeypatch)
    run(config, tmp_path / "plain", progress=False)
    assert comparable_rows(read_metrics(tmp_path / "progress")) == comparable_rows(
        read_metrics(tmp_path / "plain")
    )
    cycles = config.trainer.cycles_per_epoch
    assert [text.split("  ")[0] for text in shown[:cycles]] == [
        f"cycle {k}/{cycles}" for k in range(1, cycles + 1)
    ]
    under_bar = [line for line in lines if line.startswith("episodes ")]
    assert len(under_bar) == 1 and "coverage " in under_bar[0] and "global_sr_nontrivial" not in under_bar[0]
    legend = [
        line for line in RunPaths(tmp_path / "progress").log.read_text().splitlines() if "fields:" in line
    ]
    assert len(legend) == 1 and "coverage: maze: share of the cells known" in legend[0]


@pytest.mark.parametrize(("seconds", "text"), [(0.4, "0s"), (44.6, "45s"), (185, "3m05s"), (7620, "2h07m")])
def test_durations_read_as_hours_minutes_seconds(seconds: float, text: str) -> None:
    assert _duration(seconds) == text
