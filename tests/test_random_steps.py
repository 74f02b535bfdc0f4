"""``trainer.random_eps``: training steps acting uniformly at random (HER's exploration), its own RNG stream
in checkpoints, and nothing drawn when it is 0 (real trainer, real MuJoCo)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from fetch_settings import SMALL_FETCH, comparable_rows, run_whole_and_split
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.fetch.trainer import FetchTrainer
from hme.train.run_dir import read_metrics
from hme.train.trainer import TrainerContext


def _trainer(extra: list[str]) -> FetchTrainer:
    config = resolve("individual", "tiny", [*SMALL_FETCH, *extra], seed=0, epochs=1)
    return FetchTrainer(config, TrainerContext(None, logging.getLogger("hme.test.random_steps"), "cpu"))


def _policy(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """A stand-in policy whose actions lie outside [-1, 1], so that a replaced one shows."""
    return np.full((obs.shape[0], 4), 7.0, dtype=np.float32)


def test_a_share_random_eps_of_the_steps_act_uniformly_and_the_rest_as_the_policy() -> None:
    trainer = _trainer(["trainer.random_eps=0.3"])
    try:
        acting = trainer._with_random_steps(_policy)
        obs = np.zeros((500, 3))
        actions = np.concatenate([acting(obs, obs, obs) for _ in range(8)])  # 4 000 world steps
        replaced = (actions != 7.0).all(axis=1)
        assert ((actions == 7.0).all(axis=1) | replaced).all()  # a whole action is replaced or none of it
        assert abs(replaced.mean() - 0.3) < 0.03  # +-4 sd
        uniform = actions[replaced]
        assert uniform.dtype == np.float32 and np.abs(uniform).max() <= 1.0
        assert np.abs(uniform.mean(axis=0)).max() < 0.05 and abs(uniform.std() - 1 / np.sqrt(3)) < 0.02
    finally:
        trainer.close()


def test_without_random_eps_the_policy_acts_alone_and_no_stream_exists() -> None:
    trainer = _trainer([])
    try:
        assert trainer.random_steps_rng is None and trainer._with_random_steps(_policy) is _policy
        assert "random_steps_rng" not in trainer.state_dict()["rngs"]
    finally:
        trainer.close()


def _random_steps_config(epochs: int):
    extra = ["trainer.random_eps=0.5", "trainer.her.strategy=future"]
    return resolve("individual", "tiny", [*SMALL_FETCH, *extra], seed=3, epochs=epochs)


def test_a_run_with_random_steps_resumes_exactly_and_differs_from_one_without(tmp_path: Path) -> None:
    whole, split = run_whole_and_split(_random_steps_config, tmp_path)
    rows = comparable_rows(read_metrics(whole.paths.metrics))
    assert comparable_rows(read_metrics(split / "metrics.csv")) == rows
    assert (split / "discoveries.csv").read_text() == (whole.paths.root / "discoveries.csv").read_text()
    from hme.train.runner import run

    config = resolve("individual", "tiny", [*SMALL_FETCH, "trainer.her.strategy=future"], seed=3, epochs=2)
    plain = comparable_rows(read_metrics(run(config, tmp_path / "plain", progress=False).paths.metrics))
    assert [row["loss/critic"] for row in plain] != [row["loss/critic"] for row in rows]


def test_a_checkpoint_is_resumed_only_with_the_random_eps_it_was_trained_with() -> None:
    trained, other = _trainer(["trainer.random_eps=0.2"]), _trainer([])
    try:
        with pytest.raises(ValueError, match=r"trained with random steps, but trainer\.random_eps=0\.0"):
            other.load_state_dict(trained.state_dict())
        with pytest.raises(ValueError, match=r"trained without random steps, but trainer\.random_eps=0\.2"):
            trained.load_state_dict(other.state_dict())
    finally:
        trained.close()
        other.close()


@pytest.mark.parametrize("value", ["-0.1", "1.5"])
def test_a_random_eps_outside_0_1_is_refused_naming_it(value: str) -> None:
    with pytest.raises(ConfigError, match="random_eps"):
        resolve("individual", "tiny", [f"trainer.random_eps={value}"])
