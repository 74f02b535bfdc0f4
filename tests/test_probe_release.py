"""benchmarks/probe_release.py: scripted releases from raised starts, on real physics. Letting go and
rising leaves the stack of three standing; the raised start itself is not yet that stack; the report
writes every schedule; bad arguments are refused."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import probe_release
from hme.envs.vector import FetchManipulateVectorEnv
from hme.semantics.layout import ON_TABLE_Z


@pytest.fixture
def env() -> Iterator[FetchManipulateVectorEnv]:
    vector = FetchManipulateVectorEnv(4, n_blocks=3, num_threads=1, on_table_z=ON_TABLE_Z)
    yield vector
    vector.close()


def test_letting_go_then_rising_leaves_the_stack_of_three(env: FetchManipulateVectorEnv) -> None:
    result = probe_release.release_schedule(env, still=2, motion="up", steps=6, gap=0.02, seed=3)
    assert result["worlds"] == 4
    assert result["after_still"] == 1.0  # two steps with the fingers open drop the block onto the stack
    assert result["end"] == 1.0 and result["ever"] == 1.0
    assert result["median_offset_m"] < 0.01


def test_the_raised_start_is_not_yet_the_stack_of_three(env: FetchManipulateVectorEnv) -> None:
    result = probe_release.release_schedule(env, still=0, motion="still", steps=0, gap=0.02, seed=3)
    assert result["after_still"] == 0.0 and result["end"] == 0.0 and result["ever"] == 0.0


def test_motions_open_the_fingers_and_move_as_named() -> None:
    rng = np.random.default_rng(0)
    actions = {m: probe_release.motion_actions(m, 5, rng) for m in probe_release.MOTIONS}
    assert all((a[:, 3] == 1.0).all() for a in actions.values())
    assert (actions["still"][:, :3] == 0.0).all()
    assert (actions["up"][:, 2] == 1.0).all() and (actions["up"][:, :2] == 0.0).all()
    assert (
        np.allclose(np.linalg.norm(actions["side"][:, :2], axis=1), 1.0)
        and (actions["side"][:, 2] == 0).all()
    )
    assert np.allclose(actions["up-side"][:, 2], 0.8)
    slow = probe_release.motion_actions("up-side", 5, rng, horizontal_norm=0.25)
    assert np.allclose(np.linalg.norm(slow[:, :2], axis=1), 0.25)
    with pytest.raises(ValueError, match="unknown motion 'twist'"):
        probe_release.motion_actions("twist", 5, rng)


def test_each_horizontal_norm_is_a_schedule_of_its_own(tmp_path: Path) -> None:
    out = tmp_path / "norms"
    argv = ["--worlds", "2", "--still", "1", "--steps", "1", "--horizontal", "0.5", "1", "--out", str(out)]
    assert probe_release.main(argv) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["schedules"] == ["still", "up", "side@0.5", "side", "up-side@0.5", "up-side"]
    assert len(report["results"]) == 6 and "| up-side@0.5 | " in out.with_suffix(".md").read_text()


def test_the_report_holds_every_schedule(tmp_path: Path) -> None:
    out = tmp_path / "release"
    schedules = ["--still", "0", "2", "--steps", "2", "--motions", "up", "side"]
    argv = ["--worlds", "2", *schedules, "--out", str(out)]
    assert probe_release.main(argv) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    assert sorted(report["results"]) == ["side/0", "side/2", "up/0", "up/2"]
    assert report["schedules"] == ["up", "side"]
    text = out.with_suffix(".md").read_text()
    assert "| up | " in text and "| side/2 | 2 |" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--worlds", "0"], "--worlds must be at least 1, got 0"),
        (["--still", "-1"], "--still and --steps must be 0 or more"),
        (["--gap", "0"], "--gap must be above 0"),
        (["--horizontal", "1.5"], "--horizontal norms must lie in [0, 1]"),
    ],
)
def test_bad_arguments_are_refused(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        probe_release.main(argv)
    assert message in capsys.readouterr().err
