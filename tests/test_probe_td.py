"""benchmarks/probe_td.py: the TD errors of a real trainer's batches, grouped by the goal's class and the
step; the groups partition the rows and the loss, and the loss is the critic loss the agent computes."""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import probe_td
from fetch_settings import SMALL_FETCH
from hme.config.presets import resolve
from hme.fetch.trainer import FetchTrainer
from hme.rl.her import TransitionBatch
from hme.train.trainer import TrainerContext


@pytest.fixture(scope="module")
def trainer() -> Iterator[FetchTrainer]:
    config = resolve("individual", "tiny", SMALL_FETCH, seed=0, epochs=1)
    fetch = FetchTrainer(config, TrainerContext(None, logging.getLogger("hme.test.td"), "cpu"))
    fetch.train_epoch(1)
    yield fetch
    fetch.close()


def test_the_groups_partition_the_rows_and_the_loss(trainer: FetchTrainer) -> None:
    result = probe_td.td_by_group(trainer, batches=3, batch_size=128, seed=4)
    assert result["largest_return"] == pytest.approx(trainer.agent.largest_return(trainer.sampler.max_reward))
    for key in ("by_class", "by_class_and_step"):
        groups = result[key].values()
        assert sum(group["rows"] for group in groups) == 3 * 128
        assert sum(group["share"] for group in groups) == pytest.approx(1.0)
        assert sum(group["loss_share"] for group in groups) == pytest.approx(1.0)
        mean = sum(group["squared_error"] * group["rows"] for group in groups) / (3 * 128)
        assert mean == pytest.approx(result["loss"])
    # the loss is the agent's own, over the same draws
    rng = np.random.default_rng(4)
    errors = [
        trainer.agent.td_errors(trainer.sampler.sample(trainer.replay, 128, rng), seed=4 + i)["squared_error"]
        for i in range(3)
    ]
    assert result["loss"] == pytest.approx(float(np.concatenate(errors).mean()), rel=1e-6)
    # a class's groups by step add up to the class
    for label, group in result["by_class"].items():
        steps = result["by_class_and_step"]
        parts = [steps[f"{label}/{step}"] for step in probe_td.STEPS if f"{label}/{step}" in steps]
        assert sum(part["rows"] for part in parts) == group["rows"]
        assert sum(part["loss_share"] for part in parts) == pytest.approx(group["loss_share"])


def test_on_a_clipped_run_above_bound_is_where_the_clip_binds(
    trainer: FetchTrainer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the clip on and its ceiling lowered under most targets, every target the probe reports sits
    at or under the ceiling, and the share above it is the share of bootstrapped targets the clip cut."""
    unclipped = probe_td.td_by_group(trainer, batches=2, batch_size=128, seed=7)
    ceiling = float(np.median([group["target"] for group in unclipped["by_class"].values()]))
    agent = trainer.agent
    monkeypatch.setattr(agent, "config", agent.config.model_copy(update={"clip_target": True}))
    monkeypatch.setattr(agent, "largest_return", lambda max_reward: ceiling)
    clipped = probe_td.td_by_group(trainer, batches=2, batch_size=128, seed=7)
    assert clipped["largest_return"] == ceiling
    share = sum(g["above_bound"] * g["rows"] for g in clipped["by_class"].values()) / (2 * 128)
    assert 0.0 < share < 1.0
    assert all(group["target"] <= ceiling + 1e-4 for group in clipped["by_class"].values())
    rng = np.random.default_rng(7)
    rows = [agent.td_errors(trainer.sampler.sample(trainer.replay, 128, rng), seed=7 + i) for i in range(2)]
    assert share == pytest.approx(float(np.mean(np.concatenate([r["bootstrap"] for r in rows]) > ceiling)))
    assert all(np.all(r["target"] <= ceiling + 1e-4) for r in rows)


def test_step_kinds_tell_reached_kept_lost_and_away() -> None:
    goal = np.array([[1, -1]] * 4, dtype=np.float32)
    achieved = np.array([[-1, -1], [1, -1], [1, -1], [-1, 1]], dtype=np.float32)
    next_achieved = np.array([[1, -1], [1, -1], [1, 1], [-1, -1]], dtype=np.float32)
    empty = np.zeros((4, 1), dtype=np.float32)
    batch = TransitionBatch(empty, achieved, goal, empty, empty[:, 0], empty, next_achieved, goal, goal)
    assert [probe_td.STEPS[k] for k in probe_td.step_kinds(batch)] == ["reached", "kept", "lost", "away"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--batches", "0"], "--batches must be at least 1, got 0"),
        (["--batch-size", "-1"], "--batch-size must be 0 (the run's) or positive, got -1"),
    ],
)
def test_bad_arguments_are_refused(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        probe_td.main(["somewhere", *argv])
    assert message in capsys.readouterr().err
