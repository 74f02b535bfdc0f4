"""The overlapped Fetch training loop: its schedule, determinism, training, and exact resume after SIGKILL."""

from __future__ import annotations

import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fetch_settings import SMALL_FETCH, SMALL_HME, comparable_rows
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.train.run_dir import read_metrics, read_status
from hme.train.runner import resume_config, run

OVERLAPPED = "trainer.loop=overlapped"


def _config(preset: str, epochs: int, extra: tuple[str, ...] = (), small: list[str] = SMALL_FETCH):
    return resolve(preset, "tiny", [*small, *extra], seed=3, epochs=epochs)


_comparable = comparable_rows


def _trainer(preset: str, extra: tuple[str, ...] = (), small: list[str] = SMALL_FETCH):
    from hme.fetch.trainer import FetchTrainer
    from hme.train.trainer import TrainerContext

    return FetchTrainer(
        _config(preset, 1, extra, small), TrainerContext(None, logging.getLogger("test"), "cpu")
    )


def test_loop_is_validated() -> None:
    assert resolve("individual", "tiny").trainer.loop == "sequential"
    with pytest.raises(ConfigError, match="loop"):
        resolve("individual", "tiny", ["trainer.loop=parallel"])


@pytest.mark.parametrize("loop", ["sequential", "overlapped"])
def test_updates_see_the_data_of_the_schedule(loop: str) -> None:
    """Sequential: cycle k's updates sample the data up to cycle k. Overlapped: up to cycle k-1 (the first
    cycle, with an empty replay, waits for its own data), and cycle k collects with the weights left by
    cycle k-1's updates, through the snapshot."""
    trainer = _trainer("individual", (f"trainer.loop={loop}",))
    try:
        sizes: list[int] = []
        update = trainer.update

        def recording_update() -> None:
            sizes.append(trainer.replay.size)
            update()

        trainer.update = recording_update  # type: ignore[method-assign]
        if loop == "overlapped":
            overlap = trainer.loop
            cycle = overlap.cycle
            checked: list[bool] = []

            def checking_cycle(steps, act):  # type: ignore[no-untyped-def]
                before = [p.clone() for p in trainer.agent.actor.parameters()]
                episodes = cycle(steps, act)
                used = list(overlap.snapshot.actor.parameters())
                checked.append(all(torch.equal(a, b) for a, b in zip(used, before, strict=True)))
                return episodes

            overlap.cycle = checking_cycle
        metrics = trainer.train_epoch(0)
    finally:
        trainer.close()
    per_cycle = trainer.settings.worlds * trainer.settings.rollouts_per_world
    cycles = len(sizes)
    assert cycles >= 3 and metrics["replay_rollouts"] == cycles * per_cycle
    if loop == "sequential":
        assert sizes == [per_cycle * (k + 1) for k in range(cycles)]
    else:
        assert sizes == [per_cycle] + [per_cycle * k for k in range(1, cycles)]
        assert checked == [True] * cycles
    assert metrics["updates"] == cycles * trainer.settings.updates_per_cycle


def test_overlapped_is_deterministic_and_trains(tmp_path: Path) -> None:
    a = read_metrics(
        run(_config("individual", 2, (OVERLAPPED,)), tmp_path / "a", progress=False).paths.metrics
    )
    b = read_metrics(
        run(_config("individual", 2, (OVERLAPPED,)), tmp_path / "b", progress=False).paths.metrics
    )
    assert _comparable(a) == _comparable(b)
    last = a[-1]
    assert last["updates"] == last["replay_rollouts"] // 6 * 3 > 0  # 3 updates per cycle of 2 x 3 rollouts
    assert last["replay_rollouts"] > 0 and last["env_steps"] == last["replay_rollouts"] * 12
    assert math.isfinite(last["loss/critic"]) and math.isfinite(last["loss/actor"])
    assert last["profile/collection"] > 0 and last["profile/barrier_wait"] >= 0
    sequential = read_metrics(run(_config("individual", 2), tmp_path / "s", progress=False).paths.metrics)
    assert _comparable(sequential)[-1]["loss/critic"] != _comparable(a)[-1]["loss/critic"]  # another schedule


@pytest.mark.parametrize(
    ("preset", "small"), [("hme-50", SMALL_HME), ("acl-vds", SMALL_FETCH)], ids=["hme-50", "acl-vds"]
)
def test_overlapped_social_and_ensemble_runs_are_deterministic(preset: str, small: list[str]) -> None:
    """Active queries (competence estimator updated at the barrier) and acl-vds (the Q-ensemble scores
    goals through the snapshot while the learner trains it) repeat exactly."""
    rows = []
    for _ in range(2):
        trainer = _trainer(preset, (OVERLAPPED,), small)
        try:
            rows.append(trainer.train_epoch(0))
        finally:
            trainer.close()
    assert _comparable(rows)[0] == _comparable(rows)[1]
    assert rows[0]["updates"] > 0


def test_overlapped_resume_equals_uninterrupted_run(tmp_path: Path) -> None:
    whole = run(_config("individual", 2, (OVERLAPPED,)), tmp_path / "whole", progress=False)
    split_dir = tmp_path / "split"
    run(_config("individual", 1, (OVERLAPPED,)), split_dir, progress=False)
    run(resume_config(split_dir, epochs=2), split_dir, resume=True, progress=False)
    rows_whole = read_metrics(whole.paths.metrics)
    assert _comparable(read_metrics(split_dir / "metrics.csv")) == _comparable(rows_whole)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("loop", "learners"),
    [("sequential", 1), ("overlapped", 1), ("sequential", 2)],
    ids=["sequential", "overlapped", "two-learners"],
)
def test_fetch_run_killed_with_sigkill_resumes_exactly(loop: str, learners: int, tmp_path: Path) -> None:
    """A Fetch run of either loop, or with two learner processes, killed mid-run (SIGKILL) and resumed
    gives an uninterrupted run's rows."""
    epochs = 6
    overrides = [*SMALL_FETCH, f"trainer.loop={loop}", f"trainer.learners={learners}", "checkpoint_every=1"]
    killed = tmp_path / "killed"
    command = [sys.executable, "-c", "from hme.cli import main; main()", "train", "--preset", "individual"]
    command += [
        "--scale",
        "tiny",
        "--epochs",
        str(epochs),
        "--seed",
        "3",
        "--out",
        str(killed),
        "--no-progress",
    ]
    command += [item for override in overrides for item in ("--set", override)]
    process = subprocess.Popen(
        command, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and process.poll() is None:
            status = read_status(killed) if (killed / "status.json").is_file() else None
            if status is not None and status["epoch"] >= 2:
                break
            time.sleep(0.01)
        assert process.poll() is None, process.stdout.read().decode() if process.stdout else ""
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL
    assert 2 <= read_status(killed)["epoch"] < epochs
    run(resume_config(killed), killed, resume=True, progress=False)
    reference = run(
        resolve("individual", "tiny", overrides, seed=3, epochs=epochs), tmp_path / "ref", progress=False
    )
    rows_killed = read_metrics(killed / "metrics.csv")
    assert [row["epoch"] for row in rows_killed] == list(range(epochs + 1))
    assert _comparable(rows_killed) == _comparable(read_metrics(reference.paths.metrics))
    assert np.isfinite(rows_killed[-1]["loss/critic"])
