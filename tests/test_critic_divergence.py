"""The divergence warning: the bound on any return the rewards allow, and a Fetch run whose critic is
pushed above it logging one warning (real trainer, real updates)."""

from __future__ import annotations

import logging
import math

import pytest
import torch

from fetch_settings import SMALL_FETCH
from hme.config.presets import resolve
from hme.fetch.trainer import FetchTrainer
from hme.rl.sac import largest_return
from hme.train.trainer import TrainerContext


def test_the_largest_return_is_the_highest_reward_and_entropy_bonus_forever() -> None:
    # 2 blocks, the authors' alpha and gamma: (2 + 0.2 x 4 ln 2) / 0.02
    assert largest_return(2.0, 0.2, 4, 0.98) == pytest.approx(127.73, abs=0.01)
    assert largest_return(1.0, 0.0, 4, 0.5) == pytest.approx(2.0)
    assert largest_return(2.0, 0.2, 4, 1.0) == math.inf


def _trainer(extra: list[str]) -> FetchTrainer:
    config = resolve("individual", "tiny", [*SMALL_FETCH, *extra], seed=0, epochs=2)
    return FetchTrainer(config, TrainerContext(None, logging.getLogger("hme.test.critic"), "cpu"))


def test_a_critic_above_the_bound_is_reported_once(caplog: pytest.LogCaptureFixture) -> None:
    trainer = _trainer([])
    try:
        assert trainer.sampler.max_reward == 2.0
        bound = trainer.agent.largest_return(trainer.sampler.max_reward)
        assert bound == pytest.approx(largest_return(2.0, 0.2, 4, 0.98))
        heads = [
            m
            for m in trainer.agent.critic.modules()
            if isinstance(m, torch.nn.Linear) and m.out_features == 1
        ]
        assert len(heads) == 2  # Q1 and Q2
        with torch.no_grad():
            for head in heads:
                head.bias += 10 * bound  # every Q value far above any possible return
        with caplog.at_level(logging.WARNING, logger="hme.test.critic"):
            first = trainer.train_epoch(1)
            second = trainer.train_epoch(2)
        assert first["q/mean"] > bound and second["q/mean"] > bound
        warnings = [r for r in caplog.records if "the critic diverges" in r.getMessage()]
        assert len(warnings) == 1
        assert warnings[0].getMessage().startswith("epoch 1: the critic diverges: mean Q")
        assert f"{bound:.1f}, the largest return possible" in warnings[0].getMessage()
    finally:
        trainer.close()


def test_a_sane_critic_and_the_sparse_reward_are_not_reported(caplog: pytest.LogCaptureFixture) -> None:
    trainer = _trainer(["trainer.her.reward=sparse"])
    try:
        assert trainer.sampler.max_reward == 1.0
        with caplog.at_level(logging.WARNING, logger="hme.test.critic"):
            metrics = trainer.train_epoch(1)
        assert metrics["q/mean"] < trainer.agent.largest_return(1.0)
        assert not [r for r in caplog.records if "the critic diverges" in r.getMessage()]
    finally:
        trainer.close()
