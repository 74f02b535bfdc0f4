"""The maze trainer: a tiny run through the runner, resume and determinism, evaluation options, presets, and
a small version of the maze check M1 (docs/mazes.md §5.3) that fails if the social partner stops helping."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.train.run_dir import read_metrics
from hme.train.runner import evaluate_run, run
from hme.train.trainer import TrainerContext, get_trainer

TINY = ["trainer.updates_per_cycle=3"]


def comparable(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """Metrics rows without the timing columns (they differ between runs)."""
    return [{k: v for k, v in row.items() if k != "wall_s" and not k.startswith("profile/")} for row in rows]


def build(preset: str, scale: str, overrides: list[str], seed: int = 0):
    config = resolve(preset, scale, overrides, seed=seed)
    return get_trainer("maze").factory(config, TrainerContext(None, logging.getLogger("test"), "cpu"))


def test_tiny_run_resumes_with_identical_metrics_and_is_deterministic(tmp_path: Path) -> None:
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(resolve("maze-four-rooms-p100", "tiny", TINY, seed=3, epochs=2), straight, progress=False)
    run(resolve("maze-four-rooms-p100", "tiny", TINY, seed=3, epochs=1), split, progress=False)
    first_half = comparable(read_metrics(split / "metrics.csv"))
    run(resolve("maze-four-rooms-p100", "tiny", TINY, seed=3, epochs=2), split, resume=True, progress=False)
    rows = comparable(read_metrics(straight / "metrics.csv"))
    assert [int(r["epoch"]) for r in rows] == [0, 1, 2]
    assert first_half == rows[:2]  # same seed, same results
    assert comparable(read_metrics(split / "metrics.csv")) == rows  # resumed run = uninterrupted run
    last = rows[-1]
    assert last["env_steps"] == 2 * 4 * 10 * 3 * 20 and last["updates"] == 2 * 3 * 3
    assert 0 < last["coverage"] <= 1 and last["social_fraction"] > 0
    assert all(f"sr/cell{k}" in last for k in range(1, 41)) and 0 <= last["global_sr"] <= 1
    assert (straight / "checkpoints" / "latest.pt").is_file()


def test_hme_eval_reproduces_the_runs_own_rows(tmp_path: Path) -> None:
    """``evaluate_run`` of the epoch-k checkpoint gives the epoch-k row: the evaluation's reset seed comes
    from the run seed and the epoch, not from a stream that earlier evaluations advanced (with such a
    stream, seed 2 scored 0.0 instead of the row's 0.025 at epoch 1)."""
    config = resolve("maze-four-rooms-p100", "tiny", [*TINY, "checkpoint_every=1"], seed=2, epochs=2)
    run(config, tmp_path / "run", progress=False)
    rows = comparable(read_metrics(tmp_path / "run" / "metrics.csv"))
    for checkpoint, epoch in (("epoch_1", 1), ("latest", 2)):
        evaluation = evaluate_run(tmp_path / "run", checkpoint=checkpoint)
        metrics = comparable([evaluation["metrics"]])[0]
        assert evaluation["epoch"] == epoch and metrics == {key: rows[epoch][key] for key in metrics}
    fresh = comparable([evaluate_run(tmp_path / "run", seed=1)["metrics"]])[0]
    assert fresh["coverage"] == rows[2]["coverage"]  # other starts, the same agent


def test_other_seed_gives_other_results(tmp_path: Path) -> None:
    a = build("maze-four-rooms-p100", "tiny", TINY, seed=0)
    b = build("maze-four-rooms-p100", "tiny", TINY, seed=1)
    assert comparable([a.train_epoch(1)]) != comparable([b.train_epoch(1)])


def test_evaluation_options_and_the_mujoco_backend() -> None:
    trainer = build("maze-corridor-p10", "tiny", TINY)
    trainer.train_epoch(1)
    on_mujoco = trainer.evaluate({"backend": "mujoco"})
    assert len([k for k in on_mujoco if k.startswith("sr/cell")]) == 41
    assert 0.0 <= on_mujoco["global_sr"] <= 1.0
    with pytest.raises(ValueError, match="unknown evaluation option"):
        trainer.evaluate({"goals": "all"})
    with pytest.raises(ValueError, match="backend"):
        trainer.evaluate({"backend": "bullet"})
    trainer.close()


def test_state_dict_restores_the_trainer_exactly() -> None:
    a = build("maze-four-rooms-p10", "tiny", TINY, seed=4)
    a.train_epoch(1)
    b = build("maze-four-rooms-p10", "tiny", TINY, seed=4)
    state = a.state_dict()
    state["rngs"]["eval"] = np.random.default_rng(0).bit_generator.state  # as older checkpoints hold it
    b.load_state_dict(state)
    assert comparable([a.train_epoch(2)]) == comparable([b.train_epoch(2)])
    assert comparable([a.evaluate()]) == comparable([b.evaluate()])


def test_internalization_flag_turns_failed_beyond_goals_into_known_goals() -> None:
    """An agent that never moves fails every beyond goal, whatever the seed and the CPU: the first cell of
    each beyond chain from the start is one of the start's neighbours, so exactly those become known
    goals, told and never reached, and internalization episodes pursue them. (With a learning policy,
    whether a beyond goal fails within a few epochs depends on the trajectory, hence on the CPU's float
    kernels.)"""
    options = [*TINY, "trainer.internalization=true", "trainer.query_probability=0.5"]
    trainer = build("maze-four-rooms-p100", "tiny", options, seed=2)
    trainer._policy = lambda obs, achieved, goal, deterministic: np.zeros((len(obs), 2), np.float32)
    metrics = {}
    for epoch in (1, 2, 3):
        metrics = trainer.train_epoch(epoch)
    start = trainer.layout.start_cell
    memory = trainer.memory
    internalized = {key for key, flag in zip(memory.keys, memory.internalized, strict=True) if flag}
    assert internalized == set(trainer.layout.cell_graph.neighbors(start))  # told, never reached
    assert metrics["beyond_failures"] >= metrics["internalized_goals"] == len(internalized)
    assert metrics["internalization_episodes"] > 0
    assert trainer.graph.n_nodes == 1 and trainer.evaluate()["known_goals"] == 1 + len(internalized)
    assert "internalized_goals" not in build("maze-four-rooms-p100", "tiny", TINY).train_epoch(1)


def test_presets_cover_the_paper_and_reject_other_names() -> None:
    config = resolve("maze-hard-p1")
    assert (
        config.kind == "maze" and config.trainer.maze == "hard" and config.trainer.query_probability == 0.01
    )
    assert config.trainer.chains * config.trainer.rollouts_per_cycle * config.trainer.cycles_per_epoch == 4000
    assert config.trainer.updates_per_cycle == 30 and config.trainer.sac.batch_size == 256
    assert config.trainer.network.kind == "flat" and not config.trainer.internalization
    # a partial --set section keeps the other maze defaults
    config = resolve("maze-four-rooms-p0", "paper", ["trainer.network.hidden=64"])
    assert config.trainer.network.kind == "flat" and config.trainer.network.hidden == 64
    with pytest.raises(ConfigError, match="p0, p1, p10, p100"):
        resolve("maze-four-rooms-p5")
    with pytest.raises(ConfigError, match="unknown maze"):
        resolve("maze-spiral-p10")


# Check M1 in small (Four Rooms, p = 0.1 vs p = 0, one seed): 32 chains of short cycles (more
# social draws and graph updates per mini-episode) and a smaller network, so that both runs take under a
# minute. Without the partner the agent stays around the first room (the full check allows its doorways
# and one cell past each, 13 of 40 cells; 15 here); with it the agent gets well beyond. The test runs seed
# 0; the thresholds hold with a margin of 2-5 cells over seeds and CPU kernels (measured coverage without
# vs with the partner: seeds 0, 1, 2: 0.300 vs 0.550, 0.325 vs 0.600, 0.300 vs 0.525; seed 0 with MKL
# restricted to AVX2, another trajectory: 0.275 vs 0.575).
LEARN = [
    "trainer.chains=32",
    "trainer.rollouts_per_cycle=5",
    "trainer.cycles_per_epoch=10",
    "trainer.updates_per_cycle=20",
    "trainer.network.hidden=128",
    "trainer.sac.batch_size=128",
    "trainer.replay.capacity_transitions=400000",
]
LEARN_EPOCHS = 5


def coverage_after_training(preset: str) -> float:
    trainer = build(preset, "paper", LEARN, seed=0)
    for epoch in range(1, LEARN_EPOCHS + 1):
        trainer.train_epoch(epoch)
    coverage = trainer.evaluate()["coverage"]
    trainer.close()
    return coverage


@pytest.mark.slow
def test_social_partner_unlocks_exploration() -> None:
    alone = coverage_after_training("maze-four-rooms-p0")
    helped = coverage_after_training("maze-four-rooms-p10")
    assert alone <= 15 / 40, f"without the partner the agent left the first room: coverage {alone}"
    assert helped >= alone + 0.15, f"the partner did not help: coverage {helped} (p=0.1) vs {alone} (p=0)"
    assert np.isfinite(helped)
