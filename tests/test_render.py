"""``hme render``: where videos go, maze runs drawn from above, and one-line errors (cause and fix, exit
status 1 or 2, no traceback) for a corrupt checkpoint, a bad ``MUJOCO_GL`` and a missing OpenGL library."""

from __future__ import annotations

import ctypes.util
import importlib
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

from hme.cli import COMMAND_MODULES, app
from hme.config.presets import resolve
from hme.train.runner import run

for _module in COMMAND_MODULES:  # every command, as ``hme`` has them
    importlib.import_module(_module)

HME = Path(sys.executable).with_name("hme")


def one_error_line(output: str) -> str:
    """The single non-empty line of ``output``; fails when there are more (a traceback, GL noise)."""
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one error line, got {len(lines)}:\n{output}"
    assert lines[0].startswith("error: ") and "Traceback" not in output
    return lines[0]


@pytest.fixture(scope="module")
def maze_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("maze") / "run"
    config = resolve("maze-four-rooms-p100", "tiny", ["trainer.updates_per_cycle=3"], seed=2, epochs=1)
    run(config, directory, progress=False)
    return directory


def test_a_maze_run_renders_from_above_into_its_directory(maze_run: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["render", str(maze_run), "--size", "96"])
    assert result.exit_code == 0, result.output
    video = maze_run / "videos" / "latest.mp4"
    assert f"wrote {video}" in result.stdout
    frames = iio.imread(video, index=None)
    assert frames.shape[1:] == (96, 96, 3) and frames.shape[0] > 20
    assert not np.array_equal(frames[1], frames[15])  # the point moves
    chosen = tmp_path / "mine.gif"
    result = CliRunner().invoke(app, ["render", str(maze_run), "--size", "64", "--out", str(chosen)])
    assert result.exit_code == 0 and chosen.is_file() and f"wrote {chosen}" in result.stdout


def test_the_scripted_video_goes_under_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["render", "--size", "48", "--n-blocks", "2", "--task", "stack2"])
    if result.exit_code == 1 and "OpenGL" in result.output:
        pytest.skip(f"no headless OpenGL: {result.output.strip()}")
    assert result.exit_code == 0, result.output
    assert "wrote runs/videos/fetch_stack2_seed0.mp4" in result.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]  # nothing else in the current folder


def test_a_corrupt_checkpoint_is_one_line(maze_run: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("config.json", "metrics.csv"):
        (broken / name).write_bytes((maze_run / name).read_bytes())
    (broken / "checkpoints").mkdir()
    latest = (maze_run / "checkpoints" / "latest.pt").read_bytes()
    (broken / "checkpoints" / "latest.pt").write_bytes(latest[: len(latest) // 3])
    result = CliRunner().invoke(app, ["render", str(broken)])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)
    line = one_error_line(result.output)
    assert "corrupt" in line and "restart it in a new directory" in line and "epoch_" not in line
    missing = CliRunner().invoke(app, ["render", str(tmp_path / "nowhere")])
    assert missing.exit_code in (1, 2) and "nowhere" in one_error_line(missing.output)


def test_an_unknown_mujoco_gl_is_one_line() -> None:
    result = CliRunner().invoke(app, ["render"], env={"MUJOCO_GL": "vulkan"})
    assert result.exit_code == 2
    line = one_error_line(result.output)
    assert "MUJOCO_GL='vulkan'" in line and "MUJOCO_GL=egl" in line


@pytest.mark.parametrize("backend", ["osmesa", "egl"])
def test_a_missing_gl_library_is_one_line_without_gl_noise(backend: str, tmp_path: Path) -> None:
    """In a fresh process, as a user runs it: stderr holds the one error line and nothing else (no
    "Exception ignored in GLContext.__del__" trace)."""
    library = {"osmesa": "OSMesa", "egl": "EGL"}[backend]
    if ctypes.util.find_library(library):
        pytest.skip(f"lib{library} is installed here, so MUJOCO_GL={backend} works")
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)
    result = subprocess.run(
        [str(HME), "render", "--size", "48", "--n-blocks", "2", "--task", "stack2"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1, result.stderr
    line = one_error_line(result.stderr)
    assert f"MUJOCO_GL={backend} needs lib{library}" in line and "apt-get install" in line
    assert "Exception ignored" not in result.stderr and not (tmp_path / "runs").exists()
